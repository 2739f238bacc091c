"""Self-supervised loss terms (Godard et al., CVPR 2017): the left view rebuilt from the right
one by the predicted disparity, compared by SSIM and L1, and an edge-aware smoothness.

Images here are RGB in [0, 1] (:func:`psmnu.normalise.denormalise` of the network's inputs):
SSIM's constants and the smoothness's edge weights are set for that range.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["photometric_loss", "smoothness_loss", "ssim", "warp_right_to_left"]

#: Weight of the SSIM term against L1 (Godard et al.).
ALPHA = 0.85


def warp_right_to_left(right, disparity):
    """The right view sampled at ``x - d`` for each left pixel, and where that lies inside it.

    Parameters
    ----------
    right : (N, C, H, W) tensor
    disparity : (N, H, W) tensor, px (>= 0 for a point in front of the rig)

    Returns
    -------
    warped : (N, C, H, W) tensor
    inside : (N, H, W) bool tensor
        The sample point lies within the right image (a pixel whose match is off its left edge
        has nothing to be compared with).
    """
    n, _, h, w = right.shape
    xs = torch.arange(w, device=right.device, dtype=right.dtype).view(1, 1, w).expand(n, h, w)
    ys = torch.arange(h, device=right.device, dtype=right.dtype).view(1, h, 1).expand(n, h, w)
    x = xs - disparity
    grid = torch.stack([2 * x / max(w - 1, 1) - 1, 2 * ys / max(h - 1, 1) - 1], dim=-1)
    warped = F.grid_sample(right, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return warped, (x >= 0) & (x <= w - 1)


def ssim(a, b, c1=0.01 ** 2, c2=0.03 ** 2):
    """Per-pixel SSIM over 3x3 windows (mean over channels), (N, H, W), of [0, 1] images."""
    pool = lambda t: F.avg_pool2d(F.pad(t, (1, 1, 1, 1), mode="reflect"), 3, 1)  # noqa: E731
    mu_a, mu_b = pool(a), pool(b)
    var_a = pool(a * a) - mu_a ** 2
    var_b = pool(b * b) - mu_b ** 2
    cov = pool(a * b) - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))
    return s.clamp(-1, 1).mean(1)


def photometric_loss(left, right, disparity, alpha=ALPHA):
    """``alpha (1 - SSIM) / 2 + (1 - alpha) |left - warped|`` over the pixels whose match, and
    its 3x3 neighbours', lie in the right image; 0-d tensor (zero with a gradient path when none does)."""
    warped, inside = warp_right_to_left(right, disparity)
    # SSIM looks at 3x3 windows: a pixel counts only when its whole window matched inside
    outside = F.max_pool2d((~inside).float()[:, None], 3, 1, 1)[:, 0]
    inside = outside == 0
    l1 = (left - warped).abs().mean(1)
    per_pixel = alpha * (1 - ssim(left, warped)) / 2 + (1 - alpha) * l1
    if not bool(inside.any()):
        return disparity.sum() * 0.0
    return per_pixel[inside].mean()


def smoothness_loss(disparity, image):
    """Edge-aware smoothness of the disparity divided by its mean (so that the term does not
    favour shrinking it): ``|dx d*| exp(-|dx I|) + |dy d*| exp(-|dy I|)``, 0-d tensor."""
    d = disparity / (disparity.mean(dim=(-2, -1), keepdim=True).abs() + 1e-6)
    dx, dy = d[..., :, 1:] - d[..., :, :-1], d[..., 1:, :] - d[..., :-1, :]
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1)
    return (dx.abs() * torch.exp(-ix)).mean() + (dy.abs() * torch.exp(-iy)).mean()
