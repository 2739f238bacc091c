"""Disparity error metrics as the Middlebury v3 SDK defines them (``evaldisp.cpp``).

A pixel is *evaluated* where the ground truth is known (finite) and the mask selects it: ``all``
is ``mask > 0``, ``nonocc`` is ``mask == 255`` (MiddEval3's ``mask0nocc.png``: 255 non-occluded,
128 occluded, 0 no ground truth). A pixel is *predicted* where the disparity is finite.

- ``badT``: % of evaluated pixels that are predicted and have ``|err| > T``
  (T = 0.5, 1, 2, 4); ``invalid``: % of evaluated pixels without a prediction;
  ``totbadT = badT + invalid``. All three divide by every evaluated pixel.
- ``avgErr``, ``rms``, ``stdErr`` (standard deviation of ``|err|``, the paper's noise measure)
  and the quantiles ``A50``, ``A90``, ``A99`` of ``|err|`` are over predicted pixels, as the SDK
  divides ``avgErr`` by ``n - invalid`` since 2014.

As the SDK does, predictions may be clipped to ``[0, max_disparity]`` (the case's ``ndisp``)
first, in fairness to methods that do not use the given range.
"""
from __future__ import annotations

import numpy as np

__all__ = ["BAD_THRESHOLDS", "MASKS", "METRIC_KEYS", "disparity_metrics", "evaluation_mask"]

#: Error thresholds (px) of the ``badT`` / ``totbadT`` metrics.
BAD_THRESHOLDS = (0.5, 1.0, 2.0, 4.0)
#: Mask names: ``all`` = ground truth known, ``nonocc`` = known and not occluded.
MASKS = ("all", "nonocc")
#: Mask value of a non-occluded pixel in MiddEval3's ``mask0nocc.png``.
NONOCC = 255
#: Quantiles of |err| reported as ``A50``, ``A90``, ``A99``.
QUANTILES = (50, 90, 99)


def bad_key(t, prefix="bad"):
    return f"{prefix}{t:g}"  # bad0.5, bad1, bad2, bad4 (the SDK's bad1.0 is "bad1")


#: Keys of :func:`disparity_metrics`' result that are percentages or pixels, in report order.
METRIC_KEYS = tuple([bad_key(t) for t in BAD_THRESHOLDS] + ["invalid"]
                    + [bad_key(t, "totbad") for t in BAD_THRESHOLDS] + ["D1"]
                    + ["avgErr", "rms", "stdErr"] + [f"A{q}" for q in QUANTILES])


def evaluation_mask(gt, mask=None, which="all"):
    """Pixels to evaluate: finite ground truth, selected by ``mask`` as ``which`` says.

    Parameters
    ----------
    gt : (H, W) float ndarray
        Ground-truth disparity; non-finite (inf in MiddEval3's PFM, NaN here) = unknown.
    mask : (H, W) uint8 ndarray, optional
        0 = no ground truth, 128 = occluded, 255 = non-occluded. Without it, ``nonocc`` is the
        same as ``all``: give a mask that marks occlusions to tell them apart.
    which : {"all", "nonocc"}

    Returns
    -------
    (H, W) bool ndarray

    Raises
    ------
    ValueError
        If ``which`` is unknown or the shapes differ.
    """
    if which not in MASKS:
        raise ValueError(f"which must be one of {', '.join(MASKS)}, got {which!r}")
    gt = np.asarray(gt)
    if gt.ndim != 2:
        raise ValueError(f"gt must be (H, W), got shape {gt.shape}")
    out = np.isfinite(gt)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != gt.shape:
            raise ValueError(f"mask has shape {mask.shape}, gt {gt.shape}")
        out &= (mask == NONOCC) if which == "nonocc" else (mask > 0)
    return out


def disparity_metrics(disparity, gt, mask=None, which="all", *, max_disparity=None):
    """Middlebury v3 metrics of one disparity map.

    Parameters
    ----------
    disparity : (H, W) float ndarray
        Prediction; non-finite = no prediction.
    gt : (H, W) float ndarray
        Ground truth; non-finite = unknown.
    mask : (H, W) uint8 ndarray, optional
        See :func:`evaluation_mask`.
    which : {"all", "nonocc"}
    max_disparity : float, optional
        Clip predictions to ``[0, max_disparity]`` first, as the SDK does with ``maxdisp``.

    Returns
    -------
    dict
        ``bad0.5``, ``bad1``, ``bad2``, ``bad4``, ``invalid``, ``totbad0.5`` .. ``totbad4``,
        ``D1`` (KITTI 2015: |err| > 3 px and > 5% of the truth, a missing prediction counted as
        one; %),
        ``avgErr``, ``rms``, ``stdErr``, ``A50``, ``A90``, ``A99`` (px; NaN when nothing is
        predicted), ``n`` (evaluated pixels) and ``coverage`` (% of the image evaluated).

    Raises
    ------
    ValueError
        If the shapes differ or no pixel can be evaluated.

    References
    ----------
    Scharstein et al., GCPR 2014; MiddEval3 SDK ``evaldisp.cpp``. Hu et al., Sec. IV-A
    (``stdErr``).

    Examples
    --------
    >>> gt = np.array([[1.0, 2.0], [3.0, np.inf]])
    >>> m = disparity_metrics(np.array([[1.0, 4.0], [np.nan, 0.0]]), gt)
    >>> m["bad1"], m["invalid"], m["avgErr"]
    (33.333333333333336, 33.333333333333336, 1.0)
    """
    d = np.asarray(disparity)
    if d.ndim != 2 or d.shape != np.shape(gt):
        raise ValueError(f"disparity has shape {d.shape}, gt {np.shape(gt)}")
    ev = evaluation_mask(gt, mask, which)
    n = int(ev.sum())
    if n == 0:
        raise ValueError(f"no pixel to evaluate with the {which!r} mask (no known ground truth)")
    d = d[ev].astype(np.float64)
    g = np.asarray(gt)[ev].astype(np.float64)
    pred = np.isfinite(d)
    if max_disparity is not None:
        d = np.clip(d, 0.0, float(max_disparity))
    err = np.abs(d[pred] - g[pred])
    out = {bad_key(t): 100.0 * int(np.count_nonzero(err > t)) / n for t in BAD_THRESHOLDS}
    out["invalid"] = 100.0 * (n - err.size) / n
    # KITTI 2015's D1: off by more than 3 px and by more than 5% of the truth. The devkit fills
    # missing disparities by interpolation first; here, as in totbad, a missing one is an error.
    d1 = int(np.count_nonzero((err > 3.0) & (err > 0.05 * np.abs(g[pred]))))
    out["D1"] = 100.0 * d1 / n + out["invalid"]
    for t in BAD_THRESHOLDS:
        out[bad_key(t, "totbad")] = out[bad_key(t)] + out["invalid"]
    if err.size:
        out.update(avgErr=float(err.mean()), rms=float(np.sqrt(np.mean(err * err))),
                   stdErr=float(err.std()))
        out.update({f"A{q}": float(v) for q, v in zip(QUANTILES, np.percentile(err, QUANTILES))})
    else:
        out.update({k: float("nan") for k in ("avgErr", "rms", "stdErr")})
        out.update({f"A{q}": float("nan") for q in QUANTILES})
    out["n"] = n
    out["coverage"] = 100.0 * n / ev.size
    return out
