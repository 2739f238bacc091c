"""Benchmark cloud-eval: 1 M predicted points against a 5 M-point reference scan, radius 0.05 m.

A metre-scale inspection scene (a 4 x 3 m floor, two 2.5 m walls, a 1 m box, a 0.15 m pipe):
the reference is a survey-like scan with 1 mm noise; the prediction has 4 mm noise, 1% outliers
up to 0.1 m off the surface and 0.5% points where the scan has nothing. In the same run, each in
its own process (so peak memory, VmHWM, is its own):

- ``cloud-eval``: :func:`hrstereo.eval.cloud.point_to_plane` (KD-trees built inside the timing)
  and :func:`summarize`;
- ``cloud-eval CLI``: ``run_cloud_eval`` from the PLY files to the written report (reading,
  histogram, coloured cloud and JSON included);
- ``cKDTree NN`` (the peer): one :class:`scipy.spatial.cKDTree` nearest-neighbour query per point,
  the plain point-to-point distance, over the same clouds;
- ``read_ply``: reading a 12 M-point binary PLY (one 4K frame; ``--frame``), against
  ``np.fromfile`` of the same bytes.

Each method runs once at a small size first (imports, thread pools), then once timed; ``--repeat``
times it more and reports the median. Besides the wall time, the table gives the CPU time of all the
process's threads: on this shared 2-core machine the wall time depends on what else runs, and the
CPU time bounds the wall time on one idle core. The training process in ``runs/train.pid`` is paused
with SIGSTOP while timing and always resumed. Writes ``bench/results/cloud_eval.json``.

    python bench/cloud_eval.py
    python bench/cloud_eval.py --pred 100000 --ref 500000     # a quick run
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

from _record import commit, machine, peak_rss_mb, training_paused, write_json

RADIUS = 0.05
METHODS = ("cloud-eval", "cloud-eval CLI", "cKDTree NN", "read_ply", "np.fromfile")


def _surfaces(n, rng):
    """n points uniform by area on the scene's surfaces, and each point's unit normal."""
    quads = [((0, 0, 0), (4, 0, 0), (0, 3, 0)),      # floor
             ((0, 0, 0), (4, 0, 0), (0, 0, 2.5)),    # back wall
             ((0, 0, 0), (0, 3, 0), (0, 0, 2.5)),    # side wall
             ((1.5, 1, 1), (1, 0, 0), (0, 1, 0)),    # box top and sides
             ((1.5, 1, 0), (1, 0, 0), (0, 0, 1)), ((1.5, 2, 0), (1, 0, 0), (0, 0, 1)),
             ((1.5, 1, 0), (0, 1, 0), (0, 0, 1)), ((2.5, 1, 0), (0, 1, 0), (0, 0, 1))]
    pipe_r, pipe_len = 0.15, 2.5
    areas = [np.linalg.norm(np.cross(a, b)) for _, a, b in quads] + [2 * np.pi * pipe_r * pipe_len]
    pick = rng.choice(len(areas), n, p=np.array(areas) / sum(areas))
    p, nrm = np.empty((n, 3)), np.empty((n, 3))
    for k, (o, a, b) in enumerate(quads):
        m = pick == k
        u, v = rng.random((2, m.sum(), 1))
        p[m] = np.add(o, u * np.array(a, float) + v * np.array(b, float))
        c = np.cross(a, b)
        nrm[m] = c / np.linalg.norm(c)
    m = pick == len(quads)  # a pipe along y at x = 3.3, z = 0.6
    t, y = rng.random(m.sum()) * 2 * np.pi, rng.random(m.sum()) * pipe_len
    nrm[m] = np.stack([np.cos(t), np.zeros_like(t), np.sin(t)], 1)
    p[m] = np.stack([3.3 + pipe_r * np.cos(t), 0.25 + y, 0.6 + pipe_r * np.sin(t)], 1)
    return p, nrm


def make_case(n_pred, n_ref, seed, cache):
    path = cache / f"clouds-{n_pred}-{n_ref}-{seed}.npz"
    if not path.exists():
        rng = np.random.default_rng(seed)
        ref, _ = _surfaces(n_ref, rng)
        ref += rng.normal(0, 0.001, ref.shape)
        pred, nrm = _surfaces(n_pred, rng)
        pred += rng.normal(0, 0.004, pred.shape)
        out = rng.random(n_pred) < 0.01
        pred[out] += nrm[out] * rng.uniform(-0.1, 0.1, (out.sum(), 1))
        away = rng.random(n_pred) < 0.005
        pred[away] = rng.uniform([5, 4, 3], [6, 5, 4], (away.sum(), 3))  # where nothing was scanned
        np.savez(path, pred=pred, ref=ref)
    return path


def _run(method, pred, ref, tmp):
    """One timed call of ``method``; returns (seconds, CPU seconds, result numbers)."""
    c0 = time.process_time()
    sec, out = _call(method, pred, ref, tmp)
    return sec, time.process_time() - c0, out


def _call(method, pred, ref, tmp):
    from hrstereo.eval.cloud import point_to_plane
    from hrstereo.eval.cloud_report import summarize
    t0 = time.perf_counter()
    if method == "cloud-eval":
        s = summarize(point_to_plane(pred, ref, RADIUS))
        sec = time.perf_counter() - t0
        return sec, {k: s[k] for k in ("mean_m", "median_m", "rms_m", "p95_m", "share_unmatched")}
    if method == "cloud-eval CLI":
        from hrstereo.eval.cloud_command import run_cloud_eval
        s = run_cloud_eval(tmp / "pred.ply", tmp / "ref.ply", tmp / "report",
                           radius=RADIUS)["stats"]
        sec = time.perf_counter() - t0
        return sec, {k: s[k] for k in ("mean_m", "median_m", "rms_m", "p95_m", "share_unmatched")}
    if method == "cKDTree NN":
        from scipy.spatial import cKDTree
        d, _ = cKDTree(ref).query(pred, k=1, distance_upper_bound=RADIUS, workers=-1)
        sec = time.perf_counter() - t0
        ok = np.isfinite(d)
        return sec, {"mean_m": float(d[ok].mean()), "median_m": float(np.median(d[ok])),
                     "rms_m": float(np.sqrt(np.mean(d[ok] ** 2))),
                     "p95_m": float(np.percentile(d[ok], 95)), "share_unmatched": 1 - ok.mean()}
    if method == "read_ply":
        from hrstereo.io import read_ply
        pts, _ = read_ply(tmp / "frame.ply")
        return time.perf_counter() - t0, {"points": len(pts)}
    if method == "np.fromfile":
        raw = np.fromfile(tmp / "frame.ply", np.uint8)
        return time.perf_counter() - t0, {"bytes": len(raw)}
    raise ValueError(f"unknown method {method!r}")


def child(case, method, small_case, tmp, repeat):
    """Warm up on the small case, then time ``method`` on the full one; print JSON."""
    tmp = Path(tmp)
    arrays = method in ("cloud-eval", "cKDTree NN")  # the others read their files
    small = np.load(small_case) if arrays else {"pred": None, "ref": None}
    _run(method, small["pred"], small["ref"], tmp / "small")
    data = np.load(case) if arrays else {"pred": None, "ref": None}
    pred, ref = data["pred"], data["ref"]
    runs = [_run(method, pred, ref, tmp) for _ in range(repeat)]
    sec = sorted(r[0] for r in runs)[len(runs) // 2]
    cpu = sorted(r[1] for r in runs)[len(runs) // 2]
    print(json.dumps({"s": sec, "cpu_s": cpu, "all_s": [r[0] for r in runs],
                      "peak_mb": peak_rss_mb(), **runs[0][2]}))


def _write_files(case, folder, frame_points, seed):
    from hrstereo.io import write_ply
    folder.mkdir(parents=True, exist_ok=True)
    data = np.load(case)
    write_ply(folder / "pred.ply", data["pred"])
    write_ply(folder / "ref.ply", data["ref"])
    rng = np.random.default_rng(seed)
    write_ply(folder / "frame.ply", rng.random((frame_points, 3)) * [8, 6, 20],
              rng.integers(0, 256, (frame_points, 3), dtype=np.uint8))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pred", type=int, default=1_000_000, help="predicted points")
    ap.add_argument("--ref", type=int, default=5_000_000, help="reference points")
    ap.add_argument("--frame", type=int, default=12_000_000, help="points of the read_ply frame")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--json", default="bench/results/cloud_eval.json")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"))
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        case, method, small, tmp, repeat = args.child
        return child(case, method, small, tmp, int(repeat))

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    case = make_case(args.pred, args.ref, args.seed, cache)
    small = make_case(10_000, 50_000, args.seed + 1, cache)
    methods = args.methods.split(",")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("writing the PLY files ...", file=sys.stderr, flush=True)
        _write_files(case, tmp, args.frame, args.seed)
        _write_files(small, tmp / "small", 10_000, args.seed)
        with training_paused() as paused:
            load = os.getloadavg()
            for m in methods:
                print(f"{m} ...", file=sys.stderr, flush=True)
                res = subprocess.run([sys.executable, __file__, "--child", str(case), m, str(small),
                                      str(tmp), str(args.repeat)],
                                     check=True, capture_output=True, text=True)
                sys.stderr.write(res.stderr)
                rows[m] = json.loads(res.stdout.strip().splitlines()[-1])
    peers = {"cloud-eval": "cKDTree NN", "cloud-eval CLI": "cKDTree NN",
             "read_ply": "np.fromfile"}
    for m, r in rows.items():
        p = rows.get(peers.get(m))
        r["x_peer"] = r["s"] / p["s"] if p else None
        r["cpu_x_peer"] = r["cpu_s"] / p["cpu_s"] if p and p["cpu_s"] > 0 else None
        r["peer"] = peers.get(m) if p else None
    print(f"\n{args.pred} predicted vs {args.ref} reference points, radius {RADIUS} m; read_ply: "
          f"{args.frame} points; "
          f"training paused: {paused}; load at start {load[0]:.2f}")
    head = (f"{'method':<18}{'time s':>8}{'x peer':>8}{'CPU s':>8}{'x peer':>8}{'peak MiB':>10}"
            f"{'mean mm':>9}"
            f"{'median mm':>11}{'RMS mm':>8}{'95% mm':>8}{'unmatched %':>13}")
    print(head + "\n" + "-" * len(head))
    for m, r in rows.items():
        ratio = f"{r['x_peer']:.2f}" if r["x_peer"] is not None else "-"
        stats = (f"{1000 * r['mean_m']:>9.2f}{1000 * r['median_m']:>11.2f}{1000 * r['rms_m']:>8.2f}"
                 f"{1000 * r['p95_m']:>8.2f}{100 * r['share_unmatched']:>13.2f}"
                 if "mean_m" in r else "")
        cpu_ratio = f"{r['cpu_x_peer']:.2f}" if r["cpu_x_peer"] is not None else "-"
        print(f"{m:<18}{r['s']:>8.2f}{ratio:>8}{r['cpu_s']:>8.2f}{cpu_ratio:>8}{r['peak_mb']:>10.0f}"
              f"{stats}")
    print("(cKDTree NN is point-to-point to the nearest scan point: it counts the scan's 1 mm "
          "noise and spacing as error, and no plane)")
    import scipy
    write_json(args.json, {
        "pred_points": args.pred, "ref_points": args.ref, "frame_points": args.frame,
        "radius_m": RADIUS, "seed": args.seed, "repeat": args.repeat, "commit": commit(),
        "training_paused": paused, "target": {"s": 60, "peak_mb": 4096},
        "machine": machine(load, numpy=np.__version__, scipy=scipy.__version__), "methods": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
