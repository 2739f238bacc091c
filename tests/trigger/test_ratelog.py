"""Rate-limited logging: a burst, then one line saying how many were held back."""
import logging
import time

from hrstereo.trigger.ratelog import RateLimitedLog

from trigger_util import messages


def test_burst_then_count(trigger_log):
    warn = RateLimitedLog(logging.getLogger("hrstereo.trigger.test"), logging.WARNING,
                          interval=0.05, burst=2)
    for i in range(5):
        warn("fault %d", i)
    time.sleep(0.06)
    warn("fault %d", 5)
    assert messages(trigger_log) == ["fault 0", "fault 1", messages(trigger_log)[2], "fault 5"]
    assert messages(trigger_log)[2].startswith("... 3 more like this in the last")
