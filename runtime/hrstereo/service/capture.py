"""The capture side: trigger events and camera frames -> pairs -> raw pairs on disk.

Threads, each stopped by an Event and each beating a :class:`Progress` so the watchdog only
fires while all of them really go round:

- the trigger reader takes pulse reports from the board (and, with ``software_trigger``, fires
  both cameras for each pulse: the emulator, or rigs without trigger cables);
- one grabber per camera turns buffers into frames and pairs them (``camera.pairing``); a
  timeout or a failed grab is logged and counted, and the loop goes on;
- the writer gives each pair its trigger event, checks the disk, saves it (``raw_store``) and
  only then hands its name on to processing.
"""
from __future__ import annotations

import collections
import logging
import queue
import threading
import time

from ..camera.pairing import FramePairer, match_trigger
from ..errors import CameraError, CameraTimeout, TriggerError
from ..trigger.ratelog import RateLimitedLog

__all__ = ["Capture", "Progress"]

_log = logging.getLogger(__name__)

#: A trigger pulse that no pair claimed within this many seconds is counted as missed.
_EVENT_KEEP_S = 5.0
#: Consecutive failed grabs after which a camera is closed and opened again.
_REOPEN_AFTER = 3


class Progress:
    """Last time each loop went round; the watchdog beats only while none is stuck."""

    def __init__(self):
        self._lock = threading.Lock()
        self._last = {}

    def beat(self, name):
        with self._lock:
            self._last[name] = time.monotonic()

    def forget(self, name):
        with self._lock:
            self._last.pop(name, None)

    def stuck(self, max_age):
        """Names of loops that have not gone round for ``max_age`` seconds."""
        now = time.monotonic()
        with self._lock:
            return sorted(n for n, t in self._last.items() if now - t > max_age)


class Capture:
    """Runs the capture threads.

    Parameters
    ----------
    cameras : dict
        ``{"left": Camera, "right": Camera}``, open and configured.
    board : TriggerBoard
        Open; its pulses are started by the caller.
    store : RawStore
    disk : DiskGuard
    counters : Counters
    on_pair : callable
        Called with each saved :class:`RawPair` (the processing queue or the backlog).
    session : str
        Prefix of the pair names (the start time), so names never repeat across restarts.
    camera_config : CameraSection
    trigger_config : TriggerSection
    camera_trigger : TriggerConfig
        Re-applied when a camera is opened again after failures.
    raw_queue : int
        Grabbed pairs held in memory while the writer saves earlier ones.
    """

    def __init__(self, cameras, board, store, disk, counters, on_pair, *, session,
                 camera_config, trigger_config, camera_trigger, progress=None, raw_queue=8):
        self.cameras, self.board, self.store, self.disk = cameras, board, store, disk
        self.counters, self.on_pair, self.session = counters, on_pair, session
        self.cam_cfg, self.trig_cfg, self.camera_trigger = camera_config, trigger_config, camera_trigger
        self.progress = progress or Progress()
        self.pairer = self._new_pairer()
        self._pair_lock = threading.Lock()
        self._pairs = queue.Queue(maxsize=raw_queue)
        self._events = collections.deque()
        self._events_lock = threading.Lock()
        self._last_pulse = 0.0
        self._latency = trigger_config.match_latency
        self._warn_unmatched = RateLimitedLog(_log, logging.WARNING)
        self._warn_missed = RateLimitedLog(_log, logging.WARNING)
        self._last_frame = {}
        self._shapes = {}
        self._expected = None
        self._unnamed = 0
        self._stop_trigger = threading.Event()
        self._stop_cameras = threading.Event()
        self._draining = threading.Event()
        self._stop_writer = threading.Event()
        self._threads = []
        #: the error that stopped capture for good (the service then exits non-zero)
        self.failure = None

    # -- threads -----------------------------------------------------------------------------
    def start(self):
        self._threads = [threading.Thread(target=self._trigger_loop, name="trigger", daemon=True)]
        self._threads += [threading.Thread(target=self._camera_loop, args=(side,),
                                           name=f"camera-{side}", daemon=True)
                          for side in self.cameras]
        self._writer = threading.Thread(target=self._writer_loop, name="writer", daemon=True)
        self._threads.append(self._writer)
        for t in self._threads:
            t.start()

    def stop(self, timeout):
        """Stop reading pulses, let frames in flight arrive, save every pair already grabbed."""
        deadline = time.monotonic() + timeout
        self._stop_trigger.set()
        self._join("trigger", deadline)
        # frames of the last pulses are still on their way or in the SDK's buffers: each
        # grabber goes on until a grab times out, then ends
        self._draining.set()
        for side in self.cameras:
            self._join(f"camera-{side}", deadline)
        self._stop_cameras.set()
        # frames still waiting for a partner: the pairs they make are saved, the rest counted
        with self._pair_lock:
            final = self.pairer.finish()
            self.counters.set("unmatched", self.pairer.unmatched)
        for pair in final:
            try:
                self._pairs.put(pair, timeout=max(0.0, deadline - time.monotonic()))
            except queue.Full:
                self.counters.add("raw_dropped")
                _log.critical("stop timeout: the last pair (frame %s) could not be queued",
                              pair[0].frame_id)
        self._stop_writer.set()
        self._join("writer", deadline)
        left = self._pairs.qsize()
        if left:
            _log.critical("stop timeout: %d grabbed pairs could not be saved in time", left)
        return not any(t.is_alive() for t in self._threads)

    def _join(self, name, deadline):
        for t in self._threads:
            if t.name == name:
                t.join(max(0.0, deadline - time.monotonic()))
                if t.is_alive():
                    _log.error("%s thread did not stop in time", name)
                self.progress.forget(name)

    def _trigger_loop(self):
        while not self._stop_trigger.is_set():
            self.progress.beat("trigger")
            try:
                ev = self.board.read_event(self.trig_cfg.read_timeout)
            except TriggerError as e:
                # unplugs are handled inside read_event; this is its reader thread dying: let
                # the service exit non-zero, so systemd restarts it (Restart=on-failure)
                _log.critical("trigger board reader failed: %s", e)
                self.failure = e
                return
            if ev is None:
                continue
            self.counters.add("triggered")
            if self.trig_cfg.software_trigger:
                for side, cam in self.cameras.items():
                    try:
                        cam.software_trigger()
                    except CameraError as e:
                        _log.error("camera %s: software trigger for seq %d failed: %s", side,
                                   ev.seq, e)
                        self.counters.add("errors")
            with self._events_lock:
                self._events.append(ev)
                self._last_pulse = max(self._last_pulse, ev.host_time)
                self._expire_events(time.time())

    def _expire_events(self, now):
        while self._events and now - self._events[0].received > _EVENT_KEEP_S:
            ev = self._events.popleft()
            self.counters.add("missed")
            self._warn_missed("trigger seq %d: no pair arrived for it within %.0f s", ev.seq,
                              _EVENT_KEEP_S)

    def _frame_overdue(self, side):
        # a timeout matters only when a pulse older than the grab timeout has no frame yet;
        # between pulses (or with the board stopped) a camera is rightly silent
        if self.camera_trigger.mode == "Off":
            return True
        pulse = self._last_pulse
        if pulse > self._last_frame.get(side, 0.0) and time.time() - pulse > self.cam_cfg.grab_timeout:
            self._last_frame[side] = pulse  # log each missing frame once
            return True
        return False

    def _camera_loop(self, side):
        cam = self.cameras[side]
        failures = 0
        name = f"camera-{side}"
        while not self._stop_cameras.is_set():
            self.progress.beat(name)
            if self._draining.is_set() and self.camera_trigger.mode == "Off":
                return  # free run never goes quiet: stop at once
            try:
                frame = cam.grab(self.cam_cfg.grab_timeout)
            except CameraTimeout:
                if self._draining.is_set():
                    return
                if self._frame_overdue(side):
                    self.counters.add("timeouts")
                    _log.warning("camera %s (%s): no frame within %.2f s of a trigger pulse",
                                 side, cam.name, self.cam_cfg.grab_timeout)
                continue
            except CameraError as e:
                failures += 1
                self.counters.add("errors")
                self.counters.add("corrupt")
                _log.error("camera %s (%s): failed grab, frame dropped: %s", side, cam.name, e)
                if failures >= _REOPEN_AFTER:
                    failures = 0 if self._reopen(side, cam) else failures
                continue
            failures = 0
            self._last_frame[side] = frame.host_time
            if not self._check_shape(side, frame):
                continue
            for left, right in self._pair(side, frame):
                try:
                    self._pairs.put((left, right), timeout=self.cam_cfg.grab_timeout)
                except queue.Full:
                    self.counters.add("errors")
                    self.counters.add("raw_dropped")
                    _log.error("raw writer %d pairs behind (disk or CPU too slow for the "
                               "trigger rate): pair with frame %s dropped", self._pairs.maxsize,
                               left.frame_id)

    def _pair(self, side, frame):
        # the pairer also catches counter slips (a camera missed a pulse) and resynchronises
        with self._pair_lock:
            pairs = self.pairer.push(side, frame)
            self.counters.set("unmatched", self.pairer.unmatched)
            return pairs

    def _new_pairer(self):
        c = self.cam_cfg
        return FramePairer(key=c.pairing, tolerance=c.pair_tolerance, window=c.pair_window)

    def _check_shape(self, side, frame):
        # a frame of another size than the camera's first one is a corrupt buffer, not data
        shape = (frame.image.shape, frame.image.dtype)
        first = self._shapes.setdefault(side, shape)
        if shape != first:
            self.counters.add("errors")
            self.counters.add("corrupt")
            _log.error("camera %s: corrupt frame %s: %s %s instead of %s %s; dropped", side,
                       frame.frame_id, frame.image.dtype, frame.image.shape, first[1], first[0])
            return False
        return True

    def _reopen(self, side, cam):
        _log.warning("camera %s (%s): %d failed grabs in a row, opening it again", side,
                     cam.name, _REOPEN_AFTER)
        try:
            cam.close()
            cam.open()
            cam.configure(self.camera_trigger)
        except CameraError as e:
            _log.error("camera %s: cannot open it again: %s", side, e)
            self._stop_cameras.wait(1.0)
            return False
        return True

    def _writer_loop(self):
        while True:
            self.progress.beat("writer")
            try:
                left, right = self._pairs.get(timeout=0.2)
            except queue.Empty:
                if self._stop_writer.is_set():
                    return
                continue
            try:
                self._save(left, right)
            except Exception:
                # a bug on one pair must not stop capture; the pair's frames are logged
                self.counters.add("errors")
                _log.exception("raw pair (frames %s, %s) could not be saved", left.frame_id,
                               right.frame_id)

    # -- one pair ----------------------------------------------------------------------------
    def _take_event(self, left, right):
        # frames reach the host a little after their pulse (exposure, readout, transfer); the
        # delay is learnt from the pairs matched so far, starting from [trigger] match_latency
        arrived = min(left.host_time, right.host_time)
        with self._events_lock:
            ev = match_trigger(arrived, list(self._events), self.trig_cfg.match_tolerance,
                               latency=self._latency)
            if ev is not None:
                self._events.remove(ev)
                self._latency = max(0.0, 0.9 * self._latency + 0.1 * (arrived - ev.host_time))
            return ev

    def _name(self, ev, left):
        if ev is not None:
            return f"{self.session}_{ev.seq:08d}"
        self._unnamed += 1
        fid = left.frame_id if left.frame_id is not None else self._unnamed
        return f"{self.session}_f{fid:08d}"

    def _save(self, left, right):
        ev = self._take_event(left, right)
        if ev is None:
            self._warn_unmatched("pair of frames %s/%s matches no trigger pulse within %.3f s "
                                 "(latency %.3f s); saved without a seq", left.frame_id,
                                 right.frame_id, self.trig_cfg.match_tolerance, self._latency)
        name = self._name(ev, left)
        expected = self._expected or (left.image.nbytes + right.image.nbytes)
        if not self.disk.admit(expected):
            self.counters.add("disk_refused")
            _log.debug("pair %s not saved: disk below capture_min_free", name)
            return
        try:
            raw = self.store.save(name, left, right, ev)
        except OSError as e:
            self.counters.add("errors")
            self.disk.state(force=True)
            _log.error("raw pair %s NOT saved: %s", name, e)
            return
        self._expected = int(raw.nbytes * 1.25)
        self.counters.add("captured")
        if ev is not None:
            _log.debug("raw pair %s saved %.0f ms after its trigger", name,
                       1e3 * (time.time() - ev.host_time))
        self.on_pair(raw)
