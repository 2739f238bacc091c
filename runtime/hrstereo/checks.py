"""Parameter checks shared by every layer, in one message style.

Two families, as the error hierarchy says: :func:`check_int` is for API arguments (TypeError or
ValueError); :func:`check_number` and :func:`check_choice` are for configuration values
(:class:`~hrstereo.errors.ConfigError`, whose message starts with where the value came from).
"""
from __future__ import annotations

import math
import numbers

from .errors import ConfigError

__all__ = ["check_choice", "check_int", "check_number"]


def check_int(name, value, lo, hi):
    """``value`` as an int in [lo, hi]; TypeError if it is not an integer, ValueError if out."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
    return int(value)


def check_number(where, value, lo=-math.inf, hi=math.inf, *, integer=False, lo_open=False):
    """ConfigError unless ``value`` is a finite number (an int if ``integer``) in [lo, hi], or
    (lo, hi] if ``lo_open``; ``where`` names it (``"[service] queue_size"``)."""
    ok = isinstance(value, numbers.Integral if integer else numbers.Real)
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        raise ConfigError(f"{where} must be {'an integer' if integer else 'a finite number'}, "
                          f"got {value!r}")
    if value > hi or value < lo or (lo_open and value == lo):
        raise ConfigError(f"{where} must be in {'(' if lo_open else '['}{lo}, {hi}], got {value}")


def check_choice(where, value, choices):
    """ConfigError unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ConfigError(f"{where} must be one of {', '.join(map(repr, choices))}, got {value!r}")
