"""Guides by name: ``"psmnu"`` (the network), ``"coarse"`` (SGBMP on the down-sampled pair) and
``"fused"`` (both, combined per pixel by their sigmas)."""
from __future__ import annotations

from .coarse import CoarseGuide
from .fused import FusedGuide
from .onnx_guide import OnnxGuide

#: The guides :func:`make_guide` knows, in the order the CLI lists them.
GUIDES = ("psmnu", "coarse", "fused")
#: The guide used when none is named (and no model is given): the one that measured best on
#: MiddEval3 trainingQ, generated scenes and the 4K demo scene (docs/benchmarks.md, "Guides"). Where the
#: built-in model is missing, the pipeline falls back to FALLBACK_GUIDE, which needs none.
DEFAULT_GUIDE = "fused"
FALLBACK_GUIDE = "coarse"


def make_guide(name=DEFAULT_GUIDE, *, model=None, threads=None, providers=None,
               num_disparities=None, lambda_b=None):
    """Build a guide by name.

    Parameters
    ----------
    name : {"psmnu", "coarse", "fused"}
    model : str or os.PathLike, optional
        PSMNU ONNX file for "psmnu" and "fused" (the built-in one when None).
    threads, providers
        onnxruntime options of the PSMNU guide.
    num_disparities : int, optional
        Full-resolution range the coarse guide searches (default a quarter of the width).
    lambda_b : float, optional
        The matcher's band half-width in sigmas, which "fused" widens its sigma for (default
        SGBMP's 3).

    Raises
    ------
    ValueError
        For an unknown name, or a model given to the coarse guide.
    ModelError
        If the PSMNU model is missing or invalid.
    """
    if name not in GUIDES:
        raise ValueError(f"unknown guide {name!r}; choose one of {', '.join(GUIDES)}")
    if name == "coarse":
        if model is not None:
            raise ValueError("the coarse guide uses no model; pick guide psmnu or fused for --model")
        return CoarseGuide(num_disparities)
    psmnu = OnnxGuide(model, threads=threads, providers=providers)
    if name == "psmnu":
        return psmnu
    kw = {} if lambda_b is None else {"k": lambda_b, "lambda_b": lambda_b}  # K is lambda_b
    return FusedGuide(psmnu, CoarseGuide(num_disparities), **kw)
