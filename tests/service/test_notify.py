"""sd_notify against a real datagram socket, by path and in the abstract namespace."""
import os
import socket
import uuid

import pytest

from hrstereo.service.notify import Notifier, watchdog_interval


def _listener(tmp_path, abstract):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = "hrstereo-test-" + uuid.uuid4().hex
        s.bind("\0" + name)
        address = "@" + name
    else:
        address = str(tmp_path / "notify.sock")
        s.bind(address)
    s.settimeout(2)
    return s, address


@pytest.mark.parametrize("abstract", [False, True])
def test_messages_arrive(tmp_path, abstract):
    s, address = _listener(tmp_path, abstract)
    with s, Notifier(address) as n:
        assert n.enabled
        assert n.ready("running")
        assert s.recv(4096) == b"READY=1\nSTATUS=running"
        n.watchdog()
        assert s.recv(4096) == b"WATCHDOG=1"
        n.status("captured=3 processed=1")
        assert s.recv(4096) == b"STATUS=captured=3 processed=1"
        n.stopping()
        assert s.recv(4096) == b"STOPPING=1"


def test_from_environment(tmp_path, monkeypatch):
    s, address = _listener(tmp_path, False)
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    with s, Notifier() as n:
        n.status("x")
        assert s.recv(4096) == b"STATUS=x"


def test_no_socket_is_a_no_op(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    with Notifier() as n:
        assert not n.enabled and not n.ready() and not n.watchdog()


def test_gone_manager_does_not_raise(tmp_path):
    with Notifier(str(tmp_path / "nobody.sock")) as n:
        assert n.send(STATUS="x") is False


def test_error_bad_address_and_value(tmp_path):
    with pytest.raises(ValueError, match="absolute path or @abstract"):
        Notifier("relative.sock")  # raises before any socket is made
    s, address = _listener(tmp_path, False)
    with s, Notifier(address) as n, pytest.raises(ValueError, match="single lines"):
        n.status("two\nlines")


def test_watchdog_interval():
    assert watchdog_interval({}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "30000000"}) == 30.0
    assert watchdog_interval({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}) == 2.0
    assert watchdog_interval({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "soon"}) is None
