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


def test_failed_pair_is_logged_backlogged_and_the_next_goes_on(tmp_path, caplog):
    calib = tmp_path / "calib.txt"
    calib.write_text(CALIB)
    store = RawStore(tmp_path / "raw", calibration=calib)
    scene = make_scene(240, 320, seed=1, max_disparity=40)
    like = make_frame(0)
    frames = [Frame(v, like.camera, 1, None, time.time()) for v in (scene.left, scene.right)]
    store.save("bad", *frames)
    store.save("good", *frames)
    (tmp_path / "raw" / "bad" / "im1.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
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
