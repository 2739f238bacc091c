"""Stage 6a, PPSR: the per-pixel search range ``y +- lambda_b * sigma`` that SGBMP searches.

Inside the occlusion proposal the guide is not trusted, and there are two ways to treat it.
``occlusion_sigma`` > 0 *widens the range* there: sigma is raised to at least that value, which
also flattens SGBMP's prior (``1 - lambda_s * exp(-lambda_d * |d - y| / sigma)``), so no
per-pixel switch is needed in the matcher. The default, 0, leaves the range as the guide gave it
and leaves the occluded pixels to the confidence stage, which knows the proposal: measured on
ETH3D and on MiddEval3 trainingQ (``bench/occlusion.py``), widening made more wrong matches inside
the occlusions than it found right ones, most clearly with a guide that is right
(docs/confidence.md).

A memory and time budget. SGBMP stores two 16-bit costs per band entry, so its memory and time
follow the total band width: a guide that is unsure everywhere (sigma of 20+ px, an early or
out-of-domain model) would fill every band to ``max_band`` (128 entries: 6 GB at 4112x3008).
``max_mean_band`` bounds the mean entries per pixel: when the bands would exceed it, the widest
are capped (SGBMP centres a capped band on y) at the largest width that meets the budget.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import check_number
from ..sgbmp import multiple_of_16
from ._params import StageParams


@dataclass(frozen=True)
class PPSRParams(StageParams):
    """``occlusion_sigma`` (px): sigma floor inside the occlusion proposal (0: none; 16 gives
    3 sigma = 48 px; SGBMP caps a band at ``max_band`` = 128). ``min_sigma`` (px): sigma floor
    everywhere, so a very confident guide still leaves a few disparities for sub-pixel fitting."""

    occlusion_sigma: float = 0.0
    min_sigma: float = 0.5
    #: mean band entries per pixel at most (None: no budget). The pipeline needs ~4.1 bytes per
    #: entry plus ~1.1 GB at 4112x3008, so 40 keeps it near 3.1 GB there
    #: (:func:`pipeline_peak_bytes`).
    max_mean_band: float | None = 40.0

    def __post_init__(self):
        check_number("PPSRParams.occlusion_sigma", self.occlusion_sigma, 0, 1024)
        check_number("PPSRParams.min_sigma", self.min_sigma, 0, 1024)
        if self.max_mean_band is not None:
            check_number("PPSRParams.max_mean_band", self.max_mean_band, 3, 4096)


#: Measured peak memory of the pipeline: bytes per band entry (the cost volumes C and S), and
#: per pixel besides the band (images, guide maps, the confidence stage, outputs: ~1.1 GB at
#: 4112x3008). The matcher keeps the last pair's volumes while the other stages run, so from
#: the second pair on the peak is their sum: 2.65 GB on the demo's 32.4 entries a pixel (2.70 GB
#: before the bands and the evidence were kept too; 2.36 GB while the volumes were freed after
#: each pair, when ~0.7 GB covered the rest).
BYTES_PER_BAND_ENTRY = 4.1
BYTES_PER_PIXEL = 1.1e9 / (4112 * 3008)


def pipeline_peak_bytes(width, height, mean_band):
    """About the peak memory of the pipeline on a ``width`` x ``height`` pair whose bands hold
    ``mean_band`` entries per pixel on average (at most ``max_mean_band``): what a batch worker
    must hold for one pair at once."""
    return int(width * height * (BYTES_PER_PIXEL + BYTES_PER_BAND_ENTRY * mean_band))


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
    return int(min(4096, multiple_of_16(span)))


def band_cap(counts, max_mean_band, max_band):
    """Largest band width cap (3..max_band) whose capped widths average at most ``max_mean_band``.

    Parameters
    ----------
    counts : int ndarray
        How many pixels have each band width, from 0 to ``max_band`` (wider ones counted at
        ``max_band``), as :meth:`SGBMP.width_counts` gives them.
    max_mean_band : float or None
        The budget; None returns ``max_band``.
    max_band : int
        SGBMP's own cap.

    Returns
    -------
    int
    """
    counts = np.asarray(counts, np.int64)
    if counts.shape != (max_band + 1,):
        raise ValueError(f"counts must have max_band + 1 = {max_band + 1} entries, got "
                         f"{counts.shape}")
    size = int(counts.sum())
    if max_mean_band is None or size == 0:
        return int(max_band)
    k = np.arange(max_band + 1)
    below = np.concatenate([[0], np.cumsum(counts * k)[:-1]])        # sum of widths < c
    at_or_above = size - np.concatenate([[0], np.cumsum(counts)[:-1]])
    mean = (below + k * at_or_above) / size                            # mean of min(w, c), c = k
    ok = np.nonzero(mean <= max_mean_band)[0]
    return int(max(3, ok[-1] if ok.size else 3))
