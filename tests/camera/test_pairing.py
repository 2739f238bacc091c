"""FramePairer and match_trigger: interleaved, out-of-order and dropped frames."""

import logging
from dataclasses import dataclass

import numpy as np
import pytest

from hrstereo.camera import Frame
from hrstereo.camera.pairing import FramePairer, match_trigger

PERIOD = 0.2  # trigger period, s


def frame(cam, shot, frame_id=None, jitter=0.0, camera_time_ns=None):
    """A frame of trigger shot ``shot``; its image holds the shot number, so a test can tell
    which instant each camera saw."""
    image = np.full((2, 2), shot, np.uint8)
    return Frame(image, cam, shot if frame_id is None else frame_id, camera_time_ns,
                 100.0 + shot * PERIOD + jitter)


def feed(pairer, arrivals):
    pairs = []
    for side, f in arrivals:
        pairs += pairer.push(side, f)
    return pairs


def shots(pairs):
    return [(int(l.image[0, 0]), int(r.image[0, 0])) for l, r in pairs]


class TestFrameIdPairing:
    def test_interleaved_arrival(self):
        arrivals = [("left", frame("L", 0)), ("left", frame("L", 1)), ("right", frame("R", 0)),
                    ("left", frame("L", 2)), ("right", frame("R", 1)), ("right", frame("R", 2))]
        p = FramePairer()
        pairs = feed(p, arrivals)
        assert shots(pairs) == [(0, 0), (1, 1), (2, 2)]
        assert (p.pairs, p.unmatched, p.pending) == (3, 0, 0)

    def test_per_camera_offset_from_first_pair(self):
        # the right camera had counted 5 frames before the trigger board started
        arrivals = [("right", frame("R", 0, 5)), ("left", frame("L", 0, 0)),
                    ("right", frame("R", 1, 6)), ("left", frame("L", 1, 1))]
        p = FramePairer()
        assert shots(feed(p, arrivals)) == [(0, 0), (1, 1)]
        assert p.offset == 5

    def test_dropped_frame_is_unmatched_and_later_pairs_stay_correct(self, caplog):
        # the right camera drops shot 2; pairing by arrival order would join L2 with R3 and
        # every later left frame with the next right one
        arrivals = []
        for shot in range(6):
            arrivals.append(("left", frame("L", shot, jitter=0.001)))
            if shot != 2:
                arrivals.append(("right", frame("R", shot, jitter=0.004)))
        # out of order across cameras: the right camera's frames arrive late in bursts
        arrivals[3], arrivals[4] = arrivals[4], arrivals[3]
        p = FramePairer()
        with caplog.at_level(logging.WARNING, logger="hrstereo.camera.pairing"):
            pairs = feed(p, arrivals)
        assert shots(pairs) == [(0, 0), (1, 1), (3, 3), (4, 4), (5, 5)]
        assert all(l.frame_id == r.frame_id for l, r in pairs)
        assert (p.unmatched, p.unmatched_by_side) == (1, {"left": 1, "right": 0})
        assert [r.levelname for r in caplog.records] == ["WARNING"]
        assert "unmatched left frame 2 from L" in caplog.text

    def test_first_frame_dropped_on_one_side(self):
        # R0 lost: the offset must come from frames taken at the same instant, not the first two
        arrivals = [("left", frame("L", 0)), ("right", frame("R", 1, 0)),
                    ("left", frame("L", 1)), ("right", frame("R", 2, 1)), ("left", frame("L", 2))]
        p = FramePairer(tolerance=0.05)
        assert shots(feed(p, arrivals)) == [(1, 1), (2, 2)]
        assert p.offset == -1 and p.unmatched == 1

    def test_arrival_skew_beyond_tolerance_with_first_frame_dropped(self):
        # right buffers arrive 30 ms after the left ones (tolerance 5 ms) and R0 is lost: the
        # offset comes from the nearest arrivals once the trigger period is known
        arrivals = [("left", frame("L", 0)), ("left", frame("L", 1)),
                    ("right", frame("R", 1, 11, jitter=0.03)), ("left", frame("L", 2)),
                    ("right", frame("R", 2, 12, jitter=0.03)), ("left", frame("L", 3)),
                    ("right", frame("R", 3, 13, jitter=0.03))]
        p = FramePairer(tolerance=0.005)
        assert shots(feed(p, arrivals)) == [(1, 1), (2, 2), (3, 3)]
        assert p.offset == 10 and p.unmatched == 1

    def test_ambiguous_arrival_never_pairs(self, caplog):
        # buffers arrive 90 ms apart at a 200 ms period: which frames belong together cannot
        # be told from arrival times, so nothing is paired (and it says why)
        arrivals = []
        for shot in range(5):
            arrivals += [("left", frame("L", shot)), ("right", frame("R", shot, jitter=0.09))]
        p = FramePairer(tolerance=0.005)
        with caplog.at_level(logging.WARNING):
            assert feed(p, arrivals) == []
        assert p.offset is None and p.unmatched >= 3
        assert "cannot tell which frames belong together" in caplog.text

    def test_counter_restart_resynchronises(self, caplog):
        arrivals = [("left", frame("L", 0)), ("right", frame("R", 0)),
                    ("left", frame("L", 1)), ("right", frame("R", 1)),
                    ("left", frame("L", 2)),                      # R2 lost as the camera resets
                    ("right", frame("R", 3, 0)), ("left", frame("L", 3)),
                    ("left", frame("L", 4)), ("right", frame("R", 4, 1))]
        p = FramePairer()
        with caplog.at_level(logging.WARNING):
            pairs = feed(p, arrivals)
        assert shots(pairs) == [(0, 0), (1, 1), (3, 3), (4, 4)]
        assert p.unmatched == 1 and p.offset == -3
        assert "frame counter went back from 1 to 0" in caplog.text

    def test_missed_trigger_slip_is_caught(self, caplog):
        # the right camera misses pulse 2 (triggered during readout): its counter does not
        # skip, so from then on the same counter value is the next instant on the right
        arrivals = []
        for shot in range(6):
            arrivals.append(("left", frame("L", shot)))
            if shot != 2:
                arrivals.append(("right", frame("R", shot, shot if shot < 2 else shot - 1,
                                                jitter=0.01)))
        p = FramePairer()
        with caplog.at_level(logging.WARNING):
            pairs = feed(p, arrivals)
        assert shots(pairs) == [(0, 0), (1, 1), (3, 3), (4, 4), (5, 5)]
        assert p.unmatched_by_side == {"left": 1, "right": 0} and p.offset == -1
        assert "frame counters slipped" in caplog.text

    @staticmethod
    def late_left(late_shots, camera_times):
        """Seven shots; the left buffers of ``late_shots`` reach the host 150 ms late (a stalled
        grab thread). Camera clocks: left at 5 s, right at 900 s, both counting true time."""
        arrivals = []
        for shot in range(7):
            t = shot * PERIOD
            for side, cam, jitter, t0 in (("right", "R", 0.0, 900), ("left", "L", 0.0, 5)):
                if side == "left" and shot in late_shots:
                    jitter = 0.15
                ns = round((t0 + t) * 1e9) if camera_times else None
                arrivals.append((side, frame(cam, shot, jitter=jitter, camera_time_ns=ns)))
        return sorted(arrivals, key=lambda a: a[1].host_time)

    def test_late_buffer_never_mispairs(self):
        p = FramePairer()
        pairs = shots(feed(p, self.late_left({3}, camera_times=False)))
        assert all(a == b for a, b in pairs) and len(pairs) >= 5
        assert len(pairs) + p.unmatched // 2 == 7

    def test_camera_clocks_see_through_late_buffers(self):
        # by arrival, shots 3 and 4 of the left camera look like shots 4 and 5
        p = FramePairer()
        pairs = shots(feed(p, self.late_left({3, 4}, camera_times=True)))
        assert pairs == [(i, i) for i in range(7)] and p.unmatched == 0

    def test_camera_clocks_catch_a_missed_trigger_despite_late_buffers(self):
        # the right camera misses pulse 2 (its counter goes on from 2 at shot 3)
        arrivals = [a for a in self.late_left({3, 4}, camera_times=True)
                    if not (a[0] == "right" and a[1].frame_id == 2)]
        arrivals = [(side, f if side == "left" or f.frame_id < 2 else
                     Frame(f.image, f.camera, f.frame_id - 1, f.camera_time_ns, f.host_time))
                    for side, f in arrivals]
        p = FramePairer()
        pairs = shots(feed(p, arrivals))
        assert pairs == [(0, 0), (1, 1), (3, 3), (4, 4), (5, 5), (6, 6)]
        assert p.unmatched_by_side == {"left": 1, "right": 0}

    def test_silent_camera_bounded_by_window(self):
        p = FramePairer(window=4)
        for shot in range(10):
            assert p.push("left", frame("L", shot)) == []
        assert p.pending == 4 and p.unmatched == 6
        assert p.flush() == 4 and p.unmatched == 10 and p.pending == 0

    def test_error_frame_without_counter(self):
        f = Frame(np.zeros((2, 2), np.uint8), "cam", None, None, 1.0)
        with pytest.raises(ValueError, match="key='timestamp'"):
            FramePairer().push("left", f)


class TestTimestampPairing:
    def test_host_time_with_jitter_and_drop(self):
        arrivals = [("left", frame("L", 0, 100)), ("right", frame("R", 0, 7, jitter=0.02)),
                    ("right", frame("R", 1, 8, jitter=-0.01)),     # L1 lost
                    ("right", frame("R", 2, 9, jitter=0.03)), ("left", frame("L", 2, 102)),
                    ("left", frame("L", 3, 103)), ("right", frame("R", 3, 10))]
        p = FramePairer(key="timestamp", tolerance=0.05)
        assert shots(feed(p, arrivals)) == [(0, 0), (2, 2), (3, 3)]
        assert p.unmatched_by_side == {"left": 0, "right": 1}

    def test_camera_clock_used_when_both_have_it(self):
        # host times disagree by 80 ms (a late USB transfer); the PTP-synced camera clocks agree
        arrivals = [("left", frame("L", 0, camera_time_ns=5_000_000_000)),
                    ("right", frame("R", 0, jitter=0.08, camera_time_ns=5_000_100_000))]
        assert shots(feed(FramePairer(key="timestamp", tolerance=0.01), arrivals)) == [(0, 0)]
        p = FramePairer(key="timestamp", tolerance=0.01, clock="host")
        assert feed(p, arrivals) == [] and p.unmatched == 1

    def test_error_camera_clock_missing(self):
        p = FramePairer(key="timestamp", clock="camera")
        p.push("left", frame("L", 0))
        with pytest.raises(ValueError, match="camera_time_ns"):
            p.push("right", frame("R", 0))


class TestPairerArguments:
    @pytest.mark.parametrize("kw, msg", [({"key": "arrival"}, "key"), ({"tolerance": 0}, "tol"),
                                         ({"window": 0}, "window"), ({"clock": "gps"}, "clock")])
    def test_error_arguments(self, kw, msg):
        with pytest.raises(ValueError, match=msg):
            FramePairer(**kw)

    def test_error_side_and_type(self):
        with pytest.raises(ValueError, match="side"):
            FramePairer().push("centre", frame("L", 0))
        with pytest.raises(TypeError, match="Frame"):
            FramePairer().push("left", object())


@dataclass(frozen=True)
class Event:
    seq: int
    host_time: float


class TestMatchTrigger:
    events = [Event(seq, 100.0 + seq * PERIOD) for seq in range(5)]

    def test_nearest_within_tolerance(self):
        assert match_trigger(100.41, self.events, 0.05).seq == 2
        assert match_trigger(101.5, self.events, 0.05) is None
        assert match_trigger(100.4, [], 0.05) is None

    def test_latency(self):
        # frames arrive 150 ms after their pulse: without the latency the next pulse is nearer
        assert match_trigger(100.55, self.events, 0.08).seq == 3
        assert match_trigger(100.55, self.events, 0.08, latency=0.15).seq == 2

    def test_error_arguments(self):
        with pytest.raises(ValueError, match="tolerance"):
            match_trigger(1.0, self.events, -1)
        with pytest.raises(ValueError, match="latency"):
            match_trigger(1.0, self.events, 0.1, latency=-0.1)


def test_finish_saves_a_run_that_ended_at_its_first_pulse(caplog):
    # before: SIGTERM 0.5 s after the first pulse gave captured=0 unmatched=0 and no log line:
    # the first frames wait for a second pair to fix the counter offset, and stop dropped them
    p = FramePairer(tolerance=0.05)
    assert feed(p, [("left", frame("L", 0)), ("right", frame("R", 0, jitter=0.01))]) == []
    assert p.pending == 2
    pairs = p.finish()
    assert shots(pairs) == [(0, 0)] and p.pending == 0 and p.unmatched == 0


def test_finish_counts_what_cannot_be_paired(caplog):
    p = FramePairer(tolerance=0.05)
    feed(p, [("left", frame("L", 0)), ("right", frame("R", 0, jitter=0.01)),
             ("left", frame("L", 1)), ("right", frame("R", 1)), ("left", frame("L", 2))])
    with caplog.at_level(logging.WARNING):
        assert p.finish() == []
    assert p.unmatched == 1 and "the run ended before its partner arrived" in caplog.text
    # a lone first frame on one side, with the other side's far away: not paired, counted
    q = FramePairer(tolerance=0.05)
    feed(q, [("left", frame("L", 0)), ("right", frame("R", 3))])
    assert q.finish() == [] and q.unmatched == 2


def test_finish_with_camera_clocks_that_do_not_agree():
    # review: the two cameras' clocks have their own zero; with no reference pair yet, finish
    # must judge by arrival time, not by comparing the two clocks
    p = FramePairer(tolerance=0.05)
    feed(p, [("left", frame("L", 0, camera_time_ns=5 * 10**9)),
             ("right", frame("R", 0, jitter=0.01, camera_time_ns=987 * 10**9))])
    assert shots(p.finish()) == [(0, 0)] and p.unmatched == 0
