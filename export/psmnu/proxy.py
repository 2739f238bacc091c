"""Proxy labels for pairs without ground truth: the confident pixels of the project's own
classical matcher (Tonioni et al., "Unsupervised Adaptation for Deep Stereo", ICCV 2017, used
confidence-filtered SGM the same way).

The matcher is hrstereo's whole pipeline with the ``coarse`` guide (full-range SGBMP on the
down-sampled pair, then SGBMP at full size; no network, so the labels do not inherit the errors
of the model being adapted). What it keeps has passed SGBMP's left-right check, and the labels
keep only the pixels whose confidence (:mod:`hrstereo.pipeline.confidence`, a calibrated
P(|err| <= 1 px)) is at least ``min_confidence``. With ``agree_with_sgbm``, a label must also lie
within 1 px of OpenCV's StereoSGBM with the paper's parameters (its uniqueness test and its own
left-right check): two matchers that fail differently rarely agree on a wrong match.
"""
from __future__ import annotations

import numpy as np

__all__ = ["DEFAULT_LABEL_CONFIDENCE", "proxy_labels"]

#: Labels are pixels the matcher rates at least this likely within 1 px.
DEFAULT_LABEL_CONFIDENCE = 0.9


def proxy_labels(left, right, num_disparities, min_confidence=DEFAULT_LABEL_CONFIDENCE,
                 agree_with_sgbm=False):
    """(H, W) float32 disparity labels, NaN where the matcher is not confident.

    Parameters
    ----------
    left, right : (H, W, 3) uint8 RGB ndarray
        A rectified pair, at the scale the labels are for.
    num_disparities : int
        The range searched, a multiple of 16.
    min_confidence : float in (0, 1]
    agree_with_sgbm : bool
        Keep only labels within 1 px of OpenCV SGBM's disparity.
    """
    from hrstereo.pipeline import Pipeline
    if not 0 < min_confidence <= 1:
        raise ValueError(f"min_confidence must be in (0, 1], got {min_confidence}")
    r = Pipeline(guide="coarse", num_disparities=int(num_disparities),
                 min_confidence=float(min_confidence)).process(left, right)
    d = np.asarray(r.disparity, np.float32).copy()
    d[~np.isfinite(d)] = np.nan
    if agree_with_sgbm:
        from hrstereo.eval.methods import sgbm_disparity
        with np.errstate(invalid="ignore"):
            d[~(np.abs(d - sgbm_disparity(left, right, int(num_disparities))) <= 1)] = np.nan
    return d
