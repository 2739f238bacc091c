"""Benchmark SGBMP against OpenCV's StereoSGBM on generated scenes with exact ground truth.

Two comparisons, each on the same pair in the same run (this machine is noisy, so the
figures that matter are the ratios):

1. ``4k``: a 4112x3008 scene whose true disparity spans ~100-1000 px, 1024 disparities, the
   paper's parameters. SGBMP searches y +- 3 sigma around a simulated guide; OpenCV searches
   everything in MODE_SGBM and MODE_SGBM_3WAY.
2. ``hh``: a 1028x752 scene, 256 disparities, full range: SGBMP (8 paths, cost_scale 1) against
   MODE_HH, for agreement and speed.

Each method runs in its own process so its peak memory is its own. Prints a table and writes
JSON (default ``bench/results/sgbmp.json``).

    python bench/sgbmp.py                 # both
    python bench/sgbmp.py --only hh       # the quick one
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

import cv2
import numpy as np

from _record import commit, machine, peak_rss_mb, write_json

PAPER = dict(block_size=7, P1=1000, P2=4000, disp12_max_diff=2, pre_filter_cap=31,
             uniqueness_ratio=10, speckle_window_size=39, speckle_range=4)
GREY = os.environ.get("HRSTEREO_BENCH_GREY") == "1"  # set by --grey for the child processes
OPENCV_MODES = {"MODE_SGBM": cv2.STEREO_SGBM_MODE_SGBM, "MODE_SGBM_3WAY": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
                "MODE_HH": cv2.STEREO_SGBM_MODE_HH}


def make_case(name, cache):
    """Generate (or load) a case: left, right, true disparity and the guide."""
    from hrstereo.guidance import simulated_guide
    from hrstereo.synthetic import make_scene
    path = cache / f"{name}.npz"
    if path.exists():
        return path
    if name == "4k":
        sc = make_scene(3008, 4112, seed=11)
    else:
        sc = make_scene(752, 1028, seed=12, min_disparity=25, max_disparity=240)
    y, sigma = simulated_guide(sc.disparity_visible)
    np.savez(path, left=sc.left, right=sc.right, gt=sc.disparity, y=y, sigma=sigma)
    return path


def run_one(case_path, method, num, out_path):
    """Child process: run one method, save its disparity, print time and memory as JSON."""
    data = np.load(case_path)
    left, right = data["left"], data["right"]
    if GREY:
        left, right = (cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) for a in (left, right))
    base = peak_rss_mb()
    if method.startswith("MODE_"):
        sgbm = cv2.StereoSGBM_create(
            minDisparity=0, numDisparities=num, blockSize=PAPER["block_size"], P1=PAPER["P1"],
            P2=PAPER["P2"], disp12MaxDiff=PAPER["disp12_max_diff"], preFilterCap=PAPER["pre_filter_cap"],
            uniquenessRatio=PAPER["uniqueness_ratio"], speckleWindowSize=PAPER["speckle_window_size"],
            speckleRange=PAPER["speckle_range"], mode=OPENCV_MODES[method])
        t0 = time.perf_counter()
        raw = sgbm.compute(left, right)
        wall = time.perf_counter() - t0
        d = raw.astype(np.float32) / 16
        d[raw < 0] = np.nan
    else:
        from hrstereo.sgbmp import SGBMP
        if method == "SGBMP-full":
            m, kw = SGBMP(num_disparities=num, cost_scale=1, **PAPER), {}
        else:
            m = SGBMP(num_disparities=num, prior=(method == "SGBMP"), **PAPER)
            kw = dict(y=data["y"], sigma=data["sigma"])
        t0 = time.perf_counter()
        d = m.compute(left, right, **kw)
        wall = time.perf_counter() - t0
    peak = peak_rss_mb()
    np.save(out_path, d)
    print(json.dumps({"wall_s": wall, "peak_rss_mb": peak, "compute_extra_mb": peak - base}))


def metrics(d, gt):
    from hrstereo.demo import errors_against  # the Middlebury definitions, in the demo's keys
    return errors_against(d, gt)


def run_case(name, methods, num, cache, tmp):
    case = make_case(name, cache)
    gt = np.load(case)["gt"]
    rows = {}
    for method in methods:
        out = Path(tmp) / f"{name}-{method}.npy"
        print(f"[{name}] {method} ...", file=sys.stderr, flush=True)
        res = subprocess.run([sys.executable, __file__, "--child", str(case), method, str(num), str(out)],
                             check=True, capture_output=True, text=True)
        row = json.loads(res.stdout.strip().splitlines()[-1])
        d = np.load(out)
        row.update(metrics(d, gt))
        rows[method] = (row, d)
    return rows


def table(title, rows, ref):
    print(f"\n{title}")
    head = f"{'method':<16}{'time s':>8}{'x ' + ref:>14}{'peak MB':>9}{'valid %':>9}{'bad1 %':>8}{'bad2 %':>8}{'bad2+inv %':>11}{'avgErr':>8}"
    print(head)
    print("-" * len(head))
    for name, r in rows.items():
        ratio = r["wall_s"] / rows[ref]["wall_s"]
        print(f"{name:<16}{r['wall_s']:>8.2f}{ratio:>14.3f}{r['peak_rss_mb']:>9.0f}{r['valid_gt_pct']:>9.1f}"
              f"{r['bad1_pct']:>8.2f}{r['bad2_pct']:>8.2f}{r['bad2_all_pct']:>11.2f}{r['avg_err_px']:>8.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["4k", "hh"])
    ap.add_argument("--json", default="bench/results/sgbmp.json")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"),
                    help="where generated scenes are kept between runs")
    ap.add_argument("--grey", action="store_true", help="match the grey versions of the pairs")
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        case, method, num, out = args.child
        return run_one(case, method, int(num), out)

    if args.grey:
        os.environ["HRSTEREO_BENCH_GREY"] = "1"
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    result = {"input": "grey" if args.grey else "RGB", "commit": commit(),
              "machine": machine(opencv=cv2.__version__)}
    with tempfile.TemporaryDirectory() as tmp:
        if args.only in (None, "hh"):
            rows = run_case("hh", ["SGBMP-full", "MODE_HH"], 256, cache, tmp)
            a, b = rows["SGBMP-full"][1], rows["MODE_HH"][1]
            both = np.isfinite(a) & np.isfinite(b)
            stats = {k: v[0] for k, v in rows.items()}
            table(f"1028x752 {'grey' if args.grey else 'RGB'}, 256 disparities, full range", stats, "MODE_HH")
            agree = float((np.abs(a - b)[both] <= 1).mean() * 100)
            print(f"agreement with MODE_HH where both are valid: {agree:.2f}% within 1 px")
            result["hh"] = {"methods": stats, "agreement_within_1px_pct": agree,
                            "time_ratio_vs_MODE_HH": stats["SGBMP-full"]["wall_s"] / stats["MODE_HH"]["wall_s"]}
        if args.only in (None, "4k"):
            rows = run_case("4k", ["SGBMP", "SGBMP-noprior", "MODE_SGBM", "MODE_SGBM_3WAY"], 1024, cache, tmp)
            stats = {k: v[0] for k, v in rows.items()}
            table(f"4112x3008 {'grey' if args.grey else 'RGB'}, 1024 disparities (SGBMP: guide y +- 3 sigma)",
                  stats, "MODE_SGBM")
            r = {m: stats["SGBMP"]["wall_s"] / stats[m]["wall_s"] for m in ("MODE_SGBM", "MODE_SGBM_3WAY")}
            print(f"SGBMP time / MODE_SGBM = {r['MODE_SGBM']:.3f} (target <= 0.25); "
                  f"/ MODE_SGBM_3WAY = {r['MODE_SGBM_3WAY']:.3f} (target <= 0.5); "
                  f"peak {stats['SGBMP']['peak_rss_mb'] / 1024:.2f} GiB (target <= 2)")
            result["4k"] = {"methods": stats, "time_ratio": r}
    print()
    write_json(args.json, result)


if __name__ == "__main__":
    sys.exit(main())
