"""``hrstereo serve``: the wiring of capture, raw store, queue, processing, disk and systemd.

Start-up order: data folders, crash recovery (raw store, backlog), the model, the cameras, the
trigger board; READY=1 only then. The main thread afterwards sends the STATUS= line and the
counters to the log every ``status_interval``, and WATCHDOG=1 while every capture loop goes round.
SIGTERM (or SIGINT) stops pulses, saves the pairs in flight, backlogs the queue, sends
STOPPING=1 and returns 0 within ``stop_timeout``.
"""
from __future__ import annotations

import logging
import signal
import threading
import time

from ..camera import TriggerConfig
from ..errors import ConfigError, HRStereoError, TriggerError
from ..trigger.board import TriggerBoard
from .backlog import Backlog, backlog_pair
from .capture import Capture, Progress
from .disk import DiskGuard
from .notify import Notifier, watchdog_interval
from ..pipeline.outputs import OutputSpec
from .preflight import check_calibration, check_data_dir, check_frame_size
from .process import Processor, clean_outputs
from .raw_store import RawStore
from .work_queue import Counters, WorkQueue

__all__ = ["Service"]

_log = logging.getLogger(__name__)


def make_cameras(config):
    """The two cameras of ``[camera.left]``/``[camera.right]``, built, not opened (ConfigError
    for a bad key)."""
    from ..camera.factory import make_camera
    return {side: make_camera(getattr(config.camera, side), side=side)
            for side in ("left", "right")}


def _session_name():
    now = time.time()
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime(now)) + f"{int(now * 1000) % 1000:03d}"


class Service:
    """The onboard service for one :class:`~hrstereo.service.config.Config`.

    Parameters
    ----------
    config : Config
    cameras : dict, optional
        ``{"left": Camera, "right": Camera}`` not yet opened; default: from ``[camera.*]``.
    board : TriggerBoard, optional
        Not yet opened; default: from ``[trigger]``.
    pipeline : Pipeline, optional
        Default: from ``[pipeline]``.
    notifier : Notifier, optional
        Default: ``$NOTIFY_SOCKET``.
    """

    def __init__(self, config, *, cameras=None, board=None, pipeline=None, notifier=None):
        self.config = config
        self.cameras = cameras
        self.board = board
        self.pipeline = pipeline
        self.notifier = notifier if notifier is not None else Notifier()
        self.counters = Counters()
        self.progress = Progress()
        self.stop_requested = threading.Event()
        self.capture = self.processor = None
        self.processing_failed = False
        svc = config.service
        self.raw_root = config.data_dir / "raw"
        self.out_root = config.data_dir / "depth"
        self.work = WorkQueue(svc.queue_size, svc.queue_policy)
        self._opened = []

    # -- start -------------------------------------------------------------------------------
    def open(self):
        """Recover the data folder, load the model, open cameras and board (in that order)."""
        cfg = self.config
        # what would fail on every pair stops here, before READY (the model: wait_ready below)
        check_data_dir(cfg)
        calib = check_calibration(cfg)
        self.notifier.status("starting: recovering data")
        self.store = RawStore(self.raw_root, cfg.pipeline.calibration, cfg.service.raw_format,
                              cfg.service.png_compression)
        self.store.recover()
        clean_outputs(self.out_root)
        self.backlog = Backlog(cfg.data_dir / "backlog", self.raw_root, self.out_root)
        self.backlog.reconcile(self.store.names())
        self.counters.set("backlog", len(self.backlog))
        self.disk = DiskGuard(cfg.data_dir, cfg.disk.derived_min_free, cfg.disk.capture_min_free,
                              cfg.disk.check_interval)
        self.disk.state(force=True)
        if cfg.service.process:
            self.notifier.status("starting: loading the model")
            # built in the processing thread, so the model's own threads inherit its priority
            self.processor = Processor(self.pipeline or self._make_pipeline, self.work,
                                       self.store, self.backlog, self.disk, self.counters,
                                       self.out_root, ply=cfg.pipeline.ply,
                                       nice=cfg.service.process_nice,
                                       outputs=OutputSpec(cfg.pipeline.outputs,
                                                          cfg.pipeline.float_format))
            self.processor.start()
            self.pipeline = self.processor.wait_ready()
            guide = self.pipeline.guide
            _log.info("guide ready: %s %s", type(guide).__name__, getattr(guide, "path", "") or "")
        self.notifier.status("starting: opening the cameras")
        cam = cfg.camera
        self.camera_trigger = TriggerConfig(mode=cam.mode, source=cam.source,
                                            activation=cam.activation,
                                            exposure_us=cam.exposure_us, gain_db=cam.gain_db)
        if self.cameras is None:
            self.cameras = make_cameras(cfg)
        for side, c in self.cameras.items():
            c.open()
            self._opened.append(c)
            c.configure(self.camera_trigger)
            _log.info("camera %s: %s open, trigger %s from %s", side, c.name, cam.mode, cam.source)
        hardware = all(getattr(cfg.camera, s).get("backend") in ("pylon", "harvesters")
                       for s in ("left", "right"))
        names = [c.name for c in self.cameras.values()]
        if hardware and len(names) == 2 and names[0] and names[0] == names[1]:
            raise ConfigError(f"both sides opened camera {names[0]}: [camera.left] and "
                              "[camera.right] must name two cameras")
        check_frame_size(cfg, calib, self.cameras)
        self.notifier.status("starting: opening the trigger board")
        trig = cfg.trigger
        if self.board is None:
            self.board = TriggerBoard(trig.port, baudrate=trig.baudrate,
                                      read_timeout=trig.read_timeout)
        self.board.open()
        self._opened.append(self.board)
        if trig.control:
            self.board.set_rate(trig.rate_hz)
            self.board.start()
            _log.info("trigger board %s: pulsing at %g Hz", trig.port, trig.rate_hz)

    def _make_pipeline(self):
        from .preflight import check_pipeline
        return check_pipeline(self.config)  # its errors name the file and [pipeline.params]

    def _on_pair(self, raw):
        # capture hands every saved pair here: to processing, or straight to the backlog
        if not self.config.service.process or not self.disk.derived_allowed():
            self._to_backlog(raw.name, "processing off or disk low")
            return
        skipped = self.work.put(raw.name)
        self.counters.set("queued", len(self.work))
        if skipped is not None:
            self._to_backlog(skipped, "queue full")

    def _to_backlog(self, name, why):
        backlog_pair(self.backlog, self.counters, name, why)

    def start(self):
        """Open everything and start the threads; READY=1 when done."""
        self.open()
        self.capture = Capture(self.cameras, self.board, self.store, self.disk, self.counters,
                               self._on_pair, session=_session_name(),
                               camera_config=self.config.camera,
                               trigger_config=self.config.trigger,
                               camera_trigger=self.camera_trigger, progress=self.progress,
                               raw_queue=self.config.service.raw_queue)
        self.capture.start()
        self.notifier.ready("running: " + self.counters.line())
        _log.info("ready: data in %s (raw/, depth/, backlog/)", self.config.data_dir)

    # -- run ---------------------------------------------------------------------------------
    def run(self, install_signals=True):
        """Start, serve until SIGTERM, SIGINT or SIGHUP (or :meth:`request_stop`), stop.

        Returns 0, or 1 when capture failed for good or the processing thread died (systemd
        then restarts the service).
        """
        if install_signals:
            # SIGHUP (the terminal or ssh session gone) stops cleanly too: board off, pairs
            # in flight saved, the queue backlogged; unless it is ignored (nohup)
            sigs = [signal.SIGTERM, signal.SIGINT]
            if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
                sigs.append(signal.SIGHUP)
            for sig in sigs:
                signal.signal(sig, lambda *_: self.request_stop())
        try:
            self.start()
        except BaseException:
            if self.processor is not None:
                self.processor.stop(1.0)
            self.close()
            raise
        wd = watchdog_interval()
        max_age = max(wd / 2 if wd else 0, 2 * self.config.camera.grab_timeout + 1.0)
        tick = min(self.config.service.status_interval, wd / 4 if wd else 1.0, 1.0)
        next_status = time.monotonic() + self.config.service.status_interval
        was_stuck = []
        while not self.stop_requested.wait(tick):
            if self.capture.failure is not None:
                break
            stuck = self.progress.stuck(max_age)
            if self.processor is not None and not self.processor.alive():
                # nothing else would notice: capture and STATUS go on, but no depth is made
                _log.error("the processing thread has died: stopping so that systemd restarts "
                           "the service")
                self.processing_failed = True
                break
            if not stuck and wd:
                self.notifier.watchdog()
            if stuck != was_stuck:  # log changes, not every tick
                if stuck:
                    _log.error("no progress in %s for %.0f s: the watchdog is not fed",
                               ", ".join(stuck), max_age)
                else:
                    _log.warning("capture loops going round again: the watchdog is fed")
                was_stuck = stuck
            self.disk.state()
            if time.monotonic() >= next_status:
                next_status += self.config.service.status_interval
                self._status()
        self.stop()
        return 0 if self.capture.failure is None and not self.processing_failed else 1

    def _status(self):
        line = self.counters.line()
        self.notifier.status(line)
        _log.info("%s", line)

    def request_stop(self):
        self.stop_requested.set()

    def stop(self):
        """Stop within ``stop_timeout``: pulses off, frames in flight saved, queue backlogged."""
        deadline = time.monotonic() + self.config.service.stop_timeout
        self.notifier.stopping("stopping: " + self.counters.line())
        _log.info("stopping: saving the pairs in flight")
        if self.config.trigger.control and self.board is not None:
            try:
                self.board.stop()
            except TriggerError as e:
                _log.warning("trigger board: stop not confirmed: %s", e)
        remaining = lambda: max(0.0, deadline - time.monotonic() - 0.5)  # noqa: E731
        if self.processor is not None:
            self.processor.finish_current()  # no new pair: the CPU goes to saving raw pairs
        if self.capture is not None:
            self.capture.stop(remaining() * 0.75)
        if self.processor is not None:
            self.processor.stop(remaining())
        self.close()
        _log.info("stopped: %s", self.counters.line())
        self.notifier.close()

    def close(self):
        for dev in reversed(self._opened):
            try:
                dev.close()
            except HRStereoError as e:
                _log.warning("closing %r: %s", dev, e)
        self._opened = []
