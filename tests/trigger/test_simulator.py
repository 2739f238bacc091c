"""The simulator on its own: raw protocol lines on its pty, faults, and the bench entry point."""
import os
import select
import subprocess
import sys
import time
import tty

import pytest

from hrstereo.trigger import BoardSimulator, TriggerBoard
from hrstereo.trigger import protocol as pr

from trigger_util import collect


class _Host:
    """The host end opened by hand, without pyserial: checks the simulator independently."""

    def __init__(self, path):
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        self.splitter = pr.LineSplitter()
        self.pending = []

    def send(self, raw: bytes):
        os.write(self.fd, raw)

    def line(self, timeout=1.0):
        deadline = time.monotonic() + timeout
        while not self.pending and time.monotonic() < deadline:
            if select.select([self.fd], [], [], 0.05)[0]:
                self.pending += self.splitter.feed(os.read(self.fd, 4096))
        if not self.pending:
            raise TimeoutError("no line from the simulator")
        return self.pending.pop(0)

    def close(self):
        os.close(self.fd)


@pytest.fixture
def host(sim):
    h = _Host(sim.port)
    yield h
    h.close()


class TestSimulatorProtocol:
    @pytest.mark.parametrize("command, reply", [
        (pr.encode("VER"), ["VER", "hrstereo-sim 1.0", "1"]),
        (pr.encode("RATE", "12.5"), ["OK", "RATE", "12.500"]),
        (pr.encode("RATE", "5000"), ["ERR", "RATE", "ARG", "rate must be 0.01..1000 Hz"]),
        (pr.encode("RATE", "fast"), ["ERR", "RATE", "ARG", "rate must be 0.01..1000 Hz"]),
        (pr.encode("STOP"), ["OK", "STOP"]),
        (pr.encode("START", "now"), ["ERR", "START", "ARG", "wrong arguments"]),
        (pr.encode("FIRE"), ["ERR", "FIRE", "UNKNOWN", "unknown command"]),
        (b"$VER*00\r\n", ["ERR", "?", "LINE", "bad framing or checksum"]),
    ])
    def test_replies(self, host, command, reply):
        host.send(command)
        assert pr.decode(host.line()) == reply

    def test_pong_carries_the_board_clock(self, host, sim):
        before = sim.board_us()
        host.send(pr.encode("PING", "abc"))
        pong = pr.parse_report(pr.decode(host.line()))
        assert pong.token == "abc" and before <= pong.board_us <= sim.board_us()

    def test_pulses_when_started(self, host, sim, fired):
        host.send(pr.encode("START"))
        assert pr.decode(host.line()) == ["OK", "START"]
        pulses = [pr.parse_report(pr.decode(host.line())) for _ in range(3)]
        assert [p.seq for p in pulses] == [0, 1, 2]
        assert [(s, t) for _, s, t in fired[:3]] == [(p.seq, p.board_us) for p in pulses]


class TestSimulatorFaults:
    def test_on_pulse_sees_skipped_and_corrupted_pulses(self):
        fired = []
        with BoardSimulator(rate_hz=200, skip_seq={1}, malformed_every=3,
                            on_pulse=lambda s, t: fired.append(s)) as sim:
            host = _Host(sim.port)
            host.send(pr.encode("START"))
            lines = [host.line() for _ in range(5)][1:]       # after OK,START
            host.close()
        assert fired[:5] == [0, 1, 2, 3, 4]
        good = []
        for line in lines:
            try:
                good.append(pr.parse_report(pr.decode(line)).seq)
            except pr.ProtocolError:
                good.append(None)
        # seq 1 never sent, the 3rd pulse's line (seq 2) corrupted
        assert good == [0, None, 3, 4]

    def test_running_from_power_on(self):
        fired = []
        with BoardSimulator(rate_hz=200, running=True, on_pulse=lambda s, t: fired.append(s)):
            deadline = time.monotonic() + 2
            while len(fired) < 3 and time.monotonic() < deadline:
                time.sleep(0.005)
        assert fired[:3] == [0, 1, 2]

    def test_clock_offset_and_drift(self):
        sim = BoardSimulator(clock_offset_us=1_000_000, drift_ppm=100_000)   # 10 % fast
        t0, b0 = time.monotonic(), sim.board_us()
        time.sleep(0.05)
        b1, t1 = sim.board_us(), time.monotonic()
        sim.stop()
        assert 1_000_000 <= b0 < 1_010_000
        assert (b1 - b0) / 1e6 == pytest.approx(1.1 * (t1 - t0), abs=2e-3)

    def test_unplug_removes_the_port_and_replug_restores_it(self, sim):
        first = os.path.realpath(sim.port)
        sim.unplug()
        assert not os.path.lexists(sim.port)
        sim.replug()
        assert os.path.exists(sim.port) and os.path.realpath(sim.port).startswith("/dev/pts/")
        h = _Host(sim.port)
        h.send(pr.encode("VER"))
        assert pr.decode(h.line())[0] == "VER"
        h.close()
        assert first.startswith("/dev/pts/")

    def test_stop_removes_the_port(self):
        sim = BoardSimulator()
        sim.start()
        port = sim.port
        sim.stop()
        sim.stop()
        assert not os.path.lexists(port) and not os.path.exists(os.path.dirname(port))

    @pytest.mark.parametrize("kwargs, match", [
        ({"rate_hz": 0}, "rate_hz"), ({"malformed_every": -1}, "malformed_every"),
        ({"first_seq": 1 << 32}, "first_seq"),
    ])
    def test_error_parameters(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            BoardSimulator(**kwargs)


def test_standalone_bench_simulator_prints_its_port():
    proc = subprocess.Popen([sys.executable, "-m", "hrstereo.trigger.simulator", "--rate", "50"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        port = proc.stdout.readline().strip()
        with TriggerBoard(port) as board:
            board.start()
            assert [e.seq for e in collect(board, 3)] == [0, 1, 2]
    finally:
        proc.terminate()
        proc.wait(timeout=5)
        proc.stdout.close()
