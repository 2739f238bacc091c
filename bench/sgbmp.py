"""Benchmark SGBMP against OpenCV's StereoSGBM on generated scenes with exact ground truth.

Two comparisons, each on the same pair in the same run (this machine is noisy, so the
figures that matter are the ratios):

1. ``4k``: a 4112x3008 scene whose true disparity spans ~100-1000 px, 1024 disparities, the
   paper's parameters. SGBMP searches y +- 3 sigma around a simulated guide; OpenCV searches
   everything in MODE_SGBM and MODE_SGBM_3WAY.
2. ``hh``: a 1028x752 scene, 256 disparities, full range: SGBMP (8 paths, cost_scale 1) against
   MODE_HH, for agreement and speed.

Each method runs in its own process so its peak memory is its own. Prints a table and writes
JSON (default ``bench/results/sgbmp.json``, with ``--grey`` ``sgbmp_grey.json``).

    python bench/sgbmp.py                 # both
    python bench/sgbmp.py --only hh       # the quick one
    python bench/sgbmp.py --profile [--threads 1 2]   # the 4K case phase by phase, a roofline
    python bench/sgbmp.py --profile --only hh         # the full-range case, phase by phase

``--profile`` runs the guided 4K case (``--only hh``: the full-range one, as it is timed against
MODE_HH) once per thread count, each in its own process, and
breaks SGBMP's time down by phase (``SGBMP.profile``). Beside each phase it gives the bytes it
moves to and from memory and the integer operations it does (a model, in ``phase_work``),
and the ratio of its time to the least that this machine allows: the larger of bytes over the
memory bandwidth and operations over the integer rate, both measured in the same process
(``machine_rates``). Table and JSON (default ``bench/results/sgbmp_profile.json``, with
``--grey`` ``sgbmp_profile_grey.json``; ``sgbmp_profile_hh.json`` and ``sgbmp_profile_hh_grey.json``
for the full-range case).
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

from _record import build, commit, machine, peak_rss_mb, write_json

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
    """Child process: run one method twice, save its disparity, print the times and the
    peak memory as JSON. The first call is the one-shot figure (fresh process: its large
    buffers cost the kernel's page clearing); the second is what a service that matches
    pair after pair spends on each (``warm_s``)."""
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

        def compute():  # OpenCV's own call only; the conversion below is not timed
            return sgbm.compute(left, right)

        def as_float(raw):
            d = raw.astype(np.float32) / 16
            d[raw < 0] = np.nan
            return d
    else:
        from hrstereo.sgbmp import SGBMP
        if method == "SGBMP-full":
            m, kw = SGBMP(num_disparities=num, cost_scale=1, **PAPER), {}
        else:
            m = SGBMP(num_disparities=num, prior=(method == "SGBMP"), **PAPER)
            kw = dict(y=data["y"], sigma=data["sigma"])

        def compute():
            return m.compute(left, right, **kw)

        def as_float(d):
            return d
    t0 = time.perf_counter()
    d = compute()
    walls = [time.perf_counter() - t0]
    peak = peak_rss_mb()  # the one-shot call's
    np.save(out_path, as_float(d))
    del d
    t0 = time.perf_counter()
    compute()
    walls.append(time.perf_counter() - t0)
    # the process's peak over both calls: the warm call reuses what the first kept
    print(json.dumps({"wall_s": walls[0], "warm_s": walls[1], "peak_rss_mb": peak,
                      "peak_rss_warm_mb": peak_rss_mb(), "compute_extra_mb": peak - base}))


def machine_rates(threads, path_bits=16):
    """This machine's roofs with ``threads`` threads, measured now: memory copy bandwidth
    (bytes read + written per second, numpy copies of 256 MiB per thread), the integer
    rate (``_sgbmp.integer_rate``: operations per second of a vectorised loop in cache) in
    32- and 16-bit lanes, and the path steps of ``path_bits`` one thread makes in cache."""
    import threading
    from hrstereo import _sgbmp
    n = 256 << 20
    pairs = [(np.ones(n, np.uint8), np.empty(n, np.uint8)) for _ in range(threads)]

    def concurrently(works):  # numpy's copy and the kernel release the GIL
        ts = [threading.Thread(target=w) for w in works]
        t0 = time.perf_counter()
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        return time.perf_counter() - t0

    copies = [lambda a=a, b=b: [np.copyto(b, a) for _ in range(4)] for a, b in pairs]
    copy_s = min(concurrently(copies) for _ in range(2))
    del pairs, copies
    rates, rates16 = [], []
    concurrently([lambda: rates.append(_sgbmp.integer_rate(32))] * threads)
    concurrently([lambda: rates16.append(_sgbmp.integer_rate(16))] * threads)
    return {"bandwidth_bytes_per_s": 2 * 4 * n * threads / copy_s,
            "integer_ops_per_s": float(sum(rates)),
            "integer_ops_per_s_16bit": float(sum(rates16)),
            "path_steps_per_s_one_thread": _sgbmp.path_step_rate(bits=path_bits),
            "path_bits": path_bits}


def phase_work(n, cn, E, E_V, E_E, paths):
    """{phase: (bytes to and from memory, integer operations)}: a model of what each phase
    of SGBMP must do on ``n`` pixels with ``E`` band entries (``E_V``, ``E_E``: the bands
    widened for the window's rows and columns), ``cn`` channels and ``paths`` directions.
    Row buffers that stay in cache are not counted as memory traffic."""
    k = 2 * cn  # pre-filtered features per pixel: x-derivative and intensity per channel
    # operations of one SGM path step per entry (hs_path_step, reading its neighbour in
    # place): 3 loads, each with an index test and a blend to INF outside the band, the
    # 4 minima and 2 sums of the recursion, the store and the running minimum
    step = 20
    vert = (paths - 2) // 2  # directions in each of the sweeps from above and from below
    return {
        "checks": (0, 0),
        "band ranges": (16 * n, 12 * n),
        "prefilter": (2 * n * cn + 2 * n * k + 8 * n * cn, 24 * n * cn),
        "offsets and buffers": (32 * n + 2 * E, 3 * n),
        # the bands dilated row by row (the hull of 2 r + 1 rows, then of a row's windows:
        # 56 operations a pixel), pixel costs over E_E, then the window sums slide: 3
        # operations an entry in each direction (the band edges, summed in full, are left
        # out), and the scaled store
        "block cost": (2 * n * k + 2 * E, 56 * n + 9 * k * E_E + 3 * E_V + 6 * E),
        "aggregation": (18 * E, (paths * step + 10) * E),
        "aggregation: horizontal": (6 * E, 2 * step * E + 2 * E),
        "aggregation: from_above": (6 * E, vert * step * E + 4 * E),
        "aggregation: from_below": (6 * E, vert * step * E + 4 * E),
        "selection": (2 * E + 18 * n, 6 * E + 40 * n),
        "median": (4 * n, 30 * n),
        "speckle": (12 * n, 20 * n),
        "to float": (8 * n, 3 * n),
    }


def profile_child(case_path, name, threads, out_json):
    """Child process of --profile: the roofs and SGBMP's phases with ``threads`` threads, on
    case ``name`` as ``run_one`` matches it (4k: guided; hh: full range)."""
    from hrstereo.sgbmp import SGBMP, _dilate_range, set_num_threads
    set_num_threads(threads)
    data = np.load(case_path)
    left, right, y, sigma = data["left"], data["right"], data["y"], data["sigma"]
    if GREY:
        left, right = (cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) for a in (left, right))
    if name == "hh":
        m, y, sigma = SGBMP(num_disparities=256, cost_scale=1, **PAPER), None, None
    else:
        m = SGBMP(num_disparities=1024, **PAPER)
    runs = [m.profile(left, right, y, sigma)[1] for _ in range(2)]
    timings = {k: min(r[k] for r in runs) for k in runs[0]}
    bits = int(timings.pop("aggregation: path cost bits", 32))  # older builds: 32-bit
    roofs = machine_rates(threads, bits)
    h, w = left.shape[:2]
    lo, hi = m.ranges(h, w, y, sigma)
    r = m.block_size // 2
    loV, hiV, _ = _dilate_range(lo, hi, r, 0)
    loE, hiE, _ = _dilate_range(loV, hiV, 0, r)
    E, E_V, E_E = (int(np.maximum(b - a, 0).sum(dtype=np.int64)) for a, b in
                   ((lo, hi), (loV, hiV), (loE, hiE)))
    work = phase_work(h * w, 1 if left.ndim == 2 else 3, E, E_V, E_E, m.paths)
    if threads >= 2:
        # the two sweeps run at once: on 2 threads one each, on more they share their rows'
        # blocks (then each time is both's). Each alone against every thread's roof would
        # count the other's thread as idle, so they are one phase, the later end its time.
        vertical, merged = "aggregation: vertical, both sweeps", {}
        for k, v in work.items():
            if k == "aggregation: from_above":
                merged[vertical] = tuple(map(sum, zip(v, work["aggregation: from_below"])))
            elif k != "aggregation: from_below":
                merged[k] = v
        work = merged
        timings[vertical] = max(timings["aggregation: from_above"],
                                timings["aggregation: from_below"])
    rows = {}
    for name, (nbytes, ops) in work.items():
        t = timings.get(name, 0.0)
        # the aggregation's lanes are as wide as its path costs
        rate = roofs["integer_ops_per_s_16bit" if bits == 16 and name.startswith("aggregation")
                     else "integer_ops_per_s"]
        bound = max(nbytes / roofs["bandwidth_bytes_per_s"], ops / rate)
        rows[name] = {"seconds": t, "bytes": nbytes, "ops": ops, "bound_s": bound,
                      "x_bound": t / bound if bound else None,
                      "limit": "memory" if nbytes / roofs["bandwidth_bytes_per_s"]
                      >= ops / rate else "arithmetic"}
    agg = [k for k in rows if k.startswith("aggregation: ")]
    total = sum(v for k, v in timings.items() if ": " not in k)
    Path(out_json).write_text(json.dumps({
        "threads": threads, "size": [w, h], "entries": E, "mean_band": E / (h * w),
        "roofs": roofs, "total_s": total, "aggregation_s": timings.get("aggregation"),
        "phases": rows, "aggregation_parts": agg}))


def run_profile(threads_list, cache, json_path, case_name="4k"):
    case = make_case(case_name, cache)
    grey = os.environ.get("HRSTEREO_BENCH_GREY") == "1"  # --grey sets it after GREY was read
    result = {"case": case_name, "input": "grey" if grey else "RGB", "commit": commit(),
              "hrstereo": build(), "machine": machine(opencv=cv2.__version__), "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        for t in threads_list:
            out = Path(tmp) / f"profile-{t}.json"
            print(f"[profile] {t} thread(s) ...", file=sys.stderr, flush=True)
            subprocess.run([sys.executable, __file__, "--profile-child", str(case), case_name,
                            str(t), str(out)], check=True)
            result["runs"].append(json.loads(out.read_text()))
    for run in result["runs"]:
        roofs = run["roofs"]
        w, h = run["size"]
        how = "full range" if case_name == "hh" else "guided"
        print(f"\n{w}x{h} {result['input']}, {how} (mean band {run['mean_band']:.1f}), "
              f"{run['threads']} thread(s): SGBMP {run['total_s']:.2f} s; memory "
              f"{roofs['bandwidth_bytes_per_s'] / 1e9:.1f} GB/s, integer "
              f"{roofs['integer_ops_per_s'] / 1e9:.1f} Gop/s (16-bit "
              f"{roofs['integer_ops_per_s_16bit'] / 1e9:.1f}), {roofs.get('path_bits', 32)}-bit "
              f"path steps {roofs['path_steps_per_s_one_thread'] / 1e9:.2f} G/s per thread")
        head = f"{'phase':<26}{'s':>8}{'% ':>6}{'GB':>8}{'Gop':>8}{'bound s':>9}{'x bound':>9}  limit"
        print(head)
        print("-" * len(head))
        for name, p in run["phases"].items():
            share = f"{100 * p['seconds'] / run['total_s']:6.1f}" if ": " not in name else " " * 6
            xb = f"{p['x_bound']:9.2f}" if p["x_bound"] else f"{'-':>9}"
            print(f"{name:<26}{p['seconds']:8.3f}{share}{p['bytes'] / 1e9:8.2f}"
                  f"{p['ops'] / 1e9:8.2f}{p['bound_s']:9.3f}{xb}  {p['limit']}")
    if len(result["runs"]) > 1:
        base = result["runs"][0]
        for run in result["runs"][1:]:
            print(f"{run['threads']} threads: {base['total_s'] / run['total_s']:.2f}x faster than "
                  f"{base['threads']}")
    write_json(json_path, result)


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
    head = f"{'method':<16}{'time s':>8}{'x ' + ref:>14}{'warm s':>8}{'x ' + ref:>14}{'peak MB':>9}{'valid %':>9}{'bad1 %':>8}{'bad2 %':>8}{'bad2+inv %':>11}{'avgErr':>8}"
    print(head)
    print("-" * len(head))
    for name, r in rows.items():
        ratio = r["wall_s"] / rows[ref]["wall_s"]
        warm = r["warm_s"] / rows[ref]["warm_s"]
        print(f"{name:<16}{r['wall_s']:>8.2f}{ratio:>14.3f}{r['warm_s']:>8.2f}{warm:>14.3f}{r['peak_rss_mb']:>9.0f}{r['valid_gt_pct']:>9.1f}"
              f"{r['bad1_pct']:>8.2f}{r['bad2_pct']:>8.2f}{r['bad2_all_pct']:>11.2f}{r['avg_err_px']:>8.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["4k", "hh"])
    ap.add_argument("--json", default="bench/results/sgbmp.json")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"),
                    help="where generated scenes are kept between runs")
    ap.add_argument("--grey", action="store_true", help="match the grey versions of the pairs")
    ap.add_argument("--profile", action="store_true", help="the 4K case (--only hh: the "
                    "full-range one) phase by phase, with a roofline (see the module's doc)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="thread counts of --profile (default 1 2)")
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    ap.add_argument("--profile-child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        case, method, num, out = args.child
        return run_one(case, method, int(num), out)
    if args.profile_child:
        case, name, threads, out = args.profile_child
        return profile_child(case, name, int(threads), out)

    if args.grey:
        os.environ["HRSTEREO_BENCH_GREY"] = "1"
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    if args.profile:
        default = "bench/results/sgbmp.json"
        name = args.only or "4k"
        own = "bench/results/sgbmp_profile{}{}.json".format("_hh" if name == "hh" else "",
                                                             "_grey" if args.grey else "")
        return run_profile(args.threads, cache, own if args.json == default else args.json, name)
    if args.grey and args.json == "bench/results/sgbmp.json":
        args.json = "bench/results/sgbmp_grey.json"  # the RGB results stay
    result = {"input": "grey" if args.grey else "RGB", "commit": commit(), "hrstereo": build(),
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
                            "time_ratio_vs_MODE_HH": stats["SGBMP-full"]["wall_s"] / stats["MODE_HH"]["wall_s"],
                            "warm_time_ratio_vs_MODE_HH":
                                stats["SGBMP-full"]["warm_s"] / stats["MODE_HH"]["warm_s"]}
        if args.only in (None, "4k"):
            rows = run_case("4k", ["SGBMP", "SGBMP-noprior", "MODE_SGBM", "MODE_SGBM_3WAY"], 1024, cache, tmp)
            stats = {k: v[0] for k, v in rows.items()}
            table(f"4112x3008 {'grey' if args.grey else 'RGB'}, 1024 disparities (SGBMP: guide y +- 3 sigma)",
                  stats, "MODE_SGBM")
            r = {m: stats["SGBMP"]["wall_s"] / stats[m]["wall_s"] for m in ("MODE_SGBM", "MODE_SGBM_3WAY")}
            rw = {m: stats["SGBMP"]["warm_s"] / stats[m]["warm_s"] for m in ("MODE_SGBM", "MODE_SGBM_3WAY")}
            print(f"SGBMP time / MODE_SGBM = {r['MODE_SGBM']:.3f} one-shot, {rw['MODE_SGBM']:.3f} warm "
                  f"(target {'0.04' if args.grey else '0.05'}); / MODE_SGBM_3WAY = {r['MODE_SGBM_3WAY']:.3f}; "
                  f"peak {stats['SGBMP']['peak_rss_mb'] * 2**20 / 1e9:.2f} GB, "
                  f"{stats['SGBMP']['peak_rss_warm_mb'] * 2**20 / 1e9:.2f} GB over both calls "
                  f"(target <= 1.2 GB)")
            result["4k"] = {"methods": stats, "time_ratio": r, "warm_time_ratio": rw}
    print()
    write_json(args.json, result)


if __name__ == "__main__":
    sys.exit(main())
