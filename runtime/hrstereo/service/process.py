"""The processing side: the pipeline on queued raw pairs, one at a time, in its own thread.

It reads each pair back from its raw folder (so what is processed is exactly what was saved) and
writes the depth products to ``depth/<name>/`` with ``hrstereo batch``'s code, so the service and
a later batch run give the same files. A pair that fails is logged, counted and put in the
backlog; the next one goes on. Below the disk's first watermark pairs go to the backlog instead.
"""
from __future__ import annotations

import logging
import os
import threading
import time

from ..pipeline.files import PairBusy, PairSpec, clear_after_crash, process_pair
from ..pipeline.outputs import OutputSpec
from ..pipeline.outputs import SIDECAR
from ..sgbmp import release_buffers
from .backlog import backlog_pair

__all__ = ["Processor", "clean_outputs"]

_log = logging.getLogger(__name__)


class _NoRoom(Exception):
    pass


def clean_outputs(out_root):
    """Remove output folders without ``result.json`` (a pair cut off mid-write by a crash).

    Their pairs are still in ``raw/`` and go back to the backlog, so nothing is lost; what is
    removed is only half a set of derived files. Returns the number of folders removed.
    """
    out_root.mkdir(parents=True, exist_ok=True)
    partial = [p for p in out_root.iterdir() if p.is_dir() and not (p / SIDECAR).exists()]
    for folder in list(partial):
        try:
            clear_after_crash(folder)  # a batch writing it now is not a crash's leftover
        except PairBusy:
            partial.remove(folder)
        except OSError as e:  # e.g. a folder another user's batch left: keep it, start anyway
            partial.remove(folder)
            _log.warning("cannot check or remove the incomplete output folder %s: %s", folder, e)
    if partial:
        _log.warning("removed %d incomplete output folders in %s (their pairs are redone from "
                     "the backlog)", len(partial), out_root)
    return len(partial)


class Processor:
    """Takes pair names from a :class:`WorkQueue` and runs the pipeline on them.

    Parameters
    ----------
    pipeline : hrstereo.pipeline.Pipeline, or a callable that makes one
        A callable is called in the processing thread (see :meth:`wait_ready`).
    work : WorkQueue
    store : RawStore
    backlog : Backlog
    disk : DiskGuard
    counters : Counters
    out_root : pathlib.Path
        ``<out_root>/<name>/`` receives each pair's outputs.
    ply : bool
    outputs : OutputSpec, optional
        Which files, in which float format (default: every one, PFM).
    nice : int
        How much lower than capture the processing thread runs (0: same priority).
    idle_release_s : float
        After this long without a pair, the matcher's kept cost volumes (1-2 GB at 4K) are
        freed for the rest of the drone computer; the next pair makes them anew.
    """

    def __init__(self, pipeline, work, store, backlog, disk, counters, out_root, *, ply=False,
                 nice=10, outputs=None, idle_release_s=30.0):
        self.pipeline, self.work, self.store, self.backlog = pipeline, work, store, backlog
        self._ready = threading.Event()
        self._error = None
        self.disk, self.counters, self.out_root, self.ply = disk, counters, out_root, ply
        self.nice = nice
        self.idle_release_s = idle_release_s
        self.outputs = outputs if outputs is not None else OutputSpec()
        self.current = None
        self._out_bytes = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="process", daemon=True)

    def start(self):
        self._thread.start()

    def to_backlog(self, name, why):
        backlog_pair(self.backlog, self.counters, name, why)

    def alive(self):
        """Whether the processing thread runs (False before start, after stop, or if it died)."""
        return self._thread.is_alive()

    def _lower_priority(self):
        # Linux nice values are per thread, and threads this one starts (onnxruntime's,
        # OpenMP's) inherit it: capture and the raw writer always get the CPU first
        if not self.nice or not hasattr(os, "setpriority"):
            return
        tid = threading.get_native_id()
        try:
            os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + self.nice)
        except OSError as e:
            _log.warning("cannot lower the processing thread's priority: %s", e)

    def wait_ready(self):
        """The pipeline, once the thread has built it; re-raises its error (ModelError...)."""
        self._ready.wait()
        if self._error is not None:
            raise self._error
        return self.pipeline

    def _loop(self):
        self._lower_priority()
        try:
            if callable(self.pipeline) and not hasattr(self.pipeline, "process"):
                self.pipeline = self.pipeline()
        except BaseException as e:
            self._error = e
            return
        finally:
            self._ready.set()
        try:
            last, kept = time.monotonic(), False
            while not self._stop.is_set():
                name = self.work.get(0.2)
                self.counters.set("queued", len(self.work))
                if name is None:
                    if kept and time.monotonic() - last >= self.idle_release_s:
                        release_buffers()
                        kept = False
                        _log.debug("idle for %.0f s: the matcher's buffers freed",
                                   self.idle_release_s)
                    continue
                self.current = name
                try:
                    self._one(name)
                except Exception as e:  # whatever one pair raises, the next one is processed
                    self.counters.add("errors")
                    _log.error("pair %s: %s: %s", name, type(e).__name__, e,
                               exc_info=_log.isEnabledFor(logging.DEBUG))
                finally:
                    self.current = None
                    last, kept = time.monotonic(), True
        except BaseException as e:  # the service sees the thread gone and stops (alive())
            _log.critical("processing thread ended by %s: %s", type(e).__name__, e, exc_info=True)

    def _one(self, name):
        if not self.disk.derived_allowed():
            self.to_backlog(name, "disk below derived_min_free")
            return
        t0 = time.perf_counter()
        try:
            raw = self.store.pair(name)
            # first guess: float maps of 4 bytes a pixel are about 3x a compressed raw pair
            nbytes = self._out_bytes or 3 * raw.nbytes

            def room_check():  # raw capture goes on meanwhile and may have taken the room
                if not self.disk.derived_room_for(nbytes):
                    raise _NoRoom

            spec = PairSpec(name, raw.left, raw.right, raw.calib)
            side = process_pair(self.pipeline, spec, self.out_root / name, ply=self.ply,
                                before_write=room_check, outputs=self.outputs)
            self._out_bytes = int(1.25 * sum(f.stat().st_size
                                             for f in (self.out_root / name).iterdir()))
        except _NoRoom:
            self.to_backlog(name, "no room for its depth products above derived_min_free")
            self.disk.state(force=True)
            return
        except PairBusy as e:  # `hrstereo batch` over the backlog is writing it right now
            _log.info("pair %s: %s; left in the backlog", name, e)
            self.to_backlog(name, "being written by another process")
            return
        except Exception as e:  # one bad pair (or a bug on it) must not stop the service
            self.counters.add("errors")
            _log.error("pair %s: processing failed, kept in the backlog: %s: %s", name,
                       type(e).__name__, e, exc_info=_log.isEnabledFor(logging.DEBUG))
            self.to_backlog(name, "processing failed")
            if isinstance(e, OSError):
                self.disk.state(force=True)
            if isinstance(e, MemoryError):  # the next pair starts from what is free
                release_buffers()
            return
        self.counters.add("processed")
        _log.info("pair %s: depth in %.2f s, %.1f%% valid", name, time.perf_counter() - t0,
                  side["valid_pct"])

    def finish_current(self):
        """Take no new pair from the queue (the one in progress is finished)."""
        self._stop.set()

    def stop(self, timeout):
        """Finish the pair in progress if it fits in ``timeout``; queued pairs go to the backlog.

        Returns True if the thread ended; otherwise the pair in progress is backlogged too (its
        outputs lack ``result.json``, so ``hrstereo batch`` redoes it).
        """
        self._stop.set()
        self._thread.join(timeout)
        left = self.work.drain()
        self.counters.set("queued", 0)  # they are in the backlog now, not queued
        current = self.current if self._thread.is_alive() else None
        for name in left + ([current] if current else []):
            self.to_backlog(name, "service stopping")
        if left or current:
            _log.info("stopping: %d queued pairs put in the backlog", len(left) + bool(current))
        if current:
            _log.warning("pair %s was still processing at the stop timeout; it is in the "
                         "backlog", current)
        return not self._thread.is_alive()
