"""A simulated guide: ground truth spoiled the way an up-sampled network output is.

Used by the benchmark, the demo and tests, where a scene's exact disparity is known and the
matcher's behaviour around an imperfect guide is what is being measured.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["simulated_guide"]


def simulated_guide(gt, seed=0, outlier_fraction=0.03, noise=(1.0, 3.0), outlier_sigma=10.0):
    """Return ``(y, sigma)`` float32 maps around a true disparity ``gt``.

    The error is a smooth field made at 1/8 resolution whose standard deviation varies over the
    image within ``noise`` (px), so neighbouring pixels err alike, as an up-sampled prediction
    does; sigma is that local standard deviation. Blobs covering ``outlier_fraction`` of the
    image are off by 20-150 px, and there sigma is ``outlier_sigma``: a network that knows it is
    unsure, but not by how much.

    Parameters
    ----------
    gt : (H, W) float ndarray
        True disparity without NaN (for example ``Scene.disparity_visible``).
    seed : int
    outlier_fraction : float in [0, 1)
    noise : (float, float)
        Range of the local error standard deviation, px.
    outlier_sigma : float
    """
    gt = np.asarray(gt, np.float32)
    if gt.ndim != 2 or not np.isfinite(gt).all():
        raise ValueError("gt must be a finite (H, W) disparity map")
    if not 0 <= outlier_fraction < 1:
        raise ValueError(f"outlier_fraction must be in [0, 1), got {outlier_fraction}")
    rng = np.random.default_rng(seed)
    h, w = gt.shape
    lh, lw = h // 8 + 1, w // 8 + 1
    up = lambda a, how=cv2.INTER_LINEAR: cv2.resize(a.astype(np.float32), (w, h), interpolation=how)
    std_low = cv2.GaussianBlur(rng.uniform(*noise, (lh, lw)).astype(np.float32), (0, 0), 4)
    err_low = rng.normal(0, 1, (lh, lw)).astype(np.float32) * std_low
    y = gt + up(err_low)
    sigma = up(std_low)
    if outlier_fraction > 0:
        blobs = cv2.GaussianBlur(rng.random((lh, lw)).astype(np.float32), (0, 0), 2)
        mask_low = blobs > np.quantile(blobs, 1 - outlier_fraction)
        offset_low = rng.uniform(20, 150, (lh, lw)) * rng.choice([-1, 1], (lh, lw)) * mask_low
        out = up(mask_low, cv2.INTER_NEAREST) > 0
        y = y + up(offset_low, cv2.INTER_NEAREST)
        sigma = np.where(out, np.float32(outlier_sigma), sigma)
    return y.astype(np.float32), sigma.astype(np.float32)
