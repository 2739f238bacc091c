"""A trigger board simulator speaking PROTOCOL.md on a real pseudo-terminal.

The board end is the pty master; the host opens the slave through a stable symlink (``port``),
exactly as it opens ``/dev/ttyACM0``. Faults are the ones a field rig shows: a drifting board clock,
corrupted report lines, reports that never arrive, and unplugging (the master closes, the host's
reads fail with EIO and the device node goes away). Bench use::

    python -m hrstereo.trigger.simulator --rate 10
"""
from __future__ import annotations

import argparse
import logging
import os
import select
import shutil
import tempfile
import threading
import time
import tty

from . import protocol as pr

__all__ = ["BoardSimulator", "main"]

_log = logging.getLogger(__name__)

_MIN_HZ, _MAX_HZ = 0.01, 1000.0
_COMMANDS = ("PING", "VER", "RATE", "START", "STOP")


class BoardSimulator:
    """Simulated trigger board on a pty.

    Parameters
    ----------
    rate_hz : float
        Pulse rate at power-on (``RATE`` changes it).
    clock_offset_us : int
        Board clock at power-on, microseconds.
    drift_ppm : float
        How much faster the board clock runs than the host's ``time.monotonic``.
    malformed_every : int
        Corrupt every n-th pulse report (0: never); the pulse itself is still fired.
    skip_seq : iterable of int
        Seqs whose report is never sent (the pulse is still fired).
    on_pulse : callable(seq, board_time_us), optional
        Called for every pulse fired, reported or not (e.g. to software-trigger cameras), in the
        board's thread before the report is sent: keep it short.
    first_seq : int
        Seq of the first pulse after power-on (to exercise the 32-bit wrap).
    running : bool
        Pulse from power-on instead of waiting for ``START``.
    firmware : str
        Name reported by ``VER``.
    protocol_version : int
        Protocol version reported by ``VER`` (another one tests the host's refusal).

    Attributes
    ----------
    port : str
        Stable path of the host end (a symlink in a temporary directory to ``/dev/pts/N``).
    commands : list of list of str
        Every well-formed command received, as fields.
    pulses : int
        Pulses fired since power-on.
    """

    def __init__(self, *, rate_hz: float = 5.0, clock_offset_us: int = 0, drift_ppm: float = 0.0,
                 malformed_every: int = 0, skip_seq=(), on_pulse=None, first_seq: int = 0,
                 running: bool = False, firmware: str = "hrstereo-sim 1.0",
                 protocol_version: int = pr.PROTOCOL_VERSION):
        if not _MIN_HZ <= rate_hz <= _MAX_HZ:
            raise ValueError(f"rate_hz must be in [{_MIN_HZ}, {_MAX_HZ}], got {rate_hz}")
        if malformed_every < 0:
            raise ValueError(f"malformed_every must be >= 0, got {malformed_every}")
        if not 0 <= first_seq < pr.SEQ_MODULUS:
            raise ValueError(f"first_seq must be a 32-bit unsigned value, got {first_seq}")
        self._power_on = dict(rate_hz=rate_hz, clock_offset_us=clock_offset_us,
                              first_seq=first_seq, running=running)
        self.drift_ppm, self.malformed_every = drift_ppm, malformed_every
        self.skip_seq, self.on_pulse, self.firmware = set(skip_seq), on_pulse, firmware
        self.protocol_version = protocol_version
        self.commands = []
        self._dir = tempfile.mkdtemp(prefix="hrstereo-trigger-")
        self.port = os.path.join(self._dir, "ttyTRIG0")
        self._master = self._slave = None
        self._wake_r, self._wake_w = os.pipe()
        self._requests = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        self._boot()
        self._plug()

    # -- control, from any thread --------------------------------------------------------------

    def start(self):
        """Run the board in a background thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="trigger simulator",
                                            daemon=True)
            self._thread.start()

    def stop(self):
        """Stop the thread, close the pty and remove the port link."""
        if self._wake_w is None:
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._unplug()
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)
        self._wake_r = self._wake_w = None
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def inject(self, line: bytes):
        """Send ``line`` as it is, as line noise or a faulty board would (fault campaigns)."""
        self._write(line)

    def unplug(self):
        """Close the pty master and remove ``port``; pulses go on firing, unreported."""
        self._call(self._unplug)

    def replug(self, reset: bool = False):
        """A new pty behind the same ``port``; ``reset=True`` also power-cycles the board."""
        self._call(lambda: (self._boot() if reset else None, self._plug()))

    def _call(self, fn):
        # the board thread owns the fds: run fn there, between two selects
        if self._thread is None:
            fn()
            return
        done = threading.Event()
        with self._lock:
            self._requests.append((fn, done))
        os.write(self._wake_w, b"x")
        done.wait()

    # -- the board -----------------------------------------------------------------------------

    def _boot(self):
        self.rate_hz = self._power_on["rate_hz"]
        self.running = self._power_on["running"]
        self._seq = self._power_on["first_seq"]
        self._clock0_ns = time.monotonic_ns()
        self._offset_us = self._power_on["clock_offset_us"]
        self.pulses = 0
        self._next_pulse = time.monotonic() + 1.0 / self.rate_hz
        self._splitter = pr.LineSplitter()

    def board_us(self) -> int:
        """The board clock now, microseconds."""
        elapsed_ns = time.monotonic_ns() - self._clock0_ns
        return self._offset_us + int(elapsed_ns * (1.0 + self.drift_ppm * 1e-6)) // 1000

    def _plug(self):
        self._master, self._slave = os.openpty()
        # raw at once: with the default echo on, our reports would come back to us as commands
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        link = self.port + ".new"
        os.symlink(os.ttyname(self._slave), link)
        os.replace(link, self.port)
        self._splitter.reset()

    def _unplug(self):
        if os.path.lexists(self.port):
            os.unlink(self.port)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def _run(self):
        while not self._stop.is_set():
            now = time.monotonic()
            timeout = max(0.0, self._next_pulse - now) if self.running else None
            fds = [self._wake_r] + ([self._master] if self._master is not None else [])
            ready, _, _ = select.select(fds, [], [], timeout)
            if self._wake_r in ready:
                os.read(self._wake_r, 64)
                with self._lock:
                    requests, self._requests = self._requests, []
                for fn, done in requests:
                    fn()
                    done.set()
            if self._master is not None and self._master in ready:
                self._receive()
            if self.running and time.monotonic() >= self._next_pulse:
                self._pulse()

    def _receive(self):
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return                     # EIO while no host holds the slave: nothing to read
        for line in self._splitter.feed(data):
            self._send(*self._answer(line))

    def _answer(self, line):
        try:
            fields = pr.decode(line)
        except pr.ProtocolError:
            return "ERR", "?", "LINE", "bad framing or checksum"
        self.commands.append(fields)
        cmd, args = fields[0], fields[1:]
        if cmd == "PING" and len(args) == 1 and args[0]:
            return "PONG", args[0], self.board_us()
        if cmd == "VER" and not args:
            return "VER", self.firmware, self.protocol_version
        if cmd == "RATE" and len(args) == 1:
            try:
                hz = float(args[0])
            except ValueError:
                hz = float("nan")
            if not _MIN_HZ <= hz <= _MAX_HZ:
                return "ERR", "RATE", "ARG", f"rate must be {_MIN_HZ}..{_MAX_HZ:g} Hz"
            self.rate_hz = hz
            self._next_pulse = time.monotonic() + 1.0 / hz
            return "OK", "RATE", f"{hz:.3f}"
        if cmd in ("START", "STOP") and not args:
            if cmd == "START" and not self.running:
                self._next_pulse = time.monotonic() + 1.0 / self.rate_hz
            self.running = cmd == "START"
            return "OK", cmd
        if cmd in _COMMANDS:
            return "ERR", cmd, "ARG", "wrong arguments"
        return "ERR", cmd or "?", "UNKNOWN", "unknown command"

    def _pulse(self):
        board_us, seq = self.board_us(), self._seq
        self._seq = (self._seq + 1) % pr.SEQ_MODULUS
        self.pulses += 1
        period = 1.0 / self.rate_hz
        self._next_pulse += period
        if self._next_pulse < time.monotonic():     # fell behind (a stalled machine): no burst
            self._next_pulse = time.monotonic() + period
        if self.on_pulse is not None:
            try:
                self.on_pulse(seq, board_us)
            except Exception:
                _log.exception("on_pulse callback failed for seq %d", seq)
        if seq in self.skip_seq:
            return
        line = pr.encode("P", seq, board_us)
        if self.malformed_every and self.pulses % self.malformed_every == 0:
            line = _corrupt(line, self.pulses // self.malformed_every)
        self._write(line)

    def _send(self, *fields):
        self._write(pr.encode(*fields))

    def _write(self, line):
        if self._master is None:
            return
        try:
            os.write(self._master, line)
        except (BlockingIOError, OSError):
            pass                       # nobody reads the port: a real board drops it too


def _corrupt(line: bytes, k: int) -> bytes:
    """Three ways a report gets damaged on a noisy link, in turn."""
    body = line.rstrip(b"\r\n")
    if k % 3 == 0:
        return body[:-1] + (b"0" if body[-1:] != b"0" else b"1") + b"\r\n"   # checksum
    if k % 3 == 1:
        return body[: len(body) // 2] + b"\r\n"                                # truncated
    i = body.index(b",") + 1                                                   # a digit flipped
    return body[:i] + bytes([body[i] ^ 0x02]) + body[i + 1:] + b"\r\n"


def main(argv=None) -> int:
    """``python -m hrstereo.trigger.simulator``: a simulated board for the bench."""
    from ..log import setup_logging

    ap = argparse.ArgumentParser(prog="python -m hrstereo.trigger.simulator",
                                 description="Simulated hrstereo trigger board on a pty.")
    ap.add_argument("--rate", type=float, default=5.0, help="pulse rate at power-on, Hz")
    ap.add_argument("--running", action="store_true", help="pulse without waiting for START")
    ap.add_argument("--offset-us", type=int, default=0, help="board clock at power-on")
    ap.add_argument("--drift-ppm", type=float, default=0.0, help="board clock drift")
    ap.add_argument("--malformed-every", type=int, default=0, help="corrupt every n-th report")
    ap.add_argument("-v", "--verbose", action="store_true", help="log every pulse")
    args = ap.parse_args(argv)
    setup_logging(1 if args.verbose else 0)
    sim = BoardSimulator(rate_hz=args.rate, running=args.running, clock_offset_us=args.offset_us,
                         drift_ppm=args.drift_ppm, malformed_every=args.malformed_every,
                         on_pulse=lambda s, t: _log.debug("pulse seq %d at %d us", s, t))
    with sim:
        print(sim.port, flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
