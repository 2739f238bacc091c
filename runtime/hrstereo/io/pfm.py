"""Portable Float Map (PFM) reading and writing: Middlebury and Scene Flow disparities."""

from __future__ import annotations

import logging
import os
import re

import numpy as np

from .atomic import atomic_write
from ..errors import excerpt

_log = logging.getLogger(__name__)

_HEADER = re.compile(rb"^(P[fF])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", re.DOTALL)


def read_pfm(path):
    """Read a PFM file.

    Parameters
    ----------
    path : str or os.PathLike
        File to read. ``Pf`` is one channel, ``PF`` three; a negative scale means little-endian.

    Returns
    -------
    (H, W) or (H, W, 3) float32 ndarray
        Values top row first (PFM stores rows bottom-to-top); ``inf`` is kept as stored.

    Raises
    ------
    ValueError
        If the header is malformed or the data is truncated.
    """
    with open(path, "rb") as f:
        raw = f.read()
    m = _HEADER.match(raw[:256])
    if m is None:
        raise ValueError(f"malformed PFM header in {path}")
    kind, width, height = m.group(1), int(m.group(2)), int(m.group(3))
    try:
        scale = float(m.group(4))
    except ValueError:
        raise ValueError(f"malformed PFM scale in {path}: {excerpt(m.group(4))}") from None
    if width <= 0 or height <= 0 or scale == 0 or not np.isfinite(scale):
        raise ValueError(f"malformed PFM header in {path}: size {width}x{height}, scale {scale}")
    channels = 3 if kind == b"PF" else 1
    count = width * height * channels
    data = raw[m.end():]
    if len(data) < 4 * count:
        raise ValueError(f"truncated PFM data in {path}: {len(data)} bytes, "
                         f"expected {4 * count}")
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    arr = np.frombuffer(data, dtype=dtype, count=count).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(arr.reshape(shape)[::-1])


def write_pfm(path, array, invalid=np.inf):
    """Write a float array as little-endian PFM, NaN stored as ``invalid``.

    Parameters
    ----------
    path : str or os.PathLike
        Destination; written atomically.
    array : (H, W) or (H, W, 3) float ndarray
        Values, top row first.
    invalid : float
        What NaN becomes: ``inf`` for disparities (Middlebury's "unknown"), NaN for depth (ROS
        REP 117: +inf is "no return, too far", so an invalid pixel stored as inf reads as free
        space).

    Raises
    ------
    ValueError
        If the array is not 2-D or 3-channel 3-D, or is not a floating-point array.
    """
    a = np.asarray(array)
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)) or a.size == 0:
        raise ValueError(f"write_pfm needs a non-empty (H, W) or (H, W, 3) array, got {a.shape}")
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"write_pfm needs a float array, got {a.dtype}; convert it to float32")
    a = a.astype("<f4")
    a[np.isnan(a)] = invalid
    kind = "PF" if a.ndim == 3 else "Pf"
    header = f"{kind}\n{a.shape[1]} {a.shape[0]}\n-1.0\n".encode("ascii")
    with atomic_write(path, "wb") as f:
        f.write(header)
        f.write(np.ascontiguousarray(a[::-1]).tobytes())
    _log.debug("wrote %s %s", os.fspath(path), a.shape)
