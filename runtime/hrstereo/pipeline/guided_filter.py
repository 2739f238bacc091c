"""Stage 5, the guided filter of the paper's Algorithm 1 (Cython kernel)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _filters
from ._params import StageParams

#: Columns per parallel task in the vertical pass (rows stay contiguous in memory).
_COLUMN_BLOCK = 256


@dataclass(frozen=True)
class GuidedFilterParams(StageParams):
    """``guided_filter``: run the filter (True) or pass y and the mask through (False)."""

    guided_filter: bool = True

    def __post_init__(self):
        if not isinstance(self.guided_filter, bool):
            raise TypeError(f"GuidedFilterParams.guided_filter must be True or False, "
                            f"got {self.guided_filter!r}")


def guided_filter(y, mask, params=GuidedFilterParams()):
    """Clean y and the occlusion mask together: a horizontal 3-pixel pass, then a vertical one.

    Each pass walks its line in order, in place: where the mask pixel is not the median of its
    3-pixel window, y there becomes the mean of its two neighbours and the mask the median. The
    first and last pixel of each line are left alone (the window needs both neighbours).

    Parameters
    ----------
    y : (H, W) float ndarray
        Up-sampled guide disparity.
    mask : (H, W) bool ndarray
        Occlusion proposal.

    Returns
    -------
    (y, mask) : (H, W) float32 ndarray, (H, W) bool ndarray
        New arrays; the inputs are not modified.

    References
    ----------
    Hu et al., Algorithm 1 (horizontal version) and the text after it (vertical version on the
    horizontal result).
    """
    y, mask = np.asarray(y), np.asarray(mask)
    if y.ndim != 2:
        raise ValueError(f"y must be (H, W), got shape {y.shape}")
    if y.dtype.kind != "f":
        raise TypeError(f"y has dtype {y.dtype}; convert it to float32")
    if mask.dtype != bool:
        raise TypeError(f"mask has dtype {mask.dtype}; pass a bool mask")
    if mask.shape != y.shape:
        raise ValueError(f"mask has shape {mask.shape}, y {y.shape}")
    y = np.array(y, np.float32, order="C", copy=True)
    m = np.array(mask, np.uint8, order="C", copy=True)
    if params.guided_filter:
        _filters.guided_filter_rows(y, m)
        _filters.guided_filter_cols(y, m, _COLUMN_BLOCK)
    return y, m.view(bool)
