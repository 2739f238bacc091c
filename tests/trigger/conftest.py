"""Fixtures for the trigger board tests: a simulated board on a real pty and log capture."""
import logging
import time

import pytest

from hrstereo.trigger import BoardSimulator, TriggerBoard


@pytest.fixture
def trigger_log(caplog):
    """caplog attached to ``hrstereo.trigger`` itself: the CLI's setup_logging stops propagation."""
    logger = logging.getLogger("hrstereo.trigger")
    logger.addHandler(caplog.handler)
    old = logger.level
    logger.setLevel(logging.DEBUG)
    yield caplog
    logger.setLevel(old)
    logger.removeHandler(caplog.handler)


@pytest.fixture
def fired():
    """(host time.time(), seq, board_us) of every pulse the simulator fires."""
    return []


@pytest.fixture
def sim(fired):
    with BoardSimulator(rate_hz=100.0, on_pulse=lambda s, t: fired.append((time.time(), s, t))) \
            as board:
        yield board


@pytest.fixture
def board(sim):
    with TriggerBoard(sim.port, sync_interval=0.05, backoff=(0.02, 0.2)) as b:
        yield b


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
