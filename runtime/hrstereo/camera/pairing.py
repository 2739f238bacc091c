"""Pairing left and right frames by frame counter or timestamp, and pairs with trigger pulses.

Pairing by arrival order is the classic failure of stereo rigs: once one camera drops a frame,
every later "pair" joins two different instants. Here a frame is paired only with the frame of
the same counter value (after a per-camera offset fixed at the first pair) or of the same time
(within a tolerance); a frame without a partner is logged and counted, never paired.

Each camera is assumed to deliver its own frames in order (one grab thread per camera); the two
cameras' frames may interleave in any order.
"""
from __future__ import annotations

import logging
import math
import threading
from collections import deque

from .base import Frame

__all__ = ["FramePairer", "match_trigger", "SIDES"]

_log = logging.getLogger(__name__)

SIDES = ("left", "right")
_KEYS = ("frame_id", "timestamp")
_CLOCKS = ("auto", "camera", "host")


class FramePairer:
    """Pair left and right frames as they arrive, in any interleaving.

    Parameters
    ----------
    key : {"frame_id", "timestamp"}
        ``"frame_id"``: pair frames whose counters agree after a per-camera offset (right minus
        left), fixed at the first pair: the first left and right frames that arrive within
        ``tolerance`` seconds of each other, or, where the cameras' buffers arrive further apart,
        the nearest in arrival time once two frames per side show the trigger period. Found
        again after a camera's counter goes back (restart).
        ``"timestamp"``: pair frames whose times agree within ``tolerance``.
    tolerance : float
        Seconds. Keep it under half the trigger period, or a frame next to a dropped one can
        reach the neighbouring instant.
    window : int
        Frames held per side while waiting for a partner; beyond it the oldest is given up (the
        other camera has gone quiet).
    clock : {"auto", "camera", "host"}
        The time ``key="timestamp"`` compares: ``camera_time_ns`` (cameras on one PTP clock
        only), ``host_time``, or ``"auto"``: camera time where both frames have it.

    Attributes
    ----------
    pairs : int
        Pairs returned so far.
    unmatched : int
        Frames given up on: each logged with a WARNING, never paired.
    unmatched_by_side : dict
        ``{"left": n, "right": n}``.
    """

    def __init__(self, key="frame_id", tolerance=0.05, window=8, clock="auto"):
        if key not in _KEYS:
            raise ValueError(f"key must be one of {_KEYS}, got {key!r}")
        if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance)
                and tolerance > 0):
            raise ValueError(f"tolerance must be a positive number of seconds, got {tolerance!r}")
        if not isinstance(window, int) or isinstance(window, bool) or window < 1:
            raise ValueError(f"window must be an integer >= 1, got {window!r}")
        if clock not in _CLOCKS:
            raise ValueError(f"clock must be one of {_CLOCKS}, got {clock!r}")
        self.key, self.tolerance, self.window, self.clock = key, float(tolerance), window, clock
        self._pending = {side: deque() for side in SIDES}
        self._last_id = dict.fromkeys(SIDES)
        self._offset = None  # right frame_id - left frame_id, once fixed
        self._lock = threading.Lock()
        self.pairs = 0
        self.unmatched = 0
        self.unmatched_by_side = dict.fromkeys(SIDES, 0)

    @property
    def offset(self):
        """Right minus left frame counter, once the first pair has fixed it (``key="frame_id"``)."""
        return self._offset

    @property
    def pending(self) -> int:
        """Frames waiting for a partner."""
        return sum(len(q) for q in self._pending.values())

    def push(self, side: str, frame: Frame) -> list[tuple[Frame, Frame]]:
        """Add one frame; returns the ``(left, right)`` pairs it completes, oldest first."""
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        if not isinstance(frame, Frame):
            raise TypeError(f"frame must be a Frame, got {type(frame).__name__}")
        if self.key == "frame_id" and frame.frame_id is None:
            raise ValueError(f"{frame.camera} gives no frame counter; pair its frames with "
                             f"key='timestamp'")
        with self._lock:
            if self.key == "frame_id":
                self._check_counter(side, frame)
            self._pending[side].append(frame)
            out = self._drain()
            for s in SIDES:
                while len(self._pending[s]) > self.window:
                    self._give_up(s, "its partner did not arrive within the pairing window")
            self.pairs += len(out)
            return out

    def flush(self) -> int:
        """Give up on every waiting frame (end of a run); returns how many."""
        with self._lock:
            n = self.pending
            for s in SIDES:
                while self._pending[s]:
                    self._give_up(s, "the run ended before its partner arrived")
            return n

    # -- frame_id --------------------------------------------------------------------------
    def _check_counter(self, side, frame):
        last, self._last_id[side] = self._last_id[side], frame.frame_id
        if last is not None and frame.frame_id <= last:
            _log.warning("%s camera %s frame counter went back from %d to %d (camera "
                         "restarted?): pairing starts afresh", side, frame.camera, last,
                         frame.frame_id)
            for s in SIDES:
                while self._pending[s]:
                    self._give_up(s, "its camera's frame counter restarted")
            self._offset = None

    def _drain(self):
        left, right = self._pending["left"], self._pending["right"]
        out = []
        if self.key == "frame_id" and self._offset is None:
            self._sync(left, right)
            if self._offset is None:
                return out
        while left and right:
            d = self._distance(left[0], right[0])
            if d == 0:
                out.append((left.popleft(), right.popleft()))
            else:  # the older head can never be matched: its camera's partner was passed
                self._give_up("left" if d < 0 else "right", "no partner frame")
        return out

    def _sync(self, left, right):
        while left and right:
            dt = left[0].host_time - right[0].host_time
            if abs(dt) <= self.tolerance:
                return self._fix(left[0], right[0], abs(dt))
            # The cameras' buffers can reach the host further apart than the tolerance (a 4K
            # transfer takes tens of ms): then the pair is the nearest in arrival time, which is
            # unambiguous while that distance is well under the trigger period.
            if len(left) < 2 or len(right) < 2:
                return  # a second frame on each side gives the trigger period
            period = _period(left, right)
            lf, rf = min(((a, b) for a in left for b in right),
                         key=lambda p: abs(p[0].host_time - p[1].host_time))
            skew = abs(lf.host_time - rf.host_time)
            if skew < period / 3:
                return self._fix(lf, rf, skew)
            self._give_up("left" if dt < 0 else "right", f"cannot tell which frames belong "
                          f"together: they arrive {skew:.3f} s apart, the trigger period is "
                          f"{period:.3f} s")

    def _fix(self, lf, rf, skew):
        self._offset = rf.frame_id - lf.frame_id
        _log.info("frame counters synchronised: right - left = %d (arrival %.4f s apart)",
                  self._offset, skew)

    def _distance(self, lf, rf):
        """0 when the two frames are a pair, < 0 when the left one is older, > 0 otherwise."""
        if self.key == "frame_id":
            return lf.frame_id - (rf.frame_id - self._offset)
        dt = self._time(lf, rf)
        return 0 if abs(dt) <= self.tolerance else dt

    def _time(self, lf, rf):
        camera = self.clock == "camera" or (
            self.clock == "auto" and lf.camera_time_ns is not None
            and rf.camera_time_ns is not None)
        if camera:
            if lf.camera_time_ns is None or rf.camera_time_ns is None:
                raise ValueError("clock='camera' needs frames with camera_time_ns")
            return (lf.camera_time_ns - rf.camera_time_ns) * 1e-9
        return lf.host_time - rf.host_time

    def _give_up(self, side, why):
        frame = self._pending[side].popleft()
        self.unmatched += 1
        self.unmatched_by_side[side] += 1
        _log.warning("unmatched %s frame %s from %s (host time %.6f): %s", side, frame.frame_id,
                     frame.camera, frame.host_time, why)


def _period(left, right):
    """Mean trigger period from the frames waiting on each side (counters count the pulses)."""
    rates = [(q[-1].host_time - q[0].host_time) / (q[-1].frame_id - q[0].frame_id)
             for q in (left, right)]
    return sum(rates) / len(rates)


def match_trigger(pair_host_time: float, events, tolerance: float, *, latency: float = 0.0):
    """The trigger event a pair belongs to: nearest in host time, within a tolerance.

    Parameters
    ----------
    pair_host_time : float
        The pair's ``host_time`` (e.g. the left frame's), ``time.time()`` seconds.
    events : iterable
        Objects with ``.host_time`` (and ``.seq``), e.g. ``hrstereo.trigger.TriggerEvent``.
    tolerance : float
        Largest accepted distance, seconds.
    latency : float
        Typical delay from the pulse to the frame reaching the host (exposure + readout +
        transfer); the event nearest ``pair_host_time - latency`` is chosen. Without it a
        latency over half the trigger period would match the next pulse.

    Returns
    -------
    event or None
        None where no event lies within ``tolerance``.
    """
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number of seconds, got {tolerance!r}")
    if not (isinstance(latency, (int, float)) and math.isfinite(latency) and latency >= 0):
        raise ValueError(f"latency must be a number of seconds >= 0, got {latency!r}")
    target = pair_host_time - latency
    best = min(events, key=lambda e: abs(e.host_time - target), default=None)
    if best is None or abs(best.host_time - target) > tolerance:
        return None
    return best
