"""Stage 2, guidance: PSMNU (or another source) gives y and sigma at a reduced resolution."""
from __future__ import annotations

from dataclasses import dataclass

from ..guidance import OnnxGuide
from ._params import StageParams, check_number


@dataclass(frozen=True)
class GuidanceParams(StageParams):
    """``threads``: onnxruntime intra-op threads (None: all usable cores); ``providers``: None
    for TensorRT > CUDA > CPU, or an explicit tuple of provider names."""

    threads: int | None = None
    providers: tuple | None = None

    def __post_init__(self):
        if self.threads is not None:
            if not isinstance(self.threads, int):
                raise TypeError(f"GuidanceParams.threads must be an integer, got {self.threads!r}")
            check_number("GuidanceParams", "threads", self.threads, 1, 256)
        if self.providers is not None and (isinstance(self.providers, str) or not all(
                isinstance(p, str) for p in self.providers)):
            raise TypeError("GuidanceParams.providers must be a tuple of provider names")


def make_guide(model=None, params=GuidanceParams()):
    """The PSMNU guide for ``model`` (the built-in one when None). Raises ModelError."""
    return OnnxGuide(model, threads=params.threads,
                     providers=None if params.providers is None else tuple(params.providers))


def guidance(guide, left, right):
    """Run the guide on a rectified pair; returns its LowResGuide."""
    return guide.predict(left, right)
