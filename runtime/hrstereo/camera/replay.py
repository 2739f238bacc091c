"""Folder replay: a recorded survey played back as a camera, for offline use and tests.

Two instances over the same folder, ``side="left"`` and ``side="right"``, replay the two halves of
the same pairs with the same ``frame_id`` (the pair's index), so the service and its pairing run
unchanged on recorded data.
"""
from __future__ import annotations

import json
import logging
import re
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from ..errors import CameraError, CameraTimeout
from ..io.images import _imread
from .base import Camera, Frame, TriggerConfig, check_timeout, check_trigger

__all__ = ["ReplayCamera", "LAYOUTS", "find_pairs"]

_log = logging.getLogger(__name__)

#: Folder layouts tried in order, as glob patterns for (left, right) relative to the folder.
LAYOUTS = {
    "subfolders": ("left/*", "right/*"),
    "suffix": ("*_left.*", "*_right.*"),
    # Middlebury scenes and hrstereo's own raw pairs (raw/<name>/im0.png, im1.png, meta.json)
    "scenes": ("*/im0.*", "*/im1.*"),
}
_IMAGE_EXTS = {".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".ppm", ".pgm"}
_SIDES = ("left", "right")


def _regex(pattern):
    """A glob (``*``, ``?``, no ``/`` crossing) as a regex whose groups are the wildcards."""
    parts = re.split(r"([*?])", pattern)
    return re.compile("".join("([^/]*)" if p == "*" else "([^/])" if p == "?" else re.escape(p)
                              for p in parts) + r"\Z")


def _natural(key):
    # frame_9 before frame_10 when the names are not zero-padded
    return [[int(t) if t.isdigit() else t for t in re.split(r"(\d+)", part)] for part in key]


def _side_files(root, pattern):
    rx = _regex(pattern)
    out = {}
    for path in root.glob(pattern):
        m = rx.match(path.relative_to(root).as_posix())
        if m and path.is_file() and path.suffix.lower() in _IMAGE_EXTS:
            key = m.groups()
            if pattern.endswith(".*"):  # left.png and right.tiff of one pair still match
                key = key[:-1]
            out[key] = path
    return out


def find_pairs(root, pattern=None):
    """The stereo pairs in a folder, in natural name order.

    Parameters
    ----------
    root : str or os.PathLike
        The folder.
    pattern : str, optional
        A glob relative to ``root`` with ``{side}`` standing for ``left``/``right``, e.g.
        ``"cam_{side}/*.tiff"``. Without it the :data:`LAYOUTS` are tried in order.

    Returns
    -------
    list of (left_path, right_path)
        Files present on one side only are left out, with a warning.

    Raises
    ------
    CameraError
        If the folder is missing or holds no pair.
    """
    root = Path(root)
    if not root.is_dir():
        raise CameraError(f"replay folder {root} does not exist")
    layouts = [tuple(pattern.format(side=s) for s in _SIDES)] if pattern is not None \
        else list(LAYOUTS.values())
    for globs in layouts:
        left, right = (_side_files(root, g) for g in globs)
        common = sorted(left.keys() & right.keys(), key=_natural)
        if common:
            for side, files in zip(_SIDES, (left, right)):
                if len(files) > len(common):
                    _log.warning("replay %s: %d %s images have no partner and are skipped",
                                 root, len(files) - len(common), side)
            return [(left[k], right[k]) for k in common]
    expected = f"'{pattern}'" if pattern is not None else \
        "left/ and right/ subfolders, *_left/*_right files, or <pair>/im0, im1 folders"
    raise CameraError(f"no stereo pairs in {root}: expected {expected}")


class ReplayCamera(Camera):
    """One side of the stereo pairs recorded in a folder.

    Parameters
    ----------
    path : str or os.PathLike
        The folder (see :func:`find_pairs` for the layouts).
    side : {"left", "right"}
    pattern : str, optional
        Glob with ``{side}``, see :func:`find_pairs`.
    loop : bool
        Start again after the last pair (frame ids keep counting up).
    rate_hz : float, optional
        Free run (``TriggerConfig(mode="Off")``) at this rate; None serves frames as fast as
        they are grabbed.

    Notes
    -----
    With ``TriggerConfig(mode="On", source="Software")`` each :meth:`software_trigger` releases one
    frame, like a triggered camera. ``frame_id`` is the pair's index; ``camera_time_ns``,
    exposure and gain come from a pair folder's ``meta.json`` where hrstereo recorded one. After
    the last pair :meth:`grab` waits its timeout and raises CameraTimeout, like a camera that gets
    no more triggers.
    """

    def __init__(self, path, side="left", *, pattern=None, loop=False, rate_hz=None):
        if side not in _SIDES:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        if pattern is not None and (not isinstance(pattern, str) or "{side}" not in pattern):
            raise ValueError(f"pattern must be a glob containing '{{side}}', got {pattern!r}")
        if rate_hz is not None and not (isinstance(rate_hz, (int, float)) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.path, self.side, self.pattern = Path(path), side, pattern
        self.loop, self.rate_hz = bool(loop), rate_hz
        self.name = f"replay:{self.path.name}/{side}"
        self._files = None
        self._next = 0
        self._trigger = TriggerConfig(mode="Off")
        self._triggers = 0
        self._cond = threading.Condition()
        self._due = 0.0

    def __len__(self):
        return len(self._files or ())

    def open(self):
        if self._files is None:
            pairs = find_pairs(self.path, self.pattern)
            self._files = [p[_SIDES.index(self.side)] for p in pairs]
            _log.info("%s: %d frames", self.name, len(self._files))

    def close(self):
        self._files = None
        self._next = 0

    def configure(self, trigger: TriggerConfig):
        check_trigger(trigger)
        if trigger.mode == "On" and trigger.source != "Software":
            raise CameraError(f"{self.name}: a replay has no trigger line {trigger.source}; use "
                              f"source 'Software' or mode 'Off'")
        if trigger.exposure_us is not None or trigger.gain_db is not None:
            _log.info("%s: exposure and gain do not apply to recorded frames", self.name)
        with self._cond:
            self._trigger, self._triggers = trigger, 0

    def software_trigger(self):
        if self._trigger.mode != "On":
            raise CameraError(f"{self.name}: software trigger needs TriggerConfig(mode='On', "
                              f"source='Software')")
        with self._cond:
            self._triggers += 1
            self._cond.notify()

    def grab(self, timeout):
        timeout = check_timeout(timeout)
        files = self._opened()
        deadline = time.monotonic() + timeout
        if self._next >= len(files) and not self.loop:
            time.sleep(timeout)
            raise CameraTimeout(f"{self.name}: replay finished, all {len(files)} frames served")
        if self._trigger.mode == "On":
            with self._cond:
                if not self._cond.wait_for(lambda: self._triggers > 0, timeout):
                    raise CameraTimeout(f"{self.name}: no software trigger within {timeout:g} s")
                self._triggers -= 1
        elif self.rate_hz is not None:
            wait = self._due - time.monotonic()
            if wait > deadline - time.monotonic():
                time.sleep(max(0.0, deadline - time.monotonic()))
                raise CameraTimeout(f"{self.name}: next frame due after the {timeout:g} s timeout")
            time.sleep(max(0.0, wait))
            # the next frame one period after this one; a late grab does not make a burst
            self._due = max(self._due, time.monotonic()) + 1.0 / self.rate_hz
        index, self._next = self._next, self._next + 1
        return self._read(files[index % len(files)], index)

    def _opened(self):
        return self._require(self._files)

    def _read(self, path, index):
        try:
            image = _imread(path, cv2.IMREAD_UNCHANGED)
        except ValueError as e:
            raise CameraError(f"{self.name}: frame {index}: {e}") from e
        if image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.dtype not in (np.uint8, np.uint16) or (image.ndim == 3
                                                        and image.dtype != np.uint8):
            raise CameraError(f"{self.name}: frame {index}: {path} is {image.dtype} with shape "
                              f"{image.shape}; replay serves uint8/uint16 grey or uint8 colour")
        meta = _recorded(path, self.side)
        return Frame(image=image, camera=self.name, frame_id=index,
                     camera_time_ns=meta.get("camera_time_ns"), host_time=time.time(),
                     exposure_us=meta.get("exposure_us"), gain_db=meta.get("gain_db"))


def _recorded(path, side):
    """What hrstereo's raw store recorded about this frame (``meta.json`` beside it), or {}."""
    meta = path.parent / "meta.json"
    if not meta.is_file():
        return {}
    try:
        frame = json.loads(meta.read_text()).get(side)
    except (OSError, ValueError) as e:
        _log.warning("replay: ignoring unreadable %s: %s", meta, e)
        return {}
    return frame if isinstance(frame, dict) else {}
