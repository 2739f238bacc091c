"""3D aggregation: the stacked hourglass of PSMNet (Sec. 3.3)."""
from __future__ import annotations

import torch.nn as nn

__all__ = ["Hourglass", "convbn3d"]


def convbn3d(cin, cout, kernel, stride, pad):
    """3D convolution + batch norm."""
    return nn.Sequential(nn.Conv3d(cin, cout, kernel, stride, pad, bias=False), nn.BatchNorm3d(cout))


class Hourglass(nn.Module):
    """Encoder-decoder over (D, h, w) with two stride-2 levels and residual links between stacks.

    ``forward(x, presqu, postsqu)`` returns ``(out, pre, post)`` exactly as PSMNet's ``hourglass``:
    ``pre`` and ``post`` are the 1/2-scale features passed to the next hourglass. D, h and w of the
    input must be multiples of 4.
    """

    def __init__(self, width: int):
        super().__init__()
        w2 = 2 * width
        self.conv1 = nn.Sequential(convbn3d(width, w2, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv2 = convbn3d(w2, w2, 3, 1, 1)
        self.conv3 = nn.Sequential(convbn3d(w2, w2, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv4 = nn.Sequential(convbn3d(w2, w2, 3, 1, 1), nn.ReLU(inplace=True))
        self.conv5 = nn.Sequential(
            nn.ConvTranspose3d(w2, w2, 3, padding=1, output_padding=1, stride=2, bias=False),
            nn.BatchNorm3d(w2))
        self.conv6 = nn.Sequential(
            nn.ConvTranspose3d(w2, width, 3, padding=1, output_padding=1, stride=2, bias=False),
            nn.BatchNorm3d(width))
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x, presqu=None, postsqu=None):
        out = self.conv1(x)
        pre = self.conv2(out)
        pre = self.relu(pre + postsqu) if postsqu is not None else self.relu(pre)
        out = self.conv4(self.conv3(pre))
        skip = presqu if presqu is not None else pre
        post = self.relu(self.conv5(out) + skip)
        return self.conv6(post), pre, post


def classifier(width: int, out_channels: int = 2) -> nn.Sequential:
    """Per-hourglass head; PSMNU's last layer gives 2 channels (matching score, delta)."""
    return nn.Sequential(convbn3d(width, width, 3, 1, 1), nn.ReLU(inplace=True),
                         nn.Conv3d(width, out_channels, 3, 1, 1, bias=False))
