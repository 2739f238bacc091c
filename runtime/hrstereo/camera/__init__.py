"""Cameras: one small interface (base.py), one backend per file, and left/right pairing.

Backends: ``PylonCamera`` (Basler, pypylon), ``HarvestersCamera`` (GenICam/GenTL, optional),
``OpenCVCamera`` (V4L2 and video files, free run), ``ReplayCamera`` (recorded folders). Each
imports its vendor SDK only when a camera is opened, so this package imports anywhere.
"""

from .base import Camera, Frame, TriggerConfig
from .factory import make_camera, open_camera
from .harvesters import HarvestersCamera
from .opencv import OpenCVCamera
from .pairing import FramePairer, match_trigger
from .pylon import PylonCamera
from .replay import ReplayCamera

__all__ = ["Camera", "Frame", "TriggerConfig", "FramePairer", "match_trigger", "make_camera",
           "open_camera", "PylonCamera", "HarvestersCamera", "OpenCVCamera", "ReplayCamera"]
