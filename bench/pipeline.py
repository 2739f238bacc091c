"""Benchmark the whole pipeline against OpenCV's StereoSGBM on the demo's 4112x3008 scene.

On the same pair, in the same run, each method in its own process (so peak memory is its own):

- ``pipeline-psmnu``, ``pipeline-coarse``, ``pipeline-fused``: :class:`hrstereo.pipeline.Pipeline`,
  guidance included, with that guide over 1024 disparities (PSMNU: the built-in model or
  ``--model``; where no model is installed, the simulated guide of the demo, and the table says
  so); ``pipeline``: the default guide;
- ``MODE_SGBM`` and ``MODE_SGBM_3WAY``: ``cv2.StereoSGBM`` with the paper's parameters over
  1024 disparities.

Reports time and peak RSS per stage of the pipeline (RSS sampled every 5 ms), the methods' times
as ratios to MODE_SGBM (a fresh process's first pair, and ``warm``: the same pair again in that
process, as a service's next pair), and valid % / bad1 / bad2 / avgErr against the exact ground truth (valid %
among the pixels visible in both views), for the pipeline both at the default ``min_confidence``
and with every matched pixel (the ``dense`` rows: the same run, before the threshold), and the
figures at other thresholds read off the same run's confidence map. The training process in
``runs/train.pid`` (if any) is
paused with SIGSTOP while timing and always resumed. Writes ``bench/results/pipeline.json``.

    python bench/pipeline.py
    python bench/pipeline.py --size 1028x752      # a quick run
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from _record import build, commit, machine, peak_rss_mb, training_paused, write_json

OPENCV_MODES = ("MODE_SGBM", "MODE_SGBM_3WAY")
#: min_confidence values read off the pipeline's confidence map of the same run.
THRESHOLDS = (0.3, 0.45, 0.6, 0.7, 0.8, 0.9, 0.95)


def make_case(size, seed, cache):
    """The demo scene (and its simulated guide) cached as .npz."""
    from hrstereo.guidance import simulated_guide
    from hrstereo.synthetic import make_scene
    w, h = size
    path = cache / f"demo-{w}x{h}-{seed}.npz"
    if not path.exists():
        s = make_scene(h, w, seed=seed)
        y, sigma = simulated_guide(s.disparity_visible, seed=seed)
        np.savez(path, left=s.left, right=s.right, gt=s.disparity, y=y, sigma=sigma)
    return path


class RssSampler(threading.Thread):
    """Samples this process's resident memory every ``period`` s into ``samples`` (t, bytes)."""

    def __init__(self, period=0.005):
        super().__init__(daemon=True)
        self.period, self.samples, self.stop = period, [], threading.Event()
        self.page = os.sysconf("SC_PAGE_SIZE")

    def run(self):
        with open("/proc/self/statm") as f:
            while not self.stop.is_set():
                f.seek(0)
                self.samples.append((time.perf_counter(), int(f.read().split()[1]) * self.page))
                time.sleep(self.period)


def _peak(samples, a, b):
    """Largest sample within [a, b]; for a stage shorter than the period, the one just before b."""
    inside = [m for t, m in samples if a <= t <= b]
    return max(inside) if inside else next((m for t, m in reversed(samples) if t <= b), 0)


def child(case_path, method, model, out_path):
    """Run one method; save its disparity; print time and memory as JSON."""
    data = np.load(case_path)
    left, right = data["left"], data["right"]
    num = 1024 if left.shape[1] >= 2048 else -(-int(np.nanmax(data["gt"]) + 1) // 16) * 16
    if method in OPENCV_MODES:
        # the same OpenCV run as bench/sgbmp.py (paper's parameters); it saves and prints itself
        import sgbmp as sgbmp_bench  # bench/sgbmp.py: this script's folder is sys.path[0]
        return sgbmp_bench.run_one(case_path, method, num, out_path)
    from hrstereo.errors import ModelError
    from hrstereo.guidance import FixedGuide
    from hrstereo.pipeline import Pipeline
    sampler = RssSampler()
    sampler.start()
    row = {}
    name = method.partition("-")[2] or None  # "pipeline-coarse" -> "coarse"
    try:
        pipe = Pipeline(model=model if name != "coarse" else None, guide=name, num_disparities=num)
        guide = pipe.describe()["guide"]
    except ModelError as e:
        print(f"no model ({e}); using the simulated guide", file=sys.stderr)
        pipe, guide = Pipeline(guide=FixedGuide(data["y"], data["sigma"])), "simulated"
    small = (slice(0, 256), slice(0, 320))  # warm-up: sessions, thread pools, page faults
    if guide != "simulated":
        Pipeline(guide=pipe.guide).process(np.ascontiguousarray(left[small]),
                                           np.ascontiguousarray(right[small]))
    t0 = time.perf_counter()
    r = pipe.process(left, right)
    wall = time.perf_counter() - t0
    d = r.disparity
    np.save(str(out_path) + ".dense.npy", r.disparity_dense)
    np.save(str(out_path) + ".conf.npy", r.confidence)
    edges, acc = {}, t0
    for stage, sec in r.timings.items():
        if stage != "total":
            edges[stage] = (acc, acc + sec)
            acc += sec
    row["guide"] = guide
    row["num_disparities"] = r.num_disparities
    row["stages"] = {k: {"s": b - a, "peak_rss_mb": _peak(sampler.samples, a, b) / 2**20}
                     for k, (a, b) in edges.items()}
    sampler.stop.set()
    sampler.join()
    row.update(wall_s=wall, peak_rss_mb=peak_rss_mb())
    np.save(out_path, d)
    del r, d
    # the next pair of a service or a batch: its buffers come from a process that has run one
    t0 = time.perf_counter()
    pipe.process(left, right)
    row["warm_s"] = time.perf_counter() - t0
    print(json.dumps(row))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="4112x3008")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--model", help="PSMNU ONNX model (default: the built-in one)")
    ap.add_argument("--methods", default="pipeline-psmnu,pipeline-coarse,pipeline-fused,"
                    "MODE_SGBM,MODE_SGBM_3WAY")
    ap.add_argument("--json", default="bench/results/pipeline.json")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"))
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        case, method, model, out = args.child
        return child(case, method, None if model == "-" else model, out)

    from hrstereo.demo import errors_against
    size = tuple(int(v) for v in args.size.lower().split("x"))
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    case = make_case(size, args.seed, cache)
    gt = np.load(case)["gt"]
    methods = args.methods.split(",")
    rows, sweeps = {}, {}
    with training_paused() as paused:
        load = os.getloadavg()
        with tempfile.TemporaryDirectory() as tmp:
            for m in methods:
                print(f"{m} ...", file=sys.stderr, flush=True)
                out = Path(tmp) / f"{m}.npy"
                res = subprocess.run([sys.executable, __file__, "--child", str(case), m, args.model or "-",
                                      str(out)], check=True, capture_output=True, text=True)
                sys.stderr.write(res.stderr)
                row = json.loads(res.stdout.strip().splitlines()[-1])
                row.update(errors_against(np.load(out), gt))
                rows[m] = row
                dense = Path(str(out) + ".dense.npy")
                if dense.exists():
                    rows[m + " dense"] = {**row, **errors_against(np.load(dense), gt)}
                    conf, d = np.load(str(out) + ".conf.npy"), np.load(dense)
                    sweeps[m] = {t: errors_against(np.where(conf >= t, d, np.nan), gt)
                                 for t in THRESHOLDS}
    ref = rows.get("MODE_SGBM")
    for r in rows.values():
        r["x_MODE_SGBM"] = r["wall_s"] / ref["wall_s"] if ref else None
        r["x_MODE_SGBM_warm"] = r["warm_s"] / ref["warm_s"] if ref else None
    print(f"\n{size[0]}x{size[1]}, seed {args.seed}; training paused: {paused}")
    head = (f"{'method':<34}{'time s':>8}{'x SGBM':>8}{'warm s':>8}{'x SGBM':>8}{'peak MB':>9}"
            f"{'valid %':>9}{'bad1 %':>8}"
            f"{'bad2 %':>8}{'bad2+inv %':>11}{'avgErr':>8}")
    print(head + "\n" + "-" * len(head))
    for name, r in rows.items():
        label = f"{name} ({r['guide']} guide)" if "guide" in r else name
        ratio = f"{r['x_MODE_SGBM']:.3f}" if r["x_MODE_SGBM"] is not None else "-"
        warm = f"{r['x_MODE_SGBM_warm']:.3f}" if r["x_MODE_SGBM_warm"] is not None else "-"
        print(f"{label:<34}{r['wall_s']:>8.2f}{ratio:>8}{r['warm_s']:>8.2f}{warm:>8}"
              f"{r['peak_rss_mb']:>9.0f}{r['valid_gt_pct']:>9.2f}"
              f"{r['bad1_pct']:>8.2f}{r['bad2_pct']:>8.2f}{r['bad2_all_pct']:>11.2f}{r['avg_err_px']:>8.3f}")
    for name, sweep in sweeps.items():
        print(f"\n{name}: other min_confidence values on the same run (valid %, bad2 % of "
              "valid, avgErr px)")
        for t, e in sweep.items():
            print(f"  {t:4.2f}  {e['valid_gt_pct']:6.2f}  {e['bad2_pct']:6.3f}  "
                  f"{e['avg_err_px']:6.3f}")
    for name, r in rows.items():
        if "stages" in r and not name.endswith(" dense"):
            print(f"\n{name + ' stage':<24}{'time s':>8}{'peak MB':>9}")
            for k, v in r["stages"].items():
                print(f"{k:<24}{v['s']:>8.3f}{v['peak_rss_mb']:>9.0f}")
    write_json(args.json, {"size": list(size), "seed": args.seed, "commit": commit(),
                           "build": build(), "training_paused": paused,
                           "machine": machine(load, opencv=cv2.__version__, numpy=np.__version__),
                           "methods": rows, "min_confidence_sweep": sweeps})
    return 0


if __name__ == "__main__":
    sys.exit(main())
