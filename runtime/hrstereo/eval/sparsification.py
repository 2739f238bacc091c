"""How good a confidence is: sparsification curves and reliability, with their plots.

A *sparsification curve* keeps a method's most confident pixels at a growing density (the share
of the pixels with ground truth that are kept) and gives the kept pixels' avgErr and bad2 (% of
the kept pixels wrong by more than 2 px). The *oracle* keeps pixels in the order of their true
error: no confidence can do better at any density. The area under a curve, as the mean avgErr
over the densities from 0 to the method's own, summarises it (lower is better).

The *reliability* of a confidence: predicted P(|err| <= 1 px), in bins, against the frequency
observed in each bin. The *sigma coverage* of a guide: the share of the pixels with ground truth
whose true disparity lies within ``y ± k sigma``, against k; a Gaussian error with that sigma
would give ``erf(k / sqrt 2)``, and PPSR searches k = 3.

Plots are drawn with OpenCV (no matplotlib on the drone).
"""
from __future__ import annotations

import cv2
import numpy as np

from .figures import COLOURS, FONT, Axes
from .metrics import evaluation_mask

__all__ = ["COVERAGE_K", "DENSITIES", "auc", "coverage_counts", "curve", "curve_of",
           "gaussian_coverage", "matched_errors", "mean_curve", "plot_coverage", "plot_curves",
           "plot_reliability", "reliability"]

#: Densities (% of the pixels with ground truth) at which the curves are read.
DENSITIES = np.round(np.arange(2.5, 100.01, 2.5), 1)
_BINS = 10
#: Multiples of sigma at which the sigma coverage is read.
COVERAGE_K = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)


def _stats(err_sorted, counts):
    """avgErr and bad2 (% of kept) of the first ``counts`` entries of ``err_sorted``."""
    csum = np.concatenate([[0.0], np.cumsum(err_sorted)])
    cbad = np.concatenate([[0], np.cumsum(err_sorted > 2)])
    k = np.maximum(counts, 1)
    return csum[counts] / k, 100.0 * cbad[counts] / k


def curve(disparity, confidence, gt, mask=None, max_disparity=None, densities=DENSITIES):
    """The sparsification curve of one case, and the oracle's, at ``densities``.

    Parameters
    ----------
    disparity : (H, W) float ndarray
        Every matched pixel (NaN = none).
    confidence : (H, W) float ndarray
        Higher = more confident; NaN where ``disparity`` is NaN.
    gt, mask : as :func:`hrstereo.eval.metrics.disparity_metrics` (the ``all`` pixels).
    max_disparity : float, optional
        Clip the predictions to ``[0, max_disparity]`` first, as the scores do.
    densities : sequence of float
        % of the pixels with ground truth (:data:`DENSITIES`); those above the method's own
        density are left out.

    Returns
    -------
    dict
        ``density`` (% kept, the densities the method reaches), ``avgErr``, ``bad2``,
        ``oracle_avgErr``, ``oracle_bad2`` (lists, one value per density), ``dense_density``.
    """
    return curve_of(*matched_errors(disparity, confidence, gt, mask, max_disparity), densities)


def matched_errors(disparity, confidence, gt, mask=None, max_disparity=None):
    """``(|err|, confidence, n)`` of the matched pixels among the ``n`` with ground truth
    ("all"), predictions clipped to ``[0, max_disparity]`` as the scores are."""
    ev = evaluation_mask(gt, mask, "all")
    d = np.asarray(disparity, np.float64)[ev]
    c = np.asarray(confidence, np.float64)[ev]
    g = np.asarray(gt, np.float64)[ev]
    ok = np.isfinite(d) & np.isfinite(c)
    if max_disparity is not None:
        d = np.clip(d, 0.0, float(max_disparity))
    return np.abs(d[ok] - g[ok]), c[ok], int(ev.sum())


def curve_of(err, conf, n, densities=DENSITIES):
    """:func:`curve` from :func:`matched_errors`' output."""
    dense = 100.0 * err.size / max(n, 1)
    densities = np.asarray(densities, np.float64)
    dens = densities[densities <= dense + 1e-9]
    counts = np.round(dens / 100.0 * n).astype(np.int64)
    counts = np.minimum(counts, err.size)
    by_conf = err[np.argsort(-conf, kind="stable")]
    avg, bad2 = _stats(by_conf, counts)
    oavg, obad2 = _stats(np.sort(err), counts)
    return {"density": dens.tolist(), "avgErr": avg.tolist(), "bad2": bad2.tolist(),
            "oracle_avgErr": oavg.tolist(), "oracle_bad2": obad2.tolist(),
            "dense_density": dense}


def auc(values):
    """Mean of a curve's values over its densities (the area under it, per unit of density)."""
    v = np.asarray(values, np.float64)
    return float(v.mean()) if v.size else float("nan")


def mean_curve(curves):
    """The curves of several cases averaged at the densities that every case reaches."""
    if not curves:
        raise ValueError("no curves to average")
    k = min(len(c["density"]) for c in curves)
    out = {"density": curves[0]["density"][:k]}
    for key in ("avgErr", "bad2", "oracle_avgErr", "oracle_bad2"):
        out[key] = np.mean([c[key][:k] for c in curves], axis=0).tolist()
    out["dense_density"] = float(np.mean([c["dense_density"] for c in curves]))
    return out


def reliability(confidence, ok, bins=_BINS):
    """Predicted against observed P(|err| <= 1 px) in equal-width bins of the confidence.

    Parameters
    ----------
    confidence : float ndarray
        Predicted probabilities in [0, 1] (any shape; NaN ignored).
    ok : bool ndarray
        Whether each pixel is within 1 px, same shape.

    Returns
    -------
    list of dict
        One per non-empty bin: ``lo``, ``hi``, ``share`` (of the pixels), ``predicted``,
        ``observed``, ``n``.
    """
    p = np.asarray(confidence, np.float64).ravel()
    o = np.asarray(ok, bool).ravel()
    keep = np.isfinite(p)
    p, o = p[keep], o[keep]
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.digitize(p, edges) - 1, 0, bins - 1)
    out = []
    for i in range(bins):
        m = idx == i
        if m.any():
            out.append({"lo": float(edges[i]), "hi": float(edges[i + 1]),
                        "share": float(m.mean()), "predicted": float(p[m].mean()),
                        "observed": float(o[m].mean()), "n": int(m.sum())})
    return out


def coverage_counts(y, sigma, gt, mask=None, ks=COVERAGE_K):
    """``(counts, n)``: how many of the ``n`` pixels with ground truth ("all") have
    ``|gt - y| <= k sigma``, for each k of ``ks`` (a pixel without a finite y or sigma is not
    covered)."""
    ev = evaluation_mask(gt, mask, "all")
    dist = np.abs(np.asarray(gt, np.float64)[ev] - np.asarray(y, np.float64)[ev])
    s = np.asarray(sigma, np.float64)[ev]
    with np.errstate(invalid="ignore"):
        counts = [int(np.count_nonzero(dist <= k * s)) for k in ks]
    return np.asarray(counts, np.int64), int(ev.sum())


def gaussian_coverage(ks=COVERAGE_K):
    """The coverage an unbiased Gaussian error with standard deviation sigma would give."""
    from math import erf, sqrt
    return [erf(k / sqrt(2)) for k in ks]


# -- plots --------------------------------------------------------------------------------------


_ORACLE = (120, 120, 120)


def plot_curves(rows, *, panel=(360, 220)):
    """One RGB image: a row per case (``rows``: list of (title, curves, markers)), each with an
    avgErr and a bad2 panel against density.

    ``curves``: {method: curve dict}; the first method's oracle is drawn dashed in grey.
    ``markers``: {label: (density, avgErr, bad2)} operating points (e.g. OpenCV SGBM's).
    """
    pw, ph = panel
    mx, my = 60, 44
    img = np.full((len(rows) * (ph + my) + 30, 2 * (pw + mx) + 10, 3), 255, np.uint8)
    for r, (title, curves, markers) in enumerate(rows):
        y0 = 30 + r * (ph + my)
        for k, (key, label) in enumerate((("avgErr", "avgErr px"), ("bad2", "bad2 % of kept"))):
            values = [v for c in curves.values() for v in c[key]] + \
                     [m[1 + k] for m in markers.values() if np.isfinite(m[1 + k])]
            top = max(values) * 1.1 if values else 1.0
            ax = Axes(img, mx + k * (pw + mx), y0, pw, ph, (0, 100), (0, max(top, 1e-3)))
            ax.ticks("density % of pixels with ground truth", f"{title}: {label}")
            first = next(iter(curves.values()), None)
            if first is not None:
                ax.line(first["density"], first["oracle_" + key], _ORACLE, dashed=True)
            for i, (name, c) in enumerate(curves.items()):
                ax.line(c["density"], c[key], COLOURS[i % len(COLOURS)])
            for label_m, m in markers.items():
                ax.marker(m[0], m[1 + k], (0, 0, 0), label_m)
    x = 10
    names = list(rows[0][1]) if rows else []
    for i, name in enumerate(names):
        cv2.putText(img, name, (x, 20), FONT, 0.45, COLOURS[i % len(COLOURS)], 1, cv2.LINE_AA)
        x += cv2.getTextSize(name, FONT, 0.45, 1)[0][0] + 16
    cv2.putText(img, "grey dashed: oracle   x: OpenCV operating points", (x, 20), FONT, 0.45,
                (0, 0, 0), 1, cv2.LINE_AA)
    return img


def plot_reliability(bins, title="", *, size=320):
    """RGB image of a reliability diagram: observed against predicted per bin (the bin's share
    of the pixels above its bar), with the diagonal."""
    m = 50
    img = np.full((size + 2 * m, size + 2 * m, 3), 255, np.uint8)
    cv2.putText(img, title, (m, 30), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    ax = Axes(img, m, m, size, size, (0, 1), (0, 1))
    ax.ticks("predicted P(|err| <= 1 px)", "observed")
    ax.line([0, 1], [0, 1], _ORACLE, dashed=True)
    for b in bins:
        a = ax.px(b["lo"], 0)
        t = ax.px(b["hi"], b["observed"])
        cv2.rectangle(img, (a[0] + 2, t[1]), (t[0] - 2, a[1]), (180, 200, 230), -1)
        cv2.circle(img, ax.px(b["predicted"], b["observed"]), 4, COLOURS[0], -1)
        ax.text(f"{100 * b['share']:.0f}%", a[0] + 3, t[1] - 4, scale=0.3)
    return img


def plot_coverage(coverage, ks=COVERAGE_K, *, size=(420, 260)):
    """One RGB chart of each guide's sigma coverage (% of the pixels with ground truth within
    ``y ± k sigma``) against k, with the Gaussian's as a grey dashed line and PPSR's k = 3
    marked. ``coverage``: {method: % at each of ``ks``}."""
    w, h = size
    mx, my = 60, 40
    img = np.full((h + 2 * my, w + mx + 20, 3), 255, np.uint8)
    ax = Axes(img, mx, my, w, h, (0, max(ks)), (0, 100))
    ax.ticks("k (multiples of sigma)", "% within y +- k sigma (all pixels)")
    fine = np.linspace(0, max(ks), 41)  # fine enough for the dashes to read as a curve
    ax.line(fine, [100 * g for g in gaussian_coverage(fine)], _ORACLE, dashed=True)
    x3 = ax.px(3, 0)[0]
    cv2.line(img, (x3, my), (x3, my + h), (200, 200, 200), 1)
    x = mx
    for i, (name, values) in enumerate(coverage.items()):
        colour = COLOURS[i % len(COLOURS)]
        ax.line(ks, values, colour)
        for k, v in zip(ks, values):
            cv2.circle(img, ax.px(k, v), 3, colour, -1)
        cv2.putText(img, name, (x, 20), FONT, 0.45, colour, 1, cv2.LINE_AA)
        x += cv2.getTextSize(name, FONT, 0.45, 1)[0][0] + 16
    ax.text("grey dashed: Gaussian; line: k = 3 (PPSR)", mx + 4, my + h - 8, scale=0.35)
    return img
