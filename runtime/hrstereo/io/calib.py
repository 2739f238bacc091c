"""Rectified stereo calibration: Middlebury ``calib.txt`` and OpenCV Q matrices.

Disparity convention: ``d = x_left - x_right`` in pixels, and depth
``Z = f * baseline / (d + doffs)`` with ``doffs = cx1 - cx0`` (Middlebury's definition).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass

import numpy as np

from ..errors import excerpt

_log = logging.getLogger(__name__)

#: Keys a Middlebury 2014 ``calib.txt`` may hold; anything else is rejected as a typo.
_MIDDLEBURY_KEYS = frozenset({"cam0", "cam1", "doffs", "baseline", "width", "height", "ndisp",
                              "isint", "vmin", "vmax", "dyavg", "dymax"})
#: Tolerance (px) when checking that cam0/cam1 agree on f and cy, and doffs on cx1 - cx0.
_PIXEL_TOL = 1e-6


@dataclass(frozen=True)
class Calibration:
    """Intrinsics and baseline of a rectified stereo pair.

    Parameters
    ----------
    f : float
        Focal length in pixels, shared by both rectified cameras.
    cx0, cy : float
        Left principal point in pixels.
    cx1 : float
        Right principal point x in pixels (``doffs = cx1 - cx0``).
    baseline : float
        Distance between the optical centres in metres, > 0.
    width, height : int, optional
        Image size in pixels.
    ndisp : int, optional
        Conservative disparity search range in pixels.

    Raises
    ------
    ValueError
        If a field is out of range; the message names the field.
    """

    f: float
    cx0: float
    cy: float
    cx1: float
    baseline: float
    width: int | None = None
    height: int | None = None
    ndisp: int | None = None

    def __post_init__(self):
        for name in ("f", "cx0", "cy", "cx1", "baseline"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"calibration field {name} must be finite, "
                                 f"got {getattr(self, name)}")
        if self.f <= 0:
            raise ValueError(f"calibration field f must be > 0, got {self.f}")
        if self.baseline <= 0:
            raise ValueError(f"calibration field baseline must be > 0 m, got {self.baseline}")
        for name in ("width", "height", "ndisp"):
            v = getattr(self, name)
            if v is not None and (int(v) != v or v <= 0):
                raise ValueError(f"calibration field {name} must be a positive integer, got {v}")

    @property
    def doffs(self):
        """Principal point offset ``cx1 - cx0`` in pixels."""
        return self.cx1 - self.cx0

    @property
    def Q(self):  # noqa: N802 - OpenCV's name
        """(4, 4) float64 OpenCV reprojection matrix, as :func:`cv2.stereoRectify` returns it.

        ``[X Y Z W]^T = Q [x y d 1]^T`` gives ``Z / W = f * baseline / (d + doffs)``.
        """
        return np.array([[1.0, 0.0, 0.0, -self.cx0],
                         [0.0, 1.0, 0.0, -self.cy],
                         [0.0, 0.0, 0.0, self.f],
                         [0.0, 0.0, 1.0 / self.baseline, self.doffs / self.baseline]])

    @classmethod
    def from_q(cls, q, width=None, height=None, ndisp=None):
        """Build a calibration from an OpenCV 4x4 Q matrix (baseline in Q's unit, metres).

        Parameters
        ----------
        q : (4, 4) float ndarray
            Reprojection matrix ``[[1,0,0,-cx0],[0,1,0,-cy],[0,0,0,f],[0,0,1/B,doffs/B]]``.
        width, height, ndisp : int, optional
            Image size and search range, which Q does not hold.

        Returns
        -------
        Calibration

        Raises
        ------
        ValueError
            If Q is not 4x4 or not of the rectified form; the message names the entry.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (4, 4):
            raise ValueError(f"Q must be 4x4, got shape {q.shape}")
        expected = {(0, 0): 1, (0, 1): 0, (0, 2): 0, (1, 0): 0, (1, 1): 1, (1, 2): 0,
                    (2, 0): 0, (2, 1): 0, (2, 2): 0, (3, 0): 0, (3, 1): 0}
        for (i, j), v in expected.items():
            if abs(q[i, j] - v) > 1e-9:
                raise ValueError(f"Q[{i},{j}] must be {v} for a rectified pair, got {q[i, j]}")
        if not q[3, 2] > 0:
            raise ValueError(f"Q[3,2] = 1/baseline must be > 0, got {q[3, 2]}")
        baseline = 1.0 / q[3, 2]
        cx0 = -q[0, 3]
        return cls(f=float(q[2, 3]), cx0=float(cx0), cy=float(-q[1, 3]),
                   cx1=float(cx0 + q[3, 3] * baseline), baseline=float(baseline),
                   width=width, height=height, ndisp=ndisp)

    def depth(self, disparity):
        """Depth in metres, ``Z = f * baseline / (d + doffs)``.

        Parameters
        ----------
        disparity : (H, W) float ndarray or float
            Left disparity in pixels.

        Returns
        -------
        (H, W) float32 ndarray
            Depth; NaN where the disparity is not finite or ``d + doffs <= 0``.
        """
        d = np.asarray(disparity, dtype=np.float64) + self.doffs
        with np.errstate(divide="ignore", invalid="ignore"):
            z = self.f * self.baseline / d
        z[~(np.isfinite(d) & (d > 0))] = np.nan
        return z.astype(np.float32)


def _parse_matrix(path, key, text):
    rows = [r.split() for r in text.strip().strip("[]").split(";")]
    try:
        m = np.array([[float(v) for v in r] for r in rows])
    except ValueError:
        raise ValueError(f"{path}: field {key} is not a 3x3 matrix: {excerpt(text)}") from None
    if m.shape != (3, 3):
        raise ValueError(f"{path}: field {key} must be 3x3, got {excerpt(text)}")
    f, cx, cy = m[0, 0], m[0, 2], m[1, 2]
    pattern = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    if not np.allclose(m, pattern, rtol=0, atol=_PIXEL_TOL):
        raise ValueError(f"{path}: field {key} must be [f 0 cx; 0 f cy; 0 0 1], got {excerpt(text)}")
    return f, cx, cy


def read_middlebury_calib(path):
    """Read a Middlebury 2014 ``calib.txt``.

    Parameters
    ----------
    path : str or os.PathLike
        File with ``key=value`` lines: ``cam0``, ``cam1`` (``[f 0 cx; 0 f cy; 0 0 1]``),
        ``doffs``, ``baseline`` (mm), ``width``, ``height``, ``ndisp`` and the unused
        ``isint``, ``vmin``, ``vmax``, ``dyavg``, ``dymax``.

    Returns
    -------
    Calibration
        Baseline converted to metres.

    Raises
    ------
    ValueError
        If a line is malformed, a key is unknown or missing, or the cameras disagree on ``f``,
        ``cy`` or ``doffs``; the message names the file and the field.

    References
    ----------
    Scharstein et al., "High-resolution stereo datasets with subpixel-accurate ground truth",
    GCPR 2014 (https://vision.middlebury.edu/stereo/data/scenes2014/).
    """
    with open(path, encoding="ascii", errors="replace") as fh:
        lines = [ln.strip() for ln in fh if ln.strip()]
    fields = {}
    for ln in lines:
        m = re.fullmatch(r"(\w+)\s*=\s*(.+)", ln)
        if m is None:
            raise ValueError(f"{path}: malformed line {excerpt(ln)}, expected key=value")
        key, value = m.group(1), m.group(2).strip()
        if key not in _MIDDLEBURY_KEYS:
            raise ValueError(f"{path}: invalid field {excerpt(key)}")
        fields[key] = value
    for key in ("cam0", "cam1", "baseline", "width", "height"):
        if key not in fields:
            raise ValueError(f"{path}: missing field {key}")
    f0, cx0, cy0 = _parse_matrix(path, "cam0", fields["cam0"])
    f1, cx1, cy1 = _parse_matrix(path, "cam1", fields["cam1"])
    if abs(f0 - f1) > _PIXEL_TOL:
        raise ValueError(f"{path}: field cam1 focal {f1} differs from cam0 focal {f0}")
    if abs(cy0 - cy1) > _PIXEL_TOL:
        raise ValueError(f"{path}: field cam1 cy {cy1} differs from cam0 cy {cy0} "
                         "(images are not rectified)")

    def number(key, kind=float):
        try:
            v = float(fields[key])
        except ValueError:
            raise ValueError(f"{path}: field {key} is not a number: {excerpt(fields[key])}") from None
        if kind is int and v != int(v):
            raise ValueError(f"{path}: field {key} must be an integer, got {excerpt(fields[key])}")
        return kind(v)

    # Middlebury rounds doffs and the cx values separately (Shelves is off by 1e-3 px).
    if "doffs" in fields and abs(number("doffs") - (cx1 - cx0)) > 0.01:
        raise ValueError(f"{path}: field doffs {fields['doffs']} differs from cx1 - cx0 = "
                         f"{cx1 - cx0}")
    baseline_mm = number("baseline")
    if baseline_mm <= 0:
        raise ValueError(f"{path}: field baseline must be > 0 mm, got {baseline_mm}")
    try:
        return Calibration(f=f0, cx0=cx0, cy=cy0, cx1=cx1, baseline=baseline_mm / 1000.0,
                           width=number("width", int), height=number("height", int),
                           ndisp=number("ndisp", int) if "ndisp" in fields else None)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e


def read_q_matrix(path):
    """Read an OpenCV 4x4 reprojection matrix stored as whitespace-separated text (``Q.dat``).

    Parameters
    ----------
    path : str or os.PathLike
        Text file with 16 numbers, row by row.

    Returns
    -------
    (4, 4) float64 ndarray
        Q; pass it to :meth:`Calibration.from_q` for depth.

    Raises
    ------
    ValueError
        If the file does not hold exactly 16 numbers.
    """
    with open(path, encoding="ascii", errors="replace") as fh:
        tokens = fh.read().split()
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise ValueError(f"{path}: Q matrix holds a non-numeric entry") from None
    if len(values) != 16:
        raise ValueError(f"{path}: Q matrix must hold 16 numbers, got {len(values)}")
    return np.array(values, dtype=np.float64).reshape(4, 4)
