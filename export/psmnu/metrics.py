"""Disparity and uncertainty metrics (numpy): EPE, bad2, 3-sigma coverage, Spearman rank correlation."""
from __future__ import annotations

import numpy as np

from hrstereo.eval.metrics import disparity_metrics

__all__ = ["spearman", "stereo_metrics", "fit_sigma_scale", "summarise"]


def spearman(a, b, max_samples=2_000_000, seed=0):
    """Spearman rank correlation of two 1-D arrays (ties broken by order; fine for floats)."""
    a = np.asarray(a, np.float64).ravel()
    b = np.asarray(b, np.float64).ravel()
    if a.size != b.size:
        raise ValueError(f"arrays differ in size: {a.size} vs {b.size}")
    if a.size < 2:
        return float("nan")
    if a.size > max_samples:
        idx = np.random.default_rng(seed).choice(a.size, max_samples, replace=False)
        a, b = a[idx], b[idx]
    ra = np.empty(a.size)
    rb = np.empty(b.size)
    ra[np.argsort(a, kind="stable")] = np.arange(a.size)
    rb[np.argsort(b, kind="stable")] = np.arange(b.size)
    ra -= ra.mean()
    rb -= rb.mean()
    den = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def stereo_metrics(pred, sigma, gt, mask=None):
    """Metrics of one disparity map against ground truth.

    Parameters
    ----------
    pred, sigma, gt : (H, W) float ndarray
        Prediction, its standard deviation and the ground truth (non-finite = unknown).
    mask : (H, W) bool ndarray, optional
        Extra restriction of the evaluated pixels.

    Returns
    -------
    dict
        ``epe`` (mean |err|, px), ``bad1``/``bad2`` (% |err| > 1 / 2 px), ``cov3`` (% |err| <= 3 sigma),
        ``spearman`` (rank correlation of sigma and |err|), ``n`` (pixels), and ``err``/``sig`` arrays
        of the evaluated pixels for pooling.
    """
    valid = np.isfinite(gt)
    if mask is not None:
        valid &= mask
    err = np.abs(pred[valid] - gt[valid]).astype(np.float64)
    sig = sigma[valid].astype(np.float64)
    if err.size == 0:
        raise ValueError("no pixel with ground truth to evaluate")
    # EPE and bads as the runtime's Middlebury metrics (PSMNU is dense: avgErr, bad over all)
    m = disparity_metrics(pred, np.where(valid, gt, np.nan))
    return {
        "epe": m["avgErr"],
        "bad1": m["bad1"],
        "bad2": m["bad2"],
        "cov3": float(100.0 * (err <= 3 * sig).mean()),
        "spearman": spearman(sig, err),
        "n": int(err.size),
        "err": err,
        "sig": sig,
    }


def fit_sigma_scale(err, sig, coverage=0.9, k=3.0):
    """Smallest scale s such that ``|err| <= k * s * sigma`` holds on ``coverage`` of the pixels."""
    err = np.asarray(err, np.float64)
    sig = np.asarray(sig, np.float64)
    if err.size == 0:
        raise ValueError("no samples to fit the sigma scale")
    if not 0 < coverage < 1:
        raise ValueError(f"coverage must be in (0, 1), got {coverage}")
    ratio = err / (k * np.maximum(sig, 1e-12))
    # "higher": the quantile is an observed ratio, so the coverage is met, not interpolated under.
    return float(max(np.quantile(ratio, coverage, method="higher"), 1e-6))


def summarise(rows):
    """Mean of per-case metrics plus pooled coverage/Spearman; ``rows`` as from stereo_metrics."""
    err = np.concatenate([r["err"] for r in rows])
    sig = np.concatenate([r["sig"] for r in rows])
    out = {k: float(np.mean([r[k] for r in rows])) for k in ("epe", "bad1", "bad2", "cov3", "spearman")}
    out["cov3_pooled"] = float(100.0 * (err <= 3 * sig).mean())
    out["spearman_pooled"] = spearman(sig, err)
    return out
