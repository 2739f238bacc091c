"""The network's input convention, shared by training, evaluation and export.

RGB order, values scaled to [0, 1], then ImageNet mean/std (PSMNet's convention). The exported
model stores these numbers in its metadata so the runtime can reproduce them without torch.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["MEAN", "STD", "CHANNEL_ORDER", "denormalise", "normalise", "to_input"]

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)
CHANNEL_ORDER = "RGB"


def normalise(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 or float 0..255 RGB -> (3, H, W) float32 normalised."""
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be (H, W) or (H, W, 3), got shape {img.shape}")
    img = (img / 255.0 - np.asarray(MEAN, np.float32)) / np.asarray(STD, np.float32)
    return np.ascontiguousarray(img.transpose(2, 0, 1))


def to_input(image: np.ndarray) -> torch.Tensor:
    """Normalised (1, 3, H, W) tensor from one RGB image."""
    return torch.from_numpy(normalise(image))[None]


def denormalise(t: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) network inputs back to RGB in [0, 1] (differentiable; no clipping)."""
    mean = torch.tensor(MEAN, dtype=t.dtype, device=t.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, dtype=t.dtype, device=t.device).view(1, 3, 1, 1)
    return t * std + mean
