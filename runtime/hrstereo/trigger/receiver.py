"""What the board says, made sense of: lines -> pulse events, command replies, clock samples.

No I/O: :class:`Receiver` is fed bytes with the host times they were read at. It counts and logs
malformed lines and gaps in ``seq``, notices a board restart from its clock going back, and gives
each pulse a host time from the clock model. Used by the one thread that reads the port.
"""
from __future__ import annotations

import collections
import logging
import queue
import statistics
import threading

from ..errors import excerpt
from . import protocol as pr
from .events import SeqTracker, TriggerEvent
from .ratelog import RateLimitedLog

__all__ = ["Receiver", "Waiter"]

_log = logging.getLogger(__name__)

#: Commands the host sends; seeing one come back means the port echoes (loop://, a raw tty).
_COMMANDS = {"VER", "PING", "RATE", "START", "STOP"}
#: Board time going back by more than this means the board restarted (lines may interleave).
_RESTART_SLACK_US = 100_000
#: A pulse whose board time maps to more than this after its receipt cannot have happened yet
#: (generous: the clock model may be seconds off before it has converged).
_FUTURE_SLACK_S = 60.0
#: Pulse intervals (board us per seq step) kept to judge the next report's seq jump.
_PERIODS_KEPT = 16
#: Rejected reports in a row that, agreeing with each other, are taken as the stream.
_AGREEING = 4


class Waiter:
    """One outstanding command: which reply ends it, and that reply once it came."""

    def __init__(self, fields, sent):
        self.fields, self.sent = fields, sent
        self.done = threading.Event()
        self.msg = self.received = None

    def match(self, msg) -> bool:
        cmd = self.fields[0]
        if isinstance(msg, pr.Err):
            return msg.command in (cmd, "?")     # "?": the board could not read our line
        if cmd == "PING":
            return isinstance(msg, pr.Pong) and msg.token == self.fields[1]
        if cmd == "VER":
            return isinstance(msg, pr.Version)
        return isinstance(msg, pr.Ok) and msg.command == cmd


class Receiver:
    """Turn the board's byte stream into events (``events`` queue) and replies (waiters).

    Parameters
    ----------
    url : str
        For log messages.
    clock : ClockModel
        Fitted here from PING round trips (host times in ``time.monotonic``).
    stats : dict
        The board's counters, updated here.
    queue_size : int
        Events kept for the consumer; beyond that the oldest is dropped and counted.
    """

    def __init__(self, url, clock, stats, queue_size):
        self.url, self.clock, self.stats = url, clock, stats
        self.events = queue.Queue(maxsize=queue_size)
        #: set when our own commands come back (an echoing port, not a board)
        self.echo = False
        #: set when the board restarted; the reader then restores its rate and running state
        self.restarted = False
        self._lock = threading.Lock()     # waiters and pings are shared with caller threads
        self._waiters, self._pings = [], {}
        self._splitter = pr.LineSplitter()
        self._seq = SeqTracker()
        self._held = []                    # pulses waiting for the clock's first round trip
        self._last_board_us = None
        self._last_pulse = None            # (raw seq, board us) of the last accepted report
        self._periods = collections.deque(maxlen=_PERIODS_KEPT)
        self._rejected = []                # consecutive rejected reports (raw seq, board us)
        self._warn_malformed = RateLimitedLog(_log, logging.WARNING)
        self._warn_gap = RateLimitedLog(_log, logging.WARNING)
        # its own budget: line noise must not hide a rejected pulse (they matter more)
        self._warn_rejected = RateLimitedLog(_log, logging.WARNING)

    def new_connection(self):
        """Forget a partial line from the last connection."""
        self._splitter.reset()
        self.echo = False

    def expect(self, waiter):
        """Register a command about to be sent; a PING's send time also feeds the clock."""
        with self._lock:
            self._waiters.append(waiter)
            if waiter.fields[0] == "PING":
                self._pings[waiter.fields[1]] = waiter.sent

    def ping_sent(self, token, sent):
        with self._lock:
            self._pings[token] = sent

    def forget(self, waiter):
        with self._lock:
            if waiter in self._waiters:
                self._waiters.remove(waiter)

    def expire_pings(self, now, max_age):
        """Drop pings whose reply is overdue (lost lines): a late PONG is no clock sample."""
        with self._lock:
            for token, sent in list(self._pings.items()):
                if now - sent > max_age:
                    del self._pings[token]

    def feed(self, data: bytes, mono: float, wall: float) -> None:
        """Bytes read at host ``time.monotonic()`` ``mono`` and ``time.time()`` ``wall``."""
        for line in self._splitter.feed(data):
            msg = self._parse(line)
            if msg is not None:
                self._dispatch(msg, mono, wall)

    def _parse(self, line):
        try:
            return pr.parse_report(pr.decode(line))
        except pr.ProtocolError as e:
            self.stats["malformed"] += 1
            if line[1:].split(b",")[0].split(b"*")[0].decode("ascii", "replace") in _COMMANDS:
                self.echo = True               # reported once, by the handshake
                return None
            self._warn_malformed("trigger board on %s: malformed line %s (%s); %d so far",
                                 self.url, excerpt(line), e, self.stats["malformed"])
            return None

    def _dispatch(self, msg, mono, wall):
        if isinstance(msg, pr.Pulse):
            self._on_pulse(msg, mono, wall)
            return
        if isinstance(msg, pr.Pong):
            self._on_pong(msg, mono)
        with self._lock:
            waiter = next((w for w in self._waiters if w.match(msg)), None)
            if waiter is not None:
                self._waiters.remove(waiter)
        if waiter is not None:
            waiter.msg, waiter.received = msg, mono
            waiter.done.set()
        elif isinstance(msg, pr.Err):
            _log.warning("trigger board on %s reported %s %s: %s", self.url, msg.command,
                         msg.code, msg.text)
        elif not isinstance(msg, pr.Pong):
            _log.debug("unexpected reply %r from %s", msg, self.url)

    def _on_pong(self, msg, mono):
        with self._lock:
            sent = self._pings.pop(msg.token, None)
        if sent is None:
            return                               # a reply to a ping given up on
        self._board_time(msg.board_us)
        self.clock.add_ping(sent, msg.board_us, mono)
        held, self._held = self._held, []
        for item in held:
            self._deliver(*item)

    def _board_time(self, board_us):
        last = self._last_board_us
        if last is not None and board_us + _RESTART_SLACK_US < last:
            self.stats["restarts"] += 1
            _log.warning("trigger board on %s restarted (its clock went back from %d to %d us): "
                         "clock resynced, seq continues from %d", self.url, last, board_us,
                         (self._seq.last or 0) + 1)
            self.clock.reset()
            self._seq.restart()
            self.restarted = True
            last = None
        self._last_board_us = board_us if last is None else max(last, board_us)

    def _implausible(self, msg, mono):
        """Why a pulse report cannot be true (a valid checksum on a corrupted or injected line),
        or None. Its seq may not jump further than its board time allows at the rate seen so
        far, and its board time may not lie in the future."""
        if self._last_pulse is not None and self._periods:
            dseq, dus = msg.seq - self._last_pulse[0], msg.board_us - self._last_pulse[1]
            period = statistics.median(self._periods)
            if dus >= -_RESTART_SLACK_US and dseq > 2 * max(dus, 0) / period + 3:
                return (f"seq jumps by {dseq} in {dus / 1e6:.3f} s of board time (one pulse "
                        f"every {period / 1e6:.3f} s)")
        if self.clock.ready and self.clock.to_host(msg.board_us) > mono + _FUTURE_SLACK_S:
            return (f"its board time lies {self.clock.to_host(msg.board_us) - mono:.1f} s in the "
                    "future")
        return None

    def forget_rate(self):
        """The pulse rate is about to change (RATE sent): judge seq jumps afresh."""
        self._periods.clear()

    def _moved_on(self, msg):
        # reports that were rejected but agree with each other (seq and board time both rising
        # by the same steps) are the stream itself, at a rate not seen before: take them
        run = self._rejected + [(msg.seq, msg.board_us)]
        if len(run) < _AGREEING:
            return False
        steps = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(run[-_AGREEING:], run[-_AGREEING + 1:])]
        return all(ds > 0 and dus > 0 for ds, dus in steps) and \
            max(dus / ds for ds, dus in steps) < 2 * min(dus / ds for ds, dus in steps)

    def _accept(self, msg):
        last = self._last_pulse
        if last is not None and msg.seq > last[0] and msg.board_us > last[1]:
            self._periods.append((msg.board_us - last[1]) / (msg.seq - last[0]))
        self._last_pulse = (msg.seq, msg.board_us)

    def _on_pulse(self, msg, mono, wall):
        why = self._implausible(msg, mono)
        if why is not None and self._moved_on(msg):
            _log.warning("trigger board on %s: %d consecutive pulse reports agree with each other "
                         "from seq %d on: taking them as the stream (the rate changed)", self.url,
                         _AGREEING, self._rejected[-_AGREEING + 1][0])
            self._last_pulse, why = None, None
            self._periods.clear()
        if why is not None:
            self._rejected = (self._rejected + [(msg.seq, msg.board_us)])[-_AGREEING:]
            self.stats["rejected"] = self.stats.get("rejected", 0) + 1
            self._warn_rejected("trigger board on %s: pulse report seq %d at %d us rejected: %s",
                                 self.url, msg.seq, msg.board_us, why)
            return
        self._rejected = []
        if self._last_board_us is not None and msg.board_us + _RESTART_SLACK_US < \
                self._last_board_us:
            self._last_pulse = None  # a restart: the next reports start a new sequence
            self._periods.clear()
        self._accept(msg)
        self._board_time(msg.board_us)
        seq, missed, back = self._seq.push(msg.seq)
        if seq is None:
            _log.debug("repeated pulse report seq %d from %s", msg.seq, self.url)
            return
        if missed:
            self.stats["gaps"] += 1
            self.stats["missed"] += missed
            self._warn_gap("trigger board on %s: %d pulse report(s) missing, seq %d..%d",
                           self.url, missed, seq - missed, seq - 1)
        if back:
            _log.warning("trigger board on %s: seq went back to %d without a clock jump; "
                         "continuing at %d", self.url, msg.seq, seq)
        if self.clock.ready:
            self._deliver(seq, msg.board_us, mono, wall)
        else:
            self._held.append((seq, msg.board_us, mono, wall))

    def _deliver(self, seq, board_us, mono, wall):
        # a pulse cannot be received before it happened: caps the model's error one way
        host_mono = min(self.clock.to_host(board_us), mono)
        event = TriggerEvent(seq, board_us, host_mono + (wall - mono), wall)
        self.stats["events"] += 1
        try:
            self.events.put_nowait(event)
        except queue.Full:
            try:
                self.events.get_nowait()
            except queue.Empty:
                pass                             # the consumer just made room itself
            self.events.put_nowait(event)
            self.stats["dropped"] += 1
            self._warn_gap("trigger event queue full on %s: oldest event dropped", self.url)
