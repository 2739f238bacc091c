"""Host side of the trigger board: open, command, pulse events, clock sync, reconnect.

One reader thread owns the port's input. It turns pulse reports into :class:`TriggerEvent` (queued
for :meth:`TriggerBoard.read_event`), hands command replies to the waiting caller, sends a clock
PING every ``sync_interval`` and, when the port fails, reconnects with exponential backoff.
"""
from __future__ import annotations

import itertools
import logging
import queue
import threading
import time

import serial

from ..errors import TriggerError
from . import protocol as pr
from .clock import ClockModel
from .events import TriggerEvent
from .port import open_port
from .receiver import Receiver, Waiter

__all__ = ["TriggerBoard"]

_log = logging.getLogger(__name__)

#: What an unplugged or failing port raises; everything else is a bug and surfaces.
_PORT_ERRORS = (serial.SerialException, OSError)
#: Round trips at each (re)connect, so the clock model starts from a good minimum.
_HANDSHAKE_PINGS = 5


class TriggerBoard:
    """A trigger board on a serial port (see ``PROTOCOL.md``).

    Parameters
    ----------
    url : str
        Device path or pyserial URL (``/dev/ttyACM0``, ``hwgrep://``, ``socket://``, ``loop://``).
    baudrate : int
        Line speed (USB CDC boards ignore it).
    read_timeout : float
        Longest blocking read, seconds; bounds how fast :meth:`close` returns.
    backoff : (float, float)
        First and longest wait between reconnect attempts, seconds; doubles each attempt.
    command_timeout : float
        How long a command waits for its reply, seconds.
    sync_interval : float
        Seconds between clock PINGs while connected.
    clock : ClockModel, optional
        The board-to-host clock model (default ``ClockModel()``), fitted in ``time.monotonic``.
    queue_size : int
        Events held for :meth:`read_event`; beyond that the oldest is dropped and counted.

    Attributes
    ----------
    connected : bool
        Whether the port is open and the handshake done.
    stats : dict
        Counters: ``events``, ``gaps`` (runs of missing seqs), ``missed`` (seqs missing),
        ``malformed`` (lines dropped), ``reconnects``, ``restarts`` (board restarts seen),
        ``dropped`` (events lost to a full queue), ``rejected`` (pulse reports that cannot be
        true: a seq jump the board time does not allow, or a board time in the future).
    version : str or None
        Firmware name from the board's VER reply.

    Raises
    ------
    TriggerError
        From :meth:`ping`, :meth:`set_rate`, :meth:`start` and :meth:`stop` when the board is not
        connected (also while it reconnects), does not reply within ``command_timeout`` or
        refuses the command (the board's reason is in the message).

    Examples
    --------
    >>> with TriggerBoard("/dev/ttyACM0") as board:       # doctest: +SKIP
    ...     board.set_rate(10)
    ...     board.start()
    ...     event = board.read_event(timeout=1.0)
    """

    def __init__(self, url: str, *, baudrate: int = 115200, read_timeout: float = 0.2,
                 backoff=(0.1, 5.0), command_timeout: float = 1.0, sync_interval: float = 1.0,
                 clock: ClockModel | None = None, queue_size: int = 10_000):
        if not isinstance(url, str) or not url:
            raise ValueError(f"url must be a device path or pyserial URL, got {url!r}")
        for name, value in (("read_timeout", read_timeout), ("command_timeout", command_timeout),
                            ("sync_interval", sync_interval)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0 seconds, got {value}")
        if len(backoff) != 2 or not 0 < backoff[0] <= backoff[1]:
            raise ValueError(f"backoff must be (first, longest) with 0 < first <= longest, "
                             f"got {backoff}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.url, self.baudrate, self.read_timeout = url, baudrate, read_timeout
        self.backoff, self.command_timeout = tuple(backoff), command_timeout
        self.sync_interval = sync_interval
        self.clock = clock if clock is not None else ClockModel()
        self.stats = dict.fromkeys(("events", "gaps", "missed", "malformed", "reconnects",
                                    "restarts", "dropped", "rejected"), 0)
        self.connected = False
        self.version = None
        self._rx = Receiver(url, self.clock, self.stats, queue_size)
        self._port = None
        self._thread = None
        self._stop = threading.Event()
        self._write_lock = threading.Lock()   # one writer at a time; also guards port swaps
        self._command_lock = threading.Lock()  # one command in flight
        self._tokens = itertools.count(1)
        self._rate, self._running = None, False
        self._next_ping = 0.0
        self._failure = None

    # -- public API ----------------------------------------------------------------------------

    def open(self) -> None:
        """Open the port, check the board's protocol version, sync the clock, start reading.

        Raises
        ------
        TriggerError
            The port cannot be opened, or nothing on it answers as a trigger board.
        """
        if self._thread is not None:
            return
        self._stop.clear()
        self._failure = None
        self._connect()
        self._thread = threading.Thread(target=self._run, name=f"trigger {self.url}", daemon=True)
        self._thread.start()
        _log.info("trigger board %s on %s, clock offset known to %.2f ms", self.version, self.url,
                  self.clock.rtt * 500)

    def close(self) -> None:
        """Stop the board if it is pulsing (best effort), stop the reader and close the port."""
        if self._thread is not None and self._running and self.connected:
            try:
                self.stop()
            except TriggerError as e:
                _log.warning("could not stop the trigger board on close: %s", e)
        self._stop.set()
        port = self._port
        if port is not None and hasattr(port, "cancel_read"):
            port.cancel_read()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._close_port()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    def ping(self) -> float:
        """Round trip to the board, seconds; the sample also feeds the clock model."""
        waiter = self._command(lambda token: ("PING", token))
        return waiter.received - waiter.sent

    def set_rate(self, hz: float) -> None:
        """Set the pulse rate in Hz; restored after a reconnect."""
        hz = float(hz)
        if not 0 < hz < float("inf"):
            raise ValueError(f"rate must be a positive number of Hz, got {hz}")
        self._rx.forget_rate()
        self._command(lambda _: ("RATE", f"{hz:.3f}"))
        self._rate = hz

    def start(self) -> None:
        """Start pulsing; resumed after a reconnect."""
        self._command(lambda _: ("START",))
        self._running = True

    def stop(self) -> None:
        """Stop pulsing."""
        self._command(lambda _: ("STOP",))
        self._running = False

    def read_event(self, timeout: float) -> TriggerEvent | None:
        """The next pulse event, or ``None`` if none came within ``timeout`` seconds.

        An unplugged board or a read error does not raise here: the reader logs it once,
        reconnects with backoff and events resume.

        Raises
        ------
        TriggerError
            The board was never opened, or the reader thread died of an unexpected error.
        """
        if self._failure is not None:
            raise TriggerError(f"trigger board reader on {self.url} failed: "
                               f"{self._failure!r}") from self._failure
        if self._thread is None and self._rx.events.empty():
            raise TriggerError(f"trigger board on {self.url} is not open")
        try:
            return self._rx.events.get(timeout=timeout)
        except queue.Empty:
            return None

    # -- commands ------------------------------------------------------------------------------

    def _command(self, make_fields):
        """Send one command from a caller's thread and wait for the reader to pass its reply."""
        if self._thread is None or not self.connected:
            raise TriggerError(f"trigger board on {self.url} is not connected")
        with self._command_lock:
            waiter = self._request(make_fields)
            if not waiter.done.wait(self.command_timeout):
                self._rx.forget(waiter)
                raise TriggerError(f"no reply from the trigger board on {self.url} within "
                                   f"{self.command_timeout:g} s")
        return self._checked(waiter)

    def _request(self, make_fields):
        waiter = Waiter(make_fields(str(next(self._tokens))), time.monotonic())
        self._rx.expect(waiter)
        self._write(pr.encode(*waiter.fields))
        return waiter

    def _checked(self, waiter):
        if isinstance(waiter.msg, pr.Err):
            m = waiter.msg
            raise TriggerError(f"trigger board refused {waiter.fields[0]}: {m.code} {m.text}")
        return waiter

    def _write(self, line):
        with self._write_lock:
            if self._port is None:
                raise TriggerError(f"trigger board on {self.url} is not connected")
            try:
                self._port.write(line)
            except _PORT_ERRORS as e:
                raise TriggerError(f"write to the trigger board on {self.url} failed: {e}") from e

    # -- connection ----------------------------------------------------------------------------

    def _connect(self):
        """Open the port and handshake, in the thread that reads (caller, then reader thread)."""
        port = open_port(self.url, baudrate=self.baudrate, timeout=self.read_timeout)
        with self._write_lock:
            self._port = port
        try:
            port.reset_input_buffer()        # bytes from before we listened are stale
            self._rx.new_connection()
            self._handshake()
        except _PORT_ERRORS as e:
            self._close_port()
            raise TriggerError(f"trigger board on {self.url} failed during handshake: {e}") from e
        except TriggerError:
            self._close_port()
            raise
        self.connected = True

    def _handshake(self):
        version = self._pump_request(lambda _: ("VER",)).msg
        if version.protocol != pr.PROTOCOL_VERSION:
            raise TriggerError(f"trigger board on {self.url} speaks protocol {version.protocol}, "
                               f"this host speaks {pr.PROTOCOL_VERSION}")
        self.version = version.firmware
        for _ in range(_HANDSHAKE_PINGS):
            self._pump_request(lambda token: ("PING", token))
        self._restore()
        self._next_ping = time.monotonic() + self.sync_interval

    def _restore(self):
        """Give a reconnected or restarted board back the rate and running state it had."""
        self._rx.restarted = False
        if self._rate is not None:
            self._pump_request(lambda _: ("RATE", f"{self._rate:.3f}"))
        if self._running:
            self._pump_request(lambda _: ("START",))

    def _pump_request(self, make_fields):
        """A request made by the reading thread itself: read and dispatch until its reply."""
        waiter = self._request(make_fields)
        deadline = time.monotonic() + self.command_timeout
        while (not waiter.done.is_set() and not self._stop.is_set()
               and time.monotonic() < deadline):
            self._pump_once()
        if not waiter.done.is_set():
            self._rx.forget(waiter)
            what = ("the port echoes our commands back (loop:// or a terminal with echo on), "
                    "so no board answers" if self._rx.echo else
                    f"no reply to {waiter.fields[0]} within {self.command_timeout:g} s")
            raise TriggerError(f"trigger board on {self.url}: {what}")
        return self._checked(waiter)

    def _close_port(self):
        self.connected = False
        with self._write_lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except _PORT_ERRORS as e:
                _log.debug("closing %s: %s", self.url, e)

    def _run(self):
        try:
            while not self._stop.is_set():
                if self._port is None:
                    self._reconnect()
                    continue
                try:
                    self._pump_once()
                    if self._rx.restarted:
                        self._restore()
                    self._sync_clock()
                except (*_PORT_ERRORS, TriggerError) as e:
                    if self._stop.is_set():
                        break
                    self._lost(e)
        except Exception as e:
            # a bug, not a fault of the board: keep it for read_event to raise
            _log.exception("trigger board reader on %s failed", self.url)
            self._failure = e

    def _lost(self, error):
        self._close_port()
        self._lost_at = time.monotonic()
        _log.warning("trigger board on %s lost (%s); reconnecting, retrying every %g..%g s",
                     self.url, error, *self.backoff)

    def _reconnect(self):
        delay, attempts = self.backoff[0], 0
        while not self._stop.wait(delay):
            attempts += 1
            try:
                self._connect()
            except TriggerError as e:
                _log.debug("reconnect attempt %d to %s: %s", attempts, self.url, e)
                delay = min(2 * delay, self.backoff[1])
                continue
            self.stats["reconnects"] += 1
            _log.info("trigger board on %s back after %.1f s (%d attempt(s))", self.url,
                      time.monotonic() - self._lost_at, attempts)
            return

    def _sync_clock(self):
        now = time.monotonic()
        self._rx.expire_pings(now, self.command_timeout)
        if now >= self._next_ping:
            self._next_ping = now + self.sync_interval
            token = str(next(self._tokens))
            self._rx.ping_sent(token, time.monotonic())
            self._write(pr.encode("PING", token))

    def _pump_once(self):
        port = self._port
        data = port.read(max(1, port.in_waiting))
        self._rx.feed(data, time.monotonic(), time.time())
