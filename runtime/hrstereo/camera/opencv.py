"""Bench cameras through OpenCV's ``cv2.VideoCapture``: V4L2 devices (USB webcams) and video files.

These cameras free-run: OpenCV exposes no V4L2 trigger control, so ``TriggerConfig(mode="On")``
is refused. Frames carry the driver's buffer timestamp (V4L2) or the media time (files) as
``camera_time_ns``; pair two of them by timestamp, not by frame counter.
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path

import cv2

from ..errors import CameraError, CameraTimeout
from .base import Camera, Frame, TriggerConfig, check_timeout, check_trigger

__all__ = ["OpenCVCamera", "APIS"]

_log = logging.getLogger(__name__)

#: ``api`` names -> OpenCV capture backends.
APIS = {"any": cv2.CAP_ANY, "v4l2": cv2.CAP_V4L2, "ffmpeg": cv2.CAP_FFMPEG,
        "gstreamer": cv2.CAP_GSTREAMER}
#: V4L2's exposure_time_absolute counts 100 us units; OpenCV passes CAP_PROP_EXPOSURE through.
_V4L2_EXPOSURE_UNIT_US = 100.0
#: V4L2_EXPOSURE_MANUAL, as OpenCV's V4L2 backend takes it for CAP_PROP_AUTO_EXPOSURE.
_V4L2_MANUAL_EXPOSURE = 1
_CLOSE_WAIT_S = 2.0


class OpenCVCamera(Camera):
    """A V4L2 device (index or ``/dev/videoN``) or a video file, free-running.

    Parameters
    ----------
    device : int or str
        Device index, device path or video file path.
    width, height, fps : optional
        Requested capture format (devices); the driver may pick the nearest it has, which is
        logged.
    fourcc : str, optional
        Requested pixel format, e.g. ``"MJPG"`` (USB webcams need it for high resolutions).
    api : {"any", "v4l2", "ffmpeg", "gstreamer"}
        OpenCV capture backend.
    """

    def __init__(self, device=0, *, width=None, height=None, fps=None, fourcc=None, api="any"):
        if isinstance(device, bool) or not isinstance(device, (int, str, Path)):
            raise TypeError(f"device must be an index or a path, got {device!r}")
        if isinstance(device, int) and device < 0:
            raise ValueError(f"device index must be >= 0, got {device}")
        if api not in APIS:
            raise ValueError(f"api must be one of {tuple(APIS)}, got {api!r}")
        if fourcc is not None and (not isinstance(fourcc, str) or len(fourcc) != 4):
            raise ValueError(f"fourcc must be 4 characters such as 'MJPG', got {fourcc!r}")
        for key, value in (("width", width), ("height", height), ("fps", fps)):
            if value is not None and not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"{key} must be a positive number, got {value!r}")
        self.device = str(device) if isinstance(device, Path) else device
        self.width, self.height, self.fps, self.fourcc, self.api = width, height, fps, fourcc, api
        self.is_file = isinstance(self.device, str) and Path(self.device).is_file()
        self.name = f"video{device}" if isinstance(device, int) else Path(self.device).name
        self._cap = None
        self._reads = queue.Queue()
        self._reading = None  # the thread of the read in flight, if any

    def open(self):
        if self._cap is not None:
            return
        cap = cv2.VideoCapture(self.device, APIS[self.api])
        if not cap.isOpened():
            hint = "" if self.is_file else " (does it exist? is the user in the 'video' group?)"
            raise CameraError(f"cannot open video device {self.device!r} with OpenCV{hint}")
        if self.fourcc is not None:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*self.fourcc))
        for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, self.width),
                            (cv2.CAP_PROP_FRAME_HEIGHT, self.height), (cv2.CAP_PROP_FPS, self.fps)):
            if value is not None:
                cap.set(prop, value)
        self._cap = cap
        _log.info("opened %s (%s): %dx%d at %.3g fps", self.name, cap.getBackendName(),
                  cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT),
                  cap.get(cv2.CAP_PROP_FPS))

    def close(self):
        cap, self._cap = self._cap, None
        if cap is None:
            return
        if self._reading is not None:  # releasing under a blocked read() can crash OpenCV
            self._reading.join(_CLOSE_WAIT_S)
        cap.release()

    def image_size(self):
        cap = self._opened()
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        return (w, h) if w > 0 and h > 0 else None  # some backends report 0 until a read

    def _opened(self):
        return self._require(self._cap)

    def configure(self, trigger: TriggerConfig):
        check_trigger(trigger)
        cap = self._opened()
        if trigger.mode == "On":
            raise CameraError(f"{self.name}: OpenCV cameras free-run only (OpenCV has no V4L2 "
                              f"trigger control); use TriggerConfig(mode='Off') or a GenICam "
                              f"camera (pylon, harvesters) for a hardware trigger")
        if trigger.gain_db is not None:
            raise CameraError(f"{self.name}: V4L2 gain is in driver units, not dB; leave "
                              f"gain_db unset")
        if trigger.exposure_us is not None:
            if cap.getBackendName() != "V4L2":
                raise CameraError(f"{self.name}: exposure can be set on V4L2 devices only, not "
                                  f"through {cap.getBackendName()}")
            value = trigger.exposure_us / _V4L2_EXPOSURE_UNIT_US
            if not (cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _V4L2_MANUAL_EXPOSURE)
                    and cap.set(cv2.CAP_PROP_EXPOSURE, value)):
                raise CameraError(f"{self.name}: the driver refused manual exposure "
                                  f"{trigger.exposure_us:g} us")

    def grab(self, timeout):
        timeout = check_timeout(timeout)
        self._opened()
        # cv2 read() has no timeout of its own: it runs in a helper thread and a read that
        # outlasts the timeout delivers its frame to the next grab instead of being lost.
        if self._reading is None:
            self._reading = threading.Thread(target=self._read, name=f"read-{self.name}",
                                             daemon=True)
            self._reading.start()
        try:
            ok, image, host_time, msec, pos = self._reads.get(timeout=timeout)
        except queue.Empty:
            raise CameraTimeout(f"{self.name}: no frame within {timeout:g} s") from None
        self._reading = None
        if not ok:
            if self.is_file:
                time.sleep(timeout)  # like a camera that gets no more frames
                raise CameraTimeout(f"{self.name}: end of the video file")
            raise CameraError(f"{self.name}: read failed (device unplugged or busy?)")
        try:
            return Frame(image=image, camera=self.name,
                         frame_id=int(pos) - 1 if self.is_file else None,
                         camera_time_ns=round(msec * 1e6) if self.is_file or msec > 0 else None,
                         host_time=host_time)
        except ValueError as e:  # e.g. raw YUYV with CAP_PROP_CONVERT_RGB off
            raise CameraError(f"{self.name}: unusable frame: {e}") from e

    def _read(self):
        cap = self._cap
        ok, image = cap.read()
        host_time = time.time()
        self._reads.put((ok, image, host_time, cap.get(cv2.CAP_PROP_POS_MSEC),
                         cap.get(cv2.CAP_PROP_POS_FRAMES)))
