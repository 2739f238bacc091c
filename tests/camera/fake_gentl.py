"""A fake of the parts of ``harvesters`` and ``genicam`` that HarvestersCamera uses, so its real
open, configure and grab code runs without a GenTL producer (none ships on PyPI).

It follows the harvesters 1.4 API: ``Harvester.add_file/update/device_info_list/create/reset``,
an image acquirer with ``remote_device.node_map`` (nodes with ``.value``, ``.node.
get_access_mode()``, ``.symbolics``, ``.min``/``.max``), ``Events.INCOMPLETE_BUFFER`` callbacks,
``start/stop/is_acquiring/destroy/num_buffers`` and ``fetch(timeout=)`` giving a buffer (a
context manager) with ``payload.components[0]`` (``data``, ``width``, ``height``,
``data_format``), ``module.frame_id``, ``timestamp`` and ``timestamp_frequency``.
"""
import sys
import types
from dataclasses import dataclass, field

import numpy as np


class EAccessMode:
    NI, NA, WO, RO, RW = range(5)


class GenericException(Exception):
    pass


class TimeoutException(GenericException):
    pass


class Callback:
    def emit(self, context=None):
        raise NotImplementedError


class _Access:
    def __init__(self, node):
        self._n = node

    def get_access_mode(self):
        return self._n.access


class Node:
    """A GenApi node: ``value`` (checked against ``symbolics`` or ``min``/``max``)."""

    def __init__(self, value, access=EAccessMode.RW, symbolics=None, limits=None, on_set=None):
        self._value, self.access = value, access
        self.node = _Access(self)
        self._on_set = on_set
        if symbolics is not None:
            self.symbolics = tuple(symbolics)
        if limits is not None:
            self.min, self.max = limits

    @property
    def value(self):
        return self._value

    @value.setter
    def value(self, v):
        if self.access not in (EAccessMode.RW, EAccessMode.WO):
            raise GenericException("node is not writable")
        if hasattr(self, "symbolics") and v not in self.symbolics:
            raise GenericException(f"{v!r} is not an entry")
        if hasattr(self, "min") and not self.min <= v <= self.max:
            raise GenericException(f"{v} out of range")
        self._value = round(v, 1) if isinstance(v, float) else v  # the camera's increment
        if self._on_set is not None:
            self._on_set(v)


class _Command:
    def __init__(self, fn):
        self.node = _Access(self)
        self.access = EAccessMode.WO
        self._fn = fn

    def execute(self):
        self._fn()


class NodeMap:
    def __init__(self, nodes):
        self.__dict__.update(nodes)

    def __getattr__(self, name):  # unknown nodes: the binding raises its own error
        raise GenericException(f"no node {name}")


@dataclass
class DeviceInfo:
    serial_number: str
    vendor: str = "FakeVendor"
    model: str = "FakeCam"


@dataclass
class FakeDevice:
    """One camera: its info, and the image its sensor sees (uint8 or uint16, (H, W[, 3]))."""

    info: DeviceInfo
    image: np.ndarray
    tick_hz: int = 125_000_000
    queued: list = field(default_factory=list)  # (complete, frame_id, ticks)
    frames: int = 0
    opened: bool = False


class _Buffer:
    def __init__(self, comp, frame_id, ticks, hz, device):
        self.payload = types.SimpleNamespace(components=[comp])
        self.module = types.SimpleNamespace(frame_id=frame_id)
        self.timestamp, self.timestamp_frequency = ticks, hz
        self._device = device
        self.queued_back = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.queued_back = True


class ImageAcquirer:
    class Events:
        INCOMPLETE_BUFFER = "incomplete"

    def __init__(self, device):
        self.device = device
        device.opened = True
        self._callbacks = {}
        self._acquiring = False
        self.num_buffers = 0
        self.destroyed = False
        img = device.image
        fmt = {np.dtype(np.uint8): "Mono8", np.dtype(np.uint16): "Mono12"}[img.dtype] \
            if img.ndim == 2 else "RGB8"
        self.remote_device = types.SimpleNamespace(node_map=NodeMap({
            "Width": Node(img.shape[1], limits=(16, 8192)),
            "Height": Node(img.shape[0], limits=(16, 8192)),
            "PixelFormat": Node(fmt, symbolics=("Mono8", "Mono12", "RGB8", "BGR8", "Mono10p")),
            "TriggerSelector": Node("FrameStart", symbolics=("FrameStart", "FrameBurstStart")),
            "TriggerMode": Node("Off", symbolics=("Off", "On")),
            "TriggerSource": Node("Line1", symbolics=("Line1", "Software")),
            "TriggerActivation": Node("RisingEdge", symbolics=("RisingEdge", "FallingEdge")),
            "AcquisitionMode": Node("Continuous", symbolics=("Continuous", "SingleFrame")),
            "ExposureAuto": Node("Continuous", symbolics=("Off", "Continuous")),
            "ExposureTime": Node(10000.0, limits=(20.0, 1e6)),
            "GainAuto": Node("Off", symbolics=("Off", "Continuous")),
            "Gain": Node(0.0, limits=(0.0, 24.0)),
            "TriggerSoftware": _Command(self._software_trigger),
        }))

    def _software_trigger(self):
        nm = self.remote_device.node_map
        if nm.TriggerMode.value == "On" and nm.TriggerSource.value == "Software":
            self.device.queued.append(True)

    def add_callback(self, event, callback):
        self._callbacks[event] = callback

    def start(self):
        self._acquiring = True

    def stop(self):
        self._acquiring = False

    def is_acquiring(self):
        return self._acquiring

    def destroy(self):
        self.destroyed = True
        self.device.opened = False

    def fetch(self, timeout=None):
        dev = self.device
        while dev.queued:
            complete = dev.queued.pop(0)
            dev.frames += 1
            if not complete:  # harvesters discards it and calls the callback
                cb = self._callbacks.get(self.Events.INCOMPLETE_BUFFER)
                if cb is not None:
                    cb.emit()
                continue
            nm = self.remote_device.node_map
            img = dev.image
            fmt = nm.PixelFormat.value
            data = img[..., ::-1] if fmt == "RGB8" and img.ndim == 3 else img  # sensor is BGR
            comp = types.SimpleNamespace(data=np.ascontiguousarray(data).ravel(),
                                         width=nm.Width.value, height=nm.Height.value,
                                         data_format=fmt)
            return _Buffer(comp, dev.frames, dev.frames * dev.tick_hz // 10, dev.tick_hz, dev)
        raise TimeoutException(f"no buffer within {timeout} s")


class Harvester:
    #: the cameras every new Harvester finds, set by the test
    devices: list = []

    def __init__(self):
        self.files, self.device_info_list = [], []
        self.reset_called = False

    def add_file(self, path):
        self.files.append(path)

    def update(self):
        self.device_info_list = [d.info for d in self.devices] if self.files else []

    def create(self, index):
        return ImageAcquirer(self.devices[index])

    def reset(self):
        self.reset_called = True


def install(monkeypatch, devices):
    """Put the fake modules in ``sys.modules`` with ``devices`` (FakeDevice) on the bus."""
    Harvester.devices = list(devices)
    genicam = types.ModuleType("genicam")
    genapi = types.ModuleType("genicam.genapi")
    genapi.EAccessMode = EAccessMode
    gentl = types.ModuleType("genicam.gentl")
    gentl.GenericException, gentl.TimeoutException = GenericException, TimeoutException
    harvesters = types.ModuleType("harvesters")
    core = types.ModuleType("harvesters.core")
    core.Harvester, core.Callback = Harvester, Callback
    for name, mod in (("genicam", genicam), ("genicam.genapi", genapi), ("genicam.gentl", gentl),
                      ("harvesters", harvesters), ("harvesters.core", core)):
        monkeypatch.setitem(sys.modules, name, mod)
