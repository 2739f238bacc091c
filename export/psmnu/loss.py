"""PSMNU training loss: the paper's Eq. 2 over pixels with valid ground truth, per hourglass output.

Eq. 2: ``L = 1/(2N) sum_p E_p exp(-delta_p) + 1/(2N) sum_p delta_p`` with ``E_p = (y_p - y_p^t)^2``
(Gaussian negative log-likelihood up to a constant; Kendall & Gal 2017). The three hourglass outputs
are weighted 0.5 / 0.7 / 1.0 as in PSMNet.

Variants, opt-in only:
- ``"laplace"``: ``mean(|e| exp(-delta/2) + delta/2)``, the Laplacian NLL with scale
  ``b = exp(delta/2)``. A CPU trial here found Eq. 2 stalled from scratch (delta grew to ~8 while the
  squared error of early, far-off predictions dominated); the L1 form trained.
- ``"smoothl1"``: PSMNet's disparity-only loss.
- ``"warmup"``: smooth-L1 on the disparity plus Eq. 2 on delta with the disparity error detached, so
  delta learns the error scale while the disparity trains as in PSMNet; used before switching to
  Eq. 2, which then starts from sensible deltas instead of random (possibly very negative) ones.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["KINDS", "OUTPUT_WEIGHTS", "valid_mask", "pixel_loss", "psmnu_loss"]

KINDS = ("gaussian", "laplace", "smoothl1", "warmup")
#: PSMNet's weights of the three hourglass outputs, shallowest first.
OUTPUT_WEIGHTS = (0.5, 0.7, 1.0)


def valid_mask(gt: torch.Tensor, max_disparity: float) -> torch.Tensor:
    """Pixels the loss uses: finite ground truth with 0 < gt < max_disparity."""
    return torch.isfinite(gt) & (gt > 0) & (gt < max_disparity)


def pixel_loss(disp, delta, gt, mask, kind="gaussian"):
    """Loss of one output averaged over the ``mask`` pixels.

    Parameters
    ----------
    disp, delta, gt : (N, H, W) float tensor
        Predicted disparity, predicted delta = log sigma^2, ground truth.
    mask : (N, H, W) bool tensor
        Pixels to use; must select at least one pixel.
    kind : {"gaussian", "laplace", "smoothl1", "warmup"}

    Returns
    -------
    0-d tensor

    References
    ----------
    The paper's Eq. 2 and Eq. 3 (``kind="gaussian"``).
    """
    if kind not in KINDS:
        raise ValueError(f"loss kind must be one of {KINDS}, got {kind!r}")
    y, t = disp[mask], gt[mask]
    if kind == "smoothl1":
        return F.smooth_l1_loss(y, t, reduction="mean")
    u = delta[mask]
    if kind == "warmup":
        sq = (y.detach() - t) ** 2
        return F.smooth_l1_loss(y, t, reduction="mean") + 0.5 * (sq * torch.exp(-u)).mean() + 0.5 * u.mean()
    if kind == "gaussian":
        sq = (y - t) ** 2
        return 0.5 * (sq * torch.exp(-u)).mean() + 0.5 * u.mean()
    return ((y - t).abs() * torch.exp(-0.5 * u) + 0.5 * u).mean()


def psmnu_loss(disps, deltas, gt, max_disparity, kind="gaussian", weights=OUTPUT_WEIGHTS):
    """Weighted sum of :func:`pixel_loss` over the hourglass outputs.

    Parameters
    ----------
    disps, deltas : list of (N, H, W) float tensor
        One per hourglass, shallowest first (the model's training-mode output).
    gt : (N, H, W) float tensor
        Ground truth; NaN, <= 0 or >= max_disparity are ignored.
    max_disparity : float
    kind : {"gaussian", "laplace", "smoothl1", "warmup"}
        Default is the paper's Eq. 2.
    weights : sequence of float
        Output weights; when there are fewer outputs than weights, the last ones are used.

    Returns
    -------
    loss : 0-d tensor
        Zero (with a gradient path) when no pixel is valid.
    """
    if len(disps) != len(deltas):
        raise ValueError(f"{len(disps)} disparity outputs but {len(deltas)} delta outputs")
    if len(disps) > len(weights):
        raise ValueError(f"{len(disps)} outputs but only {len(weights)} weights")
    mask = valid_mask(gt, max_disparity)
    if not bool(mask.any()):
        return sum(d.sum() * 0.0 for d in disps)
    ws = list(weights)[len(weights) - len(disps):]
    return sum(w * pixel_loss(d, u, gt, mask, kind) for w, d, u in zip(ws, disps, deltas))
