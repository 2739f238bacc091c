"""Processing: a pair that fails (here a raw file damaged on disk) is logged, counted and put in
the backlog, and the next pair is processed."""
import logging
import time

from conftest_service import CALIB, make_frame

from hrstereo.camera import Frame
from hrstereo.pipeline import Pipeline
from hrstereo.service.backlog import Backlog
from hrstereo.service.disk import DiskGuard
from hrstereo.service.process import Processor
from hrstereo.service.raw_store import RawStore
from hrstereo.service.work_queue import Counters, WorkQueue
from hrstereo.synthetic import make_scene


def _bad_and_good(tmp_path):
    """A raw store with two acknowledged pairs: "bad" (its right image damaged on disk) and
    "good"."""
    calib = tmp_path / "calib.txt"
    calib.write_text(CALIB)
    store = RawStore(tmp_path / "raw", calibration=calib)
    scene = make_scene(240, 320, seed=1, max_disparity=40)
    like = make_frame(0)
    frames = [Frame(v, like.camera, 1, None, time.time()) for v in (scene.left, scene.right)]
    store.save("bad", *frames)
    store.save("good", *frames)
    (tmp_path / "raw" / "bad" / "im1.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    return store


def test_failed_pair_is_logged_backlogged_and_the_next_goes_on(tmp_path, caplog):
    store = _bad_and_good(tmp_path)
    backlog = Backlog(tmp_path / "backlog", tmp_path / "raw", tmp_path / "depth")
    counters, work = Counters(), WorkQueue(4, "oldest-first")
    disk = DiskGuard(tmp_path, 1024, 512)
    proc = Processor(lambda: Pipeline(guide="coarse", num_disparities=64), work, store, backlog,
                     disk, counters, tmp_path / "depth", nice=0)
    caplog.set_level(logging.INFO, logger="hrstereo")
    proc.start()
    proc.wait_ready()
    work.put("bad"), work.put("good")
    end = time.monotonic() + 30
    while counters["processed"] + counters["errors"] < 2 and time.monotonic() < end:
        time.sleep(0.05)
    assert proc.stop(10)
    assert counters["errors"] == 1 and counters["processed"] == 1
    assert "pair bad: processing failed, kept in the backlog: ValueError: cannot read image" \
        in caplog.text
    assert backlog.names() == ["bad"]
    assert (tmp_path / "depth" / "good" / "depth.png").exists()
    assert not (tmp_path / "depth" / "bad" / "result.json").exists()


class _FailingBacklog(Backlog):
    """A backlog whose links cannot be made (a read-only or full data disk)."""

    def add(self, name):
        raise OSError(30, "Read-only file system", str(self.folder / name))


def test_a_pair_that_fails_twice_does_not_stop_processing(tmp_path, caplog):
    # writing the depth failed and so did its backlog link: before, the exception ended the
    # processing thread, and no depth was made until a restart
    store = _bad_and_good(tmp_path)
    backlog = _FailingBacklog(tmp_path / "backlog", tmp_path / "raw", tmp_path / "depth")
    counters, work = Counters(), WorkQueue(4, "oldest-first")
    proc = Processor(lambda: Pipeline(guide="coarse", num_disparities=64), work, store, backlog,
                     DiskGuard(tmp_path, 1024, 512), counters, tmp_path / "depth", nice=0)
    caplog.set_level(logging.INFO, logger="hrstereo")
    proc.start()
    proc.wait_ready()
    work.put("bad"), work.put("good")
    end = time.monotonic() + 30
    while counters["processed"] < 1 and time.monotonic() < end:
        time.sleep(0.05)
    assert proc.alive()
    assert proc.stop(10)
    assert counters["processed"] == 1 and counters["errors"] == 2  # the pair, then its link
    assert "pair bad: cannot add it to the backlog (OSError: [Errno 30] Read-only" in caplog.text
    assert (tmp_path / "depth" / "good" / "result.json").exists()
    # the next start finds what could not be backlogged
    again = Backlog(tmp_path / "backlog", tmp_path / "raw", tmp_path / "depth")
    assert again.reconcile(store.names()) == (1, 0) and again.names() == ["bad"]


def test_whatever_one_pair_raises_the_loop_goes_on(tmp_path, monkeypatch, caplog):
    store = RawStore(tmp_path / "raw")
    counters, work = Counters(), WorkQueue(4, "oldest-first")
    backlog = Backlog(tmp_path / "backlog", tmp_path / "raw", tmp_path / "depth")
    proc = Processor(Pipeline(guide="coarse"), work, store, backlog,
                     DiskGuard(tmp_path, 1024, 512), counters, tmp_path / "depth", nice=0)
    seen = []

    def one(name):  # a bug outside the guarded part, e.g. in the disk check
        seen.append(name)
        raise RuntimeError(f"bug on {name}")
    monkeypatch.setattr(proc, "_one", one)
    caplog.set_level(logging.INFO, logger="hrstereo")
    proc.start()
    work.put("a"), work.put("b")
    end = time.monotonic() + 10
    while len(seen) < 2 and time.monotonic() < end:
        time.sleep(0.02)
    assert proc.alive() and seen == ["a", "b"]
    assert proc.stop(5)
    assert counters["errors"] == 2 and "pair a: RuntimeError: bug on a" in caplog.text


def _one_pair(tmp_path, until, **kw):
    """A started Processor given the "good" pair, once ``until(counters)`` holds (or 30 s)."""
    store = _bad_and_good(tmp_path)
    backlog = Backlog(tmp_path / "backlog", tmp_path / "raw", tmp_path / "depth")
    counters, work = Counters(), WorkQueue(4, "oldest-first")
    proc = Processor(lambda: Pipeline(guide="coarse", num_disparities=64), work, store, backlog,
                     DiskGuard(tmp_path, 1024, 512), counters, tmp_path / "depth", nice=0, **kw)
    proc.start()
    proc.wait_ready()
    work.put("good")
    end = time.monotonic() + 30
    while not until(counters) and time.monotonic() < end:
        time.sleep(0.01)
    return proc, counters, backlog


def test_the_matchers_buffers_are_freed_once_the_queue_stays_empty(tmp_path):
    # a drone computer's memory is shared: the cost volumes a pair leaves (1-2 GB at 4K) go
    # back once no pair has come for idle_release_s, and not before
    import hrstereo.sgbmp as hs
    hs.release_buffers()
    proc, counters, _ = _one_pair(tmp_path, lambda c: c["processed"] >= 1, idle_release_s=3.0)
    done = time.monotonic()
    assert counters["processed"] == 1 and hs._spare  # kept for the next pair
    time.sleep(1.5)
    assert hs._spare  # not at once
    while hs._spare and time.monotonic() < done + 15:
        time.sleep(0.01)
    idle = time.monotonic() - done
    assert proc.stop(10)
    # not never; the bounds leave a loaded CI machine its delays
    assert not hs._spare and 2.0 <= idle < 8, idle


def test_a_pair_that_runs_out_of_memory_frees_the_matchers_buffers(tmp_path, monkeypatch):
    # the next pair then starts from what is free, not beside the last pair's volumes
    import hrstereo.service.process as process
    freed = []
    monkeypatch.setattr(process, "release_buffers", lambda: freed.append(True))

    def no_memory(*a, **k):
        raise MemoryError("Unable to allocate 1.6 GiB")

    monkeypatch.setattr(process, "process_pair", no_memory)
    proc, counters, backlog = _one_pair(tmp_path, lambda c: c["errors"] >= 1)
    assert proc.stop(10)
    assert counters["errors"] == 1 and freed == [True] and backlog.names() == ["good"]
