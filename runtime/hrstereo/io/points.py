"""Point clouds from any of the files a survey hands over: PLY, NumPy ``.npy``, ASCII ``.xyz``
(``.pts``, ``.txt``), LAS/LAZ with the ``scans`` extra and E57 with the ``e57`` extra."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .ply import read_ply

#: Suffixes :func:`read_points` understands (``.txt`` and ``.pts`` are read as ``.xyz``;
#: ``.las``/``.laz`` with the ``scans`` extra, ``.e57`` with the ``e57`` extra).
SUFFIXES = (".ply", ".npy", ".xyz", ".txt", ".pts", ".las", ".laz", ".e57")


def _read_e57(path):
    try:
        import pye57
    except ImportError:
        raise ConfigError(f"{path}: E57 scans need the 'e57' extra: pip install 'hrstereo[e57]' "
                          "(pye57, which has wheels for x86-64, macOS and Windows: read E57 on "
                          "the ground station)") from None
    try:
        e57 = pye57.E57(str(path))
        try:
            # every scan of the file in the file's one frame: each scan's pose applied
            scans = [e57.read_scan(i, transform=True, ignore_missing_fields=True)
                     for i in range(e57.scan_count)]
        finally:
            e57.close()
    except Exception as e:  # libE57Format's own error types; keep the first line of its text
        first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise ConfigError(f"{path}: not a readable E57 file ({first})") from None
    if not scans:
        return np.empty((0, 3))
    return np.concatenate([np.stack([np.asarray(s[f"cartesian{k}"], np.float64) for k in "XYZ"], 1)
                           for s in scans])


def _read_las(path):
    try:
        import laspy
    except ImportError:
        raise ConfigError(f"{path}: LAS/LAZ scans need the 'scans' extra: pip install "
                          "'hrstereo[scans]' (laspy; LAZ also lazrs)") from None
    try:
        las = laspy.read(path)
    except Exception as e:  # laspy's own error types; keep its text
        raise ConfigError(f"{path}: not a readable LAS/LAZ file ({e})") from None
    # scaled coordinates as float64: survey scans sit at UTM-sized offsets
    return np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], 1)


def _read_npy(path):
    try:
        a = np.load(path, allow_pickle=False)
    except ValueError as e:  # also a pickled object array, which we refuse to unpickle
        raise ConfigError(f"{path}: not a readable .npy array ({e})") from None
    if a.dtype.names and all(k in a.dtype.names for k in "xyz"):
        return np.stack([a[k] for k in "xyz"], 1).astype(np.float64)
    if a.ndim != 2 or a.shape[1] < 3 or a.dtype.kind not in "fiu":
        raise ConfigError(f"{path}: a point .npy must be an (N, 3) (or wider, x y z first) numeric "
                          f"array or have x/y/z fields, got {a.dtype} {a.shape}")
    return a[:, :3].astype(np.float32 if a.dtype == np.float32 else np.float64)


def _read_xyz(path):
    # The separator is whatever the first data line uses: spaces, tabs or commas (CloudCompare).
    # Leica and FARO .pts files start with a line holding only the point count: skipped, and
    # checked against the points read.
    with open(path, "rb") as f:
        lines = (ln for ln in f if ln.strip() and not ln.lstrip().startswith(b"#"))
        first = next(lines, b"")
        count = int(first) if first.strip().isdigit() else None
        if count is not None:
            first = next(lines, b"")
        f.seek(0)
        delimiter = "," if b"," in first else None
        try:
            a = np.loadtxt(f, dtype=np.float64, comments="#", delimiter=delimiter,
                           usecols=(0, 1, 2), ndmin=2, skiprows=_count_line(path, count)) \
                if first else np.empty((0, 3))
        except ValueError as e:
            raise ConfigError(f"{path}: malformed {Path(path).suffix.lower()} point file (lines of 'x y z ...'): {e}") \
                from None
    if count is not None and len(a) != count:
        raise ConfigError(f"{path}: its first line says {count} points, the file holds {len(a)}")
    return a


def _count_line(path, count):
    """The lines loadtxt must skip to pass a .pts count line (blank and # lines before it)."""
    if count is None:
        return 0
    with open(path, "rb") as f:
        for i, ln in enumerate(f, 1):
            if ln.strip() and not ln.lstrip().startswith(b"#"):
                return i
    return 0


def read_points(path):
    """Read the ``x, y, z`` of a point cloud file; colours and other columns are ignored.

    Parameters
    ----------
    path : str or os.PathLike
        ``.ply`` (binary or ASCII, see :func:`read_ply`), ``.npy`` ((N, 3) or wider numeric
        array, or a structured array with ``x, y, z`` fields) or ``.xyz`` / ``.txt`` / ``.pts``
        (one point per line, whitespace or comma separated, ``#`` comments, extra columns
        ignored), ``.las`` / ``.laz`` (``scans`` extra) or ``.e57`` (``e57`` extra; all of its
        scans, each moved by its pose into the file's frame).

    Returns
    -------
    (N, 3) float32 or float64 ndarray
        As stored: float32 stays float32, anything else becomes float64. NaN is kept.

    Raises
    ------
    ConfigError
        If the suffix is unknown or the file is malformed.
    OSError
        If the file cannot be read.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        return read_ply(path)[0]
    if suffix == ".npy":
        return _read_npy(path)
    if suffix in (".xyz", ".txt", ".pts"):
        return _read_xyz(path)
    if suffix in (".las", ".laz"):
        return _read_las(path)
    if suffix == ".e57":
        return _read_e57(path)
    raise ConfigError(f"{path}: unknown point cloud format {suffix or '(no suffix)'!r}; "
                      f"use one of {', '.join(SUFFIXES)}")
