"""The whole pipeline in the paper's order: guidance -> up-sampling -> occlusion proposal ->
guided filter -> PPSR -> SGBMP -> confidence -> depth."""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError, ModelError
from ..guidance import DEFAULT_GUIDE, FALLBACK_GUIDE
from ..sgbmp import SGBMP, as_8bit, check_pair, give_back, set_num_threads
from .confidence import ConfidenceParams, apply_threshold, confidence, disparity_floor
from .depth import DepthParams, auto_max_depth, depth
from .guidance import GuidanceParams, guidance, guide_from_params
from .guided_filter import GuidedFilterParams, guided_filter
from .load import LoadParams, check_calibration
from .occlusion import OcclusionParams, occlusion_proposal
from .ppsr import PPSRParams, band_cap, num_disparities, ppsr_sigma
from .upsample import UpsampleParams, upsample

_log = logging.getLogger(__name__)

#: Stage parameter classes, in pipeline order; their field names are all distinct.
STAGES = {"load": LoadParams, "guidance": GuidanceParams, "upsample": UpsampleParams,
          "occlusion": OcclusionParams, "guided_filter": GuidedFilterParams, "ppsr": PPSRParams,
          "confidence": ConfidenceParams, "depth": DepthParams}
_SGBMP_FIELDS = tuple(f.name for f in dataclasses.fields(SGBMP))


@dataclass
class Result:
    """What :meth:`Pipeline.process` returns.

    Attributes
    ----------
    disparity : (H, W) float32 ndarray
        Full resolution, NaN = invalid: SGBMP's output less the pixels whose confidence is below
        ``min_confidence``.
    disparity_dense : (H, W) float32 ndarray
        SGBMP's output, every matched pixel (the same array as ``disparity`` when
        ``min_confidence`` is 0).
    confidence : (H, W) float32 ndarray
        P(|err| <= 1 px) of every matched pixel, in [0, 1]; NaN where ``disparity_dense`` is NaN.
    y, sigma : (H, W) float32 ndarray
        The guide after up-sampling and the guided filter (sigma as given to SGBMP).
    occlusion : (H, W) bool ndarray
        The filtered occlusion proposal.
    depth : (H, W) float32 ndarray or None
        Metres, NaN = invalid; only with a calibration.
    timings : dict of str to float
        Seconds per stage, and ``total``.
    num_disparities : int
        The search range SGBMP was built with.
    evidence : dict or None
        SGBMP's evidence (:meth:`SGBMP.compute_evidence`), only when asked for.
    """

    disparity: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    occlusion: np.ndarray
    depth: np.ndarray | None
    timings: dict
    num_disparities: int
    calibration: object = None
    meta: dict = field(default_factory=dict)
    disparity_dense: np.ndarray | None = None
    confidence: np.ndarray | None = None
    evidence: dict | None = None


class Pipeline:
    """Guidance and SGBMP for rectified pairs.

    Parameters
    ----------
    model : str or os.PathLike, optional
        PSMNU ONNX model for the "psmnu" and "fused" guides; the built-in one when None.
    guide : str, or object with ``predict(left, right) -> LowResGuide``, optional
        A guide by name, "psmnu", "coarse" or "fused" (:mod:`hrstereo.guidance.registry`), or
        any guidance source (for example :class:`hrstereo.guidance.FixedGuide`). Default: "psmnu"
        when a model is given, else :data:`hrstereo.guidance.DEFAULT_GUIDE`, or "coarse" (with a
        warning) where that needs the built-in model and it is not installed.
    **params
        Any field of the stages' parameter classes (:data:`STAGES`) or of
        :class:`hrstereo.sgbmp.SGBMP` (``num_disparities`` defaults to the calibration's
        ``ndisp``, rounded up to 16, where it gives one, else to the guide's range).

    Raises
    ------
    ConfigError
        For an unknown parameter name, or a value out of range.
    ModelError
        If the model is missing or does not follow the PSMNU interface.

    Examples
    --------
    >>> p = Pipeline()                                   # doctest: +SKIP
    >>> r = p.process(left, right)                       # doctest: +SKIP
    >>> r.disparity, r.y, r.sigma, r.occlusion, r.timings  # doctest: +SKIP
    """

    def __init__(self, model=None, *, guide=None, **params):
        grouped = {name: {} for name in STAGES}
        matcher = {}
        for key, value in params.items():
            owner = next((n for n, cls in STAGES.items() if key in cls.field_names()), None)
            if owner is not None:
                grouped[owner][key] = value
            elif key in _SGBMP_FIELDS:
                matcher[key] = value
            else:
                raise ConfigError(f"Invalid field {key!r}: not a parameter of any pipeline stage "
                                  "or of SGBMP")
        try:
            self.params = {n: STAGES[n].from_dict(v) for n, v in grouped.items()}
            self._matcher_kw = matcher
            SGBMP(**{"num_disparities": 16, **matcher})  # validate now, not on the first pair
        except (ValueError, TypeError) as e:
            raise ConfigError(str(e)) from e
        threads = self.params["guidance"].threads
        if threads is not None:  # one budget for the model and the matcher (a Jetson's cores)
            set_num_threads(threads)
        fallback = guide is None and model is None
        if guide is None:
            guide = "psmnu" if model is not None else DEFAULT_GUIDE
        if isinstance(guide, str):
            build = lambda name: guide_from_params(  # noqa: E731
                name, self.params["guidance"], model=model,
                num_disparities=matcher.get("num_disparities"), lambda_b=matcher.get("lambda_b"))
            try:
                guide = build(guide)
            except ValueError as e:
                raise ConfigError(str(e)) from e
            except ModelError as e:
                if not fallback or FALLBACK_GUIDE == DEFAULT_GUIDE:
                    raise
                _log.warning("%s; using the %s guide instead", e, FALLBACK_GUIDE)
                guide = build(FALLBACK_GUIDE)
        self.guide = guide

    def describe(self):
        """Parameters of every stage and of the matcher, as plain values (for the sidecar)."""
        out = {n: p.as_dict() for n, p in self.params.items()}
        # every matcher parameter as it runs, not only the overrides; num_disparities None: the
        # pair's range decides it (the sidecar's num_disparities)
        resolved = dataclasses.asdict(SGBMP(**{"num_disparities": 16, **self._matcher_kw}))
        resolved["num_disparities"] = self._matcher_kw.get("num_disparities")
        out["sgbmp"] = resolved
        out["model"] = {"path": str(self.guide.path) if self.guide.path else None,
                        "sha256": self.guide.sha256}
        out["guide"] = getattr(self.guide, "name", type(self.guide).__name__)
        out["providers"] = _session_providers(self.guide)
        return out

    def process(self, left, right, calib=None, *, keep_evidence=False):
        """Disparity (and depth, with ``calib``) of one rectified pair.

        Parameters
        ----------
        left, right : (H, W[, 3]) uint8 or uint16 ndarray
            Rectified views, RGB or grey.
        calib : Calibration, optional
        keep_evidence : bool
            Return SGBMP's evidence in ``Result.evidence`` (for fitting the confidence).

        Returns
        -------
        Result

        Raises
        ------
        ValueError, TypeError
            Mismatched or unsupported images, or a calibration for another size.
        """
        t = {}
        t0 = time.perf_counter()
        check_pair(left, right)
        check_calibration(calib, left.shape)
        shape = left.shape[:2]
        mark = time.perf_counter(); t["check"] = mark - t0

        def lap(name):
            nonlocal mark
            now = time.perf_counter(); t[name] = now - mark; mark = now

        low = guidance(self.guide, left, right); lap("guidance")
        y, sigma = upsample(low.y, low.sigma, shape, low.scale, self.params["upsample"])
        lap("upsample")
        occ = occlusion_proposal(y, self.params["occlusion"]); lap("occlusion")
        y, occ = guided_filter(y, occ, self.params["guided_filter"]); lap("guided_filter")
        sigma = ppsr_sigma(sigma, occ, self.params["ppsr"])
        kw = dict(self._matcher_kw)
        # the calibration's own range (Middlebury's ndisp) where it states one, as eval does;
        # else the guide's
        top = calib.ndisp - 1 if calib is not None and calib.ndisp else low.max_disparity
        kw.setdefault("num_disparities", num_disparities(top, kw.get("min_disparity", 0)))
        m = SGBMP(**kw)
        counts, total = m.width_counts(*shape, y, sigma)
        cap = band_cap(counts, self.params["ppsr"].max_mean_band, m.max_band)
        mean_band = total / (shape[0] * shape[1])
        if cap < m.max_band:
            _log.info("mean band %.1f > budget %.0f: bands capped at %d (of %d)", mean_band,
                      self.params["ppsr"].max_mean_band, cap, m.max_band)
            m = dataclasses.replace(m, max_band=cap)
        lap("ppsr")
        left8, right8 = as_8bit(left, right)  # once, for SGBMP and the confidence's texture
        dense, ev = m.compute_evidence(left8, right8, y=y, sigma=sigma); lap("sgbmp")
        floor = disparity_floor(y, sigma, m.lambda_b, occ)
        conf = confidence(left8, dense, ev, y, sigma, occ, floor=floor)
        del left8, right8
        d = apply_threshold(dense, conf, self.params["confidence"].min_confidence)
        if not keep_evidence:
            give_back(ev)  # the next pair's evidence goes into these arrays
            ev = None
        lap("confidence")
        z = max_depth = None
        if calib is not None:
            max_depth = self.params["depth"].max_depth
            if max_depth is None:
                max_depth = auto_max_depth(calib, floor)
            z = depth(d, calib, self.params["depth"], max_depth); lap("depth")
        t["total"] = time.perf_counter() - t0
        _log.debug("pipeline %dx%d: %s", shape[1], shape[0],
                   ", ".join(f"{k} {v:.3f} s" for k, v in t.items()))
        kept = np.isfinite(d).sum() / max(1, np.isfinite(dense).sum())
        return Result(d, y, sigma, occ, z, t, m.num_disparities, calib,
                      {"scale": low.scale, "guide_max_disparity": low.max_disparity,
                       "mean_band": mean_band, "max_band": m.max_band,
                       "min_confidence": self.params["confidence"].min_confidence,
                       "confidence_kept": float(kept), "max_depth_m": max_depth,
                       "disparity_floor": floor if np.isfinite(floor) else None},
                      dense, conf, ev)


def _session_providers(guide):
    """The onnxruntime execution providers the guide's session really uses (None: no ONNX)."""
    for g in (guide, getattr(guide, "first", None), getattr(guide, "second", None)):
        session = getattr(g, "session", None)
        if session is not None:
            return list(session.get_providers())
    return None
