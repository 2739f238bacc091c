"""Stage 6a, PPSR: the per-pixel search range ``y +- lambda_b * sigma`` that SGBMP searches.

Inside the occlusion proposal the guide is not trusted. We *widen the range* there rather than
drop the prior: sigma is raised to at least ``occlusion_sigma``. SGBMP's prior weight
``1 - lambda_s * exp(-lambda_d * |d - y| / sigma)`` flattens as sigma grows, so the same change
also makes the prior nearly flat there (a 16 px sigma leaves a pull of at most 0.3% per px),
and it needs no per-pixel switch in the matcher. Occluded pixels have no true match; their
result is whatever survives SGBMP's left-right check, as in OpenCV.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._params import StageParams, check_number


@dataclass(frozen=True)
class PPSRParams(StageParams):
    """``occlusion_sigma`` (px): sigma floor inside the occlusion proposal (3 sigma = 48 px
    with the default; SGBMP caps a band at ``max_band`` = 128). ``min_sigma`` (px): sigma floor
    everywhere, so a very confident guide still leaves a few disparities for sub-pixel fitting."""

    occlusion_sigma: float = 16.0
    min_sigma: float = 0.5

    def __post_init__(self):
        check_number("PPSRParams", "occlusion_sigma", self.occlusion_sigma, 0, 1024)
        check_number("PPSRParams", "min_sigma", self.min_sigma, 0, 1024)


def ppsr_sigma(sigma, occlusion, params=PPSRParams()):
    """The sigma map SGBMP gets: ``max(sigma, min_sigma)``, and ``occlusion_sigma`` at least
    inside the occlusion proposal.

    Parameters
    ----------
    sigma : (H, W) float32 ndarray
        Up-sampled standard deviation, full-resolution px.
    occlusion : (H, W) bool ndarray
        Filtered occlusion proposal.

    Returns
    -------
    (H, W) float32 ndarray

    References
    ----------
    Hu et al., Sec. "SGBM with PPSR" (lambda_b = 3).
    """
    if sigma.shape != occlusion.shape:
        raise ValueError(f"sigma has shape {sigma.shape}, occlusion {occlusion.shape}")
    out = np.maximum(sigma, np.float32(params.min_sigma))
    np.maximum(out, np.float32(params.occlusion_sigma), out=out, where=occlusion)
    return out


def num_disparities(max_disparity, min_disparity=0):
    """Smallest multiple of 16 that covers ``[min_disparity, max_disparity]`` (16..4096)."""
    span = max(16.0, float(max_disparity) - min_disparity + 1)
    return int(min(4096, -(-int(np.ceil(span)) // 16) * 16))
