"""Open the trigger board's serial port by path or pyserial URL, with one clear error."""
from __future__ import annotations

import errno

import serial

from ..errors import TriggerError

__all__ = ["open_port"]

_HINTS = {
    errno.ENOENT: " (is the board plugged in? see ls /dev/serial/by-id/)",
    errno.EACCES: " (add the service user to the 'dialout' group)",
    errno.EBUSY: " (another process holds the port)",
    errno.EAGAIN: " (another process holds the port: is a second service or a terminal open?)",
}


def open_port(url: str, *, baudrate: int = 115200, timeout: float = 0.2):
    """Open ``url`` with :func:`serial.serial_for_url`.

    Parameters
    ----------
    url : str
        A device path (``/dev/ttyACM0``, a ``/dev/serial/by-id/`` link) or a pyserial URL
        (``hwgrep://<regexp>``, ``socket://host:port``, ``rfc2217://``, ``loop://``).
    baudrate : int
        Line speed; USB CDC boards ignore it.
    timeout : float
        Read and write timeout, seconds.

    Returns
    -------
    serial.SerialBase
        The open port, opened for exclusive use where the platform supports it.

    Raises
    ------
    TriggerError
        The port is absent, busy, not permitted or the URL is invalid.
    """
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout,
                                     write_timeout=timeout, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as e:
        code = getattr(e, "errno", None)
        reason = getattr(e, "strerror", None) or str(e)   # pyserial repeats "[Errno N]" in it
        raise TriggerError(f"cannot open trigger board port {url}: {reason}"
                           f"{_HINTS.get(code, '')}") from e
