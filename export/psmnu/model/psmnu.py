"""PSMNU: PSMNet with stacked hourglasses whose last classifier also predicts delta = log sigma^2."""
from __future__ import annotations

import logging
import math

import torch
import torch.nn as nn

from .config import ModelConfig, get_config
from .cost_volume import concat_volume
from .feature import FeatureExtractor
from .hourglass import Hourglass, classifier, convbn3d
from .regression import regress

__all__ = ["PSMNU", "build_model"]

_log = logging.getLogger(__name__)


class PSMNU(nn.Module):
    """The uncertainty-aware PSMNet.

    ``forward(left, right)`` takes normalised ``(N, 3, H, W)`` images (H, W multiples of 32).
    In training mode it returns two lists, disparities and deltas, one ``(N, H, W)`` map per
    hourglass (PSMNet's three training outputs). In eval mode it returns ``(disparity, delta)``
    of the last hourglass only.

    References
    ----------
    Chang & Chen, "Pyramid Stereo Matching Network", CVPR 2018; the paper's Sec.
    "Deep-learning model with uncertainty" (two-channel last regression layer, delta = log sigma^2).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        vw = cfg.volume_width
        self.feature = FeatureExtractor(cfg)
        self.dres0 = nn.Sequential(convbn3d(2 * cfg.feature_width, vw, 3, 1, 1), nn.ReLU(inplace=True),
                                   convbn3d(vw, vw, 3, 1, 1), nn.ReLU(inplace=True))
        self.dres1 = nn.Sequential(convbn3d(vw, vw, 3, 1, 1), nn.ReLU(inplace=True),
                                   convbn3d(vw, vw, 3, 1, 1))
        self.hourglasses = nn.ModuleList(Hourglass(vw) for _ in range(cfg.n_hourglass))
        self.classifiers = nn.ModuleList(classifier(vw, 2) for _ in range(cfg.n_hourglass))
        self._init_weights()

    def _init_weights(self):
        # PSMNet's initialisation: He-normal convolutions, unit BN.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                n = m.kernel_size[0] * m.kernel_size[1] * m.out_channels
                m.weight.data.normal_(0, math.sqrt(2.0 / n))
            elif isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
                n = m.kernel_size[0] * m.kernel_size[1] * m.kernel_size[2] * m.out_channels
                m.weight.data.normal_(0, math.sqrt(2.0 / n))
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
                m.weight.data.fill_(1)
                m.bias.data.zero_()
        # delta starts at 0 (sigma = 1 px) everywhere: with He-normal weights some pixels start at
        # delta << 0, where exp(-delta) in Eq. 2 makes the loss ~1e7 and its gradient swamps training.
        for c in self.classifiers:
            c[-1].weight.data[1].zero_()

    def forward(self, left, right):
        size = left.shape[-2:]
        feats = self.feature(torch.cat([left, right], dim=0))
        fl, fr = torch.chunk(feats, 2, dim=0)
        cost0 = self.dres0(concat_volume(fl, fr, self.cfg.volume_levels))
        cost0 = self.dres1(cost0) + cost0

        outs = []
        out, pre1, post = self.hourglasses[0](cost0, None, None)
        out = out + cost0
        outs.append(out)
        for hg in self.hourglasses[1:]:
            out, _, post = hg(out, pre1, post)
            out = out + cost0
            outs.append(out)

        # Classifier outputs are accumulated as in PSMNet (cost2 = classif2(out2) + cost1, ...).
        if not self.training:
            volume = sum(c(o) for c, o in zip(self.classifiers, outs))
            return regress(volume, self.cfg.max_disparity, size, self.cfg.regress_at)
        disps, deltas = [], []
        volume = None
        for c, o in zip(self.classifiers, outs):
            volume = c(o) if volume is None else c(o) + volume
            d, u = regress(volume, self.cfg.max_disparity, size, self.cfg.regress_at)
            disps.append(d)
            deltas.append(u)
        return disps, deltas


def build_model(config="small", **overrides) -> PSMNU:
    """Build a PSMNU from a config name or :class:`ModelConfig`."""
    cfg = config if isinstance(config, ModelConfig) else get_config(config, **overrides)
    model = PSMNU(cfg)
    _log.debug("built PSMNU %s with %d parameters", cfg.name, sum(p.numel() for p in model.parameters()))
    return model
