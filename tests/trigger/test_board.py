"""TriggerBoard against the simulated board, through a real pty and pyserial."""
import logging
import os
import time
import tty

import pytest
import serial

from hrstereo.errors import TriggerError
from hrstereo.trigger import BoardSimulator, ClockModel, TriggerBoard
from hrstereo.trigger import protocol as pr
from hrstereo.trigger.port import open_port

from trigger_util import TcpRelay, collect, drain, messages, wait_for


class TestCommands:
    def test_open_reads_version_and_syncs_clock(self, sim, board):
        assert board.connected and board.version == "hrstereo-sim 1.0"
        assert board.clock.ready and board.clock.rtt < 0.05
        assert [c[0] for c in sim.commands[:6]] == ["VER"] + ["PING"] * 5

    def test_ping_round_trip(self, board):
        rtt = board.ping()
        assert 0 < rtt < 0.1

    def test_rate_start_stop_reach_the_board(self, sim, board):
        board.set_rate(40)
        board.start()
        assert sim.running and sim.rate_hz == 40.0
        assert ["RATE", "40.000"] in sim.commands
        board.stop()
        assert not sim.running

    def test_error_refused_command(self, board):
        with pytest.raises(TriggerError, match="refused RATE: ARG"):
            board.set_rate(5000)

    @pytest.mark.parametrize("hz", [0, -1, float("inf"), float("nan")])
    def test_error_rate_argument(self, board, hz):
        with pytest.raises(ValueError, match="rate"):
            board.set_rate(hz)

    def test_close_stops_a_running_board(self, sim):
        with TriggerBoard(sim.port) as b:
            b.start()
        assert not sim.running and not b.connected

    def test_error_command_when_not_open(self, sim):
        with pytest.raises(TriggerError, match="not connected"):
            TriggerBoard(sim.port).start()


class TestEvents:
    def test_events_in_order_with_board_times(self, sim, board, fired):
        board.start()
        events = collect(board, 20)
        assert [e.seq for e in events] == list(range(20))
        board_times = {seq: t for _, seq, t in fired}
        assert all(e.board_time_us == board_times[e.seq] for e in events)
        assert all(e.host_time <= e.received for e in events)
        assert board.stats["events"] >= 20 and board.stats["gaps"] == 0

    def test_gap_counted_and_logged(self, trigger_log):
        with BoardSimulator(rate_hz=200, skip_seq={5, 6, 7}) as sim, \
                TriggerBoard(sim.port) as board:
            board.start()
            events = collect(board, 10)
        assert [e.seq for e in events] == [0, 1, 2, 3, 4, 8, 9, 10, 11, 12]
        assert board.stats["gaps"] == 1 and board.stats["missed"] == 3
        assert any("3 pulse report(s) missing, seq 5..7" in m for m in messages(trigger_log))

    def test_malformed_lines_counted_and_skipped(self, trigger_log):
        with BoardSimulator(rate_hz=200, malformed_every=4) as sim, \
                TriggerBoard(sim.port) as board:
            board.start()
            events = collect(board, 15)
        # every 4th pulse's report (seq 3, 7, 11, 15) was corrupted, three different ways
        assert [e.seq for e in events] == [s for s in range(19) if s % 4 != 3]
        assert board.stats["malformed"] >= 4 and board.stats["missed"] >= 4
        warned = " ".join(m for m in messages(trigger_log) if "malformed line" in m)
        assert "does not end in '*HH'" in warned and "checksum" in warned

    def test_seq_unwraps_across_32_bits(self):
        top = pr.SEQ_MODULUS - 1
        with BoardSimulator(rate_hz=200, first_seq=top - 2) as sim, \
                TriggerBoard(sim.port) as board:
            board.start()
            events = collect(board, 6)
        assert [e.seq for e in events] == list(range(top - 2, top + 4))

    def test_full_queue_drops_the_oldest(self):
        with BoardSimulator(rate_hz=500) as sim, TriggerBoard(sim.port, queue_size=3) as board:
            board.start()
            time.sleep(0.1)
            board.stop()
            events = collect(board, 3, timeout=0.5)
        assert board.stats["dropped"] > 0
        assert [e.seq for e in events] == list(range(events[0].seq, events[0].seq + 3))


class TestClockSync:
    def test_offset_and_drift_recovered_through_the_pty(self):
        fired = []
        drift = 5000.0         # far beyond a crystal's, so 1 s of pings can measure it
        with BoardSimulator(rate_hz=100, clock_offset_us=987_654_321_000, drift_ppm=drift,
                            on_pulse=lambda s, t: fired.append((time.time(), s))) as sim, \
                TriggerBoard(sim.port, sync_interval=0.02,
                             clock=ClockModel(min_span=0.3)) as board:
            board.start()
            events = collect(board, 100)
        truth = dict((s, h) for h, s in fired)
        errors = sorted(abs(e.host_time - truth[e.seq]) for e in events)
        assert len(events) == 100
        assert board.clock.drift_ppm == pytest.approx(drift, abs=500)
        # the pulse's host time, not its line's arrival; the reference itself (on_pulse's clock
        # read) is late by the odd scheduling delay on a loaded machine, hence no bound on the max
        assert errors[len(errors) // 2] < 0.5e-3 and errors[len(errors) * 9 // 10] < 2e-3


class TestReconnect:
    def test_unplug_then_replug_resumes_events(self, sim, trigger_log):
        with TriggerBoard(sim.port, sync_interval=0.05, backoff=(0.02, 0.1)) as board:
            board.set_rate(100)
            board.start()
            seen = collect(board, 5)
            sim.unplug()
            assert wait_for(lambda: not board.connected)
            before = (seen + drain(board))[-1].seq
            sim.replug()
            assert wait_for(lambda: board.connected)
            after = collect(board, 5)
            assert sim.running and sim.rate_hz == 100.0
        assert [e.seq for e in after] == list(range(after[0].seq, after[0].seq + 5))
        assert after[0].seq > before + 1
        # pulses fired while unplugged were never reported: one gap from the last seen
        assert board.stats["reconnects"] == 1 and board.stats["gaps"] == 1
        assert board.stats["missed"] == after[0].seq - before - 1
        lost = [m for m in messages(trigger_log) if " lost (" in m]
        back = [m for m in messages(trigger_log, logging.INFO) if "back after" in m]
        assert len(lost) == 1 and len(back) == 1

    def test_board_restart_is_detected_and_state_restored(self, sim, trigger_log):
        with TriggerBoard(sim.port, sync_interval=0.05, backoff=(0.02, 0.1)) as board:
            board.set_rate(150)
            board.start()
            seen = collect(board, 30)     # the board clock runs past the restart slack
            sim.unplug()
            assert wait_for(lambda: not board.connected)
            before = (seen + drain(board))[-1].seq
            sim.replug(reset=True)   # power-cycled: seq 0, clock 0, stopped, default rate
            assert wait_for(lambda: board.connected)
            after = collect(board, 5)
            assert sim.running and sim.rate_hz == 150.0
        assert board.stats["restarts"] == 1 and board.stats["gaps"] == 0
        assert [e.seq for e in after] == list(range(before + 1, before + 6))
        assert [e.board_time_us for e in after] == sorted(e.board_time_us for e in after)
        assert any("restarted" in m for m in messages(trigger_log))

    def test_read_event_never_raises_while_unplugged(self, sim, board):
        sim.unplug()
        assert collect(board, 1, timeout=0.3) == []
        with pytest.raises(TriggerError, match="not connected"):
            board.start()
        sim.replug()
        assert wait_for(lambda: board.connected)
        board.start()
        assert len(collect(board, 1)) == 1


class TestOpen:
    def test_error_absent_port(self, tmp_path):
        path = str(tmp_path / "ttyACM9")
        with pytest.raises(TriggerError, match=f"cannot open trigger board port {path}:.*"
                                               r"No such file.*plugged in"):
            TriggerBoard(path).open()

    def test_error_port_held_by_another_board(self, sim, board):
        with pytest.raises(TriggerError, match="another process holds the port"):
            TriggerBoard(sim.port).open()
        assert board.connected                 # the first owner is undisturbed

    def test_error_hwgrep_without_match(self):
        with pytest.raises(TriggerError, match="no ports found"):
            TriggerBoard("hwgrep://no-such-trigger-board-xyz").open()

    def test_socket_url_through_a_tcp_relay(self, sim):
        relay = TcpRelay(sim.port)
        try:
            with TriggerBoard(relay.url) as board:
                board.start()
                assert [e.seq for e in collect(board, 5)] == [0, 1, 2, 3, 4]
        finally:
            relay.close()

    def test_loop_url_opens_and_carries_lines(self):
        port = open_port("loop://")
        try:
            port.write(pr.encode("P", 1, 2))
            assert pr.parse_report(pr.decode(port.readline())) == pr.Pulse(1, 2)
        finally:
            port.close()

    def test_error_loop_url_is_not_a_board(self):
        with pytest.raises(TriggerError, match="echoes our commands back"):
            TriggerBoard("loop://", command_timeout=0.2).open()

    def test_error_silent_device(self):
        master, slave = os.openpty()
        tty.setraw(slave)
        try:
            with pytest.raises(TriggerError, match="no reply to VER within 0.2 s"):
                TriggerBoard(os.ttyname(slave), command_timeout=0.2).open()
        finally:
            os.close(master)
            os.close(slave)

    def test_error_other_protocol_version(self):
        with BoardSimulator(protocol_version=2) as sim:
            with pytest.raises(TriggerError, match="speaks protocol 2, this host speaks 1"):
                TriggerBoard(sim.port).open()

    def test_error_read_event_when_not_open(self):
        with pytest.raises(TriggerError, match="not open"):
            TriggerBoard("/dev/null").read_event(0.01)

    @pytest.mark.parametrize("kwargs, match", [
        ({"url": ""}, "url"), ({"read_timeout": 0}, "read_timeout"),
        ({"command_timeout": -1}, "command_timeout"), ({"sync_interval": 0}, "sync_interval"),
        ({"backoff": (1, 0.5)}, "backoff"), ({"backoff": (0, 1)}, "backoff"),
        ({"queue_size": 0}, "queue_size"),
    ])
    def test_error_parameters(self, kwargs, match):
        kwargs = {"url": "/dev/ttyACM0", **kwargs}
        with pytest.raises(ValueError, match=match):
            TriggerBoard(**kwargs)


def test_serial_exceptions_are_oserrors():
    # the reader's recovery relies on it: pyserial's errors subclass OSError (IOError)
    assert issubclass(serial.SerialException, OSError)
