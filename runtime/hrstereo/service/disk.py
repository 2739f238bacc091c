"""Free-space watermarks on the data disk: derived products stop first, raw capture second.

Above ``derived_min_free`` everything runs. Below it, depth maps and other derived products
stop (their pairs go to the backlog) so the space is kept for raw frames. Below
``capture_min_free`` capture stops too, with one clear log line; it resumes by itself when space
comes back. Before each raw pair its expected size is checked against the second watermark, and
depth products against the first, so the disk never fills to 100%.
"""
from __future__ import annotations

import logging
import os
import threading
import time

__all__ = ["DiskGuard", "OK", "DERIVED_STOPPED", "CAPTURE_STOPPED", "free_bytes"]

_log = logging.getLogger(__name__)

OK, DERIVED_STOPPED, CAPTURE_STOPPED = "ok", "derived-stopped", "capture-stopped"


def free_bytes(path):
    """(free bytes for an unprivileged writer, filesystem size) of the filesystem at ``path``."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize, st.f_blocks * st.f_frsize


def _fmt(n):
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024


class DiskGuard:
    """Watches one filesystem against two watermarks.

    Parameters
    ----------
    path : str or os.PathLike
        Any folder on the data filesystem.
    derived_min_free, capture_min_free : int or float
        Bytes, or a float in (0, 1) for a share of the filesystem's size.
    check_interval : float
        Seconds between ``statvfs`` calls; :meth:`state` is cheap in between.
    """

    def __init__(self, path, derived_min_free, capture_min_free, check_interval=1.0):
        self.path = os.fspath(path)
        _, size = free_bytes(self.path)
        to_bytes = lambda v: int(v * size) if isinstance(v, float) else int(v)  # noqa: E731
        self.derived_min = to_bytes(derived_min_free)
        self.capture_min = to_bytes(capture_min_free)
        if self.derived_min <= self.capture_min:
            raise ValueError(f"derived_min_free ({_fmt(self.derived_min)}) must be above "
                             f"capture_min_free ({_fmt(self.capture_min)})")
        self.check_interval = check_interval
        self._lock = threading.Lock()
        self._checked = -float("inf")
        self._state = None
        self.free = None
        self.pair_bytes = 0

    def _evaluate(self, free):
        # capture stops when the next raw pair would not fit above the second watermark
        if free - self.pair_bytes < self.capture_min:
            return CAPTURE_STOPPED
        if free < self.derived_min:
            return DERIVED_STOPPED
        return OK

    def state(self, force=False):
        """OK, DERIVED_STOPPED or CAPTURE_STOPPED; logs each change once."""
        with self._lock:
            now = time.monotonic()
            if force or now - self._checked >= self.check_interval:
                self._checked = now
                self.free, _ = free_bytes(self.path)
                new = self._evaluate(self.free)
                if new != self._state:
                    self._log_change(self._state, new)
                    self._state = new
            return self._state

    def _log_change(self, old, new):
        free = _fmt(self.free)
        if new == CAPTURE_STOPPED:
            _log.critical("disk %s: %s free, and the next raw pair (%s) would leave less than "
                          "capture_min_free %s: raw capture stopped until space is freed",
                          self.path, free, _fmt(self.pair_bytes), _fmt(self.capture_min))
        elif new == DERIVED_STOPPED:
            _log.error("disk %s: %s free, below derived_min_free %s: depth maps stopped, pairs "
                       "go to the backlog; raw capture goes on", self.path, free,
                       _fmt(self.derived_min))
        elif old is not None:
            _log.warning("disk %s: %s free again: capture and depth maps resume", self.path, free)

    def admit(self, nbytes):
        """True if a raw pair of ``nbytes`` fits above ``capture_min_free``; checks now.

        ``nbytes`` is remembered as the size of the next pair, so the periodic checks report
        CAPTURE_STOPPED as soon as one more pair would not fit (never 100% full).
        """
        self.pair_bytes = int(nbytes)
        return self.state(force=True) != CAPTURE_STOPPED

    def derived_room_for(self, nbytes):
        """True if writing ``nbytes`` of derived products keeps free space above
        ``derived_min_free``, so depth maps never eat into the space kept for raw pairs."""
        with self._lock:
            self.free, _ = free_bytes(self.path)
            return self.free - nbytes >= self.derived_min

    def derived_allowed(self):
        return self.state() == OK
