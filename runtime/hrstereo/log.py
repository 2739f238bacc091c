"""Logging to stderr, with journald priorities when systemd runs us.

Under systemd (``JOURNAL_STREAM`` set) each line starts with the syslog priority in
angle brackets, which journald strips and files as the entry's PRIORITY; elsewhere lines
carry a timestamp and the level name for a person at a terminal.
"""
from __future__ import annotations

import logging
import os
import sys

__all__ = ["setup_logging", "PRIORITIES"]

#: Python level -> syslog priority (sd-daemon(3)).
PRIORITIES = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6,
              logging.DEBUG: 7}


class _JournalFormatter(logging.Formatter):
    def format(self, record):
        prio = PRIORITIES.get(record.levelno, 6 if record.levelno > logging.DEBUG else 7)
        text = super().format(record)
        # every line of a traceback gets the prefix, so journald keeps its priority
        return "\n".join(f"<{prio}>{line}" for line in text.splitlines())


def setup_logging(verbosity: int = 0, stream=None) -> logging.Logger:
    """Send the ``hrstereo`` loggers to stderr; ``verbosity`` 0 = INFO, >= 1 = DEBUG, < 0 = WARNING."""
    stream = stream or sys.stderr
    level = logging.DEBUG if verbosity > 0 else logging.WARNING if verbosity < 0 else logging.INFO
    handler = logging.StreamHandler(stream)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(_JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s",
                                               "%H:%M:%S"))
    root = logging.getLogger("hrstereo")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
    return root
