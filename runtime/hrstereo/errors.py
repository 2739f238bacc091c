"""The runtime's error hierarchy: one base class, raised ``from`` the underlying error.

Argument errors stay ``ValueError``/``TypeError``; these are for things that go wrong at run time.
"""
from __future__ import annotations

__all__ = ["HRStereoError", "ConfigError", "ModelError"]


class HRStereoError(RuntimeError):
    """Base of every runtime error hrstereo raises."""


class ConfigError(HRStereoError, ValueError):
    """A configuration (parameters, calibration, batch input) is invalid or inconsistent."""


class ModelError(HRStereoError):
    """The guidance model is missing, unreadable or does not follow the PSMNU interface."""
