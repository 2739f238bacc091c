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
