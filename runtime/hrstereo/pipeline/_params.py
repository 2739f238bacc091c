"""The base of every stage's parameters: frozen, validated, and strict about unknown keys."""
from __future__ import annotations

import dataclasses
import math

import cv2

from ..errors import ConfigError


#: Resampling methods a stage may offer, by name.
INTERPOLATION = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC,
                 "lanczos": cv2.INTER_LANCZOS4}


class StageParams:
    """Mixin for a stage's frozen dataclass of parameters."""

    @classmethod
    def field_names(cls):
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, values):
        """Build from a mapping; an unknown key is an error naming it ("Invalid field 'lamda_b'")."""
        names = cls.field_names()
        for key in values:
            if key not in names:
                raise ConfigError(f"Invalid field {key!r} for {cls.__name__}; valid fields are "
                                  f"{', '.join(names)}")
        return cls(**values)

    def as_dict(self):
        return dataclasses.asdict(self)


def check_number(owner, name, value, lo=-math.inf, hi=math.inf, *, lo_open=False):
    """Raise ConfigError unless ``value`` is a real number in [lo, hi] (or (lo, hi] if lo_open)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{owner}.{name} must be a finite number, got {value!r}")
    if value > hi or value < lo or (lo_open and value == lo):
        bound = f"({lo}, {hi}]" if lo_open else f"[{lo}, {hi}]"
        raise ConfigError(f"{owner}.{name} must be in {bound}, got {value}")


def check_choice(owner, name, value, choices):
    if value not in choices:
        raise ConfigError(f"{owner}.{name} must be one of {', '.join(map(repr, choices))}, "
                          f"got {value!r}")
