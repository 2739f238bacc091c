"""The trigger board's line protocol (PROTOCOL.md), as pure functions: no I/O here.

Every line is ``$BODY*HH`` + CRLF, where BODY is comma-separated printable ASCII and HH the XOR
of BODY's bytes in hex, as in NMEA 0183. Both sides use these functions: the host
(:mod:`hrstereo.trigger.board`) and the simulator (:mod:`hrstereo.trigger.simulator`).
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PROTOCOL_VERSION", "MAX_LINE", "SEQ_MODULUS", "ProtocolError", "checksum", "encode",
           "decode", "parse_report", "Pulse", "Pong", "Ok", "Err", "Version", "LineSplitter"]

#: The protocol version this host speaks; the board reports its own in the VER reply.
PROTOCOL_VERSION = 1
#: Longest valid line, from ``$`` to ``\n`` included; a microcontroller can use a fixed buffer.
MAX_LINE = 80
#: Pulse counters are unsigned 32-bit on the board and wrap to 0.
SEQ_MODULUS = 1 << 32


class ProtocolError(ValueError):
    """A line that breaks the framing, the checksum or a message's field layout."""


@dataclass(frozen=True)
class Pulse:
    """``$P,<seq>,<board_us>``: the board fired a trigger pulse."""
    seq: int
    board_us: int


@dataclass(frozen=True)
class Pong:
    """``$PONG,<token>,<board_us>``: reply to PING, with the board clock when PING arrived."""
    token: str
    board_us: int


@dataclass(frozen=True)
class Ok:
    """``$OK,<command>[,<value>]``: a command was carried out."""
    command: str
    args: tuple


@dataclass(frozen=True)
class Err:
    """``$ERR,<command>,<code>,<text>``: a command was refused (command ``?`` if unreadable)."""
    command: str
    code: str
    text: str


@dataclass(frozen=True)
class Version:
    """``$VER,<firmware>,<protocol>``: reply to VER."""
    firmware: str
    protocol: int


def checksum(body: bytes) -> int:
    """XOR of every byte of ``body`` (the part between ``$`` and ``*``)."""
    value = 0
    for byte in body:
        value ^= byte
    return value


def encode(*fields) -> bytes:
    """Frame ``fields`` as one line: ``encode("P", 7, 1000)`` -> ``b"$P,7,1000*66\\r\\n"``.

    Raises
    ------
    ValueError
        A field holds ``$``, ``*``, ``,`` or a non-printable character, or the line would exceed
        :data:`MAX_LINE` bytes.
    """
    texts = [str(f) for f in fields]
    for text in texts:
        if any(c in "$*," or not " " <= c <= "~" for c in text):
            raise ValueError(f"protocol field {text!r} holds a reserved or non-printable character")
    body = ",".join(texts).encode("ascii")
    line = b"$%s*%02X\r\n" % (body, checksum(body))
    if len(line) > MAX_LINE:
        raise ValueError(f"protocol line of {len(line)} bytes exceeds {MAX_LINE}")
    return line


def decode(line: bytes) -> list[str]:
    """Check one line's framing and checksum and split its body into fields.

    ``line`` may end in ``\\r\\n``, ``\\n`` or nothing.

    Raises
    ------
    ProtocolError
        With a short reason: framing, length, characters or checksum.
    """
    line = line.rstrip(b"\r\n")
    if len(line) + 2 > MAX_LINE:
        raise ProtocolError(f"line of {len(line)} bytes is too long")
    if not line.startswith(b"$"):
        raise ProtocolError("line does not start with '$'")
    star = line.rfind(b"*")
    if star < 0 or len(line) - star != 3:
        raise ProtocolError("line does not end in '*HH'")
    body = line[1:star]
    if any(b < 0x20 or b > 0x7E or b in b"$*" for b in body):
        raise ProtocolError("line holds a reserved or non-printable byte")
    try:
        expected = int(line[star + 1:], 16)
    except ValueError:
        raise ProtocolError("checksum is not two hex digits") from None
    if checksum(body) != expected:
        raise ProtocolError(f"checksum {expected:02X} != computed {checksum(body):02X}")
    return body.decode("ascii").split(",")


def _uint(text: str, what: str, limit: int | None = None) -> int:
    if not text.isdigit():
        raise ProtocolError(f"{what} {text!r} is not an unsigned integer")
    value = int(text)
    if limit is not None and value >= limit:
        raise ProtocolError(f"{what} {value} is out of range")
    return value


def parse_report(fields: list[str]):
    """Turn a board line's fields (from :func:`decode`) into a message object.

    Returns
    -------
    Pulse, Pong, Ok, Err or Version

    Raises
    ------
    ProtocolError
        Unknown message type or a wrong number or kind of fields.
    """
    kind, args = fields[0], fields[1:]
    if kind == "P" and len(args) == 2:
        return Pulse(_uint(args[0], "seq", SEQ_MODULUS), _uint(args[1], "board time", 1 << 64))
    if kind == "PONG" and len(args) == 2 and args[0]:
        return Pong(args[0], _uint(args[1], "board time", 1 << 64))
    if kind == "OK" and args and args[0]:
        return Ok(args[0], tuple(args[1:]))
    if kind == "ERR" and len(args) == 3 and args[0]:
        return Err(args[0], args[1], args[2])
    if kind == "VER" and len(args) == 2:
        return Version(args[0], _uint(args[1], "protocol version"))
    raise ProtocolError(f"unexpected message {kind!r} with {len(args)} field(s)")


class LineSplitter:
    """Cut a byte stream into lines; overlong runs without a newline become one bad line.

    ``feed(data)`` returns the complete lines (without their terminator). A run longer than
    :data:`MAX_LINE` is returned once, truncated, so the caller counts it as malformed instead of
    buffering garbage without bound.
    """

    def __init__(self):
        self._buf = bytearray()
        self._overlong = False

    def feed(self, data: bytes) -> list[bytes]:
        lines = []
        for chunk in data.split(b"\n")[:-1] if b"\n" in data else []:
            lines.append(self._finish(chunk))
        tail = data.rsplit(b"\n", 1)[-1] if b"\n" in data else data
        self._buf += tail
        if len(self._buf) > MAX_LINE and not self._overlong:
            lines.append(bytes(self._buf[:MAX_LINE]))
            self._overlong = True
        if self._overlong:
            self._buf.clear()
        return [line for line in lines if line is not None]

    def _finish(self, chunk: bytes):
        # the first newline after an overlong run ends it; that run was already reported
        line = bytes(self._buf + chunk)
        self._buf.clear()
        if self._overlong:
            self._overlong = False
            return None
        return line.rstrip(b"\r")

    def reset(self):
        """Forget a partial line (after a reconnect: its start came from the old connection)."""
        self._buf.clear()
        self._overlong = False
