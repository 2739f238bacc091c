"""Helpers for the trigger tests (not fixtures)."""
import logging
import time


def collect(board, n, timeout=3.0):
    """The next ``n`` events (fewer if ``timeout`` seconds pass first)."""
    events, deadline = [], time.monotonic() + timeout
    while len(events) < n and time.monotonic() < deadline:
        event = board.read_event(timeout=0.1)
        if event is not None:
            events.append(event)
    return events


def messages(caplog, level=logging.WARNING):
    return [r.getMessage() for r in caplog.records if r.levelno == level]


def drain(board):
    """Every event already queued."""
    events = []
    while (event := board.read_event(timeout=0)) is not None:
        events.append(event)
    return events


def wait_for(condition, timeout=3.0):
    """Poll ``condition()`` until true; False if ``timeout`` seconds pass first."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


class TcpRelay:
    """A ser2net-like bridge: one TCP client <-> the serial port at ``path`` (for socket://)."""

    def __init__(self, path):
        import socket
        import threading
        self.path = path
        self.server = socket.create_server(("127.0.0.1", 0))
        self.url = "socket://127.0.0.1:%d" % self.server.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        import os
        import select
        import tty
        self.server.settimeout(2.0)
        conn, _ = self.server.accept()
        fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(fd)
        try:
            while not self._stop.is_set():
                for ready in select.select([conn, fd], [], [], 0.05)[0]:
                    if ready is conn:
                        data = conn.recv(4096)
                        if not data:
                            return
                        os.write(fd, data)
                    else:
                        conn.sendall(os.read(fd, 4096))
        finally:
            os.close(fd)
            conn.close()

    def close(self):
        self._stop.set()
        self._thread.join()
        self.server.close()
