"""A guide given as full-resolution maps: a simulated one, or one computed elsewhere."""
from __future__ import annotations

import numpy as np

from .base import LowResGuide


class FixedGuide:
    """Returns the same full-resolution ``(y, sigma)`` for every pair (scale 1).

    Parameters
    ----------
    y, sigma : (H, W) float ndarray
        Disparity and standard deviation in full-resolution pixels.
    """

    sha256 = None
    path = None

    def __init__(self, y, sigma):
        y, sigma = np.asarray(y, np.float32), np.asarray(sigma, np.float32)
        if y.ndim != 2 or y.shape != sigma.shape:
            raise ValueError(f"y and sigma must be (H, W) of one shape, got {y.shape}, {sigma.shape}")
        self.y, self.sigma = y, sigma

    def predict(self, left, right):
        if left.shape[:2] != self.y.shape:
            raise ValueError(f"the fixed guide is {self.y.shape[1]}x{self.y.shape[0]}, the images "
                             f"{left.shape[1]}x{left.shape[0]}")
        top = float(np.nanmax(self.y + 3 * self.sigma)) if np.isfinite(self.y).any() else 1.0
        return LowResGuide(self.y, self.sigma, 1.0, top)
