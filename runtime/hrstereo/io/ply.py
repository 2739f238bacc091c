"""Binary little-endian PLY point clouds with colour."""
from __future__ import annotations

import numpy as np

from .atomic import atomic_write

_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path, points, colors=None):
    """Write points (and RGB colours) as a binary PLY, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination ``.ply``.
    points : (N, 3) float ndarray
        Coordinates in metres; every row must be finite.
    colors : (N, 3) uint8 ndarray, optional
        RGB per point; grey 128 when absent.

    Raises
    ------
    ValueError
        If the shapes disagree or a point is not finite.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points must be finite; keep only valid pixels")
    c = np.full(p.shape, 128, np.uint8) if colors is None else np.asarray(colors)
    if c.shape != p.shape or c.dtype != np.uint8:
        raise ValueError(f"colors must be (N, 3) uint8 like points, got {c.dtype} {c.shape}")
    v = np.empty(len(p), _VERTEX)
    v["x"], v["y"], v["z"] = p[:, 0], p[:, 1], p[:, 2]
    v["red"], v["green"], v["blue"] = c[:, 0], c[:, 1], c[:, 2]
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(p)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with atomic_write(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(v.tobytes())


def read_ply(path):
    """Read a PLY written by :func:`write_ply`: ``(points (N, 3) float32, colors (N, 3) uint8)``."""
    with open(path, "rb") as f:
        raw = f.read()
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path} is not a PLY file")
    head = raw[:end].decode("ascii").splitlines()
    n = next((int(ln.split()[2]) for ln in head if ln.startswith("element vertex")), None)
    if n is None or "format binary_little_endian 1.0" not in head:
        raise ValueError(f"{path}: expected a binary little-endian vertex PLY")
    v = np.frombuffer(raw, _VERTEX, count=n, offset=end + len(b"end_header\n"))
    pts = np.stack([v["x"], v["y"], v["z"]], 1)
    cols = np.stack([v["red"], v["green"], v["blue"]], 1)
    return pts, cols
