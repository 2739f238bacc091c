"""Seq unwrapping and gap finding."""
from hrstereo.trigger.events import SeqTracker
from hrstereo.trigger.protocol import SEQ_MODULUS


def push_all(tracker, raws):
    return [tracker.push(r) for r in raws]


class TestSeqTracker:
    def test_in_order(self):
        assert push_all(SeqTracker(), [5, 6, 7]) == [(5, 0, False), (6, 0, False), (7, 0, False)]

    def test_gap_reports_missing_count(self):
        assert push_all(SeqTracker(), [1, 2, 6])[-1] == (6, 3, False)

    def test_wrap_is_monotonic(self):
        top = SEQ_MODULUS - 1
        got = push_all(SeqTracker(), [top - 1, top, 0, 2])
        assert got == [(top - 1, 0, False), (top, 0, False), (top + 1, 0, False),
                       (top + 3, 1, False)]

    def test_repeat_is_dropped(self):
        assert push_all(SeqTracker(), [3, 3])[-1] == (None, 0, False)

    def test_counter_going_back_continues_and_is_flagged(self):
        assert push_all(SeqTracker(), [100, 101, 2, 3])[2:] == [(102, 0, True), (103, 0, False)]

    def test_announced_restart_continues_without_gap(self):
        tracker = SeqTracker()
        push_all(tracker, [40, 41])
        tracker.restart()
        assert push_all(tracker, [0, 1, 3]) == [(42, 0, False), (43, 0, False), (45, 1, False)]
