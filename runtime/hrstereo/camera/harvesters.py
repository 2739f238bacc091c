"""GenICam cameras of any vendor through a GenTL producer (``.cti``) and ``harvesters``.

Optional: ``pip install 'hrstereo[gentl]'`` installs harvesters and the genicam bindings; the
vendor's GenTL producer comes with its SDK. Trigger, exposure and gain are set through the same
SFNC node logic as the pylon backend (``genicam.py``).
"""
from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from ..errors import CameraError, CameraTimeout
from .base import Camera, Frame, TriggerConfig, check_timeout, check_trigger
from .genicam import apply_nodes, apply_trigger, check_nodes, image_size

__all__ = ["HarvestersCamera", "find_producers"]

_log = logging.getLogger(__name__)

_NO_SDK = ("the harvesters backend needs the 'gentl' extra: pip install 'hrstereo[gentl]' "
           "(harvesters and genicam)")
#: GenTL's standard variable: directories holding the installed producers (.cti).
_GENTL_PATH = "GENICAM_GENTL64_PATH"
_BAYER = ("BayerRG", "BayerGR", "BayerGB", "BayerBG")
#: Unpacked single-channel formats (harvesters hands them over as uint8 / uint16 arrays).
_GREY8 = {"Mono8"} | {b + "8" for b in _BAYER}
_GREY16 = {"Mono10", "Mono12", "Mono14", "Mono16"} | {b + n for b in _BAYER
                                                      for n in ("10", "12", "16")}


def _sdk():
    try:
        from genicam.genapi import EAccessMode
        from genicam.gentl import GenericException, TimeoutException
        from harvesters.core import Callback, Harvester
    except ImportError as e:
        raise CameraError(_NO_SDK) from e
    return Harvester, Callback, EAccessMode, GenericException, TimeoutException


def find_producers(cti=None):
    """The GenTL producer files to load: ``cti`` (a path or a list of paths), else every
    ``*.cti`` in the directories of ``$GENICAM_GENTL64_PATH``; CameraError when there is none."""
    if cti is not None:
        files = [Path(c) for c in ([cti] if isinstance(cti, (str, os.PathLike)) else cti)]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise CameraError(f"GenTL producer not found: {', '.join(missing)}")
        return files
    dirs = [Path(d) for d in os.environ.get(_GENTL_PATH, "").split(os.pathsep) if d]
    files = sorted(f for d in dirs if d.is_dir() for f in d.glob("*.cti"))
    if not files:
        raise CameraError(f"no GenTL producer: give the camera vendor's .cti file (cti=...) or "
                          f"set {_GENTL_PATH} to the directory holding it")
    return files


class _GenApiNodes:
    """:class:`~hrstereo.camera.genicam.NodeMap` over a genicam.genapi node map."""

    def __init__(self, nodemap, access_mode):
        self._nm, self._mode = nodemap, access_mode

    def _node(self, name):
        try:
            return getattr(self._nm, name)
        except Exception:  # the binding raises its own LogicalErrorException for unknown names
            return None

    def _access(self, name):
        node = self._node(name)
        return None if node is None else node.node.get_access_mode()

    def available(self, name):
        return self._access(name) in (self._mode.RO, self._mode.RW, self._mode.WO)

    def writable(self, name):
        return self._access(name) in (self._mode.RW, self._mode.WO)

    def get(self, name):
        return self._node(name).value

    def set(self, name, value):
        self._node(name).value = value

    def choices(self, name):
        node = self._node(name)
        return tuple(node.symbolics) if node is not None and hasattr(node, "symbolics") else ()

    def limits(self, name):
        node = self._node(name)
        return (node.min, node.max) if hasattr(node, "min") else None


class HarvestersCamera(Camera):
    """A GenICam camera opened by serial number or index through a GenTL producer.

    Parameters
    ----------
    serial : str, optional
        The camera's serial number (preferred over ``index``).
    index : int, optional
        Position in the producer's device list when no serial is given (default 0).
    cti : str, os.PathLike or list, optional
        GenTL producer file(s); default: those in ``$GENICAM_GENTL64_PATH``.
    nodes : dict, optional
        Extra GenICam nodes set in order on :meth:`open`.
    num_buffers : int
        Buffers announced to the producer.
    """

    def __init__(self, serial=None, index=None, *, cti=None, nodes=None, num_buffers=16):
        if serial is not None and index is not None:
            raise ValueError("give a camera serial or an index, not both")
        if index is not None and (not isinstance(index, int) or index < 0):
            raise ValueError(f"index must be an integer >= 0, got {index!r}")
        if not isinstance(num_buffers, int) or num_buffers < 1:
            raise ValueError(f"num_buffers must be an integer >= 1, got {num_buffers!r}")
        self.serial, self.index, self.cti = serial, index, cti
        self.nodes, self.num_buffers = check_nodes(nodes), num_buffers
        self.name = serial if serial is not None else f"gentl#{index or 0}"
        self._h = self._ia = self._nm = None
        self._exposure = self._gain = None
        self._stash = None
        self._incomplete = None  # counts the incomplete buffers harvesters discards

    def open(self):
        if self._ia is not None:
            return
        files = find_producers(self.cti)
        Harvester, callback, mode, error, _ = _sdk()
        h = Harvester()
        try:
            for f in files:
                h.add_file(str(f))
            h.update()
            infos = list(h.device_info_list)
            idx = self._find(infos)
            self._ia = h.create(idx)
            self._incomplete = _counter(callback)
            self._ia.add_callback(self._ia.Events.INCOMPLETE_BUFFER, self._incomplete)
        except error as e:
            h.reset()
            raise CameraError(f"cannot open GenTL camera {self.name}: {e}") from e
        except CameraError:
            h.reset()
            raise
        self._h, self.name = h, infos[idx].serial_number or self.name
        self._nm = _GenApiNodes(self._ia.remote_device.node_map, mode)
        try:
            apply_nodes(self._nm, self.name, self.nodes)
        except CameraError:
            self.close()
            raise
        _log.info("opened GenTL camera %s (%s %s)", self.name, infos[idx].vendor,
                  infos[idx].model)

    def _find(self, infos):
        found = ", ".join(f"{d.serial_number} ({d.vendor} {d.model})" for d in infos) or "none"
        if self.serial is not None:
            match = [i for i, d in enumerate(infos) if d.serial_number == self.serial]
            if not match:
                raise CameraError(f"no GenTL camera with serial {self.serial!r}; found: {found}")
            return match[0]
        if (self.index or 0) >= len(infos):
            raise CameraError(f"no GenTL camera at index {self.index or 0}; found: {found}")
        return self.index or 0

    def close(self):
        ia, h, self._ia, self._h = self._ia, self._h, None, None
        try:
            if ia is not None:
                ia.stop()
                ia.destroy()
            if h is not None:
                h.reset()
        except Exception as e:  # an unplugged camera fails to stop; nothing left to release
            _log.warning("%s: error while closing: %s", self.name, e)

    def image_size(self):
        self._opened()
        return image_size(self._nm)

    def _opened(self):
        return self._require(self._ia)

    def configure(self, trigger: TriggerConfig):
        check_trigger(trigger)
        ia = self._opened()
        if ia.is_acquiring():  # trigger and exposure nodes are locked while streaming
            ia.stop()
        self._exposure, self._gain = apply_trigger(self._nm, self.name, trigger)
        ia.num_buffers = self.num_buffers
        ia.start()

    def grab(self, timeout):
        timeout = check_timeout(timeout)
        ia = self._opened()
        _, _, _, error, timeout_error = _sdk()
        if self._stash is not None:
            frame, self._stash = self._stash, None
            return frame
        if not ia.is_acquiring():
            ia.start()
        before = self._incomplete.count
        try:
            buf = ia.fetch(timeout=timeout)
        except timeout_error:
            self._check_incomplete(before)
            raise CameraTimeout(f"{self.name}: no frame within {timeout:g} s (is the trigger "
                                f"reaching the camera?)") from None
        except error as e:
            raise CameraError(f"{self.name}: grab failed: {e}") from e
        host_time = time.time()
        with buf:  # hands the buffer back to the producer
            frame = Frame(image=self._image(buf.payload.components[0]), camera=self.name,
                          frame_id=int(buf.module.frame_id), camera_time_ns=_stamp(buf),
                          host_time=host_time, exposure_us=self._exposure, gain_db=self._gain)
        try:
            self._check_incomplete(before)
        except CameraError:
            self._stash = frame  # the good frame after the bad one comes with the next grab
            raise
        return frame

    def _check_incomplete(self, before):
        # harvesters drops incomplete buffers itself and only logs them; surface them as errors
        lost = self._incomplete.count - before
        if lost:
            raise CameraError(f"{self.name}: {lost} incomplete frame(s) discarded by the GenTL "
                              f"producer (lost packets or a USB transfer error)")

    def _image(self, comp):
        fmt = comp.data_format
        h, w = comp.height, comp.width
        if fmt in _GREY8:
            return comp.data.reshape(h, w).copy()
        if fmt in _GREY16:
            return comp.data.reshape(h, w).astype(np.uint16, copy=True)
        if fmt in ("RGB8", "BGR8"):
            img = comp.data.reshape(h, w, 3)
            # copy: the buffer goes back to the driver when the `with buf:` block ends
            return img[:, :, ::-1].copy() if fmt == "RGB8" else img.copy()
        raise CameraError(f"{self.name}: pixel format {fmt} is not supported; use an unpacked "
                          f"Mono or Bayer format, RGB8 or BGR8")

    def software_trigger(self):
        self._opened()
        try:
            self._ia.remote_device.node_map.TriggerSoftware.execute()
        except Exception as e:  # the binding's own exception types
            raise CameraError(f"{self.name}: software trigger failed (is TriggerSource "
                              f"'Software'?): {e}") from e


def _counter(callback_base):
    """A harvesters Callback (it must subclass theirs) that counts its calls."""
    class Counter(callback_base):
        count = 0

        def emit(self, context=None):
            self.count += 1
    return Counter()


def _stamp(buf):
    """The buffer's camera timestamp in ns, or None where the producer has none."""
    try:
        ticks, hz = buf.timestamp, buf.timestamp_frequency
    except Exception:
        return None
    return None if not ticks else ticks * 1_000_000_000 // hz
