"""The ``fused`` guide: PSMNU and the coarse guide combined per pixel by their sigmas.

Both guides are brought to one grid, the finer of their two (in that grid's pixels: a guide's y and
sigma are multiplied by its old width over the new one). Then, per pixel, with ``d = |y1 - y2|``
and ``s = sqrt(s1^2 + s2^2)``, the band ``y +- 3 sigma`` that SGBMP searches always **reaches
both guides' y**:

- **agree** (``d <= K * s``, K = 3, the band's own lambda_b): the inverse-variance mean for the
  centre, ``y = (y1/s1^2 + y2/s2^2) / (1/s1^2 + 1/s2^2)``, and the inverse-variance sigma
  ``(1/s1^2 + 1/s2^2) ** -0.5`` widened to ``max(|y - y1|, |y - y2|) / 3``. The two guides look
  at the same pixels, so their errors are correlated and the independent-errors sigma alone is
  over-confident: where a confident guide is wrong, its narrow band shut the other's y out;
- **disagree** (``d > K * s``): one of them is wrong and neither says which, so take the source
  with the lower sigma and widen its sigma to ``max(s_low, d / 3)``: its band still reaches the
  other source's ``y``;
- **one source** where the other has NaN (no opinion): that one, unchanged; NaN where both are.

The rule was chosen by measuring the whole pipeline (``bench/guides.py`` and
``bench/pipeline.py``; docs/benchmarks.md, "Fusion rules") against the plain inverse-variance sigma, a band covering
the union of both ``y_i +- 3 s_i``, the lower of the two sigmas, preferring PSMNU on
disagreement, a stricter agreement test and K of 1 to 3. It is within two standard errors of the
better single guide on every figure of MiddEval3 trainingQ and of generated scenes, not better
than it everywhere: PSMNU alone has a lower mean avgErr on generated scenes (3.31 px against 3.57).
A sigma of 0 counts as a very confident source (it is floored at 1e-6 before the weights).
"""
from __future__ import annotations

import numpy as np

from .base import LowResGuide, resize_scaled

#: Agreement threshold, in combined sigmas; equal to SGBMP's lambda_b.
K = 3.0
#: SGBMP's default band half-width in sigmas: a sigma of ``distance / lambda_b`` reaches
#: ``distance``. The pipeline passes its own ``lambda_b`` (the rule holds for the matcher's).
#: Bands capped by ``max_band`` or the budget may still fall short of the far guide's y.
LAMBDA_B = 3.0
_TINY = np.float32(1e-6)


def resample(low, shape):
    """``low`` on another (h, w) grid, y and sigma in that grid's pixels (linear interpolation;
    NaN spreads to the neighbours it touches, which then have no opinion either)."""
    h, w = shape
    if low.y.shape == (h, w):
        return low
    y, s = resize_scaled(low.y, low.sigma, (h, w), w / low.y.shape[1])
    return LowResGuide(y, s, low.scale * low.y.shape[1] / w, low.max_disparity)


def full_resolution(low, shape):
    """Full-resolution ``(y, sigma)`` (float32, full-resolution px) of a guide's output: what the
    pipeline's linear up-sampling stage gives, for a guide used outside the pipeline."""
    return resize_scaled(low.y, low.sigma, shape, low.scale)


def fuse(y1, s1, y2, s2, k=K, lambda_b=LAMBDA_B):
    """The per-pixel fusion rule of the module docstring on two (y, sigma) pairs of one grid.

    Returns ``(y, sigma, source)``: float32 maps and an int8 map of which rule applied
    (1 or 2: that source alone or preferred on disagreement, 3: both agree, 0: neither).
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
    diff = np.abs(b1 - b2)
    agree = ok1 & ok2 & (diff <= k * np.sqrt(a1 ** 2 + a2 ** 2))
    pick1 = ok1 & (~ok2 | (~agree & (a1 <= a2)))
    pick2 = ok2 & ~agree & ~pick1
    y = np.full(y1.shape, np.nan, np.float32)
    sigma = np.full(y1.shape, np.nan, np.float32)
    mean = (b1 * w1 + b2 * w2) / (w1 + w2)
    reach = np.maximum(np.abs(mean - b1), np.abs(mean - b2)) / np.float32(lambda_b)
    y[agree] = mean[agree]
    sigma[agree] = np.maximum(1 / np.sqrt(w1 + w2), reach)[agree]
    widened = np.where(ok1 & ok2, diff / np.float32(lambda_b), 0)
    y[pick1], sigma[pick1] = b1[pick1], np.maximum(s1, widened)[pick1]
    y[pick2], sigma[pick2] = b2[pick2], np.maximum(s2, widened)[pick2]
    source = np.zeros(y1.shape, np.int8)
    source[pick1], source[pick2], source[agree] = 1, 2, 3
    return y, sigma, source


class FusedGuide:
    """Two guides (default: PSMNU and coarse) fused per pixel by :func:`fuse`.

    Parameters
    ----------
    first, second : objects with ``predict(left, right) -> LowResGuide``
    k : float
        Agreement threshold in combined sigmas.
    """

    name = "fused"

    def __init__(self, first, second, k=K, lambda_b=LAMBDA_B):
        if not np.isfinite(k) or k <= 0:
            raise ValueError(f"k must be a positive number, got {k!r}")
        if not np.isfinite(lambda_b) or lambda_b <= 0:
            raise ValueError(f"lambda_b must be a positive number, got {lambda_b!r}")
        self.first, self.second, self.k = first, second, float(k)
        self.lambda_b = float(lambda_b)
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
                           g2.sigma * np.float32(g2.scale / g1.scale), self.k, self.lambda_b)
        return LowResGuide(y, sigma, g1.scale, max(g1.max_disparity, g2.max_disparity))
