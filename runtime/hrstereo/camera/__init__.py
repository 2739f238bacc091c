"""Cameras: one small interface (base.py), one backend per file, and left/right pairing.

Backends import their vendor SDK only when a camera is opened, so this package imports anywhere.
"""

from .base import Camera, Frame, TriggerConfig

__all__ = ["Camera", "Frame", "TriggerConfig"]
