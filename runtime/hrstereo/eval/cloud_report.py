"""cloud-eval's report: the error statistics, the histogram PNG (Fig. 7), the coloured cloud."""
from __future__ import annotations

import math

import cv2
import numpy as np

from ..io import write_ply
from ..io.images import write_png

#: Errors at or beyond this (m) are drawn pure red in the coloured cloud.
SATURATE_M = 0.05
#: The "accurate" share counts errors below this (m), as the paper quotes.
ACCURATE_M = 0.01
#: Grey for points without an error (unmatched).
UNMATCHED_RGB = (128, 128, 128)
_BINS = 50


def summarize(errors):
    """Every number of the report: counts, shares, mean/median/RMS/percentiles (m).

    Parameters
    ----------
    errors : CloudErrors

    Returns
    -------
    dict
        Error statistics are over the matched points (``None`` when there are none); the
        ``share_under_0.01m`` is of the matched points, ``share_under_0.01m_of_all`` of all.
    """
    e = errors.error[errors.matched]
    n, m = len(errors.error), len(e)
    out = {"points": n, "matched": m, "unmatched": n - m,
           "share_unmatched": (n - m) / n if n else None}
    if not m:
        return {**out, **dict.fromkeys(("mean_m", "median_m", "rms_m", "p90_m", "p95_m", "p99_m",
                                        "max_m", "share_under_0.01m", "share_under_0.01m_of_all"))}
    p90, p95, p99 = np.percentile(e, [90, 95, 99])
    under = int((e < ACCURATE_M).sum())
    nb = errors.neighbours[errors.matched]
    return {**out, "mean_m": float(e.mean()), "median_m": float(np.median(e)),
            "rms_m": float(np.sqrt(np.mean(e ** 2))), "p90_m": float(p90), "p95_m": float(p95),
            "p99_m": float(p99), "max_m": float(e.max()), "share_under_0.01m": under / m,
            "share_under_0.01m_of_all": under / n,
            "neighbours_median": int(np.median(nb)), "neighbours_min": int(nb.min()),
            "fitted_median": int(np.median(errors.fitted[errors.matched]))}


def _nice(x):
    """The smallest of 1, 2, 2.5, 5 x 10^k that is >= x."""
    base = 10.0 ** math.floor(math.log10(x))
    return next(base * f for f in (1, 2, 2.5, 5, 10) if base * f >= x * (1 - 1e-9))


def histogram(errors, radius):
    """Bins of the matched errors over [0, a round number above the 99.5th percentile]."""
    e = errors.error[errors.matched]
    top = min(_nice(max(float(np.percentile(e, 99.5)) * 1.1, 1e-6)), _nice(radius)) if len(e) \
        else radius
    counts, edges = np.histogram(np.minimum(e, top), bins=_BINS, range=(0, top))
    return {"edges_m": edges.tolist(), "counts": counts.tolist(),
            "beyond_axis": int((e > top).sum())}


def error_colors(error, saturate=SATURATE_M):
    """(N, 3) uint8 RGB: green at 0, yellow at ``saturate / 2``, red from ``saturate`` on; grey
    where the error is NaN."""
    t = np.clip(np.nan_to_num(error, nan=0.0) / saturate, 0, 1)
    rgb = np.stack([np.minimum(1, 2 * t), np.minimum(1, 2 * (1 - t)), np.zeros_like(t)], 1)
    rgb = (rgb * 255 + 0.5).astype(np.uint8)
    rgb[~np.isfinite(error)] = UNMATCHED_RGB
    return rgb


def _text(img, s, org, scale=0.45, color=(0, 0, 0), thick=1, anchor="left"):
    (w, h), _ = cv2.getTextSize(s, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x = {"left": org[0], "center": org[0] - w // 2, "right": org[0] - w}[anchor]
    cv2.putText(img, s, (x, org[1]), cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


def draw_histogram(hist, stats, radius, size=(960, 560)):
    """The error histogram as a (H, W, 3) uint8 BGR image, the mean marked in red (Fig. 7)."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, x1, y0, y1 = 80, w - 30, 70, h - 70
    edges, counts = np.asarray(hist["edges_m"]), np.asarray(hist["counts"], np.float64)
    share = 100 * counts / max(stats["matched"], 1)
    ymax = _nice(max(share.max(), 1e-3) * 1.05)
    sx = lambda v: int(round(x0 + (x1 - x0) * v / edges[-1]))  # noqa: E731
    sy = lambda v: int(round(y1 - (y1 - y0) * v / ymax))  # noqa: E731
    for a, b, s in zip(edges[:-1], edges[1:], share):
        if s > 0:
            cv2.rectangle(img, (sx(a), sy(s)), (max(sx(b) - 1, sx(a)), y1), (190, 140, 80), -1)
    cv2.line(img, (x0, y1), (x1, y1), (0, 0, 0), 1)
    cv2.line(img, (x0, y0), (x0, y1), (0, 0, 0), 1)
    step = _nice(edges[-1] / 6)
    for v in np.arange(0, edges[-1] * (1 + 1e-9), step):
        cv2.line(img, (sx(v), y1), (sx(v), y1 + 5), (0, 0, 0), 1)
        _text(img, f"{1000 * v:g}", (sx(v), y1 + 22), anchor="center")
    _text(img, "point-to-plane error (mm)", ((x0 + x1) // 2, h - 20), 0.55, anchor="center")
    ystep = _nice(ymax / 5)
    for v in np.arange(0, ymax * (1 + 1e-9), ystep):
        cv2.line(img, (x0 - 5, sy(v)), (x0, sy(v)), (0, 0, 0), 1)
        _text(img, f"{v:g}", (x0 - 8, sy(v) + 5), anchor="right")
    _text(img, "% of points", (10, y0 - 15), 0.5)
    if stats["mean_m"] is not None:
        xm = sx(min(stats["mean_m"], edges[-1]))
        cv2.line(img, (xm, y0), (xm, y1), (0, 0, 220), 2)
        _text(img, f"mean {1000 * stats['mean_m']:.2f} mm", (xm + 6, y0 + 14), 0.5, (0, 0, 220))
        lines = [f"median {1000 * stats['median_m']:.2f} mm",
                 f"RMS {1000 * stats['rms_m']:.2f} mm", f"95% {1000 * stats['p95_m']:.2f} mm",
                 f"< 10 mm {100 * stats['share_under_0.01m']:.1f}%",
                 f"unmatched {100 * stats['share_unmatched']:.1f}%"]
        for k, s in enumerate(lines):
            _text(img, s, (x1 - 5, y0 + 14 + 20 * k), anchor="right")
    _text(img, f"{stats['matched']} of {stats['points']} points matched within "
               f"{1000 * radius:g} mm", ((x0 + x1) // 2, 30), 0.6, anchor="center")
    if hist["beyond_axis"]:
        _text(img, f"{hist['beyond_axis']} beyond the axis in the last bin", (x1, y1 - 8),
              0.4, (90, 90, 90), anchor="right")
    return img


def write_histogram(path, hist, stats, radius):
    """Write :func:`draw_histogram` as a PNG, atomically."""
    write_png(path, draw_histogram(hist, stats, radius))


def write_error_cloud(path, points, errors, saturate=SATURATE_M):
    """Write the (reference-frame) predicted cloud coloured by error, with an ``error`` scalar
    property (m, NaN = unmatched) for CloudCompare."""
    write_ply(path, points, error_colors(errors.error, saturate),
              scalars={"error": errors.error.astype(np.float32)})
