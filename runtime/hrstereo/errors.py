"""The runtime's error hierarchy: one base class, raised ``from`` the underlying error.

Argument errors stay ``ValueError``/``TypeError``; these are for things that go wrong at run time.
"""
from __future__ import annotations

__all__ = ["HRStereoError", "ConfigError", "ModelError", "CameraError", "CameraTimeout",
           "TriggerError", "excerpt", "not_text"]

#: characters of a file's text that an error message quotes
EXCERPT_CHARS = 40


def excerpt(text, limit=EXCERPT_CHARS):
    """``text`` quoted for an error message: undecodable bytes as ``?``, the rest escaped to
    printable ASCII, cut to about ``limit`` characters, so binary garbage gives one short line,
    not a screenful of bytes."""
    if isinstance(text, bytes):
        text = text.decode("ascii", errors="replace")
    escaped = ascii(text.replace("\ufffd", "?"))[1:-1]
    if len(escaped) <= limit:
        return f"'{escaped}'"
    return f"'{escaped[:limit]}'... ({len(text)} characters)"


class HRStereoError(RuntimeError):
    """Base of every runtime error hrstereo raises."""


class ConfigError(HRStereoError, ValueError):
    """A configuration (parameters, calibration, batch input) is invalid or inconsistent."""


class ModelError(HRStereoError):
    """The guidance model is missing, unreadable or does not follow the PSMNU interface."""


class CameraError(HRStereoError):
    """A camera is missing, cannot be opened or configured, or delivered a failed grab."""


class CameraTimeout(CameraError, TimeoutError):
    """No frame arrived within the grab timeout."""


class TriggerError(HRStereoError):
    """The trigger board is unreachable or broke its line protocol."""


def not_text(path, error):
    """The ConfigError for a file that should be text but is not (a UnicodeDecodeError)."""
    byte = error.object[error.start]
    return ConfigError(f"{path} is not a text file: byte {byte:#04x} at offset {error.start} is "
                       f"not {error.encoding}")
