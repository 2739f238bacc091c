"""The ``fused`` guide: PSMNU and the coarse guide combined per pixel by their sigmas.

Both guides are brought to one grid, the finer of their two (in that grid's pixels: a guide's y and
sigma are multiplied by its old width over the new one). Then, per pixel, with ``d = |y1 - y2|``
and ``s = sqrt(s1^2 + s2^2)``, source 1 being the preferred one (PSMNU):

- **agree** (``d <= K * s``, K = 2): the inverse-variance mean for the centre,
  ``y = (y1/s1^2 + y2/s2^2) / (1/s1^2 + 1/s2^2)``, and the *lower* of the two sigmas,
  ``sigma = min(s1, s2)``, not the inverse-variance one. Both guides look at the same pixels, so
  their errors are correlated (a textureless wall fools both); the independent-errors sigma
  ``(1/s1^2 + 1/s2^2) ** -0.5`` is over-confident and its narrow band shuts the truth out;
  with fully correlated errors the pair is as certain as its more certain member;
- **disagree** (``d > K * s``): one of them is wrong. The lower sigma is a poor judge of which:
  on the disagreeing pixels of MiddEval3 trainingQ and of generated scenes PSMNU is the closer
  one on 56% and 79% of them, yet has the lower sigma on only 38% and 60% (the coarse matcher is
  confidently wrong on repeated texture). So the preferred source is taken as it is,
  ``(y1, s1)``;
- **one source** where the other has NaN (no opinion): that one, unchanged; NaN where both are.

K, the centre and the two sigmas were chosen by measuring the whole pipeline with
``bench/guides.py`` (README, "Guides"): the union of both bands, the independent-errors sigma,
the lower-sigma source widened to reach the other ``y``, a stricter agreement test and K of 1.5
to 3 each measured worse on one of the two data sets. This rule is still not better than both
guides everywhere: on generated scenes it leaves 0.5% more pixels invalid than the coarse guide.
A sigma of 0 counts as a very confident source (it is floored at 1e-6 before the weights).
"""
from __future__ import annotations

import cv2
import numpy as np

from .onnx_guide import LowResGuide

#: Agreement threshold, in combined sigmas (measured: 1.5 to 3 are close, 2 the best balance).
K = 2.0
_TINY = np.float32(1e-6)


def resample(low, shape):
    """``low`` on another (h, w) grid, y and sigma in that grid's pixels (linear interpolation;
    NaN spreads to the neighbours it touches, which then have no opinion either)."""
    h, w = shape
    if low.y.shape == (h, w):
        return low
    k = np.float32(w / low.y.shape[1])
    y = cv2.resize(np.asarray(low.y, np.float32), (w, h), interpolation=cv2.INTER_LINEAR) * k
    s = cv2.resize(np.asarray(low.sigma, np.float32), (w, h), interpolation=cv2.INTER_LINEAR) * k
    return LowResGuide(y, s, low.scale * low.y.shape[1] / w, low.max_disparity)


def full_resolution(low, shape):
    """Full-resolution ``(y, sigma)`` (float32, full-resolution px) of a guide's output: what the
    pipeline's linear up-sampling stage gives, for a guide used outside the pipeline."""
    r = resample(low, shape)
    return r.y * np.float32(r.scale), r.sigma * np.float32(r.scale)


def fuse(y1, s1, y2, s2, k=K):
    """The per-pixel fusion rule of the module docstring on two (y, sigma) pairs of one grid;
    source 1 is the preferred one.

    Returns ``(y, sigma, source)``: float32 maps and an int8 map of which rule applied
    (1: source 1, alone or on disagreement; 2: source 2 alone; 3: both agree; 0: neither).
    """
    y1, s1, y2, s2 = (np.asarray(a, np.float32) for a in (y1, s1, y2, s2))
    if not y1.shape == s1.shape == y2.shape == s2.shape:
        raise ValueError(f"fuse needs four maps of one shape, got {y1.shape}, {s1.shape}, "
                         f"{y2.shape}, {s2.shape}")
    ok1 = np.isfinite(y1) & np.isfinite(s1)
    ok2 = np.isfinite(y2) & np.isfinite(s2)
    a1 = np.maximum(np.where(ok1, s1, 1), _TINY)
    a2 = np.maximum(np.where(ok2, s2, 1), _TINY)
    b1, b2 = np.where(ok1, y1, 0), np.where(ok2, y2, 0)
    w1, w2 = 1 / a1 ** 2, 1 / a2 ** 2
    agree = ok1 & ok2 & (np.abs(b1 - b2) <= k * np.sqrt(a1 ** 2 + a2 ** 2))
    pick1 = ok1 & ~agree
    pick2 = ok2 & ~ok1
    y = np.full(y1.shape, np.nan, np.float32)
    sigma = np.full(y1.shape, np.nan, np.float32)
    y[agree] = ((b1 * w1 + b2 * w2) / (w1 + w2))[agree]
    sigma[agree] = np.minimum(s1, s2)[agree]
    y[pick1], sigma[pick1] = y1[pick1], s1[pick1]
    y[pick2], sigma[pick2] = y2[pick2], s2[pick2]
    source = np.zeros(y1.shape, np.int8)
    source[pick1], source[pick2], source[agree] = 1, 2, 3
    return y, sigma, source


class FusedGuide:
    """Two guides (default: PSMNU and coarse) fused per pixel by :func:`fuse`.

    Parameters
    ----------
    first, second : objects with ``predict(left, right) -> LowResGuide``
        ``first`` is the preferred source: it is kept where the two disagree.
    k : float
        Agreement threshold in combined sigmas.
    """

    name = "fused"

    def __init__(self, first, second, k=K):
        if not np.isfinite(k) or k <= 0:
            raise ValueError(f"k must be a positive number, got {k!r}")
        self.first, self.second, self.k = first, second, float(k)
        # the sidecar's model entry: the first source that has a file
        self.path = getattr(first, "path", None) or getattr(second, "path", None)
        self.sha256 = getattr(first, "sha256", None) or getattr(second, "sha256", None)

    def predict(self, left, right):
        """Both guides on the pair, fused on the finer grid."""
        g1, g2 = self.first.predict(left, right), self.second.predict(left, right)
        shape = max(g1.y.shape, g2.y.shape, key=lambda s: s[0] * s[1])
        g1, g2 = resample(g1, shape), resample(g2, shape)
        # the same grid has the same scale up to rounding; express both in g1's pixels
        y, sigma, _ = fuse(g1.y, g1.sigma, g2.y * np.float32(g2.scale / g1.scale),
                           g2.sigma * np.float32(g2.scale / g1.scale), self.k)
        return LowResGuide(y, sigma, g1.scale, max(g1.max_disparity, g2.max_disparity))
