"""What fresh memory costs on this machine, and how much of an SGBMP call it is.

Two measurements, each in a process of its own:
- **pages**: the first touch of a 0.36 GB array (the size of the 4K case's cost volume), then
  a new array of the same size straight after the first is freed, and again after a pause;
- **calls**: ``SGBMP.profile`` on the guided RGB 4K case of ``bench/sgbmp.py``, called
  back to back and then with pauses between the calls.

Freed memory that a process takes again at once costs only the kernel's zeroing. Where the
machine is a VM whose balloon reports free pages to the host (virtio-balloon's free page
reporting, which this one has), pages freed for more than about two seconds go back to the
host, and the next touch faults each of them in from there. The figures say how much of a
call's time that is here, and so how much would be gone on hardware without a hypervisor.

    python bench/page_supply.py [--json bench/results/page_supply.json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _record import build, commit, machine, training_paused, write_json
from sgbmp import PAPER, make_case

NBYTES = 360_000_000


def touch_s():
    t0 = time.perf_counter()
    a = np.empty(NBYTES // 2, np.uint16)
    a[:] = 1
    return time.perf_counter() - t0


def pages_child(pause):
    first = touch_s()
    again = touch_s()  # the first array is freed before this one is taken
    time.sleep(pause)
    after_pause = touch_s()
    return {"first_touch_s": first, "straight_after_free_s": again,
            f"after_{pause:g}_s_pause_s": after_pause}


def calls_child(case, pause, calls):
    from hrstereo.sgbmp import SGBMP
    data = np.load(case)
    m = SGBMP(num_disparities=1024, **PAPER)

    def one():
        t0 = time.perf_counter()
        m.profile(data["left"], data["right"], data["y"], data["sigma"])
        return time.perf_counter() - t0
    first = one()
    back_to_back = [one() for _ in range(calls)]
    paused = []
    for _ in range(calls):
        time.sleep(pause)
        paused.append(one())
    return {"first_s": first, "back_to_back_s": back_to_back, f"after_{pause:g}_s_pause_s": paused}


def balloon_reports_free_pages():
    """Whether a virtio balloon here offers free page reporting (feature bit 5), or None where
    there is no balloon."""
    for dev in Path("/sys/bus/virtio/devices").glob("*"):
        try:
            if (dev / "driver").resolve().name == "virtio_balloon":
                return (dev / "features").read_text()[5] == "1"
        except OSError:
            continue
    return None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="bench/results/page_supply.json")
    ap.add_argument("--pause", type=float, default=4.0, help="seconds between calls")
    ap.add_argument("--calls", type=int, default=3)
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"))
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        kind, case = args.child
        out = pages_child(args.pause) if kind == "pages" else calls_child(case, args.pause, args.calls)
        print(json.dumps(out))
        return 0
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    case = str(make_case("4k", cache))
    result = {"commit": commit(), "hrstereo": build(), "machine": machine(),
              "free_page_reporting": balloon_reports_free_pages(), "pause_s": args.pause}
    with training_paused():
        for kind in ("pages", "calls"):
            r = subprocess.run([sys.executable, __file__, "--child", kind, case, "--pause",
                                str(args.pause), "--calls", str(args.calls)],
                               capture_output=True, text=True, check=True)
            result[kind] = json.loads(r.stdout.strip().splitlines()[-1])
            print(kind, json.dumps(result[kind]), flush=True)
    p = result["pages"]
    print(f"0.36 GB: first touch {p['first_touch_s']:.3f} s, straight after a free "
          f"{p['straight_after_free_s']:.3f} s, after a {args.pause:g} s pause "
          f"{p[f'after_{args.pause:g}_s_pause_s']:.3f} s (free page reporting: "
          f"{result['free_page_reporting']})")
    c = result["calls"]
    print(f"SGBMP 4K RGB: first {c['first_s']:.2f} s, back to back "
          f"{min(c['back_to_back_s']):.2f} s (best), after pauses "
          f"{min(c[f'after_{args.pause:g}_s_pause_s']):.2f} s (best)")
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
