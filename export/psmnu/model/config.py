"""Model configurations: width, depth and max disparity of PSMNU.

``paper`` follows PSMNet (Chang & Chen, CVPR 2018) at its published size with a max disparity of 256,
as the paper trains PSMNU. ``small`` is sized to train in hours on a 2-core CPU and to run in under
a second at the runtime's 384x512 guidance input with max disparity 128.
"""
from __future__ import annotations

import dataclasses

__all__ = ["ModelConfig", "CONFIGS", "get_config"]


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of one PSMNU variant.

    Parameters
    ----------
    name : str
        Configuration name stored in the exported model.
    max_disparity : int
        Disparity range at the network input; a multiple of 16 (the cost volume lives at 1/4
        resolution and is halved twice by the hourglasses).
    first_width : int
        Channels of the three stem convolutions (stride 2).
    stage_widths : tuple of 4 int
        Channels of the four residual stages (layer1..layer4; layer2 has stride 2).
    stage_blocks : tuple of 4 int
        Residual blocks per stage.
    spp_pools : tuple of 4 int
        Average-pooling kernel sizes of the four spatial-pyramid branches at 1/4 resolution.
    spp_width : int
        Channels of each pyramid branch.
    fusion_width : int
        Channels of the 3x3 convolution fusing raw, skip and pyramid features.
    feature_width : int
        Channels of the unary features; the concatenation volume has twice as many.
    volume_width : int
        Channels of the 3D aggregation (the hourglasses double it inside).
    n_hourglass : int
        Stacked hourglasses, each with its own 2-channel classifier (PSMNet uses 3).
    regress_at : {"full", "quarter"}
        ``"full"``: up-sample the 2-channel volume trilinearly to (D, H, W), then soft-argmin
        (PSMNet). ``"quarter"``: soft-argmin at 1/4 resolution, then up-sample the disparity
        (times 4) and delta bilinearly, which avoids the (D, H, W) volume on CPU.
    """

    name: str
    max_disparity: int
    first_width: int = 32
    stage_widths: tuple = (32, 64, 128, 128)
    stage_blocks: tuple = (3, 16, 3, 3)
    spp_pools: tuple = (64, 32, 16, 8)
    spp_width: int = 32
    fusion_width: int = 128
    feature_width: int = 32
    volume_width: int = 32
    n_hourglass: int = 3
    regress_at: str = "full"

    def __post_init__(self):
        if self.max_disparity <= 0 or self.max_disparity % 16:
            raise ValueError(f"max_disparity must be a positive multiple of 16, got {self.max_disparity}")
        if len(self.stage_widths) != 4 or len(self.stage_blocks) != 4:
            raise ValueError("stage_widths and stage_blocks must have 4 entries (layer1..layer4)")
        if len(self.spp_pools) != 4:
            raise ValueError(f"spp_pools must have 4 entries (all four pyramid branches), got {self.spp_pools}")
        if min(self.stage_blocks) < 1:
            raise ValueError(f"stage_blocks must be >= 1, got {self.stage_blocks}")
        if self.n_hourglass < 1:
            raise ValueError(f"n_hourglass must be >= 1, got {self.n_hourglass}")
        if self.regress_at not in ("full", "quarter"):
            raise ValueError(f"regress_at must be 'full' or 'quarter', got {self.regress_at!r}")

    @property
    def volume_levels(self) -> int:
        """Disparity levels of the 1/4-resolution cost volume."""
        return self.max_disparity // 4

    @property
    def min_input(self) -> int:
        """Smallest input side in pixels: the widest pyramid pooling works at 1/4 resolution."""
        return 4 * max(self.spp_pools)


CONFIGS = {
    "paper": ModelConfig(name="paper", max_disparity=256),
    "small": ModelConfig(
        name="small",
        max_disparity=128,
        first_width=16,
        stage_widths=(16, 32, 48, 48),
        stage_blocks=(1, 3, 1, 1),
        spp_pools=(32, 16, 8, 4),
        spp_width=16,
        fusion_width=64,
        feature_width=16,
        volume_width=12,
        n_hourglass=3,
        regress_at="quarter",
    ),
}


def get_config(name: str, **overrides) -> ModelConfig:
    """Return the named configuration, optionally with fields replaced.

    Raises
    ------
    ValueError
        If the name or an override key is unknown.
    """
    if name not in CONFIGS:
        raise ValueError(f"Unknown model config {name!r}; choose one of {sorted(CONFIGS)}")
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    bad = set(overrides) - fields
    if bad:
        raise ValueError(f"Invalid field(s) {sorted(bad)} for ModelConfig")
    return dataclasses.replace(CONFIGS[name], **overrides)
