"""The trigger rate this machine sustains, per frame size and raw format (issue 14, defect 12).

Two measurements, side by side:

1. **The raw store alone** (:func:`hrstereo.service.raw_store.time_save`, the same function that
   ``hrstereo serve --check`` times before it warns): seconds per pair for each size, colour or
   mono, PNG or TIFF, on the folder given (default: a temporary folder on ``/tmp``'s disk). The
   sustainable rate is 0.8 / that time (``preflight.RATE_HEADROOM``).
2. **The whole service** (``bench/service.py``: the pty board, both emulated pylon cameras, the
   raw store, the pipeline) at a few rates around that prediction, for ``--soak`` seconds each:
   pairs triggered, captured, lost, and the last "raw writer behind" reading, to show where the
   prediction holds and where something else (the pairer, the cameras' grab) limits first.

    python bench/capacity.py                     # about 4 minutes
    python bench/capacity.py --no-soak           # the raw store only, about 1 minute
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from _record import commit, machine, training_paused, write_json

SIZES = ((640, 480), (1024, 768), (2056, 1504), (4112, 3008))
#: (size, colour, rate) soaks of the whole service, chosen around the raw store's prediction
SOAKS = (((640, 480), "BGR", 10), ((640, 480), "BGR", 20), ((640, 480), "BGR", 30),
         ((1024, 768), "BGR", 4), ((1024, 768), "BGR", 8), ((2056, 1504), "mono", 2))


def raw_store_table(folder, repeat):
    from hrstereo.service.preflight import RATE_HEADROOM
    from hrstereo.service.raw_store import time_save
    rows = []
    for w, h in SIZES:
        for channels in (3, 1):
            for fmt in ("png", "tiff"):
                s = time_save(folder, w, h, channels, fmt, repeat=repeat)
                rows.append({"size": f"{w}x{h}", "colour": "BGR" if channels == 3 else "mono",
                             "format": fmt, "ms_per_pair": round(1e3 * s, 1),
                             "sustainable_hz": round(RATE_HEADROOM / s, 2)})
                print(f"  raw store {w}x{h} {rows[-1]['colour']} {fmt}: "
                      f"{rows[-1]['ms_per_pair']} ms/pair", file=sys.stderr)
    return rows


def soak(size, colour, rate, seconds):
    import service as soak_bench  # bench/service.py
    with tempfile.TemporaryDirectory(prefix="hrstereo-capacity-") as tmp:
        out = Path(tmp) / "soak.json"
        argv = ["--duration", str(seconds), "--rate", str(rate), "--size", f"{size[0]}x{size[1]}",
                "--queue-size", "2", "--peer-runs", "1", "--json", str(out)]
        if colour == "mono":
            argv.append("--mono")
        soak_bench.main(argv)
        r = json.loads(out.read_text())
        log = out.with_suffix(".log").read_text()
    behind = [ln for ln in log.splitlines() if "behind" in ln]
    return {"size": f"{size[0]}x{size[1]}", "colour": colour, "rate_hz": rate,
            "triggered": r["triggered"], "captured": r["captured"], "lost": r["raw_lost"],
            "lost_pct": round(100 * r["raw_lost"] / max(1, r["triggered"]), 1),
            "unmatched": r["service_counters"].get("unmatched"),
            "latency_p95_ms": round(r["latency_ms"]["p95"], 1),
            "latency_max_ms": round(r["latency_ms"]["max"], 1),
            "behind_lines": len(behind), "last_behind": behind[-1][-120:] if behind else ""}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default=None, help="folder to time the raw store on (the data disk)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--soak", type=float, default=20.0, help="seconds per service soak")
    ap.add_argument("--no-soak", action="store_true")
    ap.add_argument("--json", default="bench/results/capacity.json")
    args = ap.parse_args(argv)
    os.environ.setdefault("PYLON_CAMEMU", "2")
    with training_paused() as paused, tempfile.TemporaryDirectory() as tmp:
        table = raw_store_table(args.dir or tmp, args.repeat)
        soaks = [] if args.no_soak else [soak(*s, args.soak) for s in SOAKS]
    print("\n| frames | raw format | ms per pair | sustainable Hz (0.8 / time) |")
    print("|---|---|---:|---:|")
    for r in table:
        print(f"| {r['size']} {r['colour']} | {r['format']} | {r['ms_per_pair']} | "
              f"{r['sustainable_hz']} |")
    if soaks:
        print("\n| service soak | Hz | triggered | captured | lost % | p95 / max latency ms | "
              "'behind' lines |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for r in soaks:
            print(f"| {r['size']} {r['colour']} png | {r['rate_hz']} | {r['triggered']} | "
                  f"{r['captured']} | {r['lost_pct']} | {r['latency_p95_ms']} / "
                  f"{r['latency_max_ms']} | {r['behind_lines']} |")
    write_json(args.json, {"raw_store": table, "soaks": soaks, "soak_s": args.soak,
                           "training_paused": paused, "commit": commit(),
                           "machine": machine(opencv=cv2.__version__, numpy=np.__version__)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
