"""The base of every stage's parameters: frozen, validated, and strict about unknown keys."""
from __future__ import annotations

import dataclasses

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
