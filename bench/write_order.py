"""The raw store's system calls for one pair, under strace, against the order that makes a power
loss safe (issue 14, "power loss"): kill -9 keeps the page cache, so only the order of write,
fsync and rename shows what survives a power cut.

What the design needs, for each file (im0, im1, the calibration copy, meta.json):
1. its bytes are written to a temporary sibling, and that file is fsynced;
2. only then is it renamed over its final name, and the folder is fsynced (the rename durable);
3. ``meta.json`` (the acknowledgement) is renamed only after every other file of the pair is
   durable; the pair folder's own entry is durable (its parent fsynced) before any of that;
4. the ``acks.log`` line is appended and fsynced after ``meta.json`` is durable.

    python bench/write_order.py            # prints the trace and each rule's verdict
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from _record import write_json

CHILD = r"""
import sys, time, numpy as np
from hrstereo.camera import Frame
from hrstereo.service.raw_store import RawStore
root, calib = sys.argv[1], sys.argv[2]
store = RawStore(root, calibration=calib)
img = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
print("BEGIN", flush=True)
sys.stderr.write("==BEGIN==\n"); sys.stderr.flush()
store.save("pair0", Frame(img, "l", 0, None, time.time()), Frame(img, "r", 0, None, time.time()))
"""

CALL = re.compile(r"^(?:\[pid\s+\d+\]\s+|\d+\s+)?(\w+)\((.*)\)\s+=\s+(-?\d+)")
FD_PATH = re.compile(r"^(\d+)<([^>]*)>")


def trace(tmp):
    root, calib = tmp / "raw", tmp / "calib.txt"
    calib.write_text("cam0=[50 0 31.5; 0 50 23.5; 0 0 1]\ncam1=[50 0 31.5; 0 50 23.5; 0 0 1]\n"
                     "doffs=0\nbaseline=100\nwidth=64\nheight=48\nndisp=16\n")
    out = tmp / "strace.txt"
    subprocess.run(["strace", "-f", "-y", "-qq", "-o", str(out), "-e",
                    "trace=openat,write,fsync,fdatasync,rename,renameat,renameat2,mkdir",
                    sys.executable, "-c", CHILD, str(root), str(calib)],
                   check=True, capture_output=True)
    events, started = [], False
    for line in out.read_text().splitlines():
        m = CALL.match(line)
        if not m:
            continue
        name, argstr, ret = m.groups()
        if name == "write" and "==BEGIN==" in argstr:
            started = True
            continue
        if not started or int(ret) < 0:
            continue
        if name in ("write", "fsync", "fdatasync"):
            fd = FD_PATH.match(argstr)
            path = fd.group(2) if fd else "?"
            if str(root) not in path and not path.startswith(str(tmp)):
                continue
            events.append((name if name != "fdatasync" else "fsync", path))
        elif name.startswith("rename"):
            paths = re.findall(r'"([^"]*)"', argstr)
            if len(paths) >= 2 and str(root) in paths[-1]:
                events.append(("rename", paths[0] + " -> " + paths[-1]))
        elif name == "mkdir":
            paths = re.findall(r'"([^"]*)"', argstr)
            if paths and str(root) in paths[0]:
                events.append(("mkdir", paths[0]))
    return [(op, p.replace(str(tmp), "<tmp>")) for op, p in events]


def check(events):
    """Each rule of the docstring: (rule, held, why)."""
    def index(op, pred):
        return [i for i, (o, p) in enumerate(events) if o == op and pred(p)]

    rules = []
    renames = index("rename", lambda p: True)
    finals = {}
    for i in renames:
        tmp, final = events[i][1].split(" -> ")
        name = final.rsplit("/", 1)[1]
        finals[name] = i
        wrote = index("write", lambda p, t=tmp: p == t)
        synced = index("fsync", lambda p, t=tmp: p == t)
        ok = bool(wrote) and bool(synced) and max(wrote) < min(synced) < i
        rules.append((f"{name}: written, then fsynced, then renamed", ok,
                      f"writes {wrote[:1]}..{wrote[-1:]}, fsync {synced}, rename {i}"))
        folder = final.rsplit("/", 1)[0]
        dsync = index("fsync", lambda p, f=folder: p == f)
        after = [j for j in dsync if j > i]
        rules.append((f"{name}: its folder fsynced after the rename", bool(after),
                      f"folder fsyncs {dsync}"))
    meta = finals.get("meta.json")
    others = [i for n, i in finals.items() if n != "meta.json"]
    pair_dir = [i for i, (o, p) in enumerate(events) if o == "mkdir" and p.endswith("/pair0")]
    root_sync = index("fsync", lambda p: p.endswith("<tmp>/raw"))
    rules.append(("the pair folder's entry fsynced (its parent) before its files",
                  bool(pair_dir) and any(pair_dir[0] < j < min(others or [0]) for j in root_sync),
                  f"mkdir {pair_dir}, raw/ fsyncs {root_sync}"))
    pair_sync = index("fsync", lambda p: p.endswith("/pair0"))
    last_other_durable = min((j for j in pair_sync if others and j > max(others)), default=None)
    rules.append(("meta.json renamed only after every other file is durable",
                  meta is not None and last_other_durable is not None
                  and last_other_durable < meta, f"others {others}, their folder fsync "
                                                 f"{last_other_durable}, meta.json {meta}"))
    acks_w = index("write", lambda p: p.endswith("acks.log"))
    acks_s = index("fsync", lambda p: p.endswith("acks.log"))
    meta_durable = min((j for j in pair_sync if meta is not None and j > meta), default=None)
    rules.append(("acks.log appended and fsynced after meta.json is durable",
                  bool(acks_w) and bool(acks_s) and meta_durable is not None
                  and meta_durable < acks_w[0] < acks_s[0],
                  f"meta.json durable {meta_durable}, acks write {acks_w}, fsync {acks_s}"))
    return rules


def main():
    if shutil.which("strace") is None:
        raise SystemExit("strace is not installed (apt-get install strace)")
    with tempfile.TemporaryDirectory(prefix="hrstereo-order-") as tmp:
        events = trace(Path(tmp))
    for i, (op, p) in enumerate(events):
        print(f"{i:3d} {op:7s} {p}")
    rules = check(events)
    print()
    for rule, ok, why in rules:
        print(f"{'ok  ' if ok else 'FAIL'} {rule}  ({why})")
    write_json("bench/results/write_order.json",
               {"events": events, "rules": [{"rule": r, "held": ok, "detail": why}
                                            for r, ok, why in rules]})
    return 0 if all(ok for _, ok, _ in rules) else 1


if __name__ == "__main__":
    sys.exit(main())
