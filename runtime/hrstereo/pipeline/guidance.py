"""Stage 2, guidance: PSMNU (or another source) gives y and sigma at a reduced resolution."""
from __future__ import annotations

from dataclasses import dataclass

from ..guidance import make_guide
from ..checks import check_number
from ._params import StageParams


@dataclass(frozen=True)
class GuidanceParams(StageParams):
    """``threads``: the threads of onnxruntime and of the matcher's kernels (the Pipeline sets
    both; None: every usable core); ``providers``: None
    for TensorRT > CUDA > CPU, or an explicit tuple of provider names."""

    threads: int | None = None
    providers: tuple | None = None

    def __post_init__(self):
        if self.threads is not None:
            if not isinstance(self.threads, int):
                raise TypeError(f"GuidanceParams.threads must be an integer, got {self.threads!r}")
            check_number("GuidanceParams.threads", self.threads, 1, 256)
        if self.providers is not None and (isinstance(self.providers, str) or not all(
                isinstance(p, str) for p in self.providers)):
            raise TypeError("GuidanceParams.providers must be a tuple of provider names")


def guide_from_params(name, params=GuidanceParams(), *, model=None, num_disparities=None,
                      lambda_b=None):
    """:func:`hrstereo.guidance.make_guide` with this stage's parameters (threads, providers):
    the guide called ``name`` ("psmnu", "coarse" or "fused"; PSMNU from ``model``, the built-in
    one when None; ``lambda_b``: the matcher's, for "fused"). Raises ModelError, or ValueError
    for an unknown name."""
    return make_guide(name, model=model, threads=params.threads,
                             providers=None if params.providers is None else tuple(params.providers),
                             num_disparities=num_disparities, lambda_b=lambda_b)


def guidance(guide, left, right):
    """Run the guide on a rectified pair; returns its LowResGuide."""
    return guide.predict(left, right)
