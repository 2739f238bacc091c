"""Fixtures for the trigger board tests: a simulated board on a real pty and log capture."""
import logging
import time

import pytest

from hrstereo.trigger import BoardSimulator, TriggerBoard


@pytest.fixture
def trigger_log(caplog):
    """caplog attached to ``hrstereo.trigger`` itself: the CLI's setup_logging stops propagation."""
    logger = logging.getLogger("hrstereo.trigger")
    old = logger.level, logger.propagate
    logger.addHandler(caplog.handler)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False          # or the root's capture handler records each line twice
    yield caplog
    logger.setLevel(old[0])
    logger.propagate = old[1]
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
