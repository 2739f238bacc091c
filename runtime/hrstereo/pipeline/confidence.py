"""Stage 7, confidence: a calibrated probability that each matched pixel is within 1 px.

SGBMP keeps every pixel that passes its left-right check, right or wrong. This stage says how far
each one can be trusted, from what the matcher and the guide already know about it:

- the aggregated cost S around the winner (:meth:`hrstereo.sgbmp.SGBMP.compute_evidence`): its
  curvature and the margin to the runner-up, both relative to the winning cost; the winning cost;
  the left-right disagreement; whether the winner sits at its band's edge; how far sub-pixel
  fitting and the median filter moved it from the winning disparity;
- the guide: sigma as SGBMP got it (after PPSR and the occlusion proposal), ``|d - y| / sigma``,
  the occlusion proposal, and whether y itself lay outside the band searched (the image edge
  cut the band, so the true match may not have been searched at all), and the guide's slope;
- the neighbourhood (7x7): the left view's texture (mean |x-gradient|: matching is ambiguous
  where it is low), the spread of the valid disparities and their share of the window.

A Cython kernel (``cython_ext/_confidence.pyx``) computes the features and the model in one pass
over the pixels; :func:`features` gives the same features as a matrix for the fit.

A logistic model combines them. Its weights are fitted offline on generated scenes and ETH3D (never
on MiddEval3, the evaluation) by ``bench/fit_confidence.py``, which prints :data:`WEIGHTS`. They
belong to the default matcher parameters: costs scale with ``P1``, ``P2``, ``paths`` and
``cost_scale``, so other settings give a ranking that is still useful but less well calibrated.

``min_confidence`` is the validity policy: pixels below it become invalid in the disparity, depth
and cloud; ``confidence.pfm`` and ``disparity_dense.pfm`` keep every matched pixel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .. import _confidence
from ..sgbmp import get_num_threads
from ..checks import check_number
from ._params import StageParams

#: Feature names, in the order of :data:`WEIGHTS` (the last weight is the intercept).
_BASE = ("log_curvature", "log_margin", "log_cost", "lr_0", "lr_1", "lr_none", "at_edge", "y_cut",
         "log_sigma", "z", "z_over_2", "occluded", "moved", "log_texture", "log_local_std",
         "valid_around", "log_slope")
#: The continuous features also enter squared: it lowered the held-out log-loss on the fitting
#: data both ways (fitted on ETH3D, tested on the generated scenes, and the other way round).
_SQUARED = ("log_curvature", "log_margin", "log_cost", "log_sigma", "z", "log_texture",
            "log_local_std", "valid_around", "log_slope")
FEATURES = _BASE + tuple(f"{n}^2" for n in _SQUARED)

#: Logistic weights from ``bench/fit_confidence.py`` (features of :data:`FEATURES`, then the
#: intercept).
WEIGHTS = np.array([0.5418, 1.2514, 5.0133, 0.1219, 0.1959, 0.0000, -1.6980, -3.7406, -0.8594,
                    -0.4884, 2.3065, -0.1178, 0.2901, 0.5299, -0.1549, -7.3993, -0.2418, 0.0677,
                    0.1583, -0.1806, 0.1263, -0.1565, -0.1690, 0.0979, 6.3906, -0.0366, -27.4319],
                   np.float32)
#: The default threshold, by the rule of ``bench/fit_confidence.py``: the lowest confidence at
#: which the fitting pixels are observed within 1 px at least half the time.
DEFAULT_MIN_CONFIDENCE = 0.45

if (len(FEATURES) != _confidence.NUM_FEATURES
        or [_BASE.index(n) for n in _SQUARED] != list(_confidence.SQUARED_INDEX)):
    raise ImportError("the confidence kernel's features differ from FEATURES: rebuild the kernels "
                      "(cython_ext/_confidence.pyx writes them in FEATURES' order)")


@dataclass(frozen=True)
class ConfidenceParams(StageParams):
    """``min_confidence``: pixels whose confidence (P(|err| <= 1 px)) is below it are invalid
    in the disparity, depth and cloud; 0 keeps every matched pixel (the dense output)."""

    min_confidence: float = DEFAULT_MIN_CONFIDENCE

    def __post_init__(self):
        check_number("ConfidenceParams.min_confidence", self.min_confidence, 0, 1)


_EVIDENCE = ("best", "best_cost", "second_cost", "curvature", "lr_diff", "lo", "hi")


def _run(left, d, evidence, y, sigma, occlusion, weights, X, row_start, floor=-np.inf):
    if y.shape != d.shape or sigma.shape != d.shape or occlusion.shape != d.shape:
        raise ValueError(f"y, sigma and occlusion must be {d.shape} as the disparity, got "
                         f"{y.shape}, {sigma.shape}, {occlusion.shape}")
    if left.shape[:2] != d.shape:
        raise ValueError(f"the left view must be {d.shape} as the disparity, got {left.shape[:2]}")
    missing = [k for k in _EVIDENCE if k not in evidence]
    if missing:
        raise ValueError(f"evidence lacks {', '.join(missing)} (SGBMP.compute_evidence gives it)")
    wrong = [k for k in _EVIDENCE if np.shape(evidence[k]) != d.shape]
    if wrong:
        raise ValueError(f"evidence {', '.join(wrong)} must be {d.shape} as the disparity")
    w = np.ascontiguousarray(WEIGHTS if weights is None else weights, np.float32)
    if w.shape != (len(FEATURES) + 1,):
        raise ValueError(f"weights must have {len(FEATURES) + 1} entries, got {w.shape}")
    if left.dtype != np.uint8:
        raise TypeError(f"the left view must be the 8-bit one SGBMP matched (hrstereo.sgbmp."
                        f"as_8bit), got {left.dtype}")
    grey = left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gx = np.abs(cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE))
    out = np.empty(d.shape if X.shape[0] == 0 else (1, 1), np.float32)
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    i32 = lambda a: np.ascontiguousarray(a, np.int32)  # noqa: E731
    ev = evidence
    _confidence.confidence(f32(d), i32(ev["best"]), f32(ev["best_cost"]),
                           f32(ev["second_cost"]), f32(ev["curvature"]), f32(ev["lr_diff"]),
                           i32(ev["lo"]), i32(ev["hi"]), f32(y), f32(sigma),
                           np.ascontiguousarray(occlusion, bool).view(np.uint8), gx, w, out, X,
                           row_start, get_num_threads(), float(floor))
    return out


def features(left, d, evidence, y, sigma, occlusion):
    """The confidence features of the pixels with a finite disparity (for fitting the weights).

    Parameters
    ----------
    left : (H, W[, 3]) uint8 ndarray
        The left view as SGBMP matched it (:func:`hrstereo.sgbmp.as_8bit`); its texture is a
        feature.
    d : (H, W) float32 ndarray
        SGBMP's disparity (NaN or inf = invalid).
    evidence : dict of str to (H, W) ndarray
        :meth:`SGBMP.compute_evidence`'s evidence (``best``, ``best_cost``, ``second_cost``,
        ``curvature``, ``lr_diff``, ``lo``, ``hi``).
    y, sigma : (H, W) float32 ndarray
        The guide as SGBMP got it (sigma after PPSR).
    occlusion : (H, W) bool ndarray

    Returns
    -------
    X : (n, len(FEATURES)) float32 ndarray
    keep : (H, W) bool ndarray
        The pixels of X's rows, in C order.
    """
    keep = np.isfinite(d)
    counts = keep.sum(axis=1)
    row_start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    X = np.empty((int(counts.sum()), len(FEATURES)), np.float32)
    if X.shape[0]:
        _run(left, d, evidence, y, sigma, occlusion, None, X, row_start)
    return X, keep


def logistic(X, weights=None):
    """``P = 1 / (1 + exp(-(X @ w + b)))`` as float32 (``weights`` None: :data:`WEIGHTS`)."""
    weights = WEIGHTS if weights is None else weights
    t = X @ weights[:-1] + weights[-1]
    return (1.0 / (1.0 + np.exp(-np.clip(t, -30, 30)))).astype(np.float32)


#: Matches below this share of the guide's smallest disparity (the 1st percentile of its lower
#: bound y - lambda_b * sigma, over the pixels it does not call occluded) are no believable
#: matches: on the 4K demo scene (smallest true disparity 100 px) they were pixels of the left
#: strip, whose match lies off the right image, and of occlusions, and became points kilometres
#: away (there the guide was wrong too, and 98% were in the occlusion proposal). The guide's
#: lower bound, not y, so that an unsure guide (wide sigma) cuts nothing; the 1st percentile, not
#: the minimum, because the guide's own outliers reach far below the scene's range.
FLOOR_SHARE = 0.5
FLOOR_PERCENTILE = 1.0


def disparity_floor(y, sigma, lambda_b, occlusion=None):
    """The smallest believable disparity: :data:`FLOOR_SHARE` of the 1st percentile of
    ``y - lambda_b * sigma`` outside ``occlusion``; -inf (no floor) when that is not positive.

    The percentile is numpy's (its default, linear method, on the float32 values), without
    the copies and the partial sort: the kernel finds the two values around it by counting."""
    y = np.ascontiguousarray(y, np.float32)
    sigma = np.ascontiguousarray(sigma, np.float32)
    skip = (np.zeros((0, 0), np.uint8) if occlusion is None
            else np.ascontiguousarray(occlusion, bool).view(np.uint8))
    n, a, b = _confidence.lower_order_statistics(y, sigma, np.float32(lambda_b), skip,
                                                 FLOOR_PERCENTILE, get_num_threads())
    if n == 0:
        return -np.inf
    p = float(percentile_between(n, FLOOR_PERCENTILE, a, b))
    return FLOOR_SHARE * p if p > 0 else -np.inf


def percentile_between(n, q, a, b):
    """``np.percentile(v, q)`` of n float32 values v, given the two of them at ranks
    ``floor((n - 1) q / 100)`` and the next (``a`` and ``b``). numpy interpolates between those
    two by the fraction of that index; its own quantile of ``[a, b]`` at the fraction does it
    by the same code, in its own order of operations and rounding (read and tested with numpy
    2.4; the tests compare it with ``np.percentile`` wherever they run)."""
    q = float(q)  # a Python float, as np.percentile gets FLOOR_PERCENTILE: its weak-typed path
    virtual = (n - 1) * (q / 100)
    return np.quantile(np.array([a, b], np.float32), virtual - math.floor(virtual))


def confidence(left, d, evidence, y, sigma, occlusion, weights=None, floor=-np.inf):
    """(H, W) float32 P(|err| <= 1 px) of each matched pixel, NaN where ``d`` is NaN.

    Arguments as :func:`features`; ``weights`` None: :data:`WEIGHTS`. One pass of the kernel:
    ``logistic(features(...)[0], weights)`` without the feature matrix; then 0 wherever the
    guide's y lies outside the band SGBMP searched (the ``y_cut`` feature), and where
    ``d < floor`` (:func:`disparity_floor`).
    """
    # the kernel applies both rules: where the guide's own disparity was never searched (the
    # image edge or the range cut the band) the true match may lie off the right image
    return _run(left, d, evidence, y, sigma, occlusion, weights,
                np.empty((0, len(FEATURES)), np.float32), np.zeros(d.shape[0], np.int64), floor)


def apply_threshold(d, conf, min_confidence):
    """A copy of ``d`` with NaN where ``conf < min_confidence``; ``d`` itself when it is 0."""
    if min_confidence <= 0:
        return d
    out = d.copy()
    out[~(conf >= min_confidence)] = np.nan
    return out
