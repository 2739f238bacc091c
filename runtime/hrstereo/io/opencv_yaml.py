"""OpenCV YAML stereo calibration for raw (unrectified) pairs, and the cached rectification maps.

Two layouts are read, both as written by ``cv2.FileStorage``:

- ``K1, D1, K2, D2, R, T`` (``cv2.stereoCalibrate``): the rectification is computed here with
  :func:`cv2.stereoRectify` (zero-disparity principal points, ``alpha=0``);
- ``K1, D1, K2, D2, R1, R2, P1, P2`` (``cv2.stereoRectify`` already run): used as given.

``T`` (and ``P2[0, 3] / f``) are in metres. ``image_width``/``image_height`` are required, so a
calibration cannot silently be applied to images of another size; the maps are built only when a
pair of that size is rectified, so a wrong size is refused before anything large is allocated.
Every failure, OpenCV's own included, is a ValueError that names the file.
"""
from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass

import cv2
import numpy as np

from .calib import Calibration
from ..errors import excerpt

_log = logging.getLogger(__name__)

_REQUIRED = ("K1", "D1", "K2", "D2", "image_width", "image_height")
_RT = ("R", "T")
_RP = ("R1", "R2", "P1", "P2")
#: What cv2.stereoCalibrate / stereoRectify and calibration tools also save, not needed here.
_IGNORED = ("E", "F", "Q", "rms", "RMS", "reprojection_error", "avg_reprojection_error",
            "roi1", "roi2", "validPixROI1", "validPixROI2", "calibration_time", "nframes", "flags")
#: Older names of the same matrices (OpenCV's stereo_calib sample writes M1 and M2).
_ALIASES = {"M1": "K1", "M2": "K2"}
#: Largest image side a calibration may claim (OpenCV's remap maps are limited to SHRT_MAX).
MAX_SIDE = 32767
#: How far R, R1, R2 may be from a rotation (max |R^T R - I|, |det R - 1|).
_ROTATION_TOL = 1e-3
_SHAPES = {"K1": (3, 3), "K2": (3, 3), "R": (3, 3), "T": (3, 1), "R1": (3, 3), "R2": (3, 3),
           "P1": (3, 4), "P2": (3, 4)}


@dataclass(frozen=True)
class Rectification:
    """Undistort-and-rectify maps of both cameras and the rectified pair's calibration.

    ``cameras``: ``((K1, D1, R1, P1), (K2, D2, R2, P2))``; the maps are built from them on first
    use (:attr:`maps`), after :meth:`apply` has checked the images' size.
    """

    calibration: Calibration
    cameras: tuple

    @functools.cached_property
    def maps(self):
        """((map1x, map1y), (map2x, map2y)) float32, as cv2.initUndistortRectifyMap gives."""
        size = (self.calibration.width, self.calibration.height)
        return tuple(cv2.initUndistortRectifyMap(K, D, R, P, size, cv2.CV_32FC1)
                     for K, D, R, P in self.cameras)

    def apply(self, left, right, interpolation=cv2.INTER_LINEAR):
        """Rectify a raw pair of the calibrated size; returns (left, right) of the same dtype."""
        w, h = self.calibration.width, self.calibration.height
        for name, img in (("left", left), ("right", right)):
            if img.shape[:2] != (h, w):
                raise ValueError(f"{name} image is {img.shape[1]}x{img.shape[0]} but the calibration "
                                 f"is for {w}x{h}")
        (l1, l2), (r1, r2) = self.maps
        return (cv2.remap(left, l1, l2, interpolation, borderMode=cv2.BORDER_CONSTANT),
                cv2.remap(right, r1, r2, interpolation, borderMode=cv2.BORDER_CONSTANT))


def _read_nodes(path):
    # OpenCV's parser raises cv2.error (and, on some malformed files, SystemError) rather than
    # returning an empty storage: a malformed, header-only or binary file
    try:
        fs = cv2.FileStorage(os.fspath(path), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_YAML)
    except (cv2.error, SystemError) as e:
        raise ValueError(f"{path}: not a readable OpenCV YAML calibration ({_first_line(e)})") \
            from None
    if not fs.isOpened():
        raise ValueError(f"cannot read OpenCV YAML calibration {path}")
    try:
        root = fs.root()
        if not root.isMap():
            raise ValueError(f"{path}: an OpenCV YAML calibration holds named fields "
                             "(K1, D1, ...); this file holds none")
        out = {}
        for key in root.keys():
            node = fs.getNode(key)
            out[key] = node.real() if node.isReal() or node.isInt() else node.mat()
    except (cv2.error, SystemError) as e:
        raise ValueError(f"{path}: not a readable OpenCV YAML calibration ({_first_line(e)})") \
            from None
    finally:
        fs.release()
    return out


def _first_line(e):
    text = str(e).strip().splitlines()
    return (text[-1] if text else type(e).__name__)[:120]


def _check_rotation(path, key, R):
    err = max(np.abs(R.T @ R - np.eye(3)).max(), abs(np.linalg.det(R) - 1))
    if err > _ROTATION_TOL:
        raise ValueError(f"{path}: field {key} is not a rotation matrix (|R^T R - I| or "
                         f"|det R - 1| is {err:.3g})")


def _matrix(path, nodes, key):
    m = nodes.get(key)
    if m is None or not isinstance(m, np.ndarray):
        raise ValueError(f"{path}: field {key} is missing or not a matrix")
    m = m.astype(np.float64)
    want = _SHAPES.get(key)
    if key == "T" and m.size == 3:
        m = m.reshape(3, 1)
    if key in ("D1", "D2"):
        if m.size not in (4, 5, 8, 12, 14):
            raise ValueError(f"{path}: field {key} must hold 4, 5, 8, 12 or 14 coefficients, "
                             f"got {m.size}")
        m = m.reshape(1, -1)
    elif m.shape != want:
        raise ValueError(f"{path}: field {key} must be {want[0]}x{want[1]}, got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"{path}: field {key} holds non-finite values")
    return m


def read_opencv_yaml(path):
    """Read an OpenCV YAML stereo calibration and build its rectification.

    Parameters
    ----------
    path : str or os.PathLike
        YAML file with ``K1, D1, K2, D2, image_width, image_height`` and either ``R, T`` or
        ``R1, R2, P1, P2`` (translation in metres).

    Returns
    -------
    Rectification
        Maps for :func:`cv2.remap` and the rectified calibration (from the Q matrix).

    Raises
    ------
    ValueError
        If the file cannot be read, a field is missing, malformed or unknown, or the geometry is
        not a horizontal stereo pair; the message names the file and the field.
    """
    return _cached(os.path.realpath(os.fspath(path)), os.stat(path).st_mtime_ns)


@functools.lru_cache(maxsize=8)
def _cached(path, _mtime_ns):
    # Maps of a 4K pair take ~1 s to build; batches reuse one calibration, so keep them.
    nodes = _read_nodes(path)
    for old, new in _ALIASES.items():
        if old in nodes:
            if new in nodes:
                raise ValueError(f"{path}: both {old} and {new} given; keep one")
            nodes[new] = nodes.pop(old)
    extra = sorted(k for k in nodes if k in _IGNORED)
    if extra:
        _log.debug("%s: not used: %s", path, ", ".join(extra))
    unknown = sorted(set(nodes) - set(_REQUIRED) - set(_RT) - set(_RP) - set(_IGNORED))
    if unknown:
        raise ValueError(f"{path}: invalid field {excerpt(unknown[0])}")
    for key in _REQUIRED:
        if key not in nodes:
            raise ValueError(f"{path}: missing field {key}")
    w, h = nodes["image_width"], nodes["image_height"]
    if not (isinstance(w, float) and isinstance(h, float) and w == int(w) > 0 and h == int(h) > 0):
        raise ValueError(f"{path}: image_width and image_height must be positive integers")
    size = (int(w), int(h))
    if max(size) > MAX_SIDE:
        raise ValueError(f"{path}: image_width x image_height of {size[0]}x{size[1]} is beyond "
                         f"{MAX_SIDE} px a side")
    K1, D1, K2, D2 = (_matrix(path, nodes, k) for k in ("K1", "D1", "K2", "D2"))
    if all(k in nodes for k in _RP):
        R1, R2, P1, P2 = (_matrix(path, nodes, k) for k in _RP)
        return rectification_from_projections(path, size, (K1, D1, R1, P1), (K2, D2, R2, P2))
    elif all(k in nodes for k in _RT):
        R, T = _matrix(path, nodes, "R"), _matrix(path, nodes, "T")
        _check_rotation(path, "R", R)
        if not np.linalg.norm(T) > 0:
            raise ValueError(f"{path}: field T is zero (the cameras are at one place)")
        try:
            R1, R2, P1, P2, q, _, _ = cv2.stereoRectify(K1, D1, K2, D2, size, R, T,
                                                        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        except cv2.error as e:
            raise ValueError(f"{path}: OpenCV cannot rectify this rig ({_first_line(e)})") \
                from None
    else:
        raise ValueError(f"{path}: needs either R and T, or R1, R2, P1 and P2")
    return _rectification(path, size, q, (K1, D1, R1, P1), (K2, D2, R2, P2))


def rectification_from_projections(path, size, left, right):
    """The Rectification of a rig already rectified elsewhere: ``left``, ``right`` are each
    camera's (K, D, R, P) as ``cv2.stereoRectify`` gives R1/P1 and R2/P2 (``path`` names the
    source in messages; ``size`` is (width, height))."""
    (_, _, R1, P1), (_, _, R2, P2) = left, right
    _check_rotation(path, "R1", R1)
    _check_rotation(path, "R2", R2)
    f, tx = P2[0, 0], P2[0, 3] / P2[0, 0]
    if not tx < 0:
        raise ValueError(f"{path}: P2[0,3] must be -f * baseline < 0 (right camera on the "
                         f"right), got {P2[0, 3]}")
    if abs(P1[0, 0] - f) > 1e-6 or abs(P1[1, 2] - P2[1, 2]) > 1e-6:
        raise ValueError(f"{path}: P1 and P2 disagree on f or cy (not a rectified pair)")
    q = np.array([[1, 0, 0, -P1[0, 2]], [0, 1, 0, -P1[1, 2]], [0, 0, 0, f],
                  [0, 0, -1 / tx, (P1[0, 2] - P2[0, 2]) / tx]])
    return _rectification(path, size, q, left, right)


def _rectification(path, size, q, left, right):
    P2 = right[3]
    if abs(P2[1, 3]) > 1e-9 * max(1.0, abs(P2[0, 3])):
        raise ValueError(f"{path}: the cameras are stacked vertically; only horizontal pairs are "
                         "supported")
    try:
        calib = Calibration.from_q(q, width=size[0], height=size[1])
    except ValueError as e:
        raise ValueError(f"{path}: inconsistent calibration: {e}") from e
    _log.debug("rectification of %s (%dx%d)", path, *size)
    return Rectification(calib, (tuple(left), tuple(right)))
