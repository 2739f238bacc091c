"""Fault campaign of `hrstereo serve` (issue 14): each run is a real service process on the pty
trigger board and both emulated pylon cameras (``PYLON_CAMEMU=2``), with one kind of fault.

Runs (``--runs`` picks some):
- ``kill9``: SIGKILL at a random moment, then a restart (recovery), several times over;
- ``unplug``: the board's USB cable pulled and put back, three times;
- ``junk``: line noise on the serial port: random bytes, a torn line, a bogus pulse with a valid
  checksum a million seqs ahead, and one with a board time far in the future;
- ``full-disk``: ``data_dir`` on a small tmpfs that a ballast file fills to below
  ``capture_min_free``, then the ballast removed (needs root to mount);
- ``read-only``: the tmpfs remounted read-only for 4 s, then read-write again (root);
- ``overload``: 640x480 pairs at 6 Hz with ``queue_size = 1``, faster than processing.

Each run ends with SIGTERM and one more start and stop (recovery, and the backlog's reconcile, as
at the next boot). Then its data folder is checked from the outside:
- **triggered**: pulses the board fired;
- **acknowledged**: pairs in ``raw/acks.log``;
- **lost**: acknowledged pairs that are not complete on disk;
- **corrupt**: complete pairs whose images differ from the emulator's source images, bit for bit;
- **temp files**: atomic-write temporaries left anywhere under ``data_dir``;
- **seq ok**: no two pairs share a trigger seq and none lies beyond the pulses fired (a bogus
  pulse report did not renumber them);
- **depth**: pairs with a depth map (``depth/*/result.json``), then after ``hrstereo batch`` over
  the backlog;
- **service**: whether it was still running at the SIGTERM, and its exit code.

    python bench/faults.py                      # about 3 minutes
    python bench/faults.py --runs kill9,junk
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from _record import commit, machine, training_paused, write_json
from service import _config, _serials  # bench/service.py: the soak's rig

RUNS = ("kill9", "unplug", "junk", "full-disk", "read-only", "overload")
SIZE = (320, 240)


class Served:
    """One ``hrstereo serve`` process, its log appended to ``log``."""

    def __init__(self, config, log):
        self.config, self.log = config, log

    def start(self, timeout=60):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("NOTIFY_SOCKET", None)
        mark = self.log.stat().st_size if self.log.exists() else 0
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen([sys.executable, "-m", "hrstereo.cli", "serve",
                                          "--config", str(self.config)],
                                         stdout=out, stderr=subprocess.STDOUT, env=env)
        end = time.monotonic() + timeout
        while "ready: data in" not in self.log.read_text()[mark:]:
            if self.proc.poll() is not None or time.monotonic() > end:
                raise SystemExit("hrstereo serve did not start:\n" + self.log.read_text()[-3000:])
            time.sleep(0.1)

    def kill(self):
        self.proc.kill()
        self.proc.wait(30)

    def stop(self):
        """SIGTERM; (was it still running, exit code)."""
        alive = self.proc.poll() is None
        self.proc.send_signal(signal.SIGTERM)
        return alive, self.proc.wait(60)


@contextlib.contextmanager
def tmpfs(folder, mib):
    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={mib}m", "tmpfs", str(folder)],
                   check=True, capture_output=True)
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def remount(folder, mode):
    subprocess.run(["mount", "-o", f"remount,{mode}", str(folder)], check=True,
                   capture_output=True)


def _rig(tmp, size, seed=3):
    from hrstereo.synthetic import make_scene
    w, h = size
    scene = make_scene(h, w, seed=seed, max_disparity=w / 8)
    files = (tmp / "left.png", tmp / "right.png")
    cv2.imwrite(str(files[0]), scene.left)
    cv2.imwrite(str(files[1]), scene.right)
    calib = tmp / "calib.txt"
    f = 0.9 * w
    calib.write_text(f"cam0=[{f} 0 {(w - 1) / 2}; 0 {f} {(h - 1) / 2}; 0 0 1]\n"
                     f"cam1=[{f} 0 {(w - 1) / 2}; 0 {f} {(h - 1) / 2}; 0 0 1]\n"
                     f"doffs=0\nbaseline=100\nwidth={w}\nheight={h}\nndisp=64\n")
    return files, calib, (scene.left, scene.right)


def check_data(data, source, triggered):
    """The data folder against the emulator's source images, from the outside."""
    raw = data / "raw"
    acks = []
    if (raw / "acks.log").exists():
        for line in (raw / "acks.log").read_text().splitlines():
            with contextlib.suppress(ValueError):
                acks.append(json.loads(line)["name"])
    lost = corrupt = 0
    seqs = []
    for name in set(acks):
        with contextlib.suppress(OSError, ValueError, TypeError):
            seqs.append(json.loads((raw / name / "meta.json").read_text())["trigger"]["seq"])
        folder = raw / name
        left, right = (cv2.imread(str(folder / f), cv2.IMREAD_UNCHANGED)
                       for f in ("im0.png", "im1.png"))
        if not (folder / "meta.json").exists() or left is None or right is None:
            lost += 1
        elif not (np.array_equal(left, source[0]) and np.array_equal(right, source[1])):
            corrupt += 1
    complete = sum(1 for p in raw.iterdir() if (p / "meta.json").exists()) if raw.exists() else 0
    temps = sum(1 for p in data.rglob(".*.tmp"))
    depth = len(list((data / "depth").glob("*/result.json")))
    backlog = len(list((data / "backlog").iterdir())) if (data / "backlog").exists() else 0
    known = [q for q in seqs if q is not None]
    return {"acknowledged": len(set(acks)), "complete_unlisted": complete - len(set(acks)),
            # no pair renumbered by a bogus pulse: seqs unique and within what the board fired
            "seq_ok": len(known) == len(set(known)) and max(known, default=0) < triggered,
            "lost": lost, "corrupt": corrupt, "temp_files": temps, "depth": depth,
            "backlog": backlog}


def finish_backlog(data, config):
    """``hrstereo batch`` over the backlog with the service's config, as the README says."""
    if not (data / "backlog").exists() or not any((data / "backlog").iterdir()):
        return 0
    r = subprocess.run([sys.executable, "-m", "hrstereo.cli", "-q", "batch",
                        str(data / "backlog"), "--out", str(data / "depth"), "--config",
                        str(config)], capture_output=True, text=True)
    return r.returncode


def run_one(kind, tmp, serials, args):
    from hrstereo.trigger import BoardSimulator
    size = (640, 480) if kind == "overload" else SIZE
    rate = 6.0 if kind == "overload" else 4.0
    files, calib, source = _rig(tmp, size)
    rng = random.Random(args.seed)
    sim = BoardSimulator(rate_hz=rate)
    sim.start()
    log = tmp / "serve.log"
    data = tmp / "data"
    disk = ("24MiB", "12MiB") if kind in ("full-disk", "read-only") else ("2GiB", "1GiB")
    events = []
    with contextlib.ExitStack() as stack:
        stack.callback(sim.stop)
        if kind in ("full-disk", "read-only"):
            stack.enter_context(tmpfs(data, 96))
        config = _config(tmp, sim.port, serials, size, rate, files, calib,
                         1 if kind == "overload" else 2, "png", False, disk=disk)
        srv = Served(config, log)
        srv.start()
        t0 = time.monotonic()
        if kind == "kill9":
            for _ in range(args.kills):
                time.sleep(rng.uniform(0.5, 3.0))
                srv.kill()
                events.append(f"kill -9 at {time.monotonic() - t0:.1f} s")
                srv.start()
            time.sleep(2)
        elif kind == "unplug":
            for _ in range(3):
                time.sleep(2)
                sim.unplug()
                time.sleep(1.0)
                sim.replug()
            time.sleep(3)
        elif kind == "junk":
            from hrstereo.trigger import protocol as pr
            for i in range(12):
                time.sleep(0.4)
                sim.inject(rng.randbytes(rng.randint(1, 80)) + b"\r\n")
                if i == 3:
                    sim.inject(b"$P,12,34")  # torn: no checksum, no end
                if i == 6:
                    sim.inject(pr.encode("P", (sim.pulses + 1_000_000) % pr.SEQ_MODULUS,
                                         sim.board_us()))
                if i == 9:
                    sim.inject(pr.encode("P", sim.pulses, sim.board_us() + 3_600_000_000))
            time.sleep(3)
        elif kind == "full-disk":
            time.sleep(2)
            st = os.statvfs(data)
            ballast = data / "ballast"
            with open(ballast, "wb") as f:
                f.write(b"\0" * max(0, st.f_bavail * st.f_frsize - 8 * 2**20))
            events.append("ballast: 8 MiB left, below capture_min_free 12 MiB")
            time.sleep(4)
            ballast.unlink()
            events.append("ballast removed")
            time.sleep(4)
        elif kind == "read-only":
            time.sleep(2)
            remount(data, "ro")
            time.sleep(4)
            remount(data, "rw")
            events.append("read-only for 4 s")
            time.sleep(4)
        elif kind == "overload":
            time.sleep(args.overload)
        alive, rc = srv.stop()
        srv.start()  # the next start: recovery and the backlog's reconcile, as after a landing
        _, rc_next = srv.stop()
        triggered = sim.pulses
        result = {"run": kind, "size": f"{size[0]}x{size[1]}", "rate_hz": rate,
                  "triggered": triggered, **check_data(data, source, triggered),
                  "alive_at_sigterm": alive, "exit_code": max(rc, rc_next), "events": events}
        result["batch_rc"] = finish_backlog(data, config)
        result["depth_after_batch"] = len(list((data / "depth").glob("*/result.json")))
        text = log.read_text()
        result["tracebacks"] = text.count("Traceback")
        (Path(args.logs) / f"faults_{kind}.log").write_text(text)
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=",".join(RUNS))
    ap.add_argument("--kills", type=int, default=5, help="kill -9 restarts in the kill9 run")
    ap.add_argument("--overload", type=float, default=15.0, help="seconds of the overload run")
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--json", default="bench/results/faults.json")
    ap.add_argument("--logs", default="bench/results")
    args = ap.parse_args(argv)
    os.environ.setdefault("PYLON_CAMEMU", "2")
    kinds = [k for k in args.runs.split(",") if k]
    unknown = set(kinds) - set(RUNS)
    if unknown:
        ap.error(f"unknown runs {sorted(unknown)}; choose from {', '.join(RUNS)}")
    serials = _serials()
    rows = []
    with training_paused():
        for kind in kinds:
            if kind in ("full-disk", "read-only") and os.geteuid() != 0:
                print(f"{kind}: skipped (mounting a tmpfs needs root)", file=sys.stderr)
                continue
            with tempfile.TemporaryDirectory(prefix=f"hrstereo-fault-{kind}-") as tmp:
                rows.append(run_one(kind, Path(tmp), serials, args))
            print(f"{kind}: {rows[-1]}", file=sys.stderr)
    cols = ("triggered", "acknowledged", "lost", "corrupt", "temp_files", "seq_ok", "depth",
            "depth_after_batch", "alive_at_sigterm", "exit_code", "tracebacks")
    print("\n| run | " + " | ".join(c.replace("_", " ") for c in cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for r in rows:
        print(f"| {r['run']} | " + " | ".join(str(r[c]) for c in cols) + " |")
    write_json(args.json, {"runs": rows, "commit": commit(),
                           "machine": machine(opencv=cv2.__version__, numpy=np.__version__)})
    bad = any(r["lost"] or r["corrupt"] or r["temp_files"] or not r["seq_ok"]
              or not r["alive_at_sigterm"]
              or r["exit_code"] != 0 for r in rows)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
