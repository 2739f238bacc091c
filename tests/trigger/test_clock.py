"""Clock model on synthetic round trips with known offset and drift."""
import numpy as np
import pytest

from hrstereo.trigger.clock import ClockModel

HOST0 = 12_345.0          # host clock at the board's power-on, seconds
BOARD0_US = 3_600_000_000


def board_us(host, drift_ppm):
    """The board clock at host time ``host``: it runs (1 + drift) times as fast."""
    return int(round(BOARD0_US + (host - HOST0) * (1 + drift_ppm * 1e-6) * 1e6))


def feed(clock, drift_ppm, n=64, interval=1.0, seed=0, outliers=()):
    """Pings with random one-way delays (floor 40 us, mean 300 us); returns the true host times."""
    rng = np.random.default_rng(seed)
    truths = []
    for i in range(n):
        up, down = 40e-6 + rng.exponential(260e-6, 2)
        if i in outliers:
            up = 0.05                     # a stalled USB transfer on the way out
        send = HOST0 + 1.0 + i * interval
        truth = send + up
        clock.add_ping(send, board_us(truth, drift_ppm), truth + down)
        truths.append(truth)
    return truths


class TestClockModel:
    @pytest.mark.parametrize("drift_ppm", [0.0, 50.0, -120.0, 2000.0])
    def test_offset_and_drift_recovered(self, drift_ppm):
        clock = ClockModel()
        truths = feed(clock, drift_ppm, outliers={10, 30, 50})
        assert clock.drift_ppm == pytest.approx(drift_ppm, abs=1.0)
        # every instant of the window, and one second beyond it, maps back to host time
        for host in (truths[0], truths[32], truths[-1], truths[-1] + 1.0):
            assert clock.to_host(board_us(host, drift_ppm)) == pytest.approx(host, abs=60e-6)
        assert 80e-6 <= clock.rtt < 200e-6

    def test_short_span_keeps_drift_and_fits_offset(self):
        clock = ClockModel(min_span=5.0)
        truths = feed(clock, 80.0, n=4, interval=0.2)
        assert clock.drift_ppm == 0.0
        assert clock.to_host(board_us(truths[-1], 80.0)) == pytest.approx(truths[-1], abs=300e-6)

    def test_drift_survives_into_short_span_after_reset_of_window(self):
        clock = ClockModel(window=8, bins=4, min_span=5.0)
        feed(clock, 100.0, n=8, interval=2.0)
        assert clock.drift_ppm == pytest.approx(100.0, abs=20.0)

    def test_one_bad_round_trip_is_not_trusted(self):
        clock = ClockModel()
        clock.add_ping(100.0, 1_000_000, 100.0002)         # board at 100.0001
        clock.add_ping(100.5, 1_500_000, 100.6002)         # up 0.1 s: midpoint 50 ms off
        assert clock.to_host(1_500_000) == pytest.approx(100.5001, abs=1e-6)

    def test_reset_forgets_everything(self):
        clock = ClockModel()
        feed(clock, 10.0, n=3)
        assert clock.ready
        clock.reset()
        assert not clock.ready and clock.rtt is None and clock.drift_ppm == 0.0
        with pytest.raises(RuntimeError, match="no round trip"):
            clock.to_host(0)

    @pytest.mark.parametrize("kwargs, match", [
        ({"window": 1}, "window"), ({"bins": 1}, "bins"), ({"min_span": 0}, "min_span"),
    ])
    def test_error_parameters(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            ClockModel(**kwargs)

    def test_error_reply_before_send(self):
        with pytest.raises(ValueError, match="before the ping was sent"):
            ClockModel().add_ping(2.0, 5, 1.0)
