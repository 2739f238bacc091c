"""Training scenes from the project's generator, with the photometric differences of field data.

Geometry and exact ground truth come from :func:`hrstereo.synthetic.make_scene` (``style="flying"``);
this module adds what the generator leaves out for training: natural textures and a camera model
per view (gain/brightness, gamma, vignetting, blur, sensor noise), drawn independently for the two
views as in the paper's field data.

Textures are scikit-image's bundled photographs, plus fine noise so that up-scaled crops keep
texture at pixel scale. ``motorcycle_*`` is excluded: it is Middlebury's Motorcycle, an
evaluation case.
"""
from __future__ import annotations

import functools

import cv2
import numpy as np

from hrstereo.synthetic import make_scene

__all__ = ["TEXTURE_NAMES", "texture_bank", "photometric", "training_scene"]

#: scikit-image images usable as textures (never the evaluation data).
TEXTURE_NAMES = ("brick", "gravel", "grass", "coffee", "rocket", "chelsea", "astronaut", "camera",
                 "immunohistochemistry", "moon", "hubble_deep_field", "coins", "retina", "clock",
                 "text", "page")


@functools.lru_cache(maxsize=1)
def texture_bank() -> tuple:
    """The bundled images as RGB uint8, each also with added grain (built once per process)."""
    import skimage.data as sd  # optional heavy import, only where natural textures are used

    rng = np.random.default_rng(12345)
    bank = []
    for name in TEXTURE_NAMES:
        img = np.asarray(getattr(sd, name)())
        if img.dtype != np.uint8:
            img = (img > 0).astype(np.uint8) * 255 if img.dtype == bool else img.astype(np.uint8)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        img = np.ascontiguousarray(img[:, :, :3])
        bank.append(img)
        grain = cv2.GaussianBlur(rng.standard_normal(img.shape[:2]).astype(np.float32), (0, 0), 0.7)
        noisy = img.astype(np.float32) + 25.0 * grain[:, :, None]
        bank.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return tuple(bank)


def photometric(image: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """One view through a random camera: gain, bias, gamma, vignetting, blur and noise.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
    rng : numpy Generator
        Draws every parameter, so the result is deterministic by seed.
    strength : float
        0 leaves the image unchanged; 1 gives the default ranges.

    Returns
    -------
    (H, W, 3) uint8 ndarray
    """
    if strength < 0:
        raise ValueError(f"strength must be >= 0, got {strength}")
    h, w = image.shape[:2]
    img = image.astype(np.float32) / 255.0
    gain = 1.0 + strength * rng.uniform(-0.35, 0.35)
    bias = strength * rng.uniform(-0.08, 0.08)
    gamma = np.exp(strength * rng.uniform(-0.35, 0.35))
    img = np.clip(img * gain + bias, 0.0, 1.0) ** gamma
    # Vignetting: radial cos^4-like fall-off around a jittered centre.
    cy, cx = h * rng.uniform(0.35, 0.65), w * rng.uniform(0.35, 0.65)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((yy - cy) ** 2 + (xx - cx) ** 2) / float(h * h + w * w) * 4.0
    vig = 1.0 - strength * rng.uniform(0.0, 0.45) * np.minimum(r2, 1.5)
    img *= vig[:, :, None]
    blur = strength * rng.uniform(0.0, 1.0)
    if blur > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    noise = strength * rng.uniform(0.0, 0.025)
    img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise)
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def training_scene(seed: int, height: int, width: int, max_disparity: float = 120.0,
                   photometric_strength: float = 1.0):
    """One training sample: (left, right, disparity) with NaN where there is no ground truth.

    The disparity span is drawn per scene (nearest object between 25% and 100% of
    ``max_disparity``), half of the scenes use natural textures and half procedural ones.
    """
    rng = np.random.default_rng([int(seed), 7])
    dmax = float(rng.uniform(0.25, 1.0) * max_disparity)
    dmin = float(rng.uniform(0.0, 0.3) * dmax)
    textures = list(texture_bank()) if rng.random() < 0.5 else None
    scene = make_scene(height, width, seed=int(seed), min_disparity=dmin, max_disparity=dmax,
                       n_objects=int(rng.integers(2, 7)), textures=textures, style="flying")
    left = photometric(scene.left, rng, photometric_strength)
    right = photometric(scene.right, rng, photometric_strength)
    return left, right, scene.disparity
