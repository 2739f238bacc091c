"""Stage 7, depth: metres from disparity, and a colour point cloud of the valid pixels."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import check_number
from ..errors import ConfigError
from ..sgbmp import scale_to_8bit
from ._params import StageParams


@dataclass(frozen=True)
class DepthParams(StageParams):
    """``max_depth`` (m): depths beyond it are invalid (NaN); ``inf`` keeps every one; None (the
    default) derives it from the rig and the guide (:func:`auto_max_depth`)."""

    max_depth: float | None = None

    def __post_init__(self):
        v = self.max_depth
        if v is None:
            return
        if isinstance(v, str) and v.strip().lower() in ("inf", "infinity"):  # --param, TOML text
            object.__setattr__(self, "max_depth", float("inf"))
            return
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise ConfigError(f"DepthParams.max_depth must be > 0 m (or \"inf\"), got {v!r}")
        if v != float("inf"):
            check_number("DepthParams.max_depth", v, 0, 1e9, lo_open=True)


def auto_max_depth(calib, floor):
    """The default ``max_depth``: the depth ``f * B / (floor + doffs)`` of the smallest believable
    disparity (:func:`hrstereo.pipeline.confidence.disparity_floor`, at least 1 px); inf when
    ``floor + doffs <= 0``."""
    denom = max(1.0, floor) + calib.doffs
    return float(calib.f * calib.baseline / denom) if denom > 0 else float("inf")


def depth(disparity, calib, params=DepthParams(), max_depth=None):
    """Depth ``Z = f * B / (d + doffs)`` in metres (a Q matrix gives the same f, B and doffs).

    Parameters
    ----------
    disparity : (H, W) float32 ndarray
        NaN where invalid.
    calib : Calibration
    params : DepthParams
    max_depth : float, optional
        The limit when ``params.max_depth`` is None (:func:`auto_max_depth`); none if both are.

    Returns
    -------
    (H, W) float32 ndarray
        NaN where the disparity is invalid, ``d + doffs <= 0`` or beyond the depth limit.
    """
    z = calib.depth(disparity)
    limit = params.max_depth if params.max_depth is not None else max_depth
    if limit is not None and limit != float("inf"):
        z[z > limit] = np.nan
    return z


#: The frame every hrstereo cloud is in, for its PLY comment.
CLOUD_FRAME = ("frame: rectified left camera, origin at its optical centre, x right, y down, "
               "z forward (OpenCV), metres")


def point_cloud(z, calib, image=None):
    """3-D points (metres, left camera frame) and colours of the pixels with a finite depth.

    Parameters
    ----------
    z : (H, W) float32 ndarray
        Depth from :func:`depth`.
    calib : Calibration
    image : (H, W[, 3]) uint8 or uint16 ndarray, optional
        Left view for the colours (grey is repeated; 16 bit is scaled by the full range of its
        bit depth, 2**bits - 1 for the smallest bits >= 8 that hold its maximum, so a 12-bit
        camera's frames keep one colour scale whatever they show).

    Returns
    -------
    points : (N, 3) float32 ndarray
    colors : (N, 3) uint8 ndarray or None
    """
    points, colors, _ = point_cloud_pixels(z, calib, image)
    return points, colors


def point_cloud_pixels(z, calib, image=None):
    """:func:`point_cloud` and each point's pixel ``(u, v)`` = (column, row), (N, 2) int."""
    rows, cols = np.nonzero(np.isfinite(z))
    zz = z[rows, cols].astype(np.float64)
    x = (cols - calib.cx0) * zz / calib.f
    y = (rows - calib.cy) * zz / calib.f
    points = np.stack([x, y, zz], 1).astype(np.float32)
    colors = None
    if image is not None:
        c = image[rows, cols]
        if image.dtype == np.uint16:
            bits = max(8, int(image.max()).bit_length())
            c = scale_to_8bit(c, 2 ** bits - 1)
        colors = np.repeat(c[:, None], 3, 1) if c.ndim == 1 else np.ascontiguousarray(c)
    return points, colors, np.stack([cols, rows], 1)
