"""Raw pairs: lossless, metadata complete, acknowledged only when durable, recovered after a crash."""
import json

import cv2
import numpy as np
import pytest
from conftest_service import make_event, make_frame

from hrstereo.io import read_image
from hrstereo.service.raw_store import ACKS, META, RawStore


@pytest.mark.parametrize("fmt, shape, dtype", [("png", (48, 64, 3), np.uint8),
                                               ("png", (48, 64), np.uint16),
                                               ("tiff", (48, 64), np.uint8)])
def test_lossless_with_metadata(tmp_path, fmt, shape, dtype):
    calib = tmp_path / "stereo.yml"
    calib.write_text("%YAML:1.0\n")
    store = RawStore(tmp_path / "raw", calibration=calib, fmt=fmt)
    rng = np.random.default_rng(0)
    left, right = make_frame(1, "left"), make_frame(2, "right")
    img = rng.integers(0, np.iinfo(dtype).max, shape).astype(dtype)
    left = type(left)(img, left.camera, 7, 123, left.host_time, 1500.0, 2.0)
    raw = store.save("p1", left, right, make_event(41))
    back = cv2.imread(str(raw.left), cv2.IMREAD_UNCHANGED)
    assert back.dtype == dtype and np.array_equal(back, img)
    assert np.array_equal(read_image(raw.right)[..., ::-1], right.image)  # BGR in, RGB out
    meta = json.loads((raw.folder / META).read_text())
    assert meta["trigger"]["seq"] == 41 and meta["left"]["frame_id"] == 7
    assert meta["left"]["camera_time_ns"] == 123 and meta["left"]["exposure_us"] == 1500.0
    assert meta["left"]["gain_db"] == 2.0 and meta["right"]["host_time"] == right.host_time
    assert raw.calib.name == "calib.yaml" and raw.calib.read_text() == "%YAML:1.0\n"
    assert store.names() == ["p1"] and store.pair("p1") == raw
    assert [a["name"] for a in store.acks()] == ["p1"] and store.acks()[0]["seq"] == 41
    assert not list(raw.folder.glob(".*"))


def test_error_existing_pair_is_never_overwritten(tmp_path):
    store = RawStore(tmp_path)
    store.save("a", make_frame(1), make_frame(2))
    with pytest.raises(FileExistsError, match="raw pair a already exists"):
        store.save("a", make_frame(3), make_frame(4))


def test_error_unknown_pair_and_format(tmp_path):
    with pytest.raises(ValueError, match="'png' or 'tiff'"):
        RawStore(tmp_path, fmt="jpg")
    with pytest.raises(KeyError, match="no acknowledged raw pair"):
        RawStore(tmp_path).pair("nope")


def test_recover_after_crash(tmp_path):
    store = RawStore(tmp_path / "raw")
    store.save("done", make_frame(1), make_frame(2), make_event(1))
    # what a kill -9 leaves: a temporary file, a folder with one image and no meta.json,
    # and a torn last line in the journal
    half = tmp_path / "raw" / "half"
    half.mkdir()
    (half / "im0.png").write_bytes(b"\x89PNG")
    (half / ".im1.png.abc123.tmp").write_bytes(b"partial")
    (tmp_path / "raw" / "done" / ".meta.json.x.tmp").write_bytes(b"{")
    with open(tmp_path / "raw" / ACKS, "a") as f:
        f.write('{"name": "ha')
    temps, moved = store.recover()
    assert (temps, moved) == (2, 1)
    assert store.names() == ["done"]
    assert (tmp_path / "incomplete" / "half" / "im0.png").exists()
    assert not list((tmp_path / "raw").rglob("*.tmp"))
    store.save("next", make_frame(3), make_frame(4))
    assert [a["name"] for a in store.acks()] == ["done", "next"]


def test_error_full_disk_leaves_no_partial_pair(small_fs):
    root = small_fs(64 * 1024)
    store = RawStore(root / "raw", png_compression=0)
    big = make_frame(1, shape=(200, 200, 3))  # 120 kB per image, more than the disk holds
    with pytest.raises(OSError):
        store.save("big", big, make_frame(2, shape=(200, 200, 3)))
    assert list((root / "raw").iterdir()) == []


def test_recover_adds_a_complete_pair_missing_from_acks(tmp_path, monkeypatch, caplog):
    # a kill -9 between the durable meta.json and the acks.log line: before, recovery left the
    # pair out of acks.log, which promises every acknowledged pair (2 of 8 random kills)
    store = RawStore(tmp_path / "raw")
    store.save("first", make_frame(1), make_frame(2), make_event(1))

    def killed(record):
        raise SystemExit("killed after meta.json")
    monkeypatch.setattr(store, "_journal", killed)
    with pytest.raises(SystemExit):
        store.save("second", make_frame(3), make_frame(4), make_event(2))
    monkeypatch.undo()
    assert [a["name"] for a in store.acks()] == ["first"] and store.names() == ["first", "second"]
    again = RawStore(tmp_path / "raw")
    assert again.recover() == (0, 0)
    acks = again.acks()
    assert [a["name"] for a in acks] == ["first", "second"]
    assert acks[1]["seq"] == 2 and acks[1]["recovered"] is True and acks[1]["acked"] > 0
    assert "1 complete pairs (meta.json written, then a crash) were missing" in caplog.text
    assert again.recover() == (0, 0) and len(again.acks()) == 2  # once only


def test_acks_repair_failing_does_not_stop_recovery(tmp_path, monkeypatch, caplog):
    store = RawStore(tmp_path / "raw")
    store.save("a", make_frame(1), make_frame(2))
    (tmp_path / "raw" / ACKS).unlink()

    def readonly(record):
        raise OSError(30, "Read-only file system")
    again = RawStore(tmp_path / "raw")
    monkeypatch.setattr(again, "_journal", readonly)
    assert again.recover() == (0, 0)
    assert "cannot add the complete pairs missing from it" in caplog.text


_KILLED_MID_SAVE = """
import os, sys
import numpy as np
from hrstereo.camera import Frame
from hrstereo.service import raw_store
real = raw_store.atomic_write
def dying(path, *a, **kw):
    if str(path).endswith("im1.png"):
        os._exit(9)  # killed between the two images
    return real(path, *a, **kw)
raw_store.atomic_write = dying
img = np.zeros((8, 8, 3), np.uint8)
store = raw_store.RawStore(sys.argv[1])
store.save("p", Frame(img, "L", 1, None, 1.0), Frame(img, "R", 1, None, 1.0))
"""


def test_meta_json_is_written_last(tmp_path):
    # "a folder with meta.json is a complete, acknowledged pair": a process killed between the
    # two images leaves no meta.json, and recovery sets the folder aside (before, only a random
    # kill -9 test stood for this)
    import subprocess
    import sys
    rc = subprocess.run([sys.executable, "-c", _KILLED_MID_SAVE, str(tmp_path / "raw")]).returncode
    assert rc == 9
    folder = tmp_path / "raw" / "p"
    assert (folder / "im0.png").exists() and not (folder / META).exists()
    store = RawStore(tmp_path / "raw")
    assert store.names() == [] and store.recover() == (0, 1)
    assert (tmp_path / "incomplete" / "p" / "im0.png").exists() and store.acks() == []


# An fsync that fails with EIO for the files whose path holds $FAIL_FSYNC, as a disk that loses
# a write reports it (a power-loss stand-in: the bytes may not be on the medium).
_FSYNC_SHIM = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
int fsync(int fd) {
    static int (*real)(int) = 0;
    if (!real) real = (int (*)(int))dlsym(RTLD_NEXT, "fsync");
    const char *match = getenv("FAIL_FSYNC");
    char link[64], path[4096];
    snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
    ssize_t n = readlink(link, path, sizeof path - 1);
    if (match && n > 0) {
        path[n] = 0;
        const char *base = strrchr(path, '/');
        if (strstr(path, match) && (match[0] != '/' || strcmp(base, match) == 0)) {
            errno = EIO;
            return -1;
        }
    }
    return real(fd);
}
"""

_SAVE_ONE = r"""
import json, sys, time
import numpy as np
from hrstereo.camera import Frame
from hrstereo.service.raw_store import RawStore
store = RawStore(sys.argv[1], calibration=sys.argv[2])
img = np.zeros((16, 16, 3), np.uint8)
try:
    store.save("pair0", Frame(img, "l", 0, None, time.time()), Frame(img, "r", 0, None, time.time()))
    print(json.dumps({"raised": None}))
except OSError as e:
    print(json.dumps({"raised": str(e)}))
"""


@pytest.fixture(scope="module")
def fsync_shim(tmp_path_factory):
    import shutil
    import subprocess
    cc = shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler for the failing-fsync shim")
    d = tmp_path_factory.mktemp("shim")
    (d / "shim.c").write_text(_FSYNC_SHIM)
    subprocess.run([cc, "-shared", "-fPIC", "-o", str(d / "shim.so"), str(d / "shim.c"), "-ldl"],
                   check=True, capture_output=True)
    return d / "shim.so"


@pytest.mark.parametrize("fails", [".im0.png.", ".calib.txt.", ".meta.json.", "/pair0"],
                         ids=["left-image", "calibration", "meta.json", "pair-folder"])
def test_a_failed_fsync_is_never_acknowledged(tmp_path, fsync_shim, fails):
    # whichever fsync the disk fails (a file's bytes, or the folder that makes a rename
    # durable), save() raises and leaves neither the pair nor its acks.log line
    import os
    import subprocess
    import sys
    calib = tmp_path / "calib.txt"
    calib.write_text("cam0=[9 0 7.5; 0 9 7.5; 0 0 1]\n")
    env = dict(os.environ, LD_PRELOAD=str(fsync_shim), FAIL_FSYNC=fails)
    r = subprocess.run([sys.executable, "-c", _SAVE_ONE, str(tmp_path / "raw"), str(calib)],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["raised"] and "Input/output error" in out["raised"], out
    store = RawStore(tmp_path / "raw")
    assert store.names() == [] and store.acks() == []
    assert not (tmp_path / "raw" / "pair0").exists()


def test_every_rename_and_the_acks_line_are_made_durable(tmp_path, monkeypatch):
    # the order a power cut needs (bench/write_order.py shows it under strace): each file fsynced
    # before its rename, the folder fsynced after it, meta.json's last; then the acks.log line
    # written and fsynced. Recorded from the os calls themselves, deterministically.
    import os
    events = []
    real_fsync, real_replace, real_write = os.fsync, os.replace, os.write

    def where(fd):
        return os.readlink(f"/proc/self/fd/{fd}")

    def fsync(fd):
        events.append(("fsync", where(fd)))
        return real_fsync(fd)

    def replace(src, dst):
        events.append(("rename", str(dst)))
        return real_replace(src, dst)

    def write(fd, data):
        events.append(("write", where(fd)))
        return real_write(fd, data)
    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr(os, "write", write)
    store = RawStore(tmp_path / "raw")
    store.save("pair0", make_frame(1), make_frame(2, "right"), make_event(7))
    monkeypatch.undo()
    folder = str(tmp_path / "raw" / "pair0")
    # the pair folder's own entry is durable (raw/ fsynced) before any file goes into it
    first_write = next(i for i, e in enumerate(events) if e[0] == "fsync" and "/." in e[1])
    assert ("fsync", str(tmp_path / "raw")) in events[:first_write]
    renames = [i for i, e in enumerate(events) if e[0] == "rename"]
    assert [events[i][1].rsplit("/", 1)[1] for i in renames] == ["im0.png", "im1.png", "meta.json"]
    for i in renames:  # the rename follows its file's fsync and is followed by the folder's
        assert events[i - 1][0] == "fsync" and events[i - 1][1].startswith(folder + "/.")
        assert events[i + 1] == ("fsync", folder)
    acks = str(tmp_path / "raw" / "acks.log")
    tail = events[renames[-1] + 2:]
    assert tail == [("write", acks), ("fsync", acks)]
