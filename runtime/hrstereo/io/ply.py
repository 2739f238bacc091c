"""PLY point clouds: binary little-endian writing; binary (either byte order) and ASCII reading.

Reading is vectorised through numpy structured dtypes (a 12 M-point binary cloud loads in about a
second), takes the vertex element's ``x, y, z`` (and ``red, green, blue`` where present), ignores
every other property and element (normals, intensity, faces), and rejects a malformed file with
one sentence that names it.
"""
from __future__ import annotations

import os

import numpy as np

from ..errors import ConfigError, excerpt
from .atomic import atomic_write

_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])
#: PLY scalar type names (both spellings of the 1.0 spec) to numpy type codes.
_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_FORMATS = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": None}
#: Colour property names, as written by hrstereo, Open3D and PCL (first) or by some scanners.
_COLOUR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"),
                 ("r", "g", "b"))
#: A header longer than this is not a PLY header: stop reading instead of scanning a huge file.
_MAX_HEADER_BYTES = 1 << 20


#: Beyond this |coordinate| (m) float32 steps exceed 1 mm (at 1e4 m they are 1 mm, at UTM
#: northings of 5e6 m they are 0.5 m): such clouds are written with double coordinates.
DOUBLE_ABOVE_M = 1e4


def write_ply(path, points, colors=None, scalars=None, comments=(), pixels=None):
    """Write points (and RGB colours) as a binary PLY, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination ``.ply``.
    points : (N, 3) float ndarray
        Coordinates in metres; every row must be finite. Written as ``float``, or as ``double``
        when any |coordinate| exceeds :data:`DOUBLE_ABOVE_M` (georeferenced clouds).
    colors : (N, 3) uint8 ndarray, optional
        RGB per point; grey 128 when absent.
    scalars : dict of str to (N,) float ndarray, optional
        Extra per-point ``float`` properties after the colours (CloudCompare shows them as scalar
        fields), for example ``{"error": e}``; NaN is allowed.
    comments : sequence of str
        Header ``comment`` lines (units, frame, software), one line each.
    pixels : (N, 2) int ndarray, optional
        Each point's pixel ``(u, v)`` (column, row) in the image it came from, written as
        ``ushort`` properties ``u`` and ``v``.

    Raises
    ------
    ValueError
        If the shapes disagree, a point is not finite, a scalar name is not a plain word, or a
        comment holds a line break.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points must be finite; keep only valid pixels")
    c = np.full(p.shape, 128, np.uint8) if colors is None else np.asarray(colors)
    if c.shape != p.shape or c.dtype != np.uint8:
        raise ValueError(f"colors must be (N, 3) uint8 like points, got {c.dtype} {c.shape}")
    scalars = dict(scalars or {})
    for name, s in scalars.items():
        if not name.isidentifier() or name in _VERTEX.names + ("u", "v"):
            raise ValueError(f"scalar name must be a plain word other than x/y/z/red/green/blue/"
                             f"u/v, got {name!r}")
        if np.shape(s) != (len(p),):
            raise ValueError(f"scalar {name!r} must be ({len(p)},), got shape {np.shape(s)}")
    if pixels is not None and np.shape(pixels) != (len(p), 2):
        raise ValueError(f"pixels must be ({len(p)}, 2), got shape {np.shape(pixels)}")
    if any("\n" in t or "\r" in t for t in comments):
        raise ValueError("a PLY comment must be one line")
    coord, ctype = ("<f8", "double") if len(p) and np.abs(p).max() > DOUBLE_ABOVE_M \
        else ("<f4", "float")
    fields = [("x", coord), ("y", coord), ("z", coord)] + _VERTEX.descr[3:]
    fields += [("u", "<u2"), ("v", "<u2")] if pixels is not None else []
    dtype = np.dtype(fields + [(name, "<f4") for name in scalars])
    v = np.empty(len(p), dtype)
    v["x"], v["y"], v["z"] = p[:, 0], p[:, 1], p[:, 2]
    v["red"], v["green"], v["blue"] = c[:, 0], c[:, 1], c[:, 2]
    if pixels is not None:
        v["u"], v["v"] = np.asarray(pixels)[:, 0], np.asarray(pixels)[:, 1]
    for name, s in scalars.items():
        v[name] = s
    header = ("ply\nformat binary_little_endian 1.0\n"
              + "".join(f"comment {t}\n" for t in comments)
              + f"element vertex {len(p)}\n"
              + "".join(f"property {ctype} {a}\n" for a in "xyz")
              + "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              + ("property ushort u\nproperty ushort v\n" if pixels is not None else "")
              + "".join(f"property float {name}\n" for name in scalars) + "end_header\n")
    with atomic_write(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(v.tobytes())


def _parse_header(f, path):
    """``(format, [(element, count, [(property, type code or None for a list)])])``; f after it."""
    if f.readline(8).rstrip(b"\r\n") != b"ply":
        raise ConfigError(f"{path} is not a PLY file (it does not start with 'ply')")
    fmt, elements, used = None, [], 0
    while True:
        raw = f.readline(_MAX_HEADER_BYTES)
        used += len(raw)
        if not raw or used >= _MAX_HEADER_BYTES:
            raise ConfigError(f"{path}: malformed PLY header (no end_header)")
        try:
            words = raw.decode("ascii").split()
        except UnicodeDecodeError:
            raise ConfigError(f"{path}: malformed PLY header (non-ASCII bytes)") from None
        if not words or words[0] in ("comment", "obj_info"):
            continue
        key = words[0]
        if key == "end_header":
            break
        if key == "format" and len(words) == 3 and words[1] in _FORMATS and fmt is None:
            fmt = words[1]
        elif key == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif (key == "property" and elements and len(words) == 3 and words[1] in _TYPES):
            elements[-1][2].append((words[2], _TYPES[words[1]]))
        elif (key == "property" and elements and len(words) == 5 and words[1] == "list"
              and words[2] in _TYPES and words[3] in _TYPES):
            elements[-1][2].append((words[4], None))
        else:
            raise ConfigError(f"{path}: malformed PLY header line {excerpt(raw.strip())}")
    if fmt is None:
        raise ConfigError(f"{path}: malformed PLY header (no 'format ascii|binary_little_endian|"
                          "binary_big_endian 1.0' line)")
    return fmt, elements


def _vertex_layout(elements, path):
    """Index of the vertex element, its properties, and the elements before it."""
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise ConfigError(f"{path}: the PLY file has no vertex element")
    i = names.index("vertex")
    props = elements[i][2]
    pnames = [p[0] for p in props]
    missing = [a for a in "xyz" if a not in pnames]
    if missing:
        raise ConfigError(f"{path}: the PLY vertex element has no {'/'.join(missing)} property")
    if len(set(pnames)) != len(pnames):
        raise ConfigError(f"{path}: the PLY vertex element repeats a property name")
    if any(code is None for _, code in props):
        raise ConfigError(f"{path}: list properties in the PLY vertex element are not supported")
    return i, props, elements[:i]


def _check_count(f, path, fmt, props, before, n):
    """Refuse a header whose vertex count the file's bytes cannot hold, before allocating."""
    left = os.fstat(f.fileno()).st_size - f.tell()
    if fmt == "ascii":  # a line a vertex at the very least
        fits = left
    else:
        skip = sum(c * sum(np.dtype(code).itemsize for _, code in p if code is not None)
                   for _, c, p in before)
        fits = max(0, left - skip) // sum(np.dtype(code).itemsize for _, code in props)
    if n > fits:
        raise ConfigError(f"{path}: truncated PLY file: {n} vertices in the header, room for "
                          f"{fits} in its {left} bytes of data")


def _read_binary(f, path, order, props, before, n):
    for name, count, eprops in before:
        if any(code is None for _, code in eprops):
            raise ConfigError(f"{path}: a PLY element with list properties ({name}) before the "
                              "vertices is not supported")
        f.seek(count * sum(np.dtype(code).itemsize for _, code in eprops), 1)
    dtype = np.dtype([(name, order + code) for name, code in props])
    v = np.fromfile(f, dtype, count=n)
    if len(v) != n:
        raise ConfigError(f"{path}: truncated PLY file: {n} vertices in the header, "
                          f"{len(v)} in the data")
    return v


def _read_ascii(f, path, props, before, n):
    dtype = np.dtype([(name, code) for name, code in props])
    if n == 0:
        return np.empty(0, dtype)
    skip = sum(count for _, count, _ in before)  # one line per element instance in ASCII
    try:
        v = np.loadtxt(f, dtype=np.float64, skiprows=skip, max_rows=n, ndmin=2, comments=None)
    except ValueError as e:
        raise ConfigError(f"{path}: malformed ASCII PLY vertex data: {e}") from None
    if len(v) != n:
        raise ConfigError(f"{path}: truncated PLY file: {n} vertices in the header, "
                          f"{len(v)} in the data")
    if v.shape[1] != len(props):
        raise ConfigError(f"{path}: malformed ASCII PLY vertex data: {v.shape[1]} values per "
                          f"line, the header declares {len(props)} properties")
    out = np.empty(n, dtype)
    for k, (name, _) in enumerate(props):
        out[name] = v[:, k]
    return out


def _colours(v, names):
    for trio in _COLOUR_NAMES:
        if all(c in names for c in trio):
            c = np.stack([v[k] for k in trio], 1)
            if c.dtype.kind == "f":  # float colours are 0..1 by convention
                return (np.clip(c, 0, 1) * 255 + 0.5).astype(np.uint8)
            if c.dtype.itemsize > 1:
                return (np.clip(c, 0, 65535).astype(np.uint32) >> 8).astype(np.uint8)
            return c.astype(np.uint8)
    return None


def read_ply(path):
    """Read the vertices of a PLY point cloud (binary either byte order, or ASCII).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    points : (N, 3) float32 or float64 ndarray
        ``x, y, z``; float32 when stored as ``float``, float64 otherwise (survey coordinates
        need the precision). Values are as stored (NaN is kept).
    colors : (N, 3) uint8 ndarray or None
        ``red, green, blue`` where present (16-bit and 0..1 float colours are scaled to 8 bit).

    Raises
    ------
    ConfigError
        If the file is not a PLY file, its header is malformed, it has no vertex ``x, y, z``, its
        data are truncated or (ASCII) not numbers. A ``ValueError``.
    OSError
        If the file cannot be read.

    Examples
    --------
    >>> pts, cols = read_ply("out/demo/cloud.ply")  # doctest: +SKIP
    """
    with open(path, "rb") as f:
        fmt, elements = _parse_header(f, path)
        i, props, before = _vertex_layout(elements, path)
        n = elements[i][1]
        _check_count(f, path, fmt, props, before, n)
        if fmt == "ascii":
            v = _read_ascii(f, path, props, before, n)
        else:
            v = _read_binary(f, path, _FORMATS[fmt], props, before, n)
    types = {v.dtype[a].kind + str(v.dtype[a].itemsize) for a in "xyz"}
    out = np.float32 if types == {"f4"} else np.float64
    points = np.empty((n, 3), out)
    for k, a in enumerate("xyz"):
        points[:, k] = v[a]
    return points, _colours(v, set(v.dtype.names))
