"""The bounded queue's two policies and the counters' status line."""
import threading

import pytest

from hrstereo.service.work_queue import Counters, WorkQueue


def test_newest_first():
    q = WorkQueue(3, "newest-first")
    skipped = [q.put(i) for i in range(5)]
    assert skipped == [None, None, None, 0, 1]
    assert [q.get(0) for _ in range(4)] == [4, 3, 2, None]


def test_oldest_first():
    q = WorkQueue(3, "oldest-first")
    skipped = [q.put(i) for i in range(5)]
    assert skipped == [None, None, None, 3, 4]
    assert [q.get(0) for _ in range(4)] == [0, 1, 2, None]


def test_get_wakes_on_put_and_drain():
    q = WorkQueue(2)
    threading.Timer(0.05, q.put, args=("x",)).start()
    assert q.get(5) == "x"
    q.put("a"), q.put("b")
    assert q.drain() == ["a", "b"] and len(q) == 0


def test_error_arguments():
    with pytest.raises(ValueError, match="maxsize"):
        WorkQueue(0)
    with pytest.raises(ValueError, match="policy"):
        WorkQueue(2, "random")


def test_counters_line():
    c = Counters()
    c.add("captured", 3), c.add("processed"), c.set("backlog", 2), c.add("timeouts")
    assert c.line() == ("triggered=0 captured=3 processed=1 backlog=2 unmatched=0 errors=0 "
                        "timeouts=1")
    assert c["captured"] == 3
