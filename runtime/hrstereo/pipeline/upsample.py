"""Stage 3, up-sampling: y and sigma to full resolution, in full-resolution pixels."""
from __future__ import annotations

from dataclasses import dataclass

from ..guidance.base import resize_scaled
from ..checks import check_choice
from ._params import INTERPOLATION, StageParams


@dataclass(frozen=True)
class UpsampleParams(StageParams):
    """``upsample_interpolation``: a name in ``INTERPOLATION`` (default "linear")."""

    upsample_interpolation: str = "linear"

    def __post_init__(self):
        check_choice("UpsampleParams.upsample_interpolation", self.upsample_interpolation,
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
    return resize_scaled(y, sigma, shape, scale, INTERPOLATION[params.upsample_interpolation])
