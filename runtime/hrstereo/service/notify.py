"""sd_notify(3) with the standard library: READY=1, WATCHDOG=1, STATUS=..., STOPPING=1.

systemd passes ``NOTIFY_SOCKET`` (a path, or ``@name`` for an abstract socket) and, with
``WatchdogSec=``, ``WATCHDOG_USEC`` (and ``WATCHDOG_PID``). Outside systemd every call is a
no-op, so the service runs the same from a terminal.
"""
from __future__ import annotations

import logging
import os
import socket

__all__ = ["Notifier", "watchdog_interval"]

_log = logging.getLogger(__name__)


def watchdog_interval(environ=None):
    """The watchdog timeout systemd expects us to beat, in seconds, or None without one.

    Honours ``WATCHDOG_PID``: a watchdog meant for another process (a wrapper) is not ours.
    """
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC")
    if not usec:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        _log.warning("ignoring WATCHDOG_USEC=%r: not an integer", usec)
        return None
    return value / 1e6 if value > 0 else None


class Notifier:
    """Send state changes to the service manager.

    Parameters
    ----------
    address : str, optional
        The socket; default ``$NOTIFY_SOCKET``. A leading ``@`` means the Linux abstract
        namespace. None (and no variable) makes every call a no-op.

    Examples
    --------
    >>> n = Notifier(address=None)
    >>> n.enabled
    False
    >>> n.ready()   # no socket: nothing is sent
    False
    """

    def __init__(self, address=...):
        if address is ...:
            address = os.environ.get("NOTIFY_SOCKET")
        self.address = address or None
        self._sock = None
        if self.address:
            if self.address[0] not in "/@":
                raise ValueError(f"NOTIFY_SOCKET must be an absolute path or @abstract, got "
                                 f"{self.address!r}")
            self._target = "\0" + self.address[1:] if self.address[0] == "@" else self.address
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    @property
    def enabled(self):
        return self._sock is not None

    def send(self, **fields):
        """Send ``KEY=value`` lines (``send(READY=1, STATUS="up")``); True if sent."""
        if self._sock is None:
            return False
        text = "\n".join(f"{k}={v}" for k, v in fields.items())
        if "\n" in "".join(str(v) for v in fields.values()):
            raise ValueError("sd_notify values must be single lines")
        try:
            self._sock.sendto(text.encode("utf-8"), self._target)
        except OSError as e:
            # the manager went away or the socket is full: the service must go on regardless
            _log.debug("sd_notify to %s failed: %s", self.address, e)
            return False
        return True

    def ready(self, status=None):
        return self.send(READY=1, **({"STATUS": status} if status else {}))

    def watchdog(self):
        return self.send(WATCHDOG=1)

    def status(self, text):
        return self.send(STATUS=text)

    def stopping(self, status=None):
        return self.send(STOPPING=1, **({"STATUS": status} if status else {}))

    def close(self):
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
