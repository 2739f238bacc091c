"""Time SGBMP's kernels alone, on buffers allocated once, so that the kernel's page supply
does not hide their own speed: `bench/sgbmp.py --profile` counts the first touch of the
0.36 GB cost volume in the block cost, and that of the aggregated cost S in the horizontal
pass, which writes S first.

The guided RGB 4K case of ``bench/sgbmp.py``; ``block_cost`` on its real features and bands,
then ``aggregate`` on the cost it wrote (also its parts: the horizontal pass and each
vertical sweep); each the minimum of ``--repeats`` calls, 2 threads. Then the smaller phases
on the same data: the selection on the aggregated cost, the band ranges, the pre-filter of one
view, both passes of the range dilation (which the block cost now makes row by row, included
in its time), and the speckle filter on the selection's median-filtered
disparity (``_sgbmp.speckle_filter`` where the build has it, else ``cv2.filterSpeckles``,
which such a build calls).

    python bench/sgbmp_kernels.py [--json bench/results/sgbmp_kernels.json]

Run it with ``PYTHONPATH`` pointing at another build's ``runtime/`` to time that build (with
that checkout's copy of this script, which calls that build's kernels).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _record import build, commit, machine, write_json
from sgbmp import PAPER, make_case


def best_of(repeats, call):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return min(times), times


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--json")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"))
    args = ap.parse_args(argv)
    from hrstereo import _sgbmp
    from hrstereo.sgbmp import SGBMP, _features, set_num_threads
    set_num_threads(2)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    data = np.load(make_case("4k", cache))
    m = SGBMP(num_disparities=1024, **PAPER)
    h, w = data["y"].shape
    lo, hi = m.ranges(h, w, data["y"], data["sigma"])
    r = m.block_size // 2
    fL, fR = _features(data["left"], m.pre_filter_cap), _features(data["right"], m.pre_filter_cap)
    off = np.empty(h * w + 1, np.int64)
    row_max, max_w = _sgbmp.band_offsets(lo, hi, off)
    total = int(off[-1])
    C = np.zeros(total + _sgbmp.CHUNK, np.uint16)
    S = np.zeros(total, np.uint16)
    C[:] = 1  # touched once, before any timing
    S[:] = 1
    block, block_all = best_of(args.repeats, lambda: _sgbmp.block_cost(
        fL, fR, 3, lo, hi, off, C, r, float(m.cost_scale), int(lo.min()), int(hi.max()),
        row_max))
    parts = []  # each call's horizontal pass, sweep from above, sweep from below

    def aggregate():  # which overwrites S
        phases = np.zeros(3)
        _sgbmp.aggregate(C, S, lo, hi, off, m.P1, m.P2, m.paths, row_max, max_w, int(C.max()),
                         phases)
        parts.append(phases.tolist())
    agg, agg_all = best_of(args.repeats, aggregate)
    built = build()
    print(f"{built}: block cost {block:.3f} s {[round(t, 3) for t in block_all]}, "
          f"aggregation {agg:.3f} s {[round(t, 3) for t in agg_all]} ({total / 1e6:.0f} M entries)")
    print("  aggregation parts (least of each): horizontal {:.3f} s, from above {:.3f} s, "
          "from below {:.3f} s".format(*np.min(parts, axis=0)))
    small = small_phases(m, data, lo, hi, S, off, max_w, r, args.repeats)
    for name, times in small.items():
        print(f"  {name:<22} {min(times):.4f} s {[round(t, 4) for t in times]}")
    if args.json:
        write_json(args.json, {"commit": commit(), "hrstereo": built, "machine": machine(),
                               "entries": total, "block_cost_s": block_all,
                               "aggregation_s": agg_all,
                               "aggregation_parts_s": {"horizontal": [p[0] for p in parts],
                                                       "from_above": [p[1] for p in parts],
                                                       "from_below": [p[2] for p in parts]},
                               "small_phases_s": small})
    return 0


def small_phases(m, data, lo, hi, S, off, max_w, r, repeats):
    """{phase: the seconds of each call}, every output allocated and touched once."""
    import cv2
    from hrstereo import _sgbmp
    y = np.ascontiguousarray(data["y"], np.float32)
    sigma = np.ascontiguousarray(data["sigma"], np.float32)
    h, w = lo.shape
    lo2, hi2, a, b, c, d = (np.ones_like(lo) for _ in range(6))
    left = np.ascontiguousarray(data["left"])
    feat = np.ones((h, 6, w), np.uint8)
    disp = np.empty((h, w), np.int16)
    _sgbmp.select(S, lo, hi, off, y, sigma, True, m.lambda_s, m.lambda_d, 0, m.disp12_max_diff,
                  m.min_disparity, disp, max_w)
    fixed = cv2.medianBlur(disp, 3)
    invalid = (m.min_disparity - 1) * 16
    labels = np.ones(fixed.size, np.int32)
    work = fixed.copy()

    def speckle():
        work[...] = fixed  # a copy of 25 MB inside the timing, the same for either filter
        if hasattr(_sgbmp, "speckle_filter"):
            _sgbmp.speckle_filter(work, invalid, m.speckle_window_size, 16 * m.speckle_range,
                                  labels)
        else:
            cv2.filterSpeckles(work, invalid, m.speckle_window_size, 16 * m.speckle_range)
    calls = {
        "selection": lambda: _sgbmp.select(S, lo, hi, off, y, sigma, True, m.lambda_s,
                                           m.lambda_d, 0, m.disp12_max_diff, m.min_disparity,
                                           disp, max_w),
        "band ranges": lambda: _sgbmp.band_ranges(y, sigma, True, m.lambda_b, m.max_band,
                                                  m.min_disparity, m.max_disparity, lo2, hi2),
        "pre-filter, one view": lambda: _sgbmp.prefilter(left.reshape(h, w * 3), 3,
                                                         max(m.pre_filter_cap, 15) | 1, feat),
        "range dilation": lambda: (_sgbmp.dilate_ranges(lo, hi, r, 0, a, b),
                                   _sgbmp.dilate_ranges(a, b, 0, r, c, d)),
        "speckle filter": speckle,
    }
    return {name: best_of(repeats, call)[1] for name, call in calls.items()}


if __name__ == "__main__":
    sys.exit(main())
