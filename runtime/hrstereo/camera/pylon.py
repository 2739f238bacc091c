"""Basler cameras through pypylon (the pylon SDK): USB3, GigE and the pylon camera emulator.

The emulator (``PYLON_CAMEMU=N`` in the environment when cameras are enumerated) is a real SDK
path: it enumerates, triggers and fails grabs like a camera, which is what the tests run against.
"""
from __future__ import annotations

import functools
import logging
import time
import warnings

import numpy as np

from ..errors import CameraError, CameraTimeout
from .base import Camera, Frame, TriggerConfig, check_timeout, check_trigger
from .genicam import apply_nodes, apply_trigger, check_nodes, image_size

__all__ = ["PylonCamera", "list_pylon_cameras"]

_log = logging.getLogger(__name__)

# GigE Vision 1.x block IDs are 16 bit and skip 0, so they wrap every 65535 frames (under two
# hours at 10 Hz); pairing by frame counter needs them unwrapped.
_GEV1_BLOCK_PERIOD = 0xFFFF
_NO_BLOCK_ID = 0xFFFFFFFFFFFFFFFF
_NO_SDK = "pypylon is not installed; install the hardware extra: pip install 'hrstereo[hw]'"


@functools.cache  # also keeps catch_warnings (not thread-safe) off the grab threads
def _pylon():
    try:
        with warnings.catch_warnings():
            # pypylon's SWIG types warn while its C module loads; under -W error (pytest's
            # filterwarnings) that warning would be raised inside the module init and crash it.
            warnings.filterwarnings("ignore", "builtin type .* has no __module__",
                                    DeprecationWarning)
            from pypylon import genicam, pylon
    except ImportError as e:
        raise CameraError(_NO_SDK) from e
    return pylon, genicam


def list_pylon_cameras():
    """``[(serial, model, device_class), ...]`` of the pylon cameras the host sees now."""
    pylon, _ = _pylon()
    return [(d.GetSerialNumber(), d.GetModelName(), d.GetDeviceClass())
            for d in pylon.TlFactory.GetInstance().EnumerateDevices()]


class _PylonNodes:
    """:class:`~hrstereo.camera.genicam.NodeMap` over a pypylon node map."""

    def __init__(self, nodemap, genicam):
        self._nm, self._g = nodemap, genicam

    def _node(self, name):
        return self._nm.GetNode(name)

    def available(self, name):
        node = self._node(name)
        return node is not None and self._g.IsAvailable(node)

    def writable(self, name):
        return self.available(name) and self._g.IsWritable(self._node(name))

    def get(self, name):
        return self._node(name).Value

    def set(self, name, value):
        self._node(name).Value = value

    def choices(self, name):
        return tuple(self._node(name).GetSymbolics()) if self.available(name) else ()

    def limits(self, name):
        node = self._node(name)
        return (node.Min, node.Max) if hasattr(node, "Min") else None


class PylonCamera(Camera):
    """A Basler camera opened by serial number or enumeration index.

    Parameters
    ----------
    serial : str, optional
        The camera's serial number (printed on its label, ``pylon Viewer`` shows it). Preferred:
        enumeration order changes with USB ports and boot order.
    index : int, optional
        Position in pylon's enumeration when no serial is given (default 0).
    nodes : dict, optional
        Extra GenICam nodes set in order on :meth:`open`, e.g. ``{"Width": 2048, "PixelFormat":
        "Mono8"}`` or an emulator's ``ImageFilename``.
    feature_file : str or os.PathLike, optional
        A pylon feature file (``.pfs``, saved from pylon Viewer) loaded on :meth:`open` before
        ``nodes``.
    max_buffers : int
        Grab buffers queued in the SDK, so a slow consumer does not lose frames at once.
    """

    def __init__(self, serial=None, index=None, *, nodes=None, feature_file=None,
                 max_buffers=16):
        if serial is not None and index is not None:
            raise ValueError("give a camera serial or an index, not both")
        if serial is not None and (not isinstance(serial, str) or not serial):
            raise TypeError(f"serial must be a non-empty string, got {serial!r}")
        if index is not None and (not isinstance(index, int) or index < 0):
            raise ValueError(f"index must be an integer >= 0, got {index!r}")
        if not isinstance(max_buffers, int) or max_buffers < 1:
            raise ValueError(f"max_buffers must be an integer >= 1, got {max_buffers!r}")
        self.serial, self.index = serial, index
        self.nodes = check_nodes(nodes)
        self.feature_file = feature_file
        self.max_buffers = max_buffers
        self.name = serial if serial is not None else f"pylon#{index or 0}"
        self._cam = self._nm = None
        self._exposure = self._gain = None
        self._tick_hz = None
        self._chunks = False
        self._last_block = None
        self._gige = False
        self._block_wraps = 0

    # -- open / close ----------------------------------------------------------------------
    def _find(self, pylon):
        tl = pylon.TlFactory.GetInstance()
        devices = tl.EnumerateDevices()
        found = ", ".join(f"{d.GetSerialNumber()} ({d.GetModelName()})" for d in devices) \
            or "none (check power, cable, udev rules for USB, the network for GigE; the " \
               "emulator needs PYLON_CAMEMU=N)"
        if self.serial is not None:
            match = [d for d in devices if d.GetSerialNumber() == self.serial]
            if not match:
                raise CameraError(f"no pylon camera with serial {self.serial!r}; found: {found}")
            return tl, match[0]
        idx = self.index or 0
        if idx >= len(devices):
            raise CameraError(f"no pylon camera at index {idx}; found: {found}")
        return tl, devices[idx]

    def open(self):
        if self._cam is not None:
            return
        pylon, genicam = _pylon()
        tl, info = self._find(pylon)
        try:
            cam = pylon.InstantCamera(tl.CreateDevice(info))
            cam.Open()
        except genicam.GenericException as e:
            raise CameraError(f"cannot open pylon camera {info.GetSerialNumber()} "
                              f"({info.GetModelName()}), in use by another program? {e}") from e
        self._cam, self.name = cam, info.GetSerialNumber()
        self._gige = info.GetDeviceClass() == "BaslerGigE"
        self._nm = _PylonNodes(cam.GetNodeMap(), genicam)
        try:
            self._setup(pylon, genicam)
        except CameraError:
            self.close()
            raise
        _log.info("opened pylon camera %s (%s, %s)", self.name, info.GetModelName(),
                  info.GetDeviceClass())

    def _setup(self, pylon, genicam):
        if self.feature_file is not None:
            try:
                pylon.FeaturePersistence.Load(str(self.feature_file), self._cam.GetNodeMap(), True)
            except genicam.GenericException as e:
                raise CameraError(f"{self.name}: cannot load feature file {self.feature_file}: "
                                  f"{e}") from e
        apply_nodes(self._nm, self.name, self.nodes)
        # GigE stamps are ticks of this clock; USB3 stamps are already ns.
        if self._nm.available("GevTimestampTickFrequency"):
            self._tick_hz = int(self._nm.get("GevTimestampTickFrequency"))
        self._chunks = self._enable_chunks()

    def close(self):
        cam, self._cam = self._cam, None
        if cam is None:
            return
        try:
            if cam.IsGrabbing():
                cam.StopGrabbing()
            cam.Close()
        except Exception as e:  # an unplugged camera fails to close; nothing left to release
            _log.warning("%s: error while closing: %s", self.name, e)

    @property
    def sdk(self):
        """The open ``pypylon.pylon.InstantCamera``, for features this class does not wrap."""
        return self._opened()

    def image_size(self):
        self._opened()
        return image_size(self._nm)

    def _opened(self):
        return self._require(self._cam)

    # -- configure / grab ------------------------------------------------------------------
    def configure(self, trigger: TriggerConfig):
        check_trigger(trigger)
        cam = self._opened()
        if cam.IsGrabbing():  # most cameras lock trigger and exposure nodes while grabbing
            cam.StopGrabbing()
        self._exposure, self._gain = apply_trigger(self._nm, self.name, trigger)
        self._start()

    def _start(self):
        pylon, genicam = _pylon()
        cam = self._opened()
        cam.MaxNumBuffer.Value = max(self.max_buffers, cam.MaxNumBuffer.Min)
        self._last_block, self._block_wraps = None, 0
        try:  # OneByOne: frames are handed out in order and none is overwritten unseen
            cam.StartGrabbing(pylon.GrabStrategy_OneByOne)
        except genicam.GenericException as e:
            raise CameraError(f"{self.name}: cannot start grabbing: {e}") from e

    def grab(self, timeout):
        timeout = check_timeout(timeout)
        pylon, genicam = _pylon()
        cam = self._opened()
        if not cam.IsGrabbing():
            self._start()
        try:
            res = cam.RetrieveResult(max(1, round(timeout * 1000)), pylon.TimeoutHandling_Return)
        except genicam.GenericException as e:
            removed = cam.IsCameraDeviceRemoved()
            raise CameraError(f"{self.name}: {'camera removed: ' if removed else ''}grab "
                              f"failed: {e}") from e
        host_time = time.time()
        if res is None or not res.IsValid():
            if cam.IsCameraDeviceRemoved():
                raise CameraError(f"{self.name}: camera removed (unplugged or powered off)")
            raise CameraTimeout(f"{self.name}: no frame within {timeout:g} s (is the trigger "
                                f"reaching the camera?)")
        try:
            return self._frame(res, host_time)
        finally:
            res.Release()

    def _frame(self, res, host_time):
        if not res.GrabSucceeded():
            raise CameraError(f"{self.name}: frame {res.GetBlockID()} failed: "
                              f"{res.GetErrorDescription()} (error 0x{res.GetErrorCode():x})")
        # GetArray already copies the buffer out (GetArrayZeroCopy is the view), so only a
        # padded row layout needs another copy here
        image = np.ascontiguousarray(res.GetArray())
        if res.GetPixelType() == _rgb8_type():
            image = np.ascontiguousarray(image[:, :, ::-1])  # RGB -> BGR like OpenCV
        if image.ndim == 3 and image.shape[2] != 3:
            raise CameraError(f"{self.name}: pixel format with {image.shape[2]} channels is "
                              f"not supported; use Mono8/Mono12/Mono16, BGR8 or RGB8")
        return Frame(image=image, camera=self.name, frame_id=self._unwrap(res.GetBlockID()),
                     camera_time_ns=self._stamp(res), host_time=host_time,
                     exposure_us=self._chunk(res, "ChunkExposureTime") or self._exposure,
                     gain_db=self._gain)

    def _unwrap(self, block):
        if block == _NO_BLOCK_ID:
            return None
        if not self._gige:  # USB3 Vision and GEV 2 extended IDs are 64 bit
            return block
        last, self._last_block = self._last_block, block
        if last is not None and last <= _GEV1_BLOCK_PERIOD and last - block > 0x8000:
            self._block_wraps += 1
        return block + self._block_wraps * _GEV1_BLOCK_PERIOD

    def _enable_chunks(self):
        """Ask for the frame's timestamp and exposure as chunk data, where the camera has it."""
        nm = self._nm
        if not nm.writable("ChunkModeActive"):
            return False
        try:
            nm.set("ChunkModeActive", True)
            wanted = [c for c in ("Timestamp", "ExposureTime") if c in nm.choices("ChunkSelector")]
            for chunk in wanted:
                nm.set("ChunkSelector", chunk)
                nm.set("ChunkEnable", True)
        except Exception as e:  # the SDK's exception types; buffer timestamps still work
            _log.info("%s: no chunk data (%s); using buffer timestamps", self.name, e)
            wanted = []
        if not wanted:  # e.g. the emulator: chunk mode without chunks would fail to grab
            try:
                nm.set("ChunkModeActive", False)
            except Exception as e:
                raise CameraError(f"{self.name}: cannot switch chunk mode off: {e}") from e
        return bool(wanted)

    def _chunk(self, res, name):
        try:
            return getattr(res, name).Value if self._chunks else None
        except Exception:  # this frame carries no such chunk
            return None

    def _stamp(self, res):
        ticks = self._chunk(res, "ChunkTimestamp") or res.GetTimeStamp()
        if ticks == 0:  # cameras without timestamps (the emulator among them) report 0
            return None
        return ticks if self._tick_hz is None else ticks * 1_000_000_000 // self._tick_hz

    def software_trigger(self):
        pylon, genicam = _pylon()
        cam = self._opened()
        if not cam.IsGrabbing():
            self._start()
        try:
            # The camera ignores a trigger while it is still exposing or reading out.
            if not cam.WaitForFrameTriggerReady(1000, pylon.TimeoutHandling_Return):
                raise CameraError(f"{self.name}: camera not ready for a software trigger "
                                  f"within 1 s (is TriggerSource 'Software'?)")
            cam.ExecuteSoftwareTrigger()
        except genicam.GenericException as e:
            raise CameraError(f"{self.name}: software trigger failed: {e}") from e


def _rgb8_type():
    pylon, _ = _pylon()
    return pylon.PixelType_RGB8packed
