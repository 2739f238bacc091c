"""Feature extraction: residual stages and spatial pyramid pooling (PSMNet Sec. 3.1)."""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import ModelConfig

__all__ = ["FeatureExtractor", "convbn"]


def convbn(cin, cout, kernel, stride, pad, dilation):
    """2D convolution + batch norm, with PSMNet's dilation-aware padding."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, padding=dilation if dilation > 1 else pad,
                  dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
    )


class BasicBlock(nn.Module):
    """PSMNet's residual block: conv-bn-relu, conv-bn, plus the (projected) input; no final ReLU."""

    def __init__(self, cin, cout, stride, dilation):
        super().__init__()
        self.conv1 = nn.Sequential(convbn(cin, cout, 3, stride, 1, dilation), nn.ReLU(inplace=True))
        self.conv2 = convbn(cout, cout, 3, 1, 1, dilation)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                            nn.BatchNorm2d(cout))

    def forward(self, x):
        out = self.conv2(self.conv1(x))
        return out + (x if self.downsample is None else self.downsample(x))


def _stage(cin, cout, blocks, stride, dilation):
    layers = [BasicBlock(cin, cout, stride, dilation)]
    layers += [BasicBlock(cout, cout, 1, dilation) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class FeatureExtractor(nn.Module):
    """Unary features at 1/4 resolution.

    Stem (stride 2), four residual stages (layer2 stride 2, layer4 dilated), four average-pooling
    branches whose outputs are up-sampled and concatenated with the raw (layer2) and skip (layer4)
    features, then fused to ``feature_width`` channels. All four branches are used: one public copy
    of PSMNet concatenated the same branch four times.

    Input ``(N, 3, H, W)``, output ``(N, feature_width, H/4, W/4)``. The largest pooling kernel
    must not exceed H/4 or W/4.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        w0 = cfg.first_width
        c1, c2, c3, c4 = cfg.stage_widths
        b1, b2, b3, b4 = cfg.stage_blocks
        self.stem = nn.Sequential(
            convbn(3, w0, 3, 2, 1, 1), nn.ReLU(inplace=True),
            convbn(w0, w0, 3, 1, 1, 1), nn.ReLU(inplace=True),
            convbn(w0, w0, 3, 1, 1, 1), nn.ReLU(inplace=True),
        )
        self.layer1 = _stage(w0, c1, b1, 1, 1)
        self.layer2 = _stage(c1, c2, b2, 2, 1)
        self.layer3 = _stage(c2, c3, b3, 1, 1)
        self.layer4 = _stage(c3, c4, b4, 1, 2)
        self.branches = nn.ModuleList(
            nn.Sequential(nn.AvgPool2d(k, k), convbn(c4, cfg.spp_width, 1, 1, 0, 1), nn.ReLU(inplace=True))
            for k in cfg.spp_pools
        )
        fused_in = c2 + c4 + 4 * cfg.spp_width
        self.fusion = nn.Sequential(
            convbn(fused_in, cfg.fusion_width, 3, 1, 1, 1), nn.ReLU(inplace=True),
            nn.Conv2d(cfg.fusion_width, cfg.feature_width, 1, bias=False),
        )

    def forward(self, x):
        raw = self.layer2(self.layer1(self.stem(x)))
        skip = self.layer4(self.layer3(raw))
        size = skip.shape[-2:]
        # Branches are listed finest pool last, matching PSMNet's concatenation order.
        pyramid = [F.interpolate(b(skip), size=size, mode="bilinear", align_corners=False)
                   for b in reversed(self.branches)]
        return self.fusion(torch.cat([raw, skip] + pyramid, dim=1))
