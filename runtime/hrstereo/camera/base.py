"""The camera interface every backend implements, and the two values it passes around.

A backend opens one camera, configures its trigger, exposure and gain, and turns each buffer it
receives into a :class:`Frame`. Pairing left and right frames is not a backend's job (see
``pairing.py``), and neither is saving them (the service does that before any processing).
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ..errors import CameraError

__all__ = ["TriggerConfig", "Frame", "Camera", "TRIGGER_MODES", "TRIGGER_ACTIVATIONS"]

#: GenICam TriggerMode values.
TRIGGER_MODES = ("On", "Off")
#: GenICam TriggerActivation values (SFNC); cameras support a subset.
TRIGGER_ACTIVATIONS = ("RisingEdge", "FallingEdge", "AnyEdge", "LevelHigh", "LevelLow")


@dataclass(frozen=True)
class TriggerConfig:
    """How a camera starts each frame: GenICam names, so they map 1:1 onto the camera's nodes.

    Parameters
    ----------
    mode : {"On", "Off"}
        ``"On"``: one frame per trigger pulse (hardware or software); ``"Off"``: free run.
    source : str
        GenICam ``TriggerSource``: ``"Line1"`` .. ``"Line4"`` for the trigger board's cable,
        ``"Software"`` for :meth:`Camera.software_trigger`. Other SFNC names (``"Line0"``,
        ``"Action1"``...) are passed on to the camera, which rejects what it lacks.
    activation : str
        GenICam ``TriggerActivation``, one of :data:`TRIGGER_ACTIVATIONS`.
    exposure_us : float or None
        ``ExposureTime`` in microseconds; None leaves the camera's setting alone.
    gain_db : float or None
        ``Gain`` in dB; None leaves the camera's setting alone.
    """

    mode: str = "On"
    source: str = "Line1"
    activation: str = "RisingEdge"
    exposure_us: float | None = None
    gain_db: float | None = None

    def __post_init__(self):
        if self.mode not in TRIGGER_MODES:
            raise ValueError(f"trigger mode must be one of {TRIGGER_MODES}, got {self.mode!r}")
        if not isinstance(self.source, str) or not self.source.isidentifier():
            raise ValueError(f"trigger source must be a GenICam name such as 'Line1' or "
                             f"'Software', got {self.source!r}")
        if self.activation not in TRIGGER_ACTIVATIONS:
            raise ValueError(f"trigger activation must be one of {TRIGGER_ACTIVATIONS}, "
                             f"got {self.activation!r}")
        if self.exposure_us is not None and not (_finite(self.exposure_us)
                                                 and self.exposure_us > 0):
            raise ValueError(f"exposure_us must be a positive number of microseconds, "
                             f"got {self.exposure_us!r}")
        if self.gain_db is not None and not (_finite(self.gain_db) and self.gain_db >= 0):
            raise ValueError(f"gain_db must be a number of dB >= 0, got {self.gain_db!r}")


def _finite(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Frame:
    """One image as a camera delivered it, with what is known about when it was taken.

    Parameters
    ----------
    image : (H, W) uint8/uint16 or (H, W, 3) uint8 ndarray
        Colour images are BGR, as OpenCV expects.
    camera : str
        The camera's serial number or name.
    frame_id : int or None
        The camera's own frame counter (pylon ``BlockID``); None where the backend has none.
    camera_time_ns : int or None
        The camera's timestamp in its own clock, in ns; None where unknown.
    host_time : float
        ``time.time()`` when the buffer reached the host.
    exposure_us, gain_db : float or None
        The exposure and gain the frame was taken with, where the camera reports them.
    """

    image: np.ndarray
    camera: str
    frame_id: int | None
    camera_time_ns: int | None
    host_time: float
    exposure_us: float | None = None
    gain_db: float | None = None

    def __post_init__(self):
        img = self.image
        if not isinstance(img, np.ndarray):
            raise TypeError(f"Frame.image must be a numpy array, got {type(img).__name__}")
        if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
            raise ValueError(f"Frame.image must be (H, W) or (H, W, 3), got shape {img.shape}")
        if img.dtype not in (np.uint8, np.uint16) or (img.ndim == 3 and img.dtype != np.uint8):
            raise ValueError(f"Frame.image must be uint8/uint16 (H, W) or uint8 (H, W, 3), got "
                             f"{img.dtype} {img.shape}")


class Camera(ABC):
    """One camera. Use as ``with camera:`` (opens, closes) or call :meth:`open`/:meth:`close`.

    Backends import their vendor SDK inside :meth:`open`, never at import time, so this package
    imports on a machine without any SDK.
    """

    #: serial number or name, used in log lines, errors and :attr:`Frame.camera`
    name: str = "camera"

    @abstractmethod
    def open(self) -> None:
        """Find and open the camera (again: no-op); CameraError with one clear message."""

    @abstractmethod
    def configure(self, trigger: TriggerConfig) -> None:
        """Apply trigger mode, source, activation, exposure and gain; CameraError if refused."""

    @abstractmethod
    def grab(self, timeout: float) -> Frame:
        """Wait up to ``timeout`` seconds for the next frame.

        Raises :class:`~hrstereo.errors.CameraTimeout` when none arrives and
        :class:`~hrstereo.errors.CameraError` for a failed (corrupt, incomplete) grab; never
        returns None.
        """

    def image_size(self) -> tuple[int, int] | None:
        """(width, height) of the frames the open camera will deliver, where it can say before
        the first grab (None: unknown), so a calibration for another size is refused at start."""
        return None

    def software_trigger(self) -> None:
        """Fire one software trigger (with ``TriggerConfig(source="Software")``)."""
        raise CameraError(f"{self.name}: this camera backend has no software trigger")

    @abstractmethod
    def close(self) -> None:
        """Release the camera; safe to call twice."""

    def _require(self, handle):
        """The backend's handle to its open camera, or CameraError where it is not open."""
        if handle is None:
            raise CameraError(f"{self.name}: camera is not open; call open() first")
        return handle

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return f"{type(self).__name__}({self.name!r})"


def check_timeout(timeout) -> float:
    """The grab timeout in seconds, checked: a positive finite number."""
    if not (_finite(timeout) and timeout > 0):
        raise ValueError(f"grab timeout must be a positive number of seconds, got {timeout!r}")
    return float(timeout)


def check_trigger(trigger) -> TriggerConfig:
    """``configure``'s argument, checked: a :class:`TriggerConfig`."""
    if not isinstance(trigger, TriggerConfig):
        raise TypeError(f"trigger must be a TriggerConfig, got {type(trigger).__name__}")
    return trigger
