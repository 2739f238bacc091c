"""Concatenation cost volume at 1/4 resolution (PSMNet Sec. 3.2)."""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["concat_volume"]


def concat_volume(left: torch.Tensor, right: torch.Tensor, levels: int) -> torch.Tensor:
    """Stack left features with right features shifted by each disparity level.

    Built from padded shifts and ``torch.stack`` rather than in-place slice writes, so the graph
    traces to plain Pad/Slice/Concat ONNX ops with dynamic H and W.

    Parameters
    ----------
    left, right : (N, C, h, w) float tensor
        Unary features of the two views.
    levels : int
        Disparity levels D (max disparity / 4).

    Returns
    -------
    (N, 2C, D, h, w) float tensor
        Level d holds ``left[..., x]`` and ``right[..., x - d]`` for x >= d and zeros for x < d,
        as in PSMNet.
    """
    if left.shape != right.shape:
        raise ValueError(f"left and right features differ in shape: {tuple(left.shape)} vs {tuple(right.shape)}")
    slices = [torch.cat([left, right], dim=1)]
    for d in range(1, levels):
        lft = F.pad(left[..., d:], (d, 0))
        rgt = F.pad(right[..., :-d], (d, 0))
        slices.append(torch.cat([lft, rgt], dim=1))
    return torch.stack(slices, dim=2)
