"""The watchdog's view of the capture loops: a loop that stops going round is reported stuck."""
import time

from hrstereo.service.capture import Progress


def test_stuck_loops_are_named():
    p = Progress()
    p.beat("trigger"), p.beat("writer")
    assert p.stuck(10.0) == []
    time.sleep(0.05)
    p.beat("writer")
    assert p.stuck(0.03) == ["trigger"]
    p.forget("trigger")
    assert p.stuck(0.03) == []
