"""What every guide gives (:class:`LowResGuide`) and how it reaches another grid
(:func:`resize_scaled`); the pipeline's up-sampling stage and the fused guide both use it."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["LowResGuide", "resize_scaled"]


@dataclass(frozen=True)
class LowResGuide:
    """Guidance at the model's working resolution, cropped to the image's aspect.

    ``y`` and ``sigma`` are (h, w) float32 in pixels *of that resolution*; multiply by
    ``scale`` (full width / w) after up-sampling to get full-resolution pixels.
    """

    y: np.ndarray
    sigma: np.ndarray
    scale: float
    max_disparity: float  # largest disparity the source can report, full-resolution px


def resize_scaled(y, sigma, shape, scale, interpolation=cv2.INTER_LINEAR):
    """``y`` and ``sigma`` resized to ``shape`` (H, W) and multiplied by ``scale``: float32
    copies. sigma is a standard deviation of a disparity, so it scales linearly, as y does.
    Interpolations that overshoot (cubic, Lanczos) are kept from giving sigma < 0."""
    H, W = shape
    if scale <= 0:
        raise ValueError(f"scale must be > 0, got {scale}")
    out = []
    for a in (y, sigma):
        a = np.asarray(a, np.float32)
        a = cv2.resize(a, (W, H), interpolation=interpolation) if a.shape != (H, W) else a.copy()
        a *= np.float32(scale)
        out.append(a)
    if interpolation in (cv2.INTER_CUBIC, cv2.INTER_LANCZOS4):
        np.maximum(out[1], 0, out=out[1])
    return out[0], out[1]
