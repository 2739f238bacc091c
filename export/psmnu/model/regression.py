"""Soft-argmin disparity regression and the reduction of delta over the disparity axis."""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["regress"]


def _softmax_parts(score):
    """(unnormalised weights, their sum over axis 1) of the softmax over the disparity axis.

    Exported graphs get the softmax written out and normalised after the sums: ONNX Softmax on a
    non-last axis makes onnxruntime's CPU kernel transpose the whole volume twice, which cost the
    paper config 2.2 of its 8.5 s at 384x512 (``bench/psmnu_profile.py``). torch eager keeps its
    fused softmax, which is the faster of the two there.
    """
    if torch.onnx.is_in_onnx_export():
        weight = torch.exp(score - score.amax(dim=1, keepdim=True))
        return weight, weight.sum(dim=1)
    return F.softmax(score, dim=1), 1.0


def regress(volume: torch.Tensor, max_disparity: int, size, mode: str = "full"):
    """Turn a 2-channel classifier volume into disparity and delta = log(sigma^2) maps.

    Channel 0 is a matching score: its softmax over the disparity axis gives p_d and the disparity is
    the soft-argmin ``sum_d p_d d`` (PSMNet Eq. 1; the network learns the sign, so no negation).
    Channel 1 is reduced to delta by the **weighted mean under the same softmax**,
    ``delta = sum_d p_d u_d``: delta is read where the match is, not averaged over implausible
    disparities (the issue leaves the reduction open; this is the choice documented here).

    Parameters
    ----------
    volume : (N, 2, D, h, w) float tensor
        Classifier output at 1/4 resolution, D = max_disparity / 4.
    max_disparity : int
        Disparity range at the input.
    size : (H, W)
        Input resolution.
    mode : {"full", "quarter"}
        ``"full"`` up-samples the volume trilinearly to (max_disparity, H, W) first (PSMNet).
        ``"quarter"`` regresses at 1/4 resolution, scales the disparity by 4 and up-samples
        both maps bilinearly; this is a departure made for CPU cost (no (D, H, W) volume).

    Returns
    -------
    disparity, delta : (N, H, W) float tensors
    """
    if mode == "full":
        vol = F.interpolate(volume, size=(max_disparity, size[0], size[1]), mode="trilinear",
                            align_corners=False)
        scale = 1.0
    elif mode == "quarter":
        vol = volume
        scale = 4.0
    else:
        raise ValueError(f"mode must be 'full' or 'quarter', got {mode!r}")
    levels = vol.shape[2]
    weight, norm = _softmax_parts(vol[:, 0])
    disp_values = torch.arange(levels, dtype=vol.dtype, device=vol.device).view(1, levels, 1, 1)
    disparity = (weight * disp_values).sum(dim=1) / norm * scale
    delta = (weight * vol[:, 1]).sum(dim=1) / norm
    if mode == "quarter":
        both = torch.stack([disparity, delta], dim=1)
        both = F.interpolate(both, size=(size[0], size[1]), mode="bilinear", align_corners=False)
        disparity, delta = both[:, 0], both[:, 1]
    return disparity, delta
