"""The backlog: raw pairs the service did not turn into depth maps, kept for ``hrstereo batch``.

The backlog is a folder of symbolic links, one per pair, each pointing at the pair's raw folder
(``backlog/<name> -> ../raw/<name>``). Creating a link is atomic, and the folder is fsynced after
each one, so a crash never leaves a half-written record. The folder is a Middlebury-style batch
input, so the field engineer finishes it with::

    hrstereo batch /var/lib/hrstereo/backlog --out /var/lib/hrstereo/depth

Batch resumes on ``result.json``, so pairs finished meanwhile are skipped; the service prunes
their links on its next start.
"""
from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

from ..io.atomic import _fsync_dir
from ..pipeline.outputs import SIDECAR

__all__ = ["Backlog"]

_log = logging.getLogger(__name__)


class Backlog:
    """Links to unprocessed raw pairs.

    Parameters
    ----------
    folder : str or os.PathLike
        The backlog folder (created).
    raw_root : str or os.PathLike
        Where the raw pair folders are.
    out_root : str or os.PathLike
        Where depth outputs go (``<out_root>/<name>/result.json`` marks a finished pair).
    """

    def __init__(self, folder, raw_root, out_root):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.raw_root = Path(raw_root)
        self.out_root = Path(out_root)
        self._lock = threading.Lock()

    def add(self, name):
        """Record ``name``; True if it was new. Durable when this returns."""
        link = self.folder / name
        target = os.path.relpath(self.raw_root / name, self.folder)
        with self._lock:
            try:
                os.symlink(target, link, target_is_directory=True)
            except FileExistsError:
                return False
            _fsync_dir(self.folder)
        return True

    def remove(self, name):
        with self._lock:
            try:
                os.unlink(self.folder / name)
            except FileNotFoundError:
                return False
            _fsync_dir(self.folder)
        return True

    def names(self):
        """Names in the backlog, sorted."""
        with os.scandir(self.folder) as it:
            return sorted(e.name for e in it if e.is_symlink())

    def __len__(self):
        return len(self.names())

    def done(self, name):
        return (self.out_root / name / SIDECAR).is_file()

    def reconcile(self, acknowledged):
        """Bring the backlog in line with the disk after a start (or a crash).

        Links to finished pairs, or to pairs no longer in ``raw``, are removed; acknowledged
        pairs that are neither finished nor in the backlog (they were queued when the service
        stopped) are added. Returns (added, removed).
        """
        acknowledged = set(acknowledged)
        present = set(self.names())
        removed = 0
        for name in sorted(present):
            if self.done(name) or name not in acknowledged:
                self.remove(name)
                removed += 1
        added = sum(self.add(n) for n in sorted(acknowledged - present) if not self.done(n))
        if added or removed:
            _log.info("backlog %s: %d unprocessed pairs added, %d finished or missing pairs "
                      "removed; %d to do (hrstereo batch %s --out %s)", self.folder, added,
                      removed, len(self), self.folder, self.out_root)
        return added, removed


def backlog_pair(backlog, counters, name, why):
    """Put ``name`` in ``backlog`` and count it, once (the service and the processor both do).

    A link that cannot be made (a read-only or full disk) is logged and counted as an error: the
    raw pair is acknowledged and has no result.json, so :meth:`Backlog.reconcile` adds it at the
    next start; it is late, not lost."""
    try:
        added = backlog.add(name)
    except OSError as e:
        counters.add("errors")
        _log.error("pair %s: cannot add it to the backlog (%s: %s); the next start finds it",
                   name, type(e).__name__, e)
        return
    if added:
        counters.add("backlog")
        _log.debug("pair %s to the backlog: %s", name, why)
