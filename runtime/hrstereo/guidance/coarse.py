"""The ``coarse`` guide: SGBMP over the full range on a down-sampled pair (hierarchical SGM).

No trained model: the pair is down-sampled by a factor ``f``, SGBMP searches every disparity there,
and the result is the guide ``y`` with a ``sigma`` from the matcher's own evidence. At full
resolution SGBMP then searches ``f * (y +- 3 sigma)`` (the classical coarse-to-fine scheme of
Rothermel et al.'s tSGM in SURE).

The factor. ``f`` is the smallest power of two that leaves at most ``max_coarse_disparities``
(128) disparities to search at the coarse scale, as long as the coarse image stays at least
``min_coarse_width`` (128) px wide: 1/8 for 4112x3008 with 1024 disparities (514x376, 128
disparities), 1/2 for 1028x752 with 256, and 1 (no down-sampling) for 13 of the 15 MiddEval3
quarter-size pairs (ndisp 60..83; 1/2 for Jadeplant's 160 and Vintage's 190). 128 disparities
is where full-range SGBMP at 514x376 still takes ~0.5 s on two cores; a coarser level would lose
thin structures (a 10 px pole is 1 px at 1/8).

Sigma, in coarse px, from the aggregated cost S at each pixel (:meth:`SGBMP.compute_evidence`),
in units of the coarse matcher's P1:

- ``curvature``: ``S[d-1] + S[d+1] - 2 S[d]`` at the winner; a flat minimum is a weak one;
- ``gap``: the lowest S more than one disparity away from the winner, minus the winner's; a small
  gap is an ambiguous match (repetitive texture, no texture);
- ``lr``: the left-right disagreement of the winners (whole disparities);
- ``edge``: the range of the coarse disparity over 3x3 pixels; up-sampling mixes the two sides of
  a depth edge, whatever the matcher's confidence.

``sigma = max(SIGMA_FLOOR, SIGMA_SCALE * exp(b0 + b1*log1p(curvature) + b2*log1p(gap)
+ b3*log1p(lr) + b4*log1p(edge)))``. The b's are a least-squares fit of log(|err| + 0.1) on
those features; SIGMA_SCALE makes |err| <= 3 sigma hold on 92.5% of the pixels (full resolution,
exact ground truth) of the fitting scenes: 18 generated scenes, seeds 1000-1017, six at each of
1028x752, 2056x1504 and 4112x3008 (factors 2, 4, 8), their views through independent random
cameras (gain, gamma, vignetting, blur, noise) of strength 0, 0.5 and 1. ``bench/fit_coarse_sigma.py``
does the fit and prints these constants; tests and evaluations use other seeds. Why cameras and
92.5% rather than the 90% the contract asks: clean renderings are easier than real pairs, and
a sigma fitted on them alone covered 96% of them but only 72% of MiddEval3 trainingQ's
non-occluded pixels; fitted to exactly 90% of the camera-varied scenes it covers 81% there
(scale 0.49), at 92.5% (scale 1.20) 91.6% (85.6% with the occluded pixels) and ~98% of clean
generated scenes. The target is all that trainingQ was used for.

Pixels that the coarse matcher leaves invalid (left-right check, speckles, no band) are filled
along their row from the nearest valid pixels on each side: ``y`` the lower of the two (an
occluded pixel belongs to the background) and ``sigma = max(FILL_SIGMA, |d_left - d_right| / 3)``
so that ``y +- 3 sigma`` also reaches the other side. The guide never has holes; a row with no
valid pixel at all gets the middle of the range and a sigma spanning all of it.
"""
from __future__ import annotations

import logging

import cv2
import numpy as np

from ..sgbmp import SGBMP, multiple_of_16
from .base import LowResGuide

_log = logging.getLogger(__name__)

#: Fitted by bench/fit_coarse_sigma.py (see the module docstring); tied to the coarse matcher's
#: parameters below (block 3, P1 = 8*cn*9, P2 = 4*P1, 8 paths, cost_scale 1).
SIGMA_COEF = (1.4697, -0.5580, -0.4038, -0.0127, 0.4272)  # b0, curvature, gap, lr, edge
SIGMA_SCALE = 1.2019  # 92.50% coverage on the fitting scenes
#: Smallest sigma, coarse px (PPSR adds its own floor at full resolution).
SIGMA_FLOOR = 0.05
#: Sigma of a filled pixel, coarse px (2 px = 16 full-resolution px at 1/8).
FILL_SIGMA = 2.0


def coarse_factor(width, num_disparities, max_coarse_disparities=128, min_coarse_width=128):
    """The down-sampling factor: the smallest power of two that leaves at most
    ``max_coarse_disparities`` to search, unless the image would get narrower than
    ``min_coarse_width``."""
    f = 1
    while num_disparities / f > max_coarse_disparities and width / (2 * f) >= min_coarse_width:
        f *= 2
    return f


def default_num_disparities(width):
    """The range searched when none is given: a quarter of the width, a multiple of 16 (1024 at
    4112 px, the appliance's rig)."""
    return max(16, int(width) // 4 // 16 * 16)


def coarse_matcher(num_disparities, channels):
    """The SGBMP used at the coarse scale. OpenCV's suggested P1 = 8*cn*block^2, P2 = 4*P1;
    no uniqueness check (the gap feeds sigma instead)."""
    p1 = 8 * channels * 9
    return SGBMP(num_disparities=num_disparities, block_size=3, P1=p1, P2=4 * p1,
                 cost_scale=1.0, uniqueness_ratio=0, disp12_max_diff=1,
                 speckle_window_size=16, speckle_range=2)


def features(ev, disparity, p1):
    """The evidence in the sigma model's units: (curvature, gap, lr, edge), each >= 0, (h, w)
    float32. Pixels without evidence get 0 (they are filled, not modelled)."""
    curv = np.nan_to_num(ev["curvature"] / p1, nan=0.0)
    gap = np.nan_to_num((ev["second_cost"] - ev["best_cost"]) / p1, nan=0.0)
    lr = np.nan_to_num(ev["lr_diff"], nan=0.0)
    lr[lr < 0] = 8.0  # the right view has no winner there: as bad as a large disagreement
    d = np.nan_to_num(disparity, nan=0.0).astype(np.float32)
    k = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(d, k) - cv2.erode(d, k)
    return [np.maximum(a, 0).astype(np.float32) for a in (curv, gap, lr, edge)]


def sigma_from_features(feats, coef=None, scale=None, floor=None):
    """The calibrated sigma (coarse px) from :func:`features`."""
    coef = SIGMA_COEF if coef is None else coef
    scale = SIGMA_SCALE if scale is None else scale
    floor = SIGMA_FLOOR if floor is None else floor
    z = np.full(feats[0].shape, coef[0], np.float32)
    for b, a in zip(coef[1:], feats):
        z += np.float32(b) * np.log1p(a)
    return np.maximum(np.float32(scale) * np.exp(z), np.float32(floor))


def fill_invalid(y, sigma, num_disparities, fill_sigma=None):
    """Fill NaN pixels of ``y`` along rows (see the module docstring); returns new arrays."""
    fill_sigma = FILL_SIGMA if fill_sigma is None else fill_sigma
    y = np.array(y, np.float32)
    sigma = np.array(sigma, np.float32)
    bad = ~np.isfinite(y)
    if not bad.any():
        return y, sigma
    h, w = y.shape
    cols = np.broadcast_to(np.arange(w), (h, w))
    left_i = np.maximum.accumulate(np.where(bad, -1, cols), axis=1)
    right_i = np.minimum.accumulate(np.where(bad, w, cols)[:, ::-1], axis=1)[:, ::-1]
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    dl = np.where(left_i >= 0, y[rows, np.maximum(left_i, 0)], np.nan)
    dr = np.where(right_i < w, y[rows, np.minimum(right_i, w - 1)], np.nan)
    with np.errstate(invalid="ignore"):
        fill = np.fmin(dl, dr)  # the background side; fmin ignores a missing side
        spread = np.abs(dl - dr) / 3.0
    spread = np.nan_to_num(spread, nan=0.0)
    none = ~np.isfinite(fill)
    fill[none] = num_disparities / 2.0
    spread[none] = num_disparities / 6.0
    y[bad] = fill[bad]
    sigma[bad] = np.maximum(np.float32(fill_sigma), spread[bad])
    return y, sigma


def _downsample(img, w, h):
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


class CoarseGuide:
    """Guidance from full-range SGBMP on the down-sampled pair.

    Parameters
    ----------
    num_disparities : int, optional
        Full-resolution disparities to cover, ``[0, num_disparities)``; default a quarter of the
        image width (:func:`default_num_disparities`).
    factor : int, optional
        Down-sampling factor; default :func:`coarse_factor` of the width and range.

    ``predict`` returns a :class:`LowResGuide` at the coarse scale (``scale`` = full width over
    coarse width), like PSMNU's; the pipeline's up-sampling stage turns it into full-resolution
    ``y`` and ``sigma`` (both multiplied by ``scale``), and so does :func:`hrstereo.guidance.
    full_resolution`.
    """

    name = "coarse"
    path = None
    sha256 = None

    def __init__(self, num_disparities=None, factor=None):
        if num_disparities is not None and (isinstance(num_disparities, bool) or not isinstance(
                num_disparities, (int, np.integer)) or not 1 <= num_disparities <= 4096):
            raise ValueError(f"num_disparities must be an integer in [1, 4096], got "
                             f"{num_disparities!r}")
        if factor is not None and (isinstance(factor, bool) or not isinstance(
                factor, (int, np.integer)) or not 1 <= factor <= 64):
            raise ValueError(f"factor must be an integer in [1, 64], got {factor!r}")
        self.num_disparities = None if num_disparities is None else int(num_disparities)
        self.factor = None if factor is None else int(factor)

    def describe(self):
        return {"name": self.name, "num_disparities": self.num_disparities, "factor": self.factor}

    def plan(self, height, width):
        """(factor, coarse height, coarse width, coarse disparities) for an image size."""
        num = self.num_disparities or default_num_disparities(width)
        f = self.factor or coarse_factor(width, num)
        w, h = max(8, round(width / f)), max(8, round(height / f))
        return f, h, w, multiple_of_16(num * w / width)

    def predict_with_evidence(self, left, right):
        """:meth:`predict` plus the evidence features (for calibration)."""
        H, W = left.shape[:2]
        f, h, w, ndisp = self.plan(H, W)
        small_l, small_r = (_downsample(a, w, h) for a in (left, right))
        m = coarse_matcher(ndisp, 1 if small_l.ndim == 2 else small_l.shape[2])
        d, ev = m.compute_evidence(small_l, small_r)
        feats = features(ev, d, m.P1)
        sigma = sigma_from_features(feats)
        y, sigma = fill_invalid(d, sigma, ndisp)
        scale = W / w
        _log.debug("coarse guide: 1/%d (%dx%d, %d disparities), %.1f%% filled", f, w, h, ndisp,
                   100 * (~np.isfinite(d)).mean())
        top = (self.num_disparities or default_num_disparities(W)) - 1  # the largest searched
        return LowResGuide(y, sigma, scale, float(top)), d, feats

    def predict(self, left, right):
        """The coarse ``y`` and ``sigma`` (coarse px, no NaN) of a rectified pair."""
        return self.predict_with_evidence(left, right)[0]
