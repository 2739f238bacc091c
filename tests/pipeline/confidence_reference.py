"""A plain numpy transcription of the confidence features, to check the Cython kernel against.

Written from the feature list in ``hrstereo.pipeline.confidence`` (its module docstring and
FEATURES), independently of ``cython_ext/_confidence.pyx``: whole-image array operations and
OpenCV box filters where the kernel keeps running sums.
"""
import cv2
import numpy as np

from hrstereo.pipeline.confidence import FEATURES

_BASE = [n for n in FEATURES if not n.endswith("^2")]
_SQUARED = [_BASE.index(n[:-2]) for n in FEATURES if n.endswith("^2")]  # by name, not by index


def _box(a):
    # sum over the 7x7 window clipped to the image
    return cv2.boxFilter(a.astype(np.float64), -1, (7, 7), normalize=False,
                         borderType=cv2.BORDER_CONSTANT)


def reference_features(left, d, ev, y, sigma, occ):
    grey = left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gx = np.abs(cv2.Sobel(grey, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE))
    valid = np.isfinite(d)
    dz = np.where(valid, d, 0).astype(np.float64)
    npix = _box(np.ones(d.shape))
    cnt = _box(valid)
    mean = np.where(cnt > 0, _box(dz) / np.maximum(cnt, 1), 0)
    var = np.where(cnt > 0, _box(dz * dz) / np.maximum(cnt, 1) - mean ** 2, 0)
    yz = np.nan_to_num(y, nan=0.0).astype(np.float64)
    slope = (np.abs(cv2.Sobel(yz, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE))
             + np.abs(cv2.Sobel(yz, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE))) / 8
    k = valid
    cost = ev["best_cost"][k].astype(np.float64)
    rel = 1 / (cost + 1)
    lo, hi, best = ev["lo"][k], ev["hi"][k], ev["best"][k].astype(np.float64)
    lr = ev["lr_diff"][k]
    dk, yk, sk = d[k].astype(np.float64), y[k].astype(np.float64), sigma[k].astype(np.float64)
    s = np.maximum(sk, 0.05)
    z = np.abs(dk - yk) / s
    z = np.where(np.isnan(z) | np.isnan(sk) | (z > 10), 10, z)
    with np.errstate(invalid="ignore", divide="ignore"):
        cols = [np.log(ev["curvature"][k] * rel + 1e-3),
                np.log((ev["second_cost"][k] - cost) * rel + 1e-3),
                np.log(cost + 1), lr == 0, lr == 1, lr < 0, (best == lo) | (best == hi - 1),
                np.where(np.isnan(yk), True, (yk < lo - 0.5) | (yk > hi - 0.5)),
                np.where(np.isnan(sk), 0, np.log(s)), z, np.maximum(z - 2, 0), occ[k],
                np.minimum(np.abs(dk - best), 4), np.log(_box(gx)[k] / npix[k] + 1),
                np.log(np.sqrt(np.maximum(var[k], 0)) + 0.1), cnt[k] / npix[k],
                np.log(np.minimum(slope[k], 4) + 0.01)]
    X = np.nan_to_num(np.stack([np.asarray(c, np.float64) for c in cols], 1), nan=0.0)
    return np.hstack([X, X[:, _SQUARED] ** 2])
