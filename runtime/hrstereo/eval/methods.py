"""The stereo methods ``hrstereo eval`` compares, by name.

A method is registered with a *factory*: ``factory(**options) -> run`` where
``run(left, right, num_disparities)`` returns an (H, W) float32 disparity, NaN = no prediction,
or a :class:`Prediction` that adds a confidence (for the sparsification curves).
Options are what every factory is offered (``model``, ``threads``); a factory takes the ones it
uses and ignores the rest (``**_``). Methods that are given the ground truth (``needs_gt``, for
tests and sanity checks) are called ``run(left, right, num_disparities, gt=gt)``.

Adding one::

    @register("mine", "what it is")
    def _mine(**_):
        return lambda left, right, num_disparities: my_disparity(left, right)

The OpenCV methods use the paper's parameters (Fig. 5 caption) and the same disparity range as
SGBMP, so the comparison changes one thing at a time.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

__all__ = ["METHODS", "PAPER_SGBM", "Method", "Prediction", "build", "register", "search_range",
           "sgbm_disparity"]

#: The paper's StereoSGBM parameters (Fig. 5 caption), in OpenCV's own spelling.
PAPER_SGBM = dict(blockSize=7, P1=1000, P2=4000, disp12MaxDiff=2, preFilterCap=31,
                  uniquenessRatio=10, speckleWindowSize=39, speckleRange=4)


@dataclass(frozen=True)
class Method:
    """A registered method. ``dense``: predicts every pixel, so (as the paper brackets PSMNU's)
    its ``invalid`` is not compared in the counts."""

    name: str
    description: str
    factory: Callable
    dense: bool = False
    needs_gt: bool = False


@dataclass(frozen=True)
class Prediction:
    """What a method with a confidence returns: the disparity it is scored on, the confidence of
    every matched pixel and the matched pixels' disparities (``dense``); a guided method also
    gives the guide at full resolution (``y``, ``sigma``: as the matcher searched around them),
    for the sigma coverage."""

    disparity: np.ndarray
    confidence: np.ndarray | None = None
    dense: np.ndarray | None = None
    y: np.ndarray | None = None
    sigma: np.ndarray | None = None


#: Every registered method, by name, in registration order.
METHODS: dict[str, Method] = {}


def register(name, description, *, dense=False, needs_gt=False):
    """Decorator: register ``factory`` under ``name`` (an existing name is an error)."""
    def deco(factory):
        if name in METHODS:
            raise ValueError(f"method {name!r} is already registered")
        METHODS[name] = Method(name, description, factory, dense, needs_gt)
        return factory
    return deco


def build(names, **options):
    """``{name: (Method, run)}`` for ``names``, in order.

    Raises
    ------
    ValueError
        For an unknown or repeated name; the message lists the known ones.
    """
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        raise ValueError("no method given")
    out = {}
    for n in names:
        if n not in METHODS:
            raise ValueError(f"unknown method {n!r}; known: {', '.join(METHODS)}")
        if n in out:
            raise ValueError(f"method {n!r} given twice")
        out[n] = (METHODS[n], METHODS[n].factory(**options))
    return out


def search_range(num_disparities):
    """The ``num_disparities`` every method searches for a case's range: rounded up to a
    multiple of 16 as OpenCV requires, the pipeline's own rule (so SGBM and SGBMP agree)."""
    from ..pipeline.ppsr import num_disparities as rounded
    return rounded(int(num_disparities) - 1)


def sgbm_disparity(left, right, num_disparities, *, min_disparity=0,
                   mode=cv2.STEREO_SGBM_MODE_SGBM, **overrides):
    """``cv2.StereoSGBM`` with the paper's parameters; float32 disparity, NaN = invalid.

    Parameters
    ----------
    left, right : (H, W[, 3]) uint8 ndarray
    num_disparities : int
        Rounded up by :func:`search_range`.
    **overrides
        StereoSGBM parameters by OpenCV name, e.g. ``uniquenessRatio=0``.

    Raises
    ------
    ValueError
        For an unknown parameter, or a range that does not fit the image.
    """
    unknown = set(overrides) - set(PAPER_SGBM)
    if unknown:
        raise ValueError(f"unknown StereoSGBM parameter(s): {', '.join(sorted(unknown))}")
    num = search_range(num_disparities)
    block = overrides.get("blockSize", PAPER_SGBM["blockSize"])
    if left.shape[1] - (min_disparity + num) <= block // 2:  # OpenCV's own precondition
        raise ValueError(f"StereoSGBM cannot search {num} disparities (from {min_disparity}) in an "
                         f"image {left.shape[1]} px wide")
    matcher = cv2.StereoSGBM_create(minDisparity=int(min_disparity), numDisparities=num,
                                    mode=mode, **{**PAPER_SGBM, **overrides})
    raw = matcher.compute(left, right)
    d = raw.astype(np.float32) / 16
    d[raw < (min_disparity * 16)] = np.nan  # OpenCV marks invalid as (minDisparity - 1) * 16
    return d


@register("sgbm", "cv2.StereoSGBM, the paper's parameters (uniquenessRatio 10)")
def _sgbm(**_):
    return lambda left, right, num_disparities: sgbm_disparity(left, right, num_disparities)


@register("sgbmur", "cv2.StereoSGBM, the paper's parameters with uniquenessRatio 0")
def _sgbmur(**_):
    return lambda left, right, num_disparities: sgbm_disparity(left, right, num_disparities,
                                                               uniquenessRatio=0)


def _psmnu_guide(model, threads):
    # one onnxruntime session per model file for every method of a run (predict keeps no state)
    from ..guidance import onnx_guide
    return _cached_guide(str(model or onnx_guide.DEFAULT_MODEL), threads)


@functools.lru_cache(maxsize=4)
def _cached_guide(model, threads):
    from ..pipeline import GuidanceParams, guide_from_params
    return guide_from_params("psmnu", GuidanceParams(threads=threads), model=model)


def make_pipeline(model=None, threads=None, guide=None, **params):
    """A Pipeline with the PSMNU guide (``model``, the built-in one when None) unless ``guide``
    gives another source; ``params`` as :class:`hrstereo.pipeline.Pipeline` takes them."""
    from ..pipeline import Pipeline
    if guide is None:  # the paper's method: PSMNU, whatever the pipeline's default guide
        guide = _psmnu_guide(model, threads)
    return Pipeline(guide=guide, **params)


@register("psmnu", "the PSMNU guide y alone, up-sampled to full resolution", dense=True)
def _psmnu(model=None, threads=None, guide=None, **_):
    from ..pipeline import upsample
    from ..pipeline.guidance import guidance
    guide = guide if guide is not None else _psmnu_guide(model, threads)

    def run(left, right, num_disparities):
        low = guidance(guide, left, right)
        y, sigma = upsample(low.y, low.sigma, left.shape[:2], low.scale)
        return Prediction(y, y=y, sigma=sigma)
    return run


def _pipeline_run(guide_for, **params):
    """A run of the whole pipeline over the case's range (the OpenCV methods get the same one);
    ``guide_for(num)`` gives the guide for a range of ``num`` disparities (built once where it
    can be: the model is loaded once and shared by the per-case pipelines)."""
    from ..pipeline import Pipeline

    def run(left, right, num_disparities):
        num = search_range(num_disparities)
        r = Pipeline(guide=guide_for(num), num_disparities=num, **params).process(left, right)
        return Prediction(r.disparity, r.confidence, r.disparity_dense, r.y, r.sigma)
    return run


def _ranged(model, threads, guide, **params):
    guide = guide if guide is not None else _psmnu_guide(model, threads)
    return _pipeline_run(lambda num: guide, **params)


def _fused(model, threads, guide, **params):
    from ..guidance import CoarseGuide, FusedGuide
    psmnu = guide if guide is not None else _psmnu_guide(model, threads)
    return _pipeline_run(lambda num: FusedGuide(psmnu, CoarseGuide(num)), **params)


@register("sgbmp", "the whole pipeline: PSMNU guidance, occlusion, guided filter, PPSR, SGBMP, "
          "the default confidence threshold")
def _sgbmp(model=None, threads=None, guide=None, **_):
    return _ranged(model, threads, guide)


@register("sgbmp-noprior", "ablation: the pipeline's per-pixel ranges without the prior weight")
def _sgbmp_noprior(model=None, threads=None, guide=None, **_):
    return _ranged(model, threads, guide, prior=False)


@register("sgbmp-coarse", "the whole pipeline with the coarse guide (full-range SGBMP on the "
          "down-sampled pair; no model)")
def _sgbmp_coarse(**_):
    return _pipeline_run(lambda num: "coarse")


@register("sgbmp-fused", "the whole pipeline with the default guide (PSMNU and the coarse guide "
          "fused by their sigmas), the default confidence threshold")
def _sgbmp_fused(model=None, threads=None, guide=None, **_):
    return _fused(model, threads, guide)


@register("sgbmp-dense", "as sgbmp-fused, every matched pixel (min_confidence 0)")
def _sgbmp_dense(model=None, threads=None, guide=None, **_):
    return _fused(model, threads, guide, min_confidence=0)


@register("gt", "the ground truth itself (a check: scores 0)", dense=True, needs_gt=True)
def _gt(**_):
    return lambda left, right, num_disparities, gt: np.asarray(gt, np.float32).copy()


@register("gt-noisy", "the ground truth plus N(0, 1 px) noise, 5% of pixels dropped (a check)",
          needs_gt=True)
def _gt_noisy(seed=0, **_):
    rng = np.random.default_rng(seed)

    def run(left, right, num_disparities, gt):
        d = np.asarray(gt, np.float32) + rng.normal(0, 1, np.shape(gt)).astype(np.float32)
        d[rng.random(d.shape) < 0.05] = np.nan
        return d
    return run
