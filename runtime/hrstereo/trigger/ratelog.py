"""Log a recurring fault without flooding the journal: a burst, then a count per interval."""
from __future__ import annotations

import logging
import time

__all__ = ["RateLimitedLog"]


class RateLimitedLog:
    """Log at most ``burst`` messages per ``interval`` seconds; say how many were held back.

    Examples
    --------
    >>> warn = RateLimitedLog(logging.getLogger("hrstereo.trigger"), logging.WARNING)
    >>> warn("malformed line %r", b"$P,1*00")
    """

    def __init__(self, logger: logging.Logger, level: int, *, interval: float = 10.0,
                 burst: int = 5):
        self._logger, self._level = logger, level
        self._interval, self._burst = interval, burst
        self._start = -float("inf")
        self._count = self._held = 0

    def __call__(self, msg: str, *args) -> None:
        now = time.monotonic()
        if now - self._start >= self._interval:
            if self._held:
                self._logger.log(self._level, "... %d more like this in the last %.0f s",
                                 self._held, now - self._start)
            self._start, self._count, self._held = now, 0, 0
        if self._count < self._burst:
            self._count += 1
            self._logger.log(self._level, msg, *args)
        else:
            self._held += 1
