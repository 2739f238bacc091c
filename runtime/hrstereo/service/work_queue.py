"""The bounded queue between capture and processing, and the service's counters.

Capture never waits for processing: when the queue is full one pair leaves it for the backlog.
``newest-first`` processes the latest pair (live depth while flying) and backlogs the oldest
queued one; ``oldest-first`` processes in capture order and backlogs the incoming pair.
"""
from __future__ import annotations

import collections
import threading

from .config import QUEUE_POLICIES

__all__ = ["WorkQueue", "Counters"]


class WorkQueue:
    """A bounded, thread-safe queue of pair names with an overflow policy.

    Parameters
    ----------
    maxsize : int
    policy : {"newest-first", "oldest-first"}

    Examples
    --------
    >>> q = WorkQueue(2, "newest-first")
    >>> [q.put(n) for n in "abc"]      # "a" overflows to the backlog
    [None, None, 'a']
    >>> q.get(0), q.get(0), q.get(0)
    ('c', 'b', None)
    """

    def __init__(self, maxsize, policy="newest-first"):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        if policy not in QUEUE_POLICIES:
            raise ValueError(f"policy must be one of {QUEUE_POLICIES}, got {policy!r}")
        self.maxsize, self.policy = maxsize, policy
        self._items = collections.deque()
        self._cond = threading.Condition()

    def put(self, item):
        """Queue ``item``; returns the item that overflowed (to backlog), or None."""
        with self._cond:
            skipped = None
            if len(self._items) >= self.maxsize:
                if self.policy == "oldest-first":
                    return item
                skipped = self._items.popleft()
            self._items.append(item)
            self._cond.notify()
            return skipped

    def get(self, timeout):
        """The next item by policy, or None after ``timeout`` seconds."""
        with self._cond:
            if not self._items:
                self._cond.wait(timeout)
            if not self._items:
                return None
            return self._items.pop() if self.policy == "newest-first" else self._items.popleft()

    def drain(self):
        """Remove and return every queued item (at shutdown, for the backlog)."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self):
        with self._cond:
            return len(self._items)


class Counters:
    """Thread-safe event counts; :meth:`line` is the STATUS= text and the periodic log line."""

    SHOWN = ("triggered", "captured", "processed", "backlog", "unmatched", "errors")
    FIELDS = SHOWN + ("missed", "raw_dropped", "timeouts", "corrupt", "disk_refused", "queued")

    def __init__(self):
        self._lock = threading.Lock()
        self._n = dict.fromkeys(self.FIELDS, 0)

    def add(self, name, n=1):
        with self._lock:
            self._n[name] += n

    def set(self, name, value):
        with self._lock:
            self._n[name] = value

    def snapshot(self):
        with self._lock:
            return dict(self._n)

    def __getitem__(self, name):
        with self._lock:
            return self._n[name]

    def line(self):
        s = self.snapshot()
        text = " ".join(f"{k}={s[k]}" for k in self.SHOWN)
        extra = " ".join(f"{k}={s[k]}" for k in self.FIELDS[len(self.SHOWN):] if s[k])
        return text + (" " + extra if extra else "")
