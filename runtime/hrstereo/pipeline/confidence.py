"""Stage 7, confidence: a calibrated probability that each matched pixel is within 1 px.

SGBMP keeps every pixel that passes its left-right check, right or wrong. This stage says how far
each one can be trusted, from what the matcher and the guide already know about it:

- the aggregated cost S around the winner (:meth:`hrstereo.sgbmp.SGBMP.compute_evidence`): its
  curvature and the margin to the runner-up, both relative to the winning cost; the winning cost;
  the left-right disagreement; whether the winner sits at its band's edge;
- the guide: sigma as SGBMP got it (after PPSR and the occlusion proposal), ``|d - y| / sigma``,
  the occlusion proposal, and whether y itself lay outside the band searched (the image edge
  cut the band, so the true match may not have been searched at all).

A logistic model combines them. Its weights are fitted offline on generated scenes and ETH3D (never
on MiddEval3, the evaluation) by ``bench/fit_confidence.py``, which prints :data:`WEIGHTS`. They
belong to the default matcher parameters: costs scale with ``P1``, ``P2``, ``paths`` and
``cost_scale``, so other settings give a ranking that is still useful but less well calibrated.

``min_confidence`` is the validity policy: pixels below it become invalid in every output.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ._params import StageParams, check_number

#: Feature names, in the order of :data:`WEIGHTS` (the last weight is the intercept).
_BASE = ("log_curvature", "log_margin", "log_cost", "lr_0", "lr_1", "lr_none", "at_edge", "y_cut",
         "log_sigma", "z", "z_over_2", "occluded", "moved", "log_texture", "log_local_std",
         "valid_around", "log_slope")
#: The continuous features also enter squared: it lowered the held-out log-loss on the fitting
#: data both ways (fitted on ETH3D, tested on the generated scenes, and the other way round).
_SQUARED = ("log_curvature", "log_margin", "log_cost", "log_sigma", "z", "log_texture",
            "log_local_std", "valid_around", "log_slope")
FEATURES = _BASE + tuple(f"{n}^2" for n in _SQUARED)
_SQ_INDEX = [_BASE.index(n) for n in _SQUARED]

#: Logistic weights from ``bench/fit_confidence.py`` (features of :data:`FEATURES`, then the
#: intercept).
WEIGHTS = np.array([0.5787, 1.1615, 5.5630, 0.1268, 0.2017, 0.0000, -2.3602, -3.6784, -0.9245,
                    -0.5034, 2.3472, -0.0462, 0.2996, 0.4576, -0.1579, -7.5962, -0.2285, 0.0882,
                    0.1434, -0.2170, 0.1506, -0.1584, -0.1548, 0.1060, 6.4831, -0.0357, -29.3362],
                   np.float32)
#: The default threshold, by the rule of ``bench/fit_confidence.py``: the lowest confidence at
#: which the fitting pixels are observed within 1 px at least half the time.
DEFAULT_MIN_CONFIDENCE = 0.45

#: Rows per block: the features of one block (~14 float32 per pixel) stay a few tens of MB at 4K.
_BLOCK_ROWS = 256


@dataclass(frozen=True)
class ConfidenceParams(StageParams):
    """``min_confidence``: pixels whose confidence (P(|err| <= 1 px)) is below it are invalid
    in the disparity, depth and cloud; 0 keeps every matched pixel (the dense output)."""

    min_confidence: float = DEFAULT_MIN_CONFIDENCE

    def __post_init__(self):
        check_number("ConfidenceParams", "min_confidence", self.min_confidence, 0, 1)


#: Side of the square window of the neighbourhood features (texture, local spread, validity).
_WINDOW = 7


def neighbourhood(left, d, y):
    """Image-level maps the features read: ``texture`` (mean |x-gradient| of the grey left view
    in a window: matching is ambiguous where it is low), ``local_std`` (spread of the valid
    disparities around each pixel), ``valid_around`` (their share of the window) and ``slope``
    (the guide's disparity gradient: a square window is biased on a slanted surface).

    Parameters
    ----------
    left : (H, W[, 3]) uint8 or uint16 ndarray
    d : (H, W) float32 ndarray, NaN = invalid
    y : (H, W) float32 ndarray
        The guide's disparity.

    Returns
    -------
    dict of str to (H, W) float32 ndarray
    """
    grey = left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    grey = grey.astype(np.float32) * (255.0 / 65535.0 if grey.dtype == np.uint16 else 1.0)
    box = dict(ksize=(_WINDOW, _WINDOW), borderType=cv2.BORDER_REFLECT)
    texture = cv2.boxFilter(np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)), -1, **box)
    valid = np.isfinite(d)
    dz = np.where(valid, d, np.float32(0))
    n = cv2.boxFilter(valid.astype(np.float32), -1, normalize=False, **box)
    s1 = cv2.boxFilter(dz, -1, normalize=False, **box)
    s2 = cv2.boxFilter(dz * dz, -1, normalize=False, **box)
    safe = np.maximum(n, 1)
    var = np.maximum(s2 / safe - (s1 / safe) ** 2, 0)
    yz = np.nan_to_num(y, nan=0.0)
    slope = (np.abs(cv2.Sobel(yz, cv2.CV_32F, 1, 0, ksize=3))
             + np.abs(cv2.Sobel(yz, cv2.CV_32F, 0, 1, ksize=3))) * np.float32(1 / 8)
    return {"texture": texture, "local_std": np.sqrt(var), "valid_around": n / _WINDOW ** 2,
            "slope": slope}


def features(d, evidence, y, sigma, occlusion, around):
    """The confidence features of the pixels with a finite disparity.

    Parameters
    ----------
    d : (h, W) float32 ndarray
        SGBMP's disparity (NaN = invalid).
    evidence : dict of str to (h, W) ndarray
        :meth:`SGBMP.compute_evidence`'s evidence for the same rows (``best``, ``best_cost``,
        ``second_cost``, ``curvature``, ``lr_diff``, ``lo``, ``hi``).
    y, sigma : (h, W) float32 ndarray
        The guide as SGBMP got it (sigma after PPSR).
    occlusion : (h, W) bool ndarray
    around : dict of str to (h, W) float32 ndarray
        :func:`neighbourhood`'s maps for the same rows.

    Returns
    -------
    X : (n, len(FEATURES)) float32 ndarray
    keep : (h, W) bool ndarray
        The pixels of X's rows, in C order.
    """
    keep = np.isfinite(d)
    best = evidence["best"][keep].astype(np.float32)
    lo = evidence["lo"][keep]
    hi = evidence["hi"][keep]
    cost = evidence["best_cost"][keep]
    rel = 1.0 / (cost + 1.0)
    lr = evidence["lr_diff"][keep]
    dk, yk = d[keep], y[keep]
    s = np.maximum(sigma[keep], np.float32(0.05))
    z = np.abs(dk - yk) / s
    cut = (yk < lo - 0.5) | (yk > hi - 0.5)
    X = np.empty((dk.size, len(FEATURES)), np.float32)
    X[:, 0] = np.log(evidence["curvature"][keep] * rel + 1e-3)
    X[:, 1] = np.log((evidence["second_cost"][keep] - cost) * rel + 1e-3)
    X[:, 2] = np.log(cost + 1.0)
    X[:, 3] = lr == 0
    X[:, 4] = lr == 1
    X[:, 5] = lr < 0
    X[:, 6] = (best == lo) | (best == hi - 1)
    X[:, 7] = np.where(np.isfinite(yk), cut, True)
    X[:, 8] = np.log(s)
    X[:, 9] = np.minimum(np.nan_to_num(z, nan=10.0), 10.0)
    X[:, 10] = np.maximum(X[:, 9] - 2.0, 0.0)
    X[:, 11] = occlusion[keep]
    X[:, 12] = np.minimum(np.abs(dk - best), 4.0)
    X[:, 13] = np.log(around["texture"][keep] + 1.0)
    X[:, 14] = np.log(around["local_std"][keep] + 0.1)
    X[:, 15] = around["valid_around"][keep]
    X[:, 16] = np.log(np.minimum(around["slope"][keep], 4.0) + 0.01)
    np.square(X[:, _SQ_INDEX], out=X[:, len(_BASE):])
    np.nan_to_num(X, copy=False, nan=0.0)  # a pixel the median filter made valid has no band
    return X, keep


def logistic(X, weights=None):
    """``P = 1 / (1 + exp(-(X @ w + b)))`` as float32 (``weights`` None: :data:`WEIGHTS`)."""
    weights = WEIGHTS if weights is None else weights
    t = X @ weights[:-1] + weights[-1]
    return (1.0 / (1.0 + np.exp(-np.clip(t, -30, 30)))).astype(np.float32)


def confidence(left, d, evidence, y, sigma, occlusion, weights=None):
    """(H, W) float32 P(|err| <= 1 px) of each matched pixel, NaN where ``d`` is NaN.

    Arguments as :func:`neighbourhood` and :func:`features` (whole images); computed in blocks
    of rows to bound memory.
    """
    h = d.shape[0]
    if y.shape != d.shape or sigma.shape != d.shape or occlusion.shape != d.shape:
        raise ValueError(f"y, sigma and occlusion must be {d.shape} as the disparity")
    around = neighbourhood(left, d, y)
    out = np.full(d.shape, np.nan, np.float32)
    for r0 in range(0, h, _BLOCK_ROWS):
        rows = slice(r0, min(h, r0 + _BLOCK_ROWS))
        X, keep = features(d[rows], {k: v[rows] for k, v in evidence.items()}, y[rows],
                           sigma[rows], occlusion[rows], {k: v[rows] for k, v in around.items()})
        block = out[rows]
        block[keep] = logistic(X, weights)
    return out


def apply_threshold(d, conf, min_confidence):
    """A copy of ``d`` with NaN where ``conf < min_confidence``; ``d`` itself when it is 0."""
    if min_confidence <= 0:
        return d
    out = d.copy()
    out[~(conf >= min_confidence)] = np.nan
    return out
