"""GenICam (SFNC) trigger, exposure and gain configuration, shared by the pylon and GenTL backends.

Both SDKs expose a camera's features as a node map of named nodes; a backend wraps its own in a
:class:`NodeMap` so the feature logic (which node names to try, in what order to set them, what to
do when a camera model lacks one) lives once, here, and is testable without an SDK.
"""
from __future__ import annotations

import logging
from typing import Protocol

from ..errors import CameraError
from .base import TriggerConfig

__all__ = ["NodeMap", "apply_trigger", "apply_nodes", "EXPOSURE_NODES", "GAIN_NODES"]

_log = logging.getLogger(__name__)

#: Exposure time in microseconds: SFNC 2 name first, then the older Basler GigE one.
EXPOSURE_NODES = ("ExposureTime", "ExposureTimeAbs")
#: Gain in dB: SFNC name first, then the older Basler GigE one. GainRaw is in device units.
GAIN_NODES = ("Gain", "GainAbs")
#: Trigger selectors that would hold frames back if left On while FrameStart gates each frame.
_OTHER_SELECTORS = ("AcquisitionStart", "FrameBurstStart")


class NodeMap(Protocol):
    """The few node-map operations the configuration needs, over any GenICam SDK."""

    def available(self, name: str) -> bool: ...      # exists and is implemented and available
    def writable(self, name: str) -> bool: ...
    def get(self, name: str): ...
    def set(self, name: str, value) -> None: ...     # raises the SDK's exception on refusal
    def choices(self, name: str) -> tuple: ...       # an enumeration's available entries
    def limits(self, name: str) -> tuple | None: ... # (min, max) of a number node


def _set(nm, camera, name, value):
    if not nm.writable(name):
        raise CameraError(f"{camera}: node {name} is not writable (camera grabbing, or locked "
                          f"by another setting)")
    try:
        nm.set(name, value)
    except Exception as e:  # every SDK has its own exception types; keep its text
        raise CameraError(f"{camera}: cannot set {name} = {value!r}: {e}") from e


def _set_enum(nm, camera, name, value):
    choices = nm.choices(name)
    if value not in choices:
        raise CameraError(f"{camera}: {name} {value!r} is not supported by this camera; "
                          f"it offers {', '.join(choices)}")
    _set(nm, camera, name, value)


def _set_number(nm, camera, name, value, what):
    lim = nm.limits(name)
    if lim is not None and not lim[0] <= value <= lim[1]:
        raise CameraError(f"{camera}: {what} {value:g} is outside the camera's range "
                          f"{lim[0]:g} .. {lim[1]:g} ({name})")
    _set(nm, camera, name, value)
    return float(nm.get(name))  # the camera rounds to its increment: report what it took


def _first(nm, names):
    return next((n for n in names if nm.available(n)), None)


def _trigger(nm, camera, trig):
    if not nm.available("TriggerSelector"):
        raise CameraError(f"{camera}: camera has no TriggerSelector node; it cannot be "
                          f"triggered through GenICam")
    for sel in _OTHER_SELECTORS:
        if sel in nm.choices("TriggerSelector"):
            _set(nm, camera, "TriggerSelector", sel)
            if nm.writable("TriggerMode"):
                _set(nm, camera, "TriggerMode", "Off")
    _set_enum(nm, camera, "TriggerSelector", "FrameStart")
    if trig.mode == "On":
        _set_enum(nm, camera, "TriggerSource", trig.source)
        # Software triggers have no edge; some cameras lock TriggerActivation for them.
        if trig.source != "Software" or nm.writable("TriggerActivation"):
            _set_enum(nm, camera, "TriggerActivation", trig.activation)
    _set_enum(nm, camera, "TriggerMode", trig.mode)


def _auto_off(nm, camera, name):
    # A running auto function would overwrite the value we are about to set.
    if nm.writable(name) and "Off" in nm.choices(name):
        _set(nm, camera, name, "Off")


def _exposure(nm, camera, us):
    name = _first(nm, EXPOSURE_NODES)
    if name is None:
        raise CameraError(f"{camera}: camera has none of {', '.join(EXPOSURE_NODES)}; set its "
                          f"exposure through `nodes` in the camera's own units instead")
    _auto_off(nm, camera, "ExposureAuto")
    return _set_number(nm, camera, name, float(us), "exposure_us")


def _gain(nm, camera, db):
    name = _first(nm, GAIN_NODES)
    if name is None:
        raw = " (it has only GainRaw, in device units: set it through `nodes`)" \
            if nm.available("GainRaw") else ""
        raise CameraError(f"{camera}: camera has no gain in dB ({', '.join(GAIN_NODES)}){raw}; "
                          f"leave gain_db unset")
    _auto_off(nm, camera, "GainAuto")
    if nm.available("GainSelector") and "All" in nm.choices("GainSelector"):
        _set(nm, camera, "GainSelector", "All")
    return _set_number(nm, camera, name, float(db), "gain_db")


def apply_trigger(nm: NodeMap, camera: str, trigger: TriggerConfig):
    """Configure FrameStart triggering, exposure and gain on a GenICam node map.

    Parameters
    ----------
    nm : NodeMap
        The camera's remote-device node map; the camera must not be grabbing.
    camera : str
        Name for error messages.
    trigger : TriggerConfig
        What to apply; ``exposure_us``/``gain_db`` None leave the camera's values alone.

    Returns
    -------
    (exposure_us, gain_db) : tuple of float or None
        The values the camera reports after setting (it rounds to its increment), read back from
        the camera where they were left alone, None where it has no such node.

    Raises
    ------
    CameraError
        A node is missing, not writable, lacks the requested entry or the value is out of range;
        the message names the node and what the camera offers.
    """
    _trigger(nm, camera, trigger)
    if nm.writable("AcquisitionMode") and "Continuous" in nm.choices("AcquisitionMode"):
        _set(nm, camera, "AcquisitionMode", "Continuous")
    if trigger.exposure_us is not None:
        exposure = _exposure(nm, camera, trigger.exposure_us)
    else:
        exposure = _read(nm, EXPOSURE_NODES)
    gain = _gain(nm, camera, trigger.gain_db) if trigger.gain_db is not None \
        else _read(nm, GAIN_NODES)
    _log.info("%s: trigger %s source %s %s, exposure %s us, gain %s dB", camera, trigger.mode,
              trigger.source, trigger.activation, exposure, gain)
    return exposure, gain


def _read(nm, names):
    name = _first(nm, names)
    try:
        return None if name is None else float(nm.get(name))
    except Exception:  # write-only or momentarily unreadable: the value is unknown, not an error
        return None


def apply_nodes(nm: NodeMap, camera: str, nodes: dict) -> None:
    """Set arbitrary nodes, in the dict's order (e.g. Width before OffsetX, an emulator's
    ImageFilename); CameraError naming the node on the first one the camera refuses."""
    for name, value in nodes.items():
        if not nm.available(name):
            raise CameraError(f"{camera}: camera has no node {name!r} (from `nodes`)")
        _set(nm, camera, name, value)


def image_size(nm: NodeMap):
    """(Width, Height) the camera will deliver, from its nodes; None where it has none."""
    if not (nm.available("Width") and nm.available("Height")):
        return None
    return int(nm.get("Width")), int(nm.get("Height"))


def check_nodes(nodes):
    """``nodes`` as a dict of GenICam node names and values (None: none); ValueError otherwise."""
    if nodes is None:
        return {}
    if not isinstance(nodes, dict):
        raise ValueError(f"nodes must be a table of GenICam node names and values, got "
                         f"{type(nodes).__name__} {str(nodes)[:40]!r}")
    return dict(nodes)
