"""Soak of `hrstereo serve`: the pty trigger board fires the emulated pylon cameras faster than
the pipeline keeps up, for a bounded time.

Reports pairs triggered (pulses the board fired), captured (acknowledged raw pairs), processed,
backlogged and raw lost (triggered - captured; must be 0); the service's RSS sampled every
second with its slope over the second half of the run (must be ~0: bounded); and the latency from
the trigger pulse to the raw pair being durable on disk (median, p95, max), against its peer in
the same run: the raw store alone saving the same pair (no cameras, board or pipeline). The
pipeline's standalone time per pair on the same images is the peer of the processing rate.

    python bench/service.py [--duration 90] [--rate 4] [--size 640x480]

The training process in ``runs/train.pid`` (if any) is paused while the soak runs.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from _record import commit, machine, training_paused, write_json

ROOT = Path(__file__).resolve().parent.parent


def _rss_mib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _serials():
    from hrstereo.camera.pylon import list_pylon_cameras
    serials = [s for s, _, kind in list_pylon_cameras() if kind == "BaslerCamEmu"]
    if len(serials) < 2:
        raise SystemExit("the pylon camera emulator did not enumerate two cameras (PYLON_CAMEMU=2)")
    return serials[:2]


def _config(tmp, port, serials, size, rate, files, calib, queue_size, raw_format, mono,
            disk=("2GiB", "1GiB")):
    w, h = size
    pixels = "Mono8" if mono else "BGR8Packed"
    nodes = lambda f: (f'{{Width = {w}, Height = {h}, PixelFormat = "{pixels}", '  # noqa: E731
                       f'TestImageSelector = "Off", ImageFileMode = "On", ImageFilename = "{f}"}}')
    text = f"""
[service]
data_dir = "{tmp / 'data'}"
queue_size = {queue_size}
raw_format = "{raw_format}"
status_interval = 5.0
[disk]
derived_min_free = "{disk[0]}"
capture_min_free = "{disk[1]}"
[trigger]
port = "{port}"
rate_hz = {rate}
software_trigger = true
match_tolerance = {min(0.2, 0.4 / rate)}
[camera]
source = "Software"
grab_timeout = 1.0
pair_tolerance = 0.05
[camera.left]
backend = "pylon"
serial = "{serials[0]}"
nodes = {nodes(files[0])}
[camera.right]
backend = "pylon"
serial = "{serials[1]}"
nodes = {nodes(files[1])}
[pipeline]
guide = "coarse"
calibration = "{calib}"
"""
    path = tmp / "config.toml"
    path.write_text(text)
    return path


def _peer_write(left, right, folder, fmt, n=10):
    """The raw store alone (same encoding, atomic writes, fsyncs, journal) on the same pair,
    without cameras, board or pipeline: median seconds per pair."""
    from hrstereo.camera import Frame
    from hrstereo.service.raw_store import RawStore
    store = RawStore(folder, fmt=fmt)
    times = []
    for i in range(n):
        fl = Frame(left, "left", i, None, time.time())
        fr = Frame(right, "right", i, None, time.time())
        t0 = time.perf_counter()
        store.save(f"peer{i}", fl, fr)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _peer_pipeline(left, right, calib, n):
    from hrstereo.pipeline import Pipeline, read_calibration
    pipe = Pipeline(guide="coarse")
    cal, _ = read_calibration(calib)
    rgb = lambda a: a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_BGR2RGB)  # noqa: E731
    pipe.process(rgb(left), rgb(right), cal)  # warm-up
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        pipe.process(rgb(left), rgb(right), cal)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _slope(samples):
    """Least-squares RSS slope in MiB per minute over the second half of the samples."""
    half = samples[len(samples) // 2:]
    if len(half) < 3:
        return None
    t = np.array([s[0] for s in half])
    r = np.array([s[1] for s in half])
    return float(np.polyfit(t, r, 1)[0] * 60)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=90.0, help="soak seconds (default 90)")
    ap.add_argument("--rate", type=float, default=4.0, help="trigger rate, Hz (default 4)")
    ap.add_argument("--size", default="640x480", help="frame size (default 640x480)")
    ap.add_argument("--queue-size", type=int, default=4)
    ap.add_argument("--raw-format", choices=["png", "tiff"], default="png")
    ap.add_argument("--mono", action="store_true", help="Mono8 cameras instead of BGR8")
    ap.add_argument("--peer-runs", type=int, default=2, help="timed standalone pipeline runs")
    ap.add_argument("--json", default="bench/results/service.json")
    args = ap.parse_args(argv)
    os.environ.setdefault("PYLON_CAMEMU", "2")
    from hrstereo.synthetic import make_scene
    from hrstereo.trigger import BoardSimulator

    size = tuple(int(v) for v in args.size.lower().split("x"))
    serials = _serials()
    with training_paused() as paused, \
            tempfile.TemporaryDirectory(prefix="hrstereo-soak-") as tmpdir:
        result = _soak(args, Path(tmpdir), size, serials, make_scene, BoardSimulator)
    result["training_paused"] = paused
    _report(result, args.json)
    return 0 if result["raw_lost"] == 0 else 1


def _soak(args, tmp, size, serials, make_scene, BoardSimulator):
    w, h = size
    scene = make_scene(h, w, seed=2)
    left, right = scene.left, scene.right
    if args.mono:
        left, right = (cv2.cvtColor(v, cv2.COLOR_BGR2GRAY) for v in (left, right))
    files = (tmp / "left.png", tmp / "right.png")
    cv2.imwrite(str(files[0]), left)
    cv2.imwrite(str(files[1]), right)
    calib = tmp / "calib.txt"
    f = 0.9 * w
    calib.write_text(f"cam0=[{f} 0 {(w - 1) / 2}; 0 {f} {(h - 1) / 2}; 0 0 1]\n"
                     f"cam1=[{f} 0 {(w - 1) / 2}; 0 {f} {(h - 1) / 2}; 0 0 1]\n"
                     f"doffs=0\nbaseline=100\nwidth={w}\nheight={h}\nndisp=256\n")
    (tmp / "peer").mkdir()
    peer_write = _peer_write(left, right, tmp / "peer", args.raw_format)
    peer_pipe = _peer_pipeline(left, right, calib, args.peer_runs)
    print(f"peers: raw store alone {1e3 * peer_write:.1f} ms/pair, pipeline {peer_pipe:.2f} s/pair",
          file=sys.stderr)

    sim = BoardSimulator(rate_hz=args.rate)
    sim.start()
    log_path = tmp / "serve.log"
    config = _config(tmp, sim.port, serials, size, args.rate, files, calib, args.queue_size,
                     args.raw_format, args.mono)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("NOTIFY_SOCKET", None)
    samples = []
    try:
        with open(log_path, "wb") as log:
            proc = subprocess.Popen([sys.executable, "-m", "hrstereo.cli", "serve", "--config",
                                     str(config)], stdout=log, stderr=subprocess.STDOUT, env=env)
            while "ready: data in" not in log_path.read_text():
                if proc.poll() is not None:
                    raise SystemExit("hrstereo serve exited:\n" + log_path.read_text()[-3000:])
                time.sleep(0.1)
            t0 = time.monotonic()
            while time.monotonic() - t0 < args.duration and proc.poll() is None:
                rss = _rss_mib(proc.pid)
                if rss is not None:
                    samples.append((time.monotonic() - t0, rss))
                time.sleep(1.0)
            t_stop = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(60)
            stop_s = time.monotonic() - t_stop
    finally:
        sim.stop()
    text = log_path.read_text()
    Path(args.json).with_suffix(".log").parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).with_suffix(".log").write_text(text)  # the service's log, to look into
    final = re.findall(r"stopped: (.*)", text)
    counters = dict(kv.split("=") for kv in final[-1].split()) if final else {}
    data = tmp / "data"
    acks = [json.loads(line) for line in (data / "raw" / "acks.log").read_text().splitlines()]
    lat = np.array([a["acked"] - a["trigger_time"] for a in acks if a["trigger_time"]])
    processed = len(list((data / "depth").glob("*/result.json")))
    backlog = len(list((data / "backlog").iterdir()))
    triggered = sim.pulses
    return {
        "duration_s": args.duration, "rate_hz": args.rate, "size": [w, h],
        "queue_size": args.queue_size, "raw_format": args.raw_format, "mono": args.mono, "exit_code": rc, "sigterm_to_exit_s": round(stop_s, 2),
        "triggered": triggered, "captured": len(acks), "processed": processed,
        "backlogged": backlog, "raw_lost": triggered - len(acks),
        "service_counters": counters,
        "raw_bytes_per_pair": int(np.median([p.stat().st_size for p in
                                             (data / "raw").glob("*/im0.*")]) * 2),
        "latency_ms": {"median": float(np.median(lat) * 1e3), "p95": float(np.percentile(lat, 95) * 1e3),
                       "max": float(lat.max() * 1e3), "n": int(lat.size)},
        "peer_raw_write_ms": peer_write * 1e3,
        "latency_x_peer": float(np.median(lat)) / peer_write,
        "peer_pipeline_s": peer_pipe,
        "processed_per_s": processed / args.duration,
        "processed_x_peer": (processed / args.duration) * peer_pipe,
        "rss_mib": {"first": samples[0][1], "last": samples[-1][1],
                    "max": max(s[1] for s in samples),
                    "slope_mib_per_min_second_half": _slope(samples),
                    "samples": [[round(t, 1), round(r, 1)] for t, r in samples]},
    }


def _report(r, json_path):
    lat, rss = r["latency_ms"], r["rss_mib"]
    rows = [
        ("soak", f"{r['duration_s']:.0f} s at {r['rate_hz']:g} Hz, {r['size'][0]}x{r['size'][1]} "
                 f"{'mono' if r['mono'] else 'BGR'}, raw {r['raw_format']}, queue {r['queue_size']}"),
        ("pairs triggered", r["triggered"]), ("pairs captured (raw, acknowledged)", r["captured"]),
        ("pairs processed (depth maps)", r["processed"]), ("pairs backlogged", r["backlogged"]),
        ("raw lost", r["raw_lost"]),
        ("unmatched / errors (service)", f"{r['service_counters'].get('unmatched', '?')} / "
                                         f"{r['service_counters'].get('errors', '?')}"),
        ("trigger -> raw on disk, median", f"{lat['median']:.1f} ms"),
        ("trigger -> raw on disk, p95 / max", f"{lat['p95']:.1f} / {lat['max']:.1f} ms"),
        ("peer: the raw store alone, same pair", f"{r['peer_raw_write_ms']:.1f} ms"),
        ("latency x peer", f"{r['latency_x_peer']:.2f}"),
        ("processed per s / peer pipeline s per pair", f"{r['processed_per_s']:.3f} / "
                                                        f"{r['peer_pipeline_s']:.2f} s"),
        ("processing rate x peer (1 = pipeline-bound)", f"{r['processed_x_peer']:.2f}"),
        ("RSS first / last / max", f"{rss['first']:.0f} / {rss['last']:.0f} / {rss['max']:.0f} MiB"),
        ("RSS slope, second half", f"{rss['slope_mib_per_min_second_half']:+.2f} MiB/min"),
        ("SIGTERM -> exit", f"{r['sigterm_to_exit_s']:.2f} s, exit code {r['exit_code']}"),
        ("training paused", r["training_paused"]),
    ]
    width = max(len(k) for k, _ in rows)
    print()
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    r.update(commit=commit(), machine=machine(opencv=cv2.__version__, numpy=np.__version__))
    write_json(json_path, r)


if __name__ == "__main__":
    sys.exit(main())
