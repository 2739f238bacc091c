"""One input padder shared by training, evaluation and export (RAFT-Stereo's ``InputPadder``).

The network needs H and W to be multiples of 32. Padding goes to the bottom and the right with
edge replication, so left-image coordinates (and disparities) are unchanged and cropping back is a
plain slice. The runtime has a numpy twin of this rule (no torch there).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["InputPadder", "padded_size"]

MULTIPLE = 32


def padded_size(height: int, width: int, multiple: int = MULTIPLE):
    """Smallest (H, W) >= (height, width) that are multiples of ``multiple``."""
    if height <= 0 or width <= 0:
        raise ValueError(f"height and width must be positive, got {height}x{width}")
    return -(-height // multiple) * multiple, -(-width // multiple) * multiple


class InputPadder:
    """Pad ``(N, C, H, W)`` tensors bottom/right to multiples of 32 and crop outputs back.

    Examples
    --------
    >>> p = InputPadder((1, 3, 100, 130))
    >>> p.padded
    (128, 160)
    """

    def __init__(self, shape, multiple: int = MULTIPLE):
        self.height, self.width = int(shape[-2]), int(shape[-1])
        self.padded = padded_size(self.height, self.width, multiple)
        self._pad = (0, self.padded[1] - self.width, 0, self.padded[0] - self.height)

    def pad(self, *tensors):
        """Replicate-pad each ``(N, C, H, W)`` tensor; returns a list."""
        if self._pad == (0, 0, 0, 0):
            return list(tensors)
        return [F.pad(t, self._pad, mode="replicate") for t in tensors]

    def unpad(self, t: torch.Tensor) -> torch.Tensor:
        """Crop a ``(..., H_pad, W_pad)`` tensor back to the original size."""
        return t[..., : self.height, : self.width]
