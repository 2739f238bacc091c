"""Faults in a running service (in-process, real emulated cameras, real pty board): a camera
timeout, a corrupt (failed) frame and a serial unplug are each logged, and capture goes on."""
import logging
import threading
import time

import pytest

from hrstereo.camera.pylon import PylonCamera
from hrstereo.service.config import load_config
from hrstereo.service.service import Service
from hrstereo.trigger import BoardSimulator
from conftest_service import emulator_nodes


def _wait(cond, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def running(rig, caplog):
    """A Service in a thread; the board's pulses fire both cameras' software trigger
    (as the cable would), except for seqs the test puts in ``skip_right``."""
    state = {"svc": None, "skip_right": set()}

    def on_pulse(seq, board_us):
        svc = state["svc"]
        if svc is None or svc.capture is None:
            return
        svc.cameras["left"].software_trigger()
        if seq not in state["skip_right"]:
            svc.cameras["right"].software_trigger()

    sim = BoardSimulator(rate_hz=2.0, on_pulse=on_pulse)
    sim.start()
    # pulses 0.5 s apart, grabs wait 0.3 s: a missing frame is a real timeout
    cfg = load_config(rig.write_config(sim.port, trigger={"software_trigger": False, "rate_hz": 2.0},
                                       camera={"grab_timeout": 0.3}, service={"process": False}))
    cams = {"left": PylonCamera(rig.serials[0], nodes=emulator_nodes(rig.left_png)),
            "right": PylonCamera(rig.serials[1], nodes=emulator_nodes(rig.right_png))}
    svc = Service(cfg, cameras=cams)
    state["svc"] = svc
    result = {}
    caplog.set_level(logging.INFO, logger="hrstereo")
    t = threading.Thread(target=lambda: result.setdefault("rc", svc.run(install_signals=False)))
    t.start()
    try:
        _wait(lambda: svc.counters["captured"] >= 2, 20, "the first pairs")
        yield svc, sim, state
    finally:
        svc.request_stop()
        t.join(20)
        sim.stop()
    assert not t.is_alive() and result["rc"] == 0


def test_timeout_corrupt_frame_and_unplug_are_survived(running, caplog):
    svc, sim, state = running
    c = svc.counters

    # a pulse that never reaches the right camera: a real grab timeout on the emulator
    n = c["captured"]
    state["skip_right"].add(sim.pulses + 1)
    _wait(lambda: c["timeouts"] >= 1, 10, "a camera timeout")
    _wait(lambda: c["captured"] >= n + 2, 10, "capture after the timeout")

    # a failed buffer (the emulator's ForceFailedBuffer): a corrupt frame, dropped and counted
    n = c["captured"]
    cam = svc.cameras["left"].sdk
    cam.ForceFailedBufferCount.Value = 1
    cam.ForceFailedBuffer.Execute()
    _wait(lambda: c["corrupt"] >= 1, 10, "a corrupt frame")
    _wait(lambda: c["captured"] >= n + 2, 10, "capture after the corrupt frame")

    # the trigger board's USB cable pulled and put back: logged, reconnected, events resume
    sim.unplug()
    time.sleep(0.6)
    sim.replug()
    _wait(lambda: svc.board.connected and svc.board.stats["reconnects"] >= 1, 15, "a reconnect")
    n = c["triggered"]
    _wait(lambda: c["triggered"] >= n + 2, 10, "trigger events after the reconnect")

    text = caplog.text
    assert "no frame within 0.30 s of a trigger pulse" in text
    assert "failed grab, frame dropped" in text
    assert c["unmatched"] >= 1  # the left frame of the skipped pulse: logged, never paired
    assert c["errors"] >= 1
    # every captured pair is complete on disk
    assert len(svc.store.names()) == c["captured"]


class _Stalling(PylonCamera):
    """A real emulated camera whose grab can be made to hang, as a wedged driver call does."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.hang = threading.Event()
        self.release = threading.Event()

    def grab(self, timeout):
        if self.hang.is_set():
            self.release.wait()
        return super().grab(timeout)


def test_watchdog_fed_only_while_capture_goes_round(rig, tmp_path, monkeypatch, caplog):
    from conftest_service import NotifyListener
    listener = NotifyListener(tmp_path)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    sim = BoardSimulator(rate_hz=4.0)
    sim.start()
    cfg = load_config(rig.write_config(sim.port, camera={"grab_timeout": 0.3},
                                       service={"process": False}))
    left = _Stalling(rig.serials[0], nodes=emulator_nodes(rig.left_png))
    cams = {"left": left,
            "right": PylonCamera(rig.serials[1], nodes=emulator_nodes(rig.right_png))}
    from hrstereo.service.notify import Notifier
    svc = Service(cfg, cameras=cams, notifier=Notifier(listener.address))
    t = threading.Thread(target=svc.run, kwargs={"install_signals": False})
    caplog.set_level(logging.INFO, logger="hrstereo")
    t.start()
    beats = lambda: sum("WATCHDOG=1" in m for m in listener.messages)  # noqa: E731
    try:
        _wait(lambda: beats() >= 3, 20, "watchdog beats")
        left.hang.set()
        _wait(lambda: "no progress in camera-left" in caplog.text, 10, "the stuck loop")
        n = beats()
        time.sleep(1.5)
        assert beats() == n  # a wedged grab: systemd gets no beat and would restart us
        left.hang.clear()
        left.release.set()
        _wait(lambda: beats() >= n + 2, 10, "beats after the loop goes round again")
    finally:
        left.release.set()
        svc.request_stop()
        t.join(20)
        sim.stop()
        listener.close()
    assert not t.is_alive()


class _Fatal(BaseException):
    """Stands for what no handler in the processing thread catches (a bug in the loop)."""


def test_a_dead_processing_thread_stops_the_service(rig, tmp_path, monkeypatch, caplog):
    # before: STATUS went on, the watchdog was fed and SIGTERM exited 0, but no depth was made
    from conftest_service import NotifyListener
    from hrstereo.pipeline import Pipeline
    from hrstereo.service.notify import Notifier
    from hrstereo.service.process import Processor

    def die(self, name):
        raise _Fatal(name)
    monkeypatch.setattr(Processor, "_one", die)
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    listener = NotifyListener(tmp_path)
    sim = BoardSimulator(rate_hz=4.0)
    sim.start()
    cfg = load_config(rig.write_config(sim.port, camera={"grab_timeout": 0.3}))
    cams = {"left": PylonCamera(rig.serials[0], nodes=emulator_nodes(rig.left_png)),
            "right": PylonCamera(rig.serials[1], nodes=emulator_nodes(rig.right_png))}
    svc = Service(cfg, cameras=cams, pipeline=Pipeline(guide="coarse"),
                  notifier=Notifier(listener.address))
    caplog.set_level(logging.INFO, logger="hrstereo")
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("rc", svc.run(install_signals=False)))
    t.start()
    try:
        t.join(30)
    finally:
        svc.request_stop()
        t.join(20)
        sim.stop()
        listener.close()
    assert result.get("rc") == 1  # systemd restarts a service that exits non-zero
    assert "the processing thread has died" in caplog.text
    assert svc.counters["captured"] >= 1 and svc.processing_failed


def test_one_camera_opened_for_both_sides_is_refused_before_ready(rig, tmp_path):
    # index 0 and index 1 can name one camera when the bus enumerates differently: the serials
    # the cameras report on open are compared
    from hrstereo.errors import ConfigError
    sim = BoardSimulator(rate_hz=4.0)
    sim.start()
    try:
        cfg = load_config(rig.write_config(sim.port, service={"process": False}))
        same = {side: PylonCamera(rig.serials[0], nodes=emulator_nodes(rig.left_png))
                for side in ("left", "right")}
        svc = Service(cfg, cameras=same)
        with pytest.raises(ConfigError, match=f"both sides opened camera {rig.serials[0]}"):
            svc.run(install_signals=False)
        assert svc.capture is None  # never started, so never READY
    finally:
        sim.stop()
