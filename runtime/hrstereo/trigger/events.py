"""What the host makes of the board's pulse reports: the event type and the seq bookkeeping."""
from __future__ import annotations

from dataclasses import dataclass

from .protocol import SEQ_MODULUS

__all__ = ["TriggerEvent", "SeqTracker"]


@dataclass(frozen=True)
class TriggerEvent:
    """One trigger pulse the board fired and reported.

    Attributes
    ----------
    seq : int
        The board's pulse counter, unwrapped: monotonic across the 32-bit wrap and across board
        restarts (after a restart it continues from the last value seen).
    board_time_us : int
        The board clock when the pulse was fired.
    host_time : float
        The pulse in host ``time.time()`` seconds, from the clock model.
    received : float
        Host ``time.time()`` when the report line was read.
    """
    seq: int
    board_time_us: int
    host_time: float
    received: float


class SeqTracker:
    """Unwrap the board's 32-bit pulse counter and find the reports that never arrived.

    ``push(raw)`` returns ``(seq, missed, restarted)``: the unwrapped seq (``None`` for a repeat of
    the last one), how many seqs were skipped just before it, and whether the counter went back
    (the board restarted without the host noticing it first). :meth:`restart` tells the tracker that
    the board restarted, so its next seq continues the unwrapped count instead of being read as a
    jump back or a gap.
    """

    def __init__(self):
        self.last: int | None = None      # last unwrapped seq
        self._last_raw: int | None = None
        self._rebase = False

    def restart(self):
        self._rebase = True

    def push(self, raw: int) -> tuple[int | None, int, bool]:
        if self.last is None:
            self.last, self._last_raw = raw, raw
            return raw, 0, False
        if self._rebase:
            # the outage's missed pulses are unknowable: the new counter starts anew
            self._rebase = False
            return self._take(raw, self.last + 1), 0, False
        delta = (raw - self._last_raw) % SEQ_MODULUS
        if delta == 0:
            return None, 0, False
        if delta < SEQ_MODULUS // 2:
            return self._take(raw, self.last + delta), delta - 1, False
        return self._take(raw, self.last + 1), 0, True

    def _take(self, raw, seq):
        self.last, self._last_raw = seq, raw
        return seq
