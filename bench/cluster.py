"""``hrstereo batch`` serial against ``--workers N`` on this machine, side by side.

    python bench/cluster.py [--pairs 16] [--pairs-4k 2] [--workers 2] [--json bench/results/cluster.json]

Generated pairs (with a calib.txt, so depth is written too) at 1028x752 and a few at
4112x3008 go through the real command, each run in its own process:
- serial with ``--threads 1`` (one core: the per-core rate), serial on every core, and
  ``--workers N`` (one thread each);
- pairs per minute, for the whole command and in the steady state (first to last pair's end);
- the scheduler's overhead per task: on each worker, the idle time from one pair's end to the
  next pair's start (the result to the client, the next task to the worker), from the manifest;
- the bytes each task moves: images read, outputs written, and the pickled task and result
  that go through the scheduler;
- each run's peak memory (the largest process) against ``pipeline_peak_bytes``.
It ends with the expected time of 1800 4K pairs on 1, 8 and 64 machines like this one.
"""
from __future__ import annotations

import argparse
import datetime
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from _record import commit, machine, training_paused, write_json

ROOT = Path(__file__).resolve().parent.parent
CAMPAIGN = 1800  # one 30-minute flight at 1 Hz


def write_pairs(root, n, size, seed0):
    """``n`` generated pairs of ``size`` (w, h) in Middlebury layout with calib.txt."""
    from hrstereo.synthetic import make_scene
    w, h = size
    ndisp = 256 if w <= 1028 else 1024
    for i in range(n):
        s = make_scene(h, w, seed=seed0 + i)
        d = root / f"pair{i:03d}"
        d.mkdir(parents=True)
        cv2.imwrite(str(d / "im0.png"), s.left[:, :, ::-1])
        cv2.imwrite(str(d / "im1.png"), s.right[:, :, ::-1])
        f = 1.2 * w
        (d / "calib.txt").write_text(
            f"cam0=[{f} 0 {(w - 1) / 2}; 0 {f} {(h - 1) / 2}; 0 0 1]\n"
            f"cam1=[{f} 0 {(w - 1) / 2}; 0 {f} {(h - 1) / 2}; 0 0 1]\n"
            f"doffs=0\nbaseline=300\nwidth={w}\nheight={h}\nndisp={ndisp}\n")
    return root


def _tree_rss_mb(pid):
    """The resident memory of ``pid`` and its descendants, per process, MiB."""
    out = {}
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as f:
                rss = next((int(ln.split()[1]) for ln in f if ln.startswith("VmRSS:")), 0)
            out[p] = rss / 1024
            for task in os.listdir(f"/proc/{p}/task"):  # a child belongs to its thread
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo += [int(c) for c in f.read().split()]
        except OSError:
            continue
    return out


def run_batch(src, out, *more, env=None):
    """The command as a user runs it; (wall s, the largest process's peak RSS MiB)."""
    cmd = [sys.executable, "-m", "hrstereo.cli", "-q", "batch", str(src), "--out", str(out),
           *more]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **(env or {})})
    peak = {}
    done = threading.Event()

    def watch():  # sample the tree: each worker is its own process
        while not done.is_set():
            for p, mb in _tree_rss_mb(proc.pid).items():
                peak[p] = max(peak.get(p, 0), mb)
            time.sleep(0.05)
    t = threading.Thread(target=watch, daemon=True)
    t.start()
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    done.set()
    t.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {err}")
    return wall, max(peak.values(), default=0.0)


def _when(text):
    return datetime.datetime.fromisoformat(text).timestamp()


def manifest_figures(out):
    """From a run's manifest: mean pair seconds, the steady-state span, and each worker's
    idle gap between one pair's end and its next pair's start (ms)."""
    from hrstereo.pipeline.manifest import MANIFEST, read_manifest
    records = [r for r in read_manifest(Path(out) / MANIFEST) if r["status"] == "done"]
    by_worker = {}
    for r in records:
        start = _when(r["started_utc"])
        by_worker.setdefault(r["worker"], []).append((start, start + r["seconds"]))
    gaps = []
    for spans in by_worker.values():
        spans.sort()
        gaps += [b[0] - a[1] for a, b in zip(spans, spans[1:])]
    starts = [s for spans in by_worker.values() for s, _ in spans]
    ends = [e for spans in by_worker.values() for _, e in spans]
    return {"pairs": len(records), "mean_pair_s": float(np.mean([r["seconds"] for r in records])),
            "first_start_to_last_end_s": max(ends) - min(starts),
            "workers": len(by_worker),
            "gap_ms_median": 1e3 * float(np.median(gaps)) if gaps else None,
            "gap_ms_mean": 1e3 * float(np.mean(gaps)) if gaps else None}


def task_bytes(src, out):
    """Bytes one task moves: inputs read, outputs written, and what goes through the scheduler
    (the pickled task arguments and result, as hrstereo.cluster submits them)."""
    from hrstereo.pipeline.files import find_pairs
    from hrstereo.pipeline.manifest import MANIFEST, read_manifest
    from hrstereo.pipeline.outputs import OutputSpec
    specs = [s.resolved() for s in find_pairs(src)]
    inputs = [sum(p.stat().st_size for p in (s.left, s.right, s.calib)) for s in specs]
    outputs = [sum(p.stat().st_size for p in (Path(out) / s.name).iterdir()) for s in specs]
    s = specs[0]
    task = (s, Path(out) / s.name, dict(recipe={"model": None, "guide": None, "threads": 1},
                                         digest="0" * 64, ply=False, outputs=OutputSpec()))
    result = next(r for r in read_manifest(Path(out) / MANIFEST) if r["pair"] == s.name)
    return {"input_bytes": int(np.mean(inputs)), "output_bytes": int(np.mean(outputs)),
            "task_pickle_bytes": len(pickle.dumps(task)),
            "result_pickle_bytes": len(pickle.dumps(result))}


def side_by_side(src, work, name, k):
    """``k`` serial ``--threads 1`` commands at once, each on its share of the pairs, with no
    Dask: what running pairs side by side costs this machine (memory bus, caches). Returns
    the mean pair seconds."""
    from hrstereo.pipeline.files import find_pairs
    specs = find_pairs(src)
    procs, outs = [], []
    for i in range(k):
        lst = work / f"{name}_share{i}.txt"
        lst.write_text("".join(f"{s.left} {s.right} {s.calib}\n" for s in specs[i::k]))
        outs.append(work / f"{name}_share{i}")
        procs.append(subprocess.Popen([sys.executable, "-m", "hrstereo.cli", "-q", "batch",
                                       str(lst), "--out", str(outs[-1]), "--threads", "1"]))
    for p in procs:
        p.wait()
    seconds = [f["mean_pair_s"] for f in map(manifest_figures, outs)]
    for o in outs:
        shutil.rmtree(o)
    return float(np.mean(seconds))


def malloc_trim_cost(src, work, name, n=4):
    """Mean pair seconds of a serial ``--threads 1`` run on ``n`` pairs without and with
    MALLOC_TRIM_THRESHOLD_=65536, which Dask's nanny sets in its workers by default."""
    from hrstereo.pipeline.files import find_pairs
    lst = work / f"{name}_first.txt"
    lst.write_text("".join(f"{s.left} {s.right} {s.calib}\n" for s in find_pairs(src)[:n]))
    out = {}
    for label, env in (("default", {}), ("MALLOC_TRIM_THRESHOLD_=65536",
                                         {"MALLOC_TRIM_THRESHOLD_": "65536"})):
        o = work / f"{name}_malloc"
        run_batch(lst, o, "--threads", "1", env=env)
        out[label] = manifest_figures(o)["mean_pair_s"]
        shutil.rmtree(o)
    return out


def measure(name, n, size, workers, seed0, work, malloc_check=False):
    from hrstereo.cluster import usable_cores
    from hrstereo.pipeline.ppsr import pipeline_peak_bytes
    src = write_pairs(work / f"{name}_pairs", n, size, seed0)
    runs = {}
    cores = usable_cores()
    for label, more in (("serial, 1 thread", ["--threads", "1"]), (f"serial, {cores} threads", []),
                        (f"--workers {workers}", ["--workers", str(workers)])):
        out = work / f"{name}_{label.replace(' ', '_').replace(',', '')}"
        wall, peak = run_batch(src, out, *more)
        figures = manifest_figures(out)
        runs[label] = {"wall_s": wall, "pairs_per_min": 60 * n / wall,
                       "steady_pairs_per_min": 60 * figures["pairs"]
                       / figures["first_start_to_last_end_s"],
                       "peak_rss_mb_largest_process": peak, **figures}
        if label.startswith("--workers"):
            runs[label]["bytes"] = task_bytes(src, out)
        shutil.rmtree(out)
    beside = side_by_side(src, work, name, workers)
    malloc = malloc_trim_cost(src, work, name) if malloc_check else None
    shutil.rmtree(src)
    one = runs["serial, 1 thread"]
    many = runs[f"--workers {workers}"]
    w, h = size
    return {"size": [w, h], "pairs": n, "runs": runs,
            "workers_vs_serial_1_thread_x_cores": many["pairs_per_min"] / (one["pairs_per_min"]
                                                                            * workers),
            "workers_vs_serial_all_cores": many["pairs_per_min"]
            / runs[f"serial, {cores} threads"]["pairs_per_min"],
            "overhead_pct_of_pair": 100 * many["gap_ms_median"] / 1e3 / many["mean_pair_s"]
            if many["gap_ms_median"] is not None else None,
            "side_by_side_mean_pair_s": beside,
            "contention_pct": 100 * (beside / one["mean_pair_s"] - 1),
            "dask_per_pair_pct": 100 * (many["mean_pair_s"] / beside - 1),
            "malloc_trim_mean_pair_s": malloc,
            "estimated_pair_mb": pipeline_peak_bytes(w, h, 40.0) / 2**20}


def project(k4, small, workers):
    """1800 4K pairs on 1, 8, 64 machines like this one, from the measured 4K figures (the
    scheduler's gap from the 1028x752 run where each 4K worker had a single pair)."""
    many = k4["runs"][f"--workers {workers}"]
    per_pair_s = many["mean_pair_s"]  # one pair on one worker (one core)
    gap_ms = many["gap_ms_median"]
    if gap_ms is None:
        gap_ms = small["runs"][f"--workers {workers}"]["gap_ms_median"]
    startup_s = many["wall_s"] - many["first_start_to_last_end_s"]
    per_machine = workers / (per_pair_s + gap_ms / 1e3)  # pairs per second
    moved = many["bytes"]["input_bytes"] + many["bytes"]["output_bytes"]
    out = {"assumptions": {"pair_s_per_worker": per_pair_s, "gap_ms": gap_ms,
                           "startup_s": startup_s, "workers_per_machine": workers,
                           "bytes_per_pair": moved}}
    for m in (1, 8, 64):
        compute = CAMPAIGN / (per_machine * m)
        io_mb_s = per_machine * m * moved / 1e6  # what the shared file system must carry
        out[m] = {"hours": (startup_s + compute) / 3600, "shared_fs_mb_per_s": io_mb_s}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=16, help="1028x752 pairs (default 16)")
    ap.add_argument("--pairs-4k", type=int, default=2, help="4112x3008 pairs (default 2)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=str(ROOT / "bench" / "results" / "cluster.json"))
    args = ap.parse_args()
    load = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="hrstereo-cluster-bench-"))
    try:
        with training_paused():
            small = measure("1028", args.pairs, (1028, 752), args.workers, 100, work,
                            malloc_check=True)
            big = measure("4k", args.pairs_4k, (4112, 3008), args.workers, 200, work) \
                if args.pairs_4k else None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{'size':10s} {'run':18s} {'wall s':>7s} {'pairs/min':>9s} {'steady':>7s} "
          f"{'s/pair':>7s} {'gap ms':>7s} {'peak MiB':>9s}")
    for block in filter(None, (small, big)):
        for label, r in block["runs"].items():
            steady = f"{r['steady_pairs_per_min']:7.1f}" if r["steady_pairs_per_min"] else "      -"
            gap = f"{r['gap_ms_median']:7.1f}" if r["gap_ms_median"] is not None else "      -"
            print(f"{'x'.join(map(str, block['size'])):10s} {label:18s} {r['wall_s']:7.1f} "
                  f"{r['pairs_per_min']:9.2f} {steady} {r['mean_pair_s']:7.2f} {gap} "
                  f"{r['peak_rss_mb_largest_process']:9.0f}")
        one = block["runs"]["serial, 1 thread"]
        many = block["runs"][f"--workers {args.workers}"]
        gap = "-" if block["overhead_pct_of_pair"] is None else \
            f"{block['overhead_pct_of_pair']:.2f}%"
        print(f"  --workers {args.workers} vs serial 1 thread x {args.workers}: "
              f"{block['workers_vs_serial_1_thread_x_cores']:.2f}x (steady "
              f"{many['steady_pairs_per_min'] / (one['steady_pairs_per_min'] * args.workers):.2f}x);"
              f" vs serial on every core: {block['workers_vs_serial_all_cores']:.2f}x; "
              f"scheduler gap {gap} of a pair; estimated pair peak "
              f"{block['estimated_pair_mb']:.0f} MiB")
        print(f"  {args.workers} serial commands side by side: {block['side_by_side_mean_pair_s']:.2f}"
              f" s a pair ({block['contention_pct']:+.1f}% against one alone); a Dask worker's "
              f"pair {block['dask_per_pair_pct']:+.1f}% against that")
        if block["malloc_trim_mean_pair_s"]:
            print("  serial --threads 1, s a pair: " + ", ".join(
                f"{k} {v:.2f}" for k, v in block["malloc_trim_mean_pair_s"].items()))
        b = block["runs"][f"--workers {args.workers}"]["bytes"]
        print(f"  bytes per task: {b['input_bytes'] / 1e6:.1f} MB read, "
              f"{b['output_bytes'] / 1e6:.1f} MB written, through the scheduler "
              f"{b['task_pickle_bytes']} B task + {b['result_pickle_bytes']} B result")
    projection = project(big, small, args.workers) if big else None
    if projection:
        for m, p in projection.items():
            if m == "assumptions":
                continue
            print(f"  {CAMPAIGN} 4K pairs on {m:2d} machine(s) like this one: {p['hours']:.2f} h "
                  f"(shared file system {p['shared_fs_mb_per_s']:.0f} MB/s)")
    write_json(args.json, {"commit": commit(), "machine": machine(load), "small": small,
                           "4k": big, "projection_1800_4k": projection})


if __name__ == "__main__":
    main()
