"""Pairing left and right frames by frame counter or timestamp, and pairs with trigger pulses.

Pairing by arrival order is the classic failure of stereo rigs: once one camera drops a frame,
every later "pair" joins two different instants. Here a frame is paired only with the frame of
the same counter value (after a per-camera offset fixed at the first pairs) or of the same time
(within a tolerance); a frame without a partner is logged and counted, never paired. Counters
count frames, not pulses, so a camera that misses a trigger shifts its counter: such a slip is
caught by the time between the two frames of a pair, and pairing starts afresh.

Each camera is assumed to deliver its own frames in order (one grab thread per camera); the two
cameras' frames may interleave in any order.
"""
from __future__ import annotations

import logging
import math
import statistics
import threading
from collections import deque

from .base import Frame

__all__ = ["FramePairer", "match_trigger", "SIDES"]

_log = logging.getLogger(__name__)

SIDES = ("left", "right")
PAIRING_KEYS = ("frame_id", "timestamp")
_CLOCKS = ("auto", "camera", "host")


class FramePairer:
    """Pair left and right frames as they arrive, in any interleaving.

    Parameters
    ----------
    key : {"frame_id", "timestamp"}
        ``"frame_id"``: pair frames whose counters agree after a per-camera offset (right minus
        left). The offset is fixed once two frames per side are in: the one under which frames
        were taken well within a trigger period of each other, by the cameras' own clocks
        (measured from the last pair) where frames carry ``camera_time_ns``, else by arrival
        time, where two pairs must agree. It is found again after a camera's counter goes back
        (restart) or slips (a pair taken over half a period apart: a camera missed a trigger).
        ``"timestamp"``: pair frames whose times agree within ``tolerance``.
    tolerance : float
        Seconds. ``"timestamp"``: the largest time between the two frames of a pair; keep it
        under half the trigger period, or a frame next to a dropped one can reach the
        neighbouring instant. ``"frame_id"``: gaps up to this always fix an offset and never
        count as a slip; keep it under a third of the trigger period.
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
        if key not in PAIRING_KEYS:
            raise ValueError(f"key must be one of {PAIRING_KEYS}, got {key!r}")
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
        self._last_time = dict.fromkeys(SIDES)
        self._intervals = deque(maxlen=16)  # host seconds per counter step, both cameras
        self._offset = None  # right frame_id - left frame_id, once fixed
        self._ref = None  # the last pair, from which camera clocks measure
        self._prior = None  # the offset last fixed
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

    def finish(self) -> list[tuple[Frame, Frame]]:
        """End of a run: the pairs the waiting frames still make, then give up on the rest.

        Frames of a run that ends within its first pulses have no counter offset yet (it needs
        two pairs); their heads are paired when taken within ``tolerance`` of each other.
        """
        with self._lock:
            left, right = self._pending["left"], self._pending["right"]
            if self.key == "frame_id" and self._offset is None:
                out = []
                # _gap: host times unless a reference pair makes the two camera clocks comparable
                while left and right and self._gap(left[0], right[0])[0] <= self.tolerance:
                    out.append((left.popleft(), right.popleft()))
            else:
                out = self._drain()
            self.pairs += len(out)
        self.flush()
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
        last_time, self._last_time[side] = self._last_time[side], frame.host_time
        if last is not None and frame.frame_id <= last:
            _log.warning("%s camera %s frame counter went back from %d to %d (camera "
                         "restarted?): pairing starts afresh", side, frame.camera, last,
                         frame.frame_id)
            for s in SIDES:
                while self._pending[s]:
                    self._give_up(s, "its camera's frame counter restarted")
            self._offset = self._ref = None
        elif last is not None:
            self._intervals.append((frame.host_time - last_time) / (frame.frame_id - last))

    def _period(self):
        """The trigger period: median time per counter step over the recent frames."""
        return statistics.median(self._intervals) if self._intervals else None

    def _drain(self):
        left, right = self._pending["left"], self._pending["right"]
        out = []
        if self.key == "frame_id" and self._offset is None:
            self._sync(left, right)
            if self._offset is None:
                return out
        while left and right:
            d = self._distance(left[0], right[0])
            if d == 0 and self.key == "frame_id" and self._slipped(left[0], right[0]):
                self._give_up("left" if left[0].host_time < right[0].host_time else "right",
                              "the frame counters slipped")
                self._offset = None
                self._sync(left, right)
                if self._offset is None:
                    break
            elif d == 0:
                out.append((left.popleft(), right.popleft()))
                self._ref = out[-1]
            else:  # the older head can never be matched: its camera's partner was passed
                self._give_up("left" if d < 0 else "right", "no partner frame")
        return out

    def _slipped(self, lf, rf):
        # Counters count frames, not pulses: after a camera misses a pulse (triggered while
        # still reading out) the same counter value is a different instant on each side.
        period = self._period()
        gap, by_camera = self._gap(lf, rf)
        if period is None or gap <= max(period / 2, self.tolerance):
            return False
        _log.warning("left frame %d and right frame %d are %.3f s apart (%s) at a trigger "
                     "period of %.3f s: the frame counters slipped (a camera missed a "
                     "trigger?); pairing starts afresh", lf.frame_id, rf.frame_id, gap,
                     "camera clocks" if by_camera else "arrival", period)
        return True

    def _gap(self, a, b):
        """How far apart frames ``a`` (left) and ``b`` (right) were taken, in seconds, and
        whether camera clocks said so.

        Each camera's own clock measures from the last pair; the two clocks never need to
        agree, and a late buffer does not move them. Without camera times: arrival times.
        """
        ref = self._ref
        times = (a.camera_time_ns, b.camera_time_ns) + ((ref[0].camera_time_ns,
                                                         ref[1].camera_time_ns) if ref else ())
        if ref is not None and None not in times:
            return abs((times[0] - times[2]) - (times[1] - times[3])) * 1e-9, True
        return abs(a.host_time - b.host_time), False

    def _sync(self, left, right):
        # The counter offset is the one under which the waiting frames were taken well within
        # the trigger period of each other: one pair by camera clocks, or two pairs by arrival
        # time (so that one late buffer cannot fix a wrong offset).
        while len(left) >= 2 and len(right) >= 2:
            period = self._period()
            if period is None:
                return
            limit = max(period / 3, self.tolerance)
            matched, precise = {}, set()
            for a in left:
                for b in right:
                    gap, by_camera = self._gap(a, b)
                    matched.setdefault(b.frame_id - a.frame_id, []).append(gap)
                    if by_camera and gap < limit:
                        precise.add(b.frame_id - a.frame_id)
            close = {o: max(v) for o, v in matched.items()
                     if (len(v) >= 2 or o in precise) and max(v) < limit}
            if close:
                # where timing cannot tell offsets apart (frames faster than the clocks
                # resolve), keep the offset that held before, or equal counters
                prior = 0 if self._prior is None else self._prior
                best = prior if prior in close else min(close, key=close.get)
                self._offset = self._prior = best
                _log.info("frame counters synchronised: right - left = %d (frames taken up to "
                          "%.4f s apart)", best, close[best])
                return
            if any(min(v) < limit for v in matched.values()):
                return  # one close pair so far: wait for the next frames to confirm it
            older = "left" if left[0].host_time < right[0].host_time else "right"
            self._give_up(older, f"cannot tell which frames belong together: they arrive "
                          f"{min(min(v) for v in matched.values()):.3f} s apart or more, the "
                          f"trigger period is {period:.3f} s")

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
