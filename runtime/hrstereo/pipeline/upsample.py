"""Stage 3, up-sampling: y and sigma to full resolution, in full-resolution pixels."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._params import INTERPOLATION, StageParams, check_choice


@dataclass(frozen=True)
class UpsampleParams(StageParams):
    """``upsample_interpolation``: a name in ``INTERPOLATION`` (default "linear")."""

    upsample_interpolation: str = "linear"

    def __post_init__(self):
        check_choice("UpsampleParams", "upsample_interpolation", self.upsample_interpolation,
                     tuple(INTERPOLATION))


def upsample(y, sigma, shape, scale, params=UpsampleParams()):
    """Resize ``y`` and ``sigma`` to ``shape`` and multiply both by ``scale``.

    sigma is a standard deviation of a disparity, so it scales linearly with the image, exactly as
    y does: never scale the log-variance by ``scale ** 2`` and take its root afterwards unevenly.

    Parameters
    ----------
    y, sigma : (h, w) float32 ndarray
        Disparity and standard deviation at the reduced resolution, in its pixels.
    shape : (H, W)
    scale : float
        Full width over reduced width.

    Returns
    -------
    (y, sigma) : (H, W) float32 ndarray

    References
    ----------
    Hu et al., Sec. "SGBM with PPSR": "y_p and sigma_p are scaled ... to ensure the consistency
    between image scales".
    """
    H, W = shape
    if scale <= 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    how = INTERPOLATION[params.upsample_interpolation]
    out = []
    for a in (y, sigma):
        a = np.asarray(a, np.float32)
        if a.shape != (H, W):
            a = cv2.resize(a, (W, H), interpolation=how)
        else:
            a = a.copy()
        a *= np.float32(scale)
        out.append(a)
    if how in (cv2.INTER_CUBIC, cv2.INTER_LANCZOS4):  # overshoot: keep sigma >= 0
        np.maximum(out[1], 0, out=out[1])
    return out[0], out[1]
