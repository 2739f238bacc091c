"""The runtime's error hierarchy: one base class, raised ``from`` the underlying error.

Argument errors stay ``ValueError``/``TypeError``; these are for things that go wrong at run time.
"""
from __future__ import annotations

__all__ = ["HRStereoError", "ConfigError", "ModelError", "CameraError", "CameraTimeout",
           "TriggerError"]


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
