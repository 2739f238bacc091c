"""Pair after pair in one process, as the service matches them: SGBMP on the 4K bench case of
``bench/sgbmp.py`` (``--what sgbmp``) or the whole pipeline on the demo's pair of
``bench/pipeline.py`` (``--what pipeline``), ``--calls`` times with ``--pause`` seconds between
calls (a trigger's rate). Prints each call's seconds, the median of the calls after the first,
and the process's peak RSS; writes them as JSON. Run it with ``PYTHONPATH`` pointing at another
build's ``runtime/`` to compare builds in turn:

    python bench/repeat_calls.py --grey --pause 2 --json /tmp/new.json
    PYTHONPATH=/other/runtime python bench/repeat_calls.py --grey --pause 2 --json /tmp/old.json
"""
from __future__ import annotations

import argparse
import hashlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from _record import build, commit, machine, peak_rss_mb, write_json


def _calls(run, n, pause):
    out, times = None, []
    for i in range(n):
        if i:
            time.sleep(pause)
        out = None  # the last result goes first, as a service's would after writing it
        t0 = time.perf_counter()
        out = run()
        times.append(time.perf_counter() - t0)
    return times, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--what", choices=["sgbmp", "pipeline"], default="sgbmp")
    ap.add_argument("--grey", action="store_true", help="sgbmp: the grey versions of the pair")
    ap.add_argument("--phases", action="store_true",
                    help="sgbmp: each call through SGBMP.profile, its phases' seconds recorded")
    ap.add_argument("--calls", type=int, default=5)
    ap.add_argument("--pause", type=float, default=2.0)
    ap.add_argument("--json", default="bench/results/repeat_calls.json")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"))
    args = ap.parse_args(argv)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    if args.what == "sgbmp":
        from sgbmp import PAPER, make_case
        from hrstereo.sgbmp import SGBMP
        data = np.load(make_case("4k", cache))
        left, right, y, sigma = data["left"], data["right"], data["y"], data["sigma"]
        if args.grey:
            left, right = (cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) for a in (left, right))
        m = SGBMP(num_disparities=1024, **PAPER)
        phases = []

        def run():
            if not args.phases:
                return m.compute(left, right, y=y, sigma=sigma)
            d, t = m.profile(left, right, y, sigma)
            phases.append(t)
            return d

        times, d = _calls(run, args.calls, args.pause)
    else:
        from pipeline import make_case
        from hrstereo.pipeline import Pipeline
        data = np.load(make_case((4112, 3008), 11, cache))
        left, right = data["left"], data["right"]
        pipe = Pipeline(num_disparities=1024)
        times, r = _calls(lambda: pipe.process(left, right), args.calls, args.pause)
        d = r.disparity_dense
        phases = None
    later = statistics.median(times[1:]) if len(times) > 1 else None
    result = {"what": args.what, "grey": args.grey, "pause_s": args.pause, "calls_s": times,
              "median_after_first_s": later, "peak_rss_mb": peak_rss_mb(),
              "output_sha1": hashlib.sha1(np.ascontiguousarray(d).tobytes()).hexdigest(),
              "phases_s": phases or None, "commit": commit(),
              "build": build(), "machine": machine()}
    print(f"{args.what}{' grey' if args.grey else ''}, pause {args.pause} s: calls "
          + " ".join(f"{t:.2f}" for t in times)
          + (f" s; median after the first {later:.2f} s" if later is not None else " s")
          + f"; peak {result['peak_rss_mb']:.0f} MiB; output {result['output_sha1'][:12]}")
    for name in ("block cost", "aggregation: horizontal") if phases else ():
        print(f"  {name}: " + " ".join(f"{t[name]:.3f}" for t in phases) + " s")
    write_json(args.json, result)


if __name__ == "__main__":
    sys.exit(main())
