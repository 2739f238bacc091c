"""`hrstereo serve` as a real process: the pty trigger board drives the emulated pylon cameras,
sd_notify reaches a fake NOTIFY_SOCKET, depth maps appear, SIGTERM exits 0, kill -9 loses
nothing that was acknowledged, and a full disk stops derived products before raw capture."""
import json
import re
import signal
import time

import cv2
import numpy as np
import pytest

from hrstereo.cli import main as cli_main
from hrstereo.io import read_depth_png
from hrstereo.trigger import BoardSimulator
from conftest_service import HEIGHT, WIDTH, NotifyListener, Serve, acked, backlog, done, free_of


@pytest.fixture
def board():
    sim = BoardSimulator(rate_hz=4.0)
    sim.start()
    yield sim
    sim.stop()


def _check_raw(rig, names):
    """Every named pair is complete, bit-exact and has its metadata; no temporary file anywhere."""
    for name in names:
        folder = rig.data / "raw" / name
        meta = json.loads((folder / "meta.json").read_text())
        assert meta["trigger"]["seq"] >= 0 and meta["left"]["camera"] == rig.serials[0]
        assert meta["left"]["exposure_us"] > 0
        assert np.array_equal(cv2.imread(str(folder / "im0.png"), cv2.IMREAD_UNCHANGED),
                              rig.scene.left)
        assert np.array_equal(cv2.imread(str(folder / "im1.png"), cv2.IMREAD_UNCHANGED),
                              rig.scene.right)
    assert not [p for p in rig.data.rglob("*.tmp")]


@pytest.mark.parametrize("abstract", [False, True], ids=["path", "abstract"])
def test_notify_depth_and_sigterm(rig, board, tmp_path, abstract):
    listener = NotifyListener(tmp_path, abstract=abstract)
    serve = Serve(rig.write_config(board.port), tmp_path / "serve.log", notify=listener.address,
                  watchdog_usec=2_000_000)
    try:
        serve.wait_for(lambda: listener.has("READY=1"), 30, "READY=1")
        serve.wait_for(lambda: done(rig.data), 30, "a depth map")
        serve.wait_for(lambda: listener.has("WATCHDOG=1") and listener.has("STATUS=triggered="),
                       10, "WATCHDOG=1 and a STATUS= line with the counters")
        t0 = time.monotonic()
        rc = serve.stop(signal.SIGTERM)
        took = time.monotonic() - t0
    finally:
        if serve.proc.poll() is None:
            serve.kill()
        listener.close()
    assert rc == 0 and took < 10.0, serve.log()
    assert listener.has("STOPPING=1")
    first = next(i for i, m in enumerate(listener.messages) if "READY=1" in m)
    assert not any("WATCHDOG=1" in m for m in listener.messages[:first])
    status = [m for m in listener.messages if m.startswith("STATUS=triggered=")]
    assert re.search(r"captured=\d+ processed=\d+ backlog=\d+ unmatched=\d+ errors=\d+", status[-1])

    names = acked(rig.data)
    _check_raw(rig, names)
    # every acknowledged pair is either processed or in the backlog
    assert set(names) == set(done(rig.data)) | set(backlog(rig.data))
    name = done(rig.data)[0]
    depth = read_depth_png(rig.data / "depth" / name / "depth.png")
    assert depth.shape == (240, 320) and np.isfinite(depth).mean() > 0.5
    # depth = f * B / d with f = 300 px, B = 0.1 m: the scene's disparities 5-40 px -> 0.75-6 m
    assert 0.5 < np.nanmedian(depth) < 7.0
    # the service's own outputs (config default): a few files, float maps as TIFF
    side = json.loads((rig.data / "depth" / name / "result.json").read_text())
    assert set(side["files"]) <= {"disparity", "dense", "confidence", "depth_png"}
    assert side["files"]["disparity"] == "disparity.tiff"
    assert not (rig.data / "depth" / name / "sigma.pfm").exists()
    log = serve.log()
    assert "ready: data in" in log and "stopped: triggered=" in log


def test_kill9_restart_nothing_lost(rig, tmp_path):
    sim = BoardSimulator(rate_hz=4.0)
    sim.start()
    try:
        # queue of 1 and pulses faster than the pipeline: the backlog fills
        config = rig.write_config(sim.port, trigger={"rate_hz": 4.0},
                                  service={"queue_size": 1, "png_compression": 0})
        serve = Serve(config, tmp_path / "serve1.log")
        try:
            serve.wait_for(lambda: len(acked(rig.data)) >= 6 and done(rig.data), 40,
                           "six acknowledged pairs and one depth map")
        finally:
            serve.kill()  # SIGKILL: no clean-up of any kind
        before = acked(rig.data)

        serve = Serve(config, tmp_path / "serve2.log")
        serve.wait_for(lambda: "ready: data in" in serve.log(), 30, "the restart")
        assert serve.stop() == 0
    finally:
        sim.stop()
    after = acked(rig.data)
    assert after[:len(before)] == before
    _check_raw(rig, after)
    raw = sorted(p.name for p in (rig.data / "raw").iterdir() if p.is_dir())
    assert raw == sorted(after)  # no folder without meta.json among the raw pairs
    assert not [p for p in (rig.data / "depth").iterdir() if not (p / "result.json").exists()]
    # the backlog holds exactly the acknowledged pairs without depth maps, each link valid
    assert set(backlog(rig.data)) == set(after) - set(done(rig.data))
    assert all((rig.data / "backlog" / n / "meta.json").exists() for n in backlog(rig.data))

    # and `hrstereo batch` finishes it
    todo = backlog(rig.data)
    assert todo
    rc = cli_main(["-q", "batch", str(rig.data / "backlog"), "--out", str(rig.data / "depth"),
                   "--guide", "coarse", "--param", "num_disparities=64"])
    assert rc == 0
    assert set(done(rig.data)) == set(after)


def test_full_disk_watermarks(rig, tmp_path, small_fs):
    # 8 MiB, 3 MiB of it taken by a ballast file: room for a few raw pairs (0.46 MB each
    # uncompressed) and depth products before the watermarks at 5 and 2 MiB free
    fs = small_fs(8 * 2**20)
    ballast = fs / "ballast"
    ballast.write_bytes(b"\0" * 3 * 2**20)
    rig.data = fs / "data"
    sim = BoardSimulator(rate_hz=8.0)
    sim.start()
    config = rig.write_config(sim.port, trigger={"rate_hz": 8.0}, service={"png_compression": 0},
                              disk={"derived_min_free": "3MiB", "capture_min_free": "1MiB"})
    serve = Serve(config, tmp_path / "serve.log")
    try:
        serve.wait_for(lambda: "raw capture stopped" in serve.log(), 40, "capture to stop")
        n = len(acked(rig.data))
        time.sleep(1.0)
        assert len(acked(rig.data)) == n  # nothing is written below the second watermark
        # never full: raw pairs are checked against the second watermark before writing, and
        # depth products against the first (a concurrent write may overshoot by one raw pair)
        assert free_of(fs) >= 2**20 - 500_000
        ballast.unlink()  # space comes back (the engineer offloads data): capture resumes
        serve.wait_for(lambda: len(acked(rig.data)) > n, 20, "capture to resume")
        assert serve.stop() == 0
    finally:
        if serve.proc.poll() is None:
            serve.kill()
        sim.stop()
    log = serve.log()
    derived, capture = log.find("depth maps stopped"), log.find("raw capture stopped")
    assert 0 <= derived < capture, log
    assert "capture and depth maps resume" in log
    assert backlog(rig.data)  # pairs after the first watermark wait for hrstereo batch
    _check_raw(rig, acked(rig.data))


def test_check_and_clear_start_failure(rig, board, tmp_path, capsys):
    config = rig.write_config(board.port)
    assert cli_main(["serve", "--config", str(config), "--check"]) == 0
    bad = rig.write_config(board.port, camera__left={"serail": "123"})
    assert cli_main(["serve", "--config", str(bad), "--check"]) == 2
    assert "invalid field 'serail' for backend 'pylon'" in capsys.readouterr().err

    # a camera that is not there: one clear error, no READY=1, a non-zero exit for systemd
    listener = NotifyListener(tmp_path)
    config = rig.write_config(board.port, camera__right={"serial": "no-such-camera"})
    serve = Serve(config, tmp_path / "serve.log", notify=listener.address)
    try:
        rc = serve.wait(60)
    finally:
        listener.close()
    assert rc != 0
    assert "no pylon camera with serial 'no-such-camera'" in serve.log()
    assert not listener.has("READY=1")


def test_sighup_stops_cleanly(rig, board, tmp_path):
    # before: an abrupt exit, the board left pulsing, a pair neither processed nor backlogged
    serve = Serve(rig.write_config(board.port), tmp_path / "serve.log")
    try:
        serve.wait_for(lambda: len(acked(rig.data)) >= 2, 30, "two acknowledged pairs")
        rc = serve.stop(signal.SIGHUP)
    finally:
        if serve.proc.poll() is None:
            serve.kill()
    log = serve.log()
    assert rc == 0, log
    stopped = [ln for ln in log.splitlines() if "stopped: triggered=" in ln][-1]
    assert not re.search(r"queued=[1-9]", stopped)  # the queue went to the backlog
    assert set(acked(rig.data)) == set(done(rig.data)) | set(backlog(rig.data))


@pytest.mark.parametrize("sections, message", [
    ({"pipeline.params": {"lamda_b": 3}}, r"config\.toml: \[pipeline\.params\]: Invalid field "
                                          r"'lamda_b'"),
    ({"pipeline.params": {"min_confidence": "high"}}, r"min_confidence must be a finite number"),
    ({"pipeline": {"calibration": "GARBAGE"}}, r"\[pipeline\] calibration: .*garbage\.txt"),
    ({"pipeline": {"guide": "psmnu", "model": "RANDOM"}}, r"PSMNU model .*random\.onnx"),
    ({"service": {"data_dir": "relative/data"}}, r"data_dir relative/data is relative"),
    ({"service": {"data_dir": "A_FILE"}}, r"data_dir .*a_file is a file, not a folder"),
], ids=["param-typo", "param-type", "calibration", "model", "relative", "file"])
def test_check_refuses_what_would_fail_on_every_pair(rig, board, tmp_path, capsys, sections,
                                                     message):
    # before: --check said "configuration valid" and the service said READY, then every pair
    # failed (or the start did)
    garbage = tmp_path / "garbage.txt"
    garbage.write_bytes(b"\x00\x01 not a calibration \xff" * 20)
    model = tmp_path / "random.onnx"
    model.write_bytes(np.random.default_rng(0).bytes(4096))
    afile = tmp_path / "a_file"
    afile.write_text("x")
    subst = {"GARBAGE": str(garbage), "RANDOM": str(model), "A_FILE": str(afile)}
    sections = {k: {kk: subst.get(vv, vv) if isinstance(vv, str) else vv
                    for kk, vv in v.items()} for k, v in sections.items()}
    config = rig.write_config(board.port, **{k.replace(".", "__"): v for k, v in sections.items()})
    capsys.readouterr()
    assert cli_main(["serve", "--config", str(config), "--check"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err


def test_check_probe_opens_the_hardware(rig, board, capsys):
    assert cli_main(["serve", "--config", str(rig.write_config(board.port)), "--check",
                     "--probe"]) == 0
    wrong = rig.write_config(board.port, camera__right={"serial": "no-such-camera"})
    assert cli_main(["serve", "--config", str(wrong), "--check"]) == 0  # no hardware opened
    capsys.readouterr()
    assert cli_main(["serve", "--config", str(wrong), "--check", "--probe"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if " ERROR " in ln]
    assert len(err) == 1 and "[camera.right]" in err[0] and "no-such-camera" in err[0]


def test_a_calibration_for_another_frame_size_is_refused_before_ready(rig, board, capsys):
    # the emulated cameras deliver 320x240; a calib.txt for 640x480 would fail on every pair
    from hrstereo.errors import ConfigError
    from hrstereo.service.config import load_config
    from hrstereo.service.service import Service
    other = rig.root / "calib640.txt"
    other.write_text(rig.calib.read_text().replace("width=320", "width=640")
                     .replace("height=240", "height=480"))
    config = rig.write_config(board.port, pipeline={"calibration": str(other)},
                              service={"process": False})
    assert cli_main(["serve", "--config", str(config), "--check"]) == 0  # size needs the cameras
    capsys.readouterr()
    assert cli_main(["serve", "--config", str(config), "--check", "--probe"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if " ERROR " in ln]
    assert len(err) == 1 and "[camera.left]" in err[0] and "delivers 320x240 frames" in err[0] \
        and "calib640.txt" in err[0] and "for 640x480" in err[0], err
    svc = Service(load_config(config))  # the start itself: refused while opening, never READY
    try:
        with pytest.raises(ConfigError, match="delivers 320x240 frames.*for 640x480"):
            svc.open()
        assert svc.capture is None
    finally:
        svc.close()


def test_check_warns_when_the_rate_is_more_than_the_raw_store_sustains(rig, board, capsys):
    from hrstereo.service.raw_store import time_save
    seconds = time_save(rig.root, WIDTH, HEIGHT, 3, "png")
    assert 0 < seconds < 0.06  # a 320x240 pair: 14-15 ms measured here; its files are gone again
    assert not list(rig.root.glob(".hrstereo-rate-probe-*"))
    for rate, level in ((2.0, "INFO"), (1000.0, "WARNING")):
        capsys.readouterr()
        config = rig.write_config(board.port, trigger={"rate_hz": rate})
        assert cli_main(["serve", "--config", str(config), "--check"]) == 0  # a warning only
        lines = [ln for ln in capsys.readouterr().err.splitlines() if "rate_hz" in ln]
        assert len(lines) == 1 and f" {level} " in lines[0], lines
        assert "320x240 colour png raw pair" in lines[0]
    assert not rig.data.exists()  # --check creates nothing


def test_check_times_a_12_bit_mono_camera_as_such(rig, board, capsys):
    # Mono12 frames are uint16: timed as 8-bit frames the warning would come too late
    nodes = dict(rig.tables(board.port)["camera.left"]["nodes"], PixelFormat="Mono12")
    config = rig.write_config(board.port, camera__left={"nodes": nodes})
    capsys.readouterr()
    cli_main(["serve", "--config", str(config), "--check"])
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "rate_hz" in ln]
    assert len(lines) == 1 and "320x240 12-bit mono png raw pair" in lines[0], lines
