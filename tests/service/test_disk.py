"""Disk watermarks against a real small filesystem."""
import logging

import pytest
from conftest_service import free_of

from hrstereo.service.disk import CAPTURE_STOPPED, DERIVED_STOPPED, OK, DiskGuard


def test_watermarks_on_a_small_filesystem(small_fs, caplog):
    fs = small_fs(1024 * 1024)
    g = DiskGuard(fs, derived_min_free=600 * 1024, capture_min_free=300 * 1024, check_interval=0)
    assert g.state() == OK and g.derived_allowed()
    with caplog.at_level(logging.INFO, "hrstereo.service.disk"):
        (fs / "a").write_bytes(b"x" * 500 * 1024)
        assert g.state() == DERIVED_STOPPED and not g.derived_allowed()
        (fs / "b").write_bytes(b"x" * 300 * 1024)
        assert g.state() == CAPTURE_STOPPED and not g.admit(1)
        assert g.state() == CAPTURE_STOPPED  # logged once, not on every check
        (fs / "a").unlink(), (fs / "b").unlink()
        assert g.state() == OK
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 3
    assert "depth maps stopped" in msgs[0] and "raw capture stopped" in msgs[1]
    assert caplog.records[1].levelno == logging.CRITICAL and "resume" in msgs[2]


def test_admit_looks_one_pair_ahead(small_fs):
    fs = small_fs(1024 * 1024)
    g = DiskGuard(fs, 0.5, 0.25)
    assert g.capture_min == 256 * 1024 and g.derived_min == 512 * 1024
    free = free_of(fs)
    assert g.admit(free - g.capture_min)
    assert not g.admit(free - g.capture_min + 4096)
    assert g.state(force=True) == CAPTURE_STOPPED  # until a pair fits again
    assert g.admit(1000) and g.state() == OK
    assert g.derived_room_for(free - g.derived_min) and not g.derived_room_for(free)


def test_error_watermarks_in_wrong_order(tmp_path):
    with pytest.raises(ValueError, match="must be above capture_min_free"):
        DiskGuard(tmp_path, 100, 200)


def test_capture_stop_message_says_why_when_free_is_above_the_mark(small_fs, caplog):
    # before: "3.0 MiB free, below 2.0 MiB": the next pair's size was left out of the message
    fs = small_fs(1024 * 1024)
    g = DiskGuard(fs, 0.5, 0.25, check_interval=0)
    free = free_of(fs)
    with caplog.at_level(logging.INFO, "hrstereo.service.disk"):
        assert not g.admit(free - g.capture_min + 64 * 1024)
    msg = [r.getMessage() for r in caplog.records if r.levelno == logging.CRITICAL][-1]
    assert "free, and the next raw pair (" in msg and "would leave less than capture_min_free" \
        in msg
