"""What every benchmark does around its timed runs: pause the background training, and record
the commit and the machine beside its rows in a JSON file.

The bench scripts import this as ``_record``: a script's own folder is ``sys.path[0]``.
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRAIN_PID = ROOT / "runs" / "train.pid"


def _signal(pid, sig):
    try:
        os.kill(pid, sig)
        return True
    except OSError:
        return False


@contextlib.contextmanager
def training_paused(pid_file=TRAIN_PID):
    """SIGSTOP the training process named in ``pid_file`` (if any) for the block, and always
    SIGCONT it afterwards, SIGTERM included. Yields whether it was paused."""
    try:
        pid = int(Path(pid_file).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        pid = None
    paused = pid is not None and _signal(pid, signal.SIGSTOP)
    previous = signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))  # so finally still runs
    try:
        yield paused
    finally:
        if paused:
            _signal(pid, signal.SIGCONT)
        signal.signal(signal.SIGTERM, previous)


def peak_rss_mb():
    """This process's peak resident memory (VmHWM), MiB. Unlike ru_maxrss it starts afresh at
    exec, so a benchmark child never reports its parent's peak as its own."""
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) for ln in f if ln.startswith("VmHWM:")) / 1024


def commit():
    """HEAD, with "+dirty" when tracked code differs from it (the figures then come from code
    that no commit holds; docs and earlier results do not count)."""
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                          cwd=ROOT).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                            "runtime", "export", "cython_ext", "bench", "setup.py",
                            "pyproject.toml", ":(exclude)bench/results"],
                           capture_output=True, text=True, cwd=ROOT).stdout.strip()
    return head + ("+dirty" if dirty else "")


def build():
    """Which hrstereo this process imported, without machine paths: its folder relative to this
    checkout, or for another checkout (a worktree on PYTHONPATH) that checkout's commit."""
    import hrstereo
    path = Path(hrstereo.__file__).resolve().parent
    try:
        return str(path.relative_to(ROOT))
    except ValueError:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, cwd=path).stdout.strip()
        return f"another checkout at {sha or 'an unknown commit'}"


def machine(load=None, **versions):
    """CPU, cores, load average at the start and the versions that matter to this benchmark."""
    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "loadavg_at_start": load if load is not None else os.getloadavg(),
            "python": platform.python_version(), **versions}


def write_json(path, result):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")
