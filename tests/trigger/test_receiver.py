"""The receiver fed recorded lines, no I/O: events, replies, counters, restarts."""
import pytest

from hrstereo.trigger import protocol as pr
from hrstereo.trigger.clock import ClockModel
from hrstereo.trigger.receiver import Receiver, Waiter

from trigger_util import messages


def make_receiver(queue_size=100):
    stats = dict.fromkeys(("events", "gaps", "missed", "malformed", "restarts", "dropped",
                           "rejected"), 0)
    return Receiver("test://board", ClockModel(), stats, queue_size)


def synced(rx, host=100.0, board_us=5_000_000):
    """Give the receiver one round trip: board ``board_us`` is host ``host`` (+-50 us)."""
    rx.ping_sent("s", host - 50e-6)
    rx.feed(pr.encode("PONG", "s", board_us), host + 50e-6, host + 50e-6 + 1e9)
    return rx


def pulses(rx, seqs, board0_us=5_000_000, period_us=10_000, mono=101.0):
    data = b"".join(pr.encode("P", s, board0_us + i * period_us) for i, s in enumerate(seqs))
    rx.feed(data, mono, mono + 1e9)
    return [rx.events.get_nowait() for _ in range(rx.events.qsize())]


class TestEvents:
    def test_pulse_gets_host_time_from_the_clock(self):
        rx = synced(make_receiver())
        (event,) = pulses(rx, [0], board0_us=5_250_000)
        assert event.seq == 0 and event.board_time_us == 5_250_000
        assert event.host_time == pytest.approx(100.25 + 1e9, abs=1e-6)
        assert event.received == 101.0 + 1e9

    def test_host_time_never_after_receipt(self):
        rx = synced(make_receiver())
        (event,) = pulses(rx, [0], board0_us=9_000_000, mono=101.0)   # model says 104 s
        assert event.host_time == event.received

    def test_pulses_before_the_first_round_trip_are_held(self):
        rx = make_receiver()
        assert pulses(rx, [0, 1]) == []
        synced(rx)
        assert [e.seq for e in pulses(rx, [])] == [0, 1]

    def test_gap_and_malformed_counted(self, trigger_log):
        rx = synced(make_receiver())
        data = pr.encode("P", 0, 5_000_000) + b"$P,1,5010000*00\r\n" + b"garbage\r\n" \
            + pr.encode("P", 2, 5_020_000)
        rx.feed(data, 101.0, 101.0 + 1e9)
        assert [rx.events.get_nowait().seq for _ in range(2)] == [0, 2]
        assert rx.stats["malformed"] == 2 and rx.stats["gaps"] == 1 and rx.stats["missed"] == 1
        warned = messages(trigger_log)
        assert any("malformed line 'garbage'" in m for m in warned)
        assert any("1 pulse report(s) missing, seq 1..1" in m for m in warned)

    def test_board_clock_going_back_is_a_restart(self, trigger_log):
        rx = synced(make_receiver())
        pulses(rx, [7, 8], board0_us=9_000_000)
        assert [e.seq for e in pulses(rx, [0, 1], board0_us=1_000)] == []     # clock reset
        assert rx.stats["restarts"] == 1 and rx.restarted and not rx.clock.ready
        synced(rx, host=200.0, board_us=2_000)
        assert [e.seq for e in pulses(rx, [])] == [9, 10]
        assert rx.stats["gaps"] == 0
        assert any("restarted" in m for m in messages(trigger_log))

    def test_full_queue_drops_oldest(self):
        rx = synced(make_receiver(queue_size=2))
        assert [e.seq for e in pulses(rx, [0, 1, 2, 3])] == [2, 3]
        assert rx.stats["dropped"] == 2 and rx.stats["events"] == 4


class TestReplies:
    @pytest.mark.parametrize("fields, reply", [
        (["VER"], ("VER", "fw", 1)),
        (["RATE", "5.000"], ("OK", "RATE", "5.000")),
        (["START"], ("OK", "START")),
        (["START"], ("ERR", "?", "LINE", "bad")),
        (["PING", "9"], ("PONG", "9", 123)),
    ])
    def test_reply_reaches_its_waiter(self, fields, reply):
        rx = make_receiver()
        waiter = Waiter(fields, 1.0)
        rx.expect(waiter)
        rx.feed(pr.encode(*reply), 1.001, 2.0)
        assert waiter.done.is_set() and waiter.received == 1.001
        assert waiter.msg == pr.parse_report([str(f) for f in reply])

    @pytest.mark.parametrize("reply", [("OK", "STOP"), ("PONG", "8", 1), ("ERR", "RATE", "ARG", "x")])
    def test_other_replies_do_not(self, reply):
        rx = make_receiver()
        waiter = Waiter(["PING", "9"], 1.0)
        rx.expect(waiter)
        rx.feed(pr.encode(*reply), 1.001, 2.0)
        assert not waiter.done.is_set()

    def test_ping_feeds_the_clock_and_expires(self):
        rx = make_receiver()
        rx.ping_sent("1", 10.0)
        rx.ping_sent("2", 10.0)
        rx.expire_pings(now=12.0, max_age=1.0)
        rx.feed(pr.encode("PONG", "1", 5), 12.0, 13.0)
        assert not rx.clock.ready                      # a late reply is no clock sample

    def test_own_commands_coming_back_flag_an_echo(self):
        rx = make_receiver()
        rx.feed(pr.encode("VER") + pr.encode("PING", "3"), 1.0, 2.0)
        assert rx.echo and rx.stats["malformed"] == 2   # neither parses as a board report
        rx.new_connection()
        assert not rx.echo


class TestImplausibleReports:
    """A line with a valid checksum can still be junk (a corrupted or injected report)."""

    def test_seq_jump_the_clock_cannot_explain_is_rejected(self, trigger_log):
        # before: "1000000 pulse report(s) missing", every later pair renumbered, and with
        # software_trigger a phantom exposure
        rx = synced(make_receiver())
        assert [e.seq for e in pulses(rx, range(5))] == [0, 1, 2, 3, 4]
        assert pulses(rx, [1_000_005], board0_us=5_050_000) == []
        assert [e.seq for e in pulses(rx, [5, 6], board0_us=5_050_000)] == [5, 6]
        assert rx.stats["rejected"] == 1 and rx.stats["gaps"] == 0 and rx.stats["missed"] == 0
        assert any("seq 1000005 at 5050000 us rejected: seq jumps by 1000001" in m
                   for m in messages(trigger_log))

    def test_board_time_in_the_future_is_not_a_restart(self, trigger_log):
        rx = synced(make_receiver())
        pulses(rx, range(3))
        assert pulses(rx, [3], board0_us=5_000_000 + 10**12) == []
        assert [e.seq for e in pulses(rx, [3], board0_us=5_030_000)] == [3]
        assert rx.stats["rejected"] == 1 and rx.stats["restarts"] == 0 and rx.clock.ready
        assert any("lies" in m and "in the future" in m for m in messages(trigger_log))

    def test_real_gaps_and_restarts_still_pass(self):
        rx = synced(make_receiver())
        pulses(rx, range(3))
        # 5 reports lost on the wire: seq 8 comes 60 ms after seq 2 at 10 ms a pulse
        assert [e.seq for e in pulses(rx, [8], board0_us=5_080_000)] == [8]
        assert rx.stats["missed"] == 5 and rx.stats["rejected"] == 0
        assert pulses(rx, [0, 1], board0_us=1_000) == []  # the board restarted
        assert rx.stats["restarts"] == 1 and rx.stats["rejected"] == 0


def test_a_faster_stream_is_taken_after_reports_that_agree(trigger_log):
    # review: after the rate went up 10x and 4 lines were lost, every later report was
    # rejected for good; now reports that agree with each other are taken as the stream
    rx = synced(make_receiver())
    assert len(pulses(rx, range(4), period_us=1_000_000, mono=110.0)) == 4   # 1 Hz learned
    seqs = list(range(8, 40))                                                 # 10 Hz, 4 lost
    got = pulses(rx, seqs, board0_us=8_500_000, period_us=100_000, mono=112.0)
    assert [e.seq for e in got][-20:] == seqs[-20:]
    assert 0 < rx.stats["rejected"] <= 4
    assert any("agree with each other" in m for m in messages(trigger_log))
