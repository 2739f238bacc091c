"""Training augmentation: random crop, asymmetric colour jitter, grey conversion.

Colour jitter is drawn independently for each view (asymmetric, as real stereo cameras differ);
cropping and grey conversion are shared so the geometry and the colour model stay consistent.
Nothing here moves pixels horizontally by different amounts, so the ground truth stays exact.
"""
from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Augment", "random_crop", "colour_jitter", "to_grey"]


def random_crop(rng, left, right, disp, height, width):
    """The same random (height, width) window of the three arrays; pads with NaN/edge if smaller."""
    h, w = disp.shape
    if h < height or w < width:
        ph, pw = max(0, height - h), max(0, width - w)
        left = np.pad(left, ((0, ph), (0, pw), (0, 0)), mode="edge")
        right = np.pad(right, ((0, ph), (0, pw), (0, 0)), mode="edge")
        disp = np.pad(disp, ((0, ph), (0, pw)), constant_values=np.nan)
        h, w = disp.shape
    y0 = int(rng.integers(h - height + 1))
    x0 = int(rng.integers(w - width + 1))
    sl = (slice(y0, y0 + height), slice(x0, x0 + width))
    return left[sl], right[sl], disp[sl]


def colour_jitter(rng, image, brightness=0.3, contrast=0.3, saturation=0.3, hue_shift=0.05):
    """Brightness, contrast, saturation and a per-channel gain tilt (a cheap hue shift)."""
    img = image.astype(np.float32)
    img *= 1.0 + rng.uniform(-brightness, brightness)
    mean = img.mean()
    img = (img - mean) * (1.0 + rng.uniform(-contrast, contrast)) + mean
    grey = img.mean(axis=2, keepdims=True)
    img = (img - grey) * (1.0 + rng.uniform(-saturation, saturation)) + grey
    img *= 1.0 + rng.uniform(-hue_shift, hue_shift, size=3).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def to_grey(image):
    """Luma (ITU-R 601) replicated to three channels: the rig's cameras may be monochrome."""
    y = image.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    return np.repeat(np.clip(y + 0.5, 0, 255).astype(np.uint8)[:, :, None], 3, axis=2)


@dataclasses.dataclass(frozen=True)
class Augment:
    """Augmentation parameters; ``crop=None`` keeps the full image."""

    crop: tuple | None = (256, 320)
    jitter_prob: float = 0.8
    grey_prob: float = 0.15

    def __post_init__(self):
        if self.crop is not None and (len(self.crop) != 2 or min(self.crop) < 32):
            raise ValueError(f"crop must be (height, width) >= 32, got {self.crop}")
        for name in ("jitter_prob", "grey_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")

    def __call__(self, rng, left, right, disp):
        if self.crop is not None:
            left, right, disp = random_crop(rng, left, right, disp, *self.crop)
        if rng.random() < self.jitter_prob:
            left = colour_jitter(rng, left)
            right = colour_jitter(rng, right)
        if rng.random() < self.grey_prob:
            left, right = to_grey(left), to_grey(right)
        return left, right, disp
