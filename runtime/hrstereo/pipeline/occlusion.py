"""Stage 4, occlusion proposal: forward-project y along each row (Cython kernel)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _filters
from ..checks import check_number
from ._params import StageParams


@dataclass(frozen=True)
class OcclusionParams(StageParams):
    """``occlusion_tolerance`` (px): how close to or left of a pixel's target column a pixel
    further right must land to claim it. 0.5 = the same column; it also catches the gaps that
    rounding to columns would leave. Keep it < 1 - (steepest disparity slope along x)."""

    occlusion_tolerance: float = 0.5

    def __post_init__(self):
        check_number("OcclusionParams.occlusion_tolerance", self.occlusion_tolerance, 0, 1)


def occlusion_proposal(y, params=OcclusionParams()):
    """Mask of left pixels that the guide says are hidden in, or outside, the right view.

    A left pixel ``x`` lands at ``x - y(x)`` in the right image. It is occluded when a pixel
    further right (which then has a larger disparity) lands within ``occlusion_tolerance`` of its
    target column or left of it, and when its target falls off the right image (``< -0.5``).
    NaN pixels are not occluded and claim nothing.

    Parameters
    ----------
    y : (H, W) float ndarray
        Full-resolution guide disparity.

    Returns
    -------
    (H, W) bool ndarray
        True where occluded.

    References
    ----------
    Hu et al., Sec. "SGBM with PPSR": the occlusion proposal derived from PSMNU's disparity.
    """
    y = np.asarray(y)
    if y.ndim != 2:
        raise ValueError(f"y must be (H, W), got shape {y.shape}")
    if y.dtype.kind != "f":
        raise TypeError(f"y has dtype {y.dtype}; convert it to float32")
    out = np.empty(y.shape, np.uint8)
    _filters.occlusion_proposal(np.ascontiguousarray(y, np.float32), out,
                                float(params.occlusion_tolerance))
    return out.view(bool)
