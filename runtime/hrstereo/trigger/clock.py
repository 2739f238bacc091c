"""Board-to-host clock model, fitted to PING round trips (NTP-style).

Each round trip gives one sample: the host sends PING at ``t0``, the board stamps its clock ``b``
when the line arrives, the host reads PONG at ``t1``. The board's instant ``b`` lies in
``[t0, t1]`` of host time; the midpoint is off by at most half the round trip, so samples with
the shortest round trips are the ones to trust (queueing on the USB link and scheduling only ever
add delay). The window is cut into equal stretches of board time, the minimum-round-trip sample
of each is kept, and a straight line through those gives offset and drift; over too short a
stretch the drift is kept from before and only the offset is refitted.
"""
from __future__ import annotations

from collections import deque

__all__ = ["ClockModel"]


class ClockModel:
    """Map board microseconds to host seconds: ``host = h0 + (board - b0) / (1 + drift)``.

    Parameters
    ----------
    window : int
        Round trips kept (the most recent ones).
    bins : int
        Stretches of board time the window is cut into; one minimum-RTT sample is kept per bin.
    min_span : float
        Board seconds the kept samples must span before the drift is fitted.

    Attributes
    ----------
    drift_ppm : float
        How much faster the board clock runs than the host's, in parts per million.
    rtt : float or None
        Shortest round trip in the window, seconds (bounds the offset's error at ``rtt / 2``).

    Examples
    --------
    >>> clock = ClockModel()
    >>> clock.add_ping(10.0, 5_000_000, 10.002)
    >>> round(clock.to_host(5_500_000), 6)
    10.501
    """

    def __init__(self, *, window: int = 64, bins: int = 8, min_span: float = 5.0):
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        if bins < 2:
            raise ValueError(f"bins must be >= 2, got {bins}")
        if not min_span > 0:
            raise ValueError(f"min_span must be > 0 seconds, got {min_span}")
        self._bins, self._min_span = bins, min_span
        self._samples = deque(maxlen=window)    # (board seconds, host midpoint, rtt)
        self.drift_ppm = 0.0
        self.rtt = None
        self._b0 = self._h0 = None

    @property
    def ready(self) -> bool:
        """Whether at least one round trip has been seen."""
        return self._h0 is not None

    def reset(self):
        """Forget everything (the board restarted: its clock is a new one)."""
        self._samples.clear()
        self.drift_ppm, self.rtt = 0.0, None
        self._b0 = self._h0 = None

    def add_ping(self, host_send: float, board_us: int, host_recv: float) -> None:
        """Add one round trip: host send time, board time in the reply, host receive time."""
        if not host_recv >= host_send:
            raise ValueError(f"reply received ({host_recv}) before the ping was sent ({host_send})")
        self._samples.append((board_us * 1e-6, 0.5 * (host_send + host_recv),
                              host_recv - host_send))
        self._fit()

    def to_host(self, board_us: int) -> float:
        """Host seconds (in the clock the samples were given in) at board time ``board_us``."""
        if self._h0 is None:
            raise RuntimeError("the clock model has no round trip yet")
        return self._h0 + (board_us * 1e-6 - self._b0) / (1.0 + self.drift_ppm * 1e-6)

    def _fit(self):
        best = self._bin_minima()
        self.rtt = min(s[2] for s in self._samples)
        # reference at the newest sample: events are mostly converted near it
        b_ref = self._samples[-1][0]
        if len(best) >= 2 and best[-1][0] - best[0][0] >= self._min_span:
            n = len(best)
            mb = sum(b - b_ref for b, _, _ in best) / n
            mh = sum(h for _, h, _ in best) / n
            sbb = sum((b - b_ref - mb) ** 2 for b, _, _ in best)
            sbh = sum((b - b_ref - mb) * (h - mh) for b, h, _ in best)
            slope = sbh / sbb
            self.drift_ppm = (1.0 / slope - 1.0) * 1e6
            self._b0, self._h0 = b_ref, mh - mb * slope
            return
        # too short to see drift: keep the drift, take the offset from the best recent sample
        b, h, _ = min(best[-2:], key=lambda s: s[2])
        self._b0, self._h0 = b_ref, h + (b_ref - b) / (1.0 + self.drift_ppm * 1e-6)

    def _bin_minima(self):
        lo, hi = self._samples[0][0], self._samples[-1][0]
        width = (hi - lo) / self._bins or 1.0
        best = {}
        for sample in self._samples:
            k = min(int((sample[0] - lo) / width), self._bins - 1)
            if k not in best or sample[2] < best[k][2]:
                best[k] = sample
        return [best[k] for k in sorted(best)]
