"""Image, KITTI disparity and 16-bit depth PNG reading and writing (OpenCV backed)."""

from __future__ import annotations

import logging
import os

import cv2
import numpy as np

from .atomic import atomic_write

_log = logging.getLogger(__name__)

#: KITTI stores disparity as uint16 PNG in 1/256 px; 0 means no ground truth.
KITTI_DISPARITY_SCALE = 256.0
#: Depth PNGs store millimetres; 0 means invalid. Largest storable depth is 65.535 m.
DEPTH_PNG_SCALE = 1000.0
DEPTH_PNG_INVALID = 0


#: Largest image read, in pixels: 8192x8192, twice the width of the rig's 4112x3008 frames
#: squared. A small file can claim a huge image (a 425 KB PNG of 20000x20000 decodes to 1.2 GB).
MAX_IMAGE_PIXELS = 8192 * 8192


def _header_size(buf):
    """(width, height) from a PNG's IHDR, or None for other formats (not checked before
    decoding: OpenCV's own pixel limit and a MemoryError as one line remain)."""
    if buf.size >= 24 and bytes(buf[:8]) == b"\x89PNG\r\n\x1a\n" and bytes(buf[12:16]) == b"IHDR":
        return int.from_bytes(bytes(buf[16:20]), "big"), int.from_bytes(bytes(buf[20:24]), "big")
    return None


def _imread(path, flags):
    # cv2.imread returns None instead of raising; imdecode also copes with non-ASCII paths.
    try:
        buf = np.fromfile(os.fspath(path), dtype=np.uint8)
    except OSError:
        buf = None
    size = None if buf is None else _header_size(buf)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise ValueError(f"image {path} is {size[0]}x{size[1]}: more than {MAX_IMAGE_PIXELS} "
                         "pixels, refused before decoding")
    img = None if buf is None or buf.size == 0 else cv2.imdecode(buf, flags)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return img


def read_image(path):
    """Read a PNG, JPEG or TIFF image, 8 or 16 bit, grey or colour.

    Parameters
    ----------
    path : str or os.PathLike
        Image file.

    Returns
    -------
    (H, W) or (H, W, 3) uint8 or uint16 ndarray
        Grey images stay 2-D; colour is returned in RGB order (alpha dropped).

    Raises
    ------
    ValueError
        If the file is missing or cannot be decoded.
    """
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_kitti_disparity(path):
    """Read a KITTI 2012/2015 disparity PNG.

    Parameters
    ----------
    path : str or os.PathLike
        uint16 PNG storing disparity * 256.

    Returns
    -------
    (H, W) float32 ndarray
        Disparity in pixels, NaN where the file stores 0 (no ground truth).

    Raises
    ------
    ValueError
        If the file cannot be read or is not a single-channel uint16 image.
    """
    return _read_scaled_u16(path, "KITTI disparity", KITTI_DISPARITY_SCALE)


def _read_scaled_u16(path, what, scale):
    # Both KITTI disparity and depth PNGs are uint16 values over a scale, 0 = none.
    raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise ValueError(f"{what} {path} must be single-channel uint16, "
                         f"got {raw.dtype} with shape {raw.shape}")
    out = raw.astype(np.float32) / np.float32(scale)
    out[raw == 0] = np.nan
    return out


def write_png(path, img):
    """Write a grey, BGR (OpenCV order) or uint16 image as PNG, atomically."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV encodes uint8 and uint16 PNG
        raise ValueError(f"cannot encode {path} as PNG")
    with atomic_write(path, "wb") as f:
        f.write(buf.tobytes())


def write_float_tiff(path, array):
    """Write an (H, W) float map as float32 TIFF, LZW with the floating-point predictor
    (lossless; NaN kept as NaN), atomically: a tenth of a PFM's bytes on a 4K disparity map."""
    a = np.ascontiguousarray(array, np.float32)
    if a.ndim != 2:
        raise ValueError(f"write_float_tiff needs an (H, W) array, got shape {a.shape}")
    params = [cv2.IMWRITE_TIFF_COMPRESSION, 5]  # LZW
    if hasattr(cv2, "IMWRITE_TIFF_PREDICTOR"):  # OpenCV >= 4.10; older ones write no predictor
        params += [cv2.IMWRITE_TIFF_PREDICTOR, 3]
    ok, buf = cv2.imencode(".tiff", a, params)
    if not ok:  # pragma: no cover - OpenCV encodes float32 TIFF
        raise ValueError(f"cannot encode {path} as TIFF")
    with atomic_write(path, "wb") as f:
        f.write(buf.tobytes())


def read_float_tiff(path):
    """An (H, W) float32 map written by :func:`write_float_tiff` (or any 1-channel float TIFF)."""
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2 or img.dtype != np.float32:
        raise ValueError(f"{path}: not a 1-channel float32 TIFF (got {img.dtype} {img.shape})")
    return img


def write_depth_png(path, depth_m):
    """Write depth in metres as a uint16 PNG of millimetres.

    Parameters
    ----------
    path : str or os.PathLike
        Destination ``.png``; written atomically.
    depth_m : (H, W) float ndarray
        Depth in metres. NaN, inf, values <= 0 and values above 65.535 m are stored as 0.

    Raises
    ------
    ValueError
        If ``depth_m`` is not a 2-D float array.
    """
    d = np.asarray(depth_m)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"depth must be a non-empty (H, W) array, got shape {d.shape}")
    if not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"depth must be float metres, got {d.dtype}; convert it to float32")
    mm, _ = depth_png_mm(d)
    write_png(path, mm)


def depth_png_mm(depth_m):
    """(uint16 millimetres as :func:`write_depth_png` stores them, the count of valid depths
    that were too deep for 16 bits and became 0)."""
    mm = np.rint(np.asarray(depth_m, np.float64) * DEPTH_PNG_SCALE)
    too_deep = np.isfinite(mm) & (mm > np.iinfo(np.uint16).max)
    bad = ~np.isfinite(mm) | (mm <= 0) | too_deep
    mm[bad] = DEPTH_PNG_INVALID
    return mm.astype(np.uint16), int(np.count_nonzero(too_deep))


def read_depth_png(path):
    """Read a depth PNG written by :func:`write_depth_png`.

    Parameters
    ----------
    path : str or os.PathLike
        uint16 PNG of millimetres.

    Returns
    -------
    (H, W) float32 ndarray
        Depth in metres, NaN where the file stores 0.

    Raises
    ------
    ValueError
        If the file cannot be read or is not a single-channel uint16 image.
    """
    return _read_scaled_u16(path, "depth PNG", DEPTH_PNG_SCALE)


def write_disparity_preview(path, disparity, max_disparity=None):
    """Write a colour-mapped 8-bit PNG of a disparity map for people to look at (black = invalid).

    Parameters
    ----------
    path : str or os.PathLike
        Destination PNG; written atomically.
    disparity : (H, W) float ndarray
        Disparity with NaN (or inf) where invalid.
    max_disparity : float, optional
        Value mapped to the top of the colour map; defaults to the largest valid value.
    """
    d = np.asarray(disparity, np.float32)
    if d.ndim != 2:
        raise ValueError(f"disparity must be (H, W), got shape {d.shape}")
    ok = np.isfinite(d)
    top = float(max_disparity) if max_disparity else float(d[ok].max()) if ok.any() else 1.0
    grey = np.clip(np.where(ok, d, 0) * (255.0 / max(top, 1e-6)), 0, 255).astype(np.uint8)
    rgb = cv2.applyColorMap(grey, cv2.COLORMAP_TURBO)
    rgb[~ok] = 0
    write_png(path, rgb)
