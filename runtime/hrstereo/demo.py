"""The demo: a deterministic 4112x3008 inspection-like scene through the whole pipeline.

Concrete-like textured slanted planes, a beam and a pillar crossing the image, and objects in
front, with disparities of about 100-1000 px and exact ground truth (:mod:`hrstereo.synthetic`).
Guidance comes from the default guide (:data:`hrstereo.guidance.DEFAULT_GUIDE`; the pipeline falls
back to ``coarse`` where the built-in model is missing) or the one named, or from a simulated guide;
the summary says which.
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from .errors import ModelError
from .eval.figures import write_rgb_png
from .eval.metrics import disparity_metrics
from .guidance import DEFAULT_GUIDE, GUIDES, FixedGuide, simulated_guide
from .io import Calibration, atomic_write, write_pfm, write_ply
from .pipeline import OutputSpec, Pipeline, depth, point_cloud, write_outputs
from .synthetic import make_scene

#: What ``run_demo(guide=...)`` and ``hrstereo demo --guide`` take.
DEMO_GUIDES = ("auto", *GUIDES, "model", "simulated")

_log = logging.getLogger(__name__)

DEMO_SIZE = (4112, 3008)
DEMO_SEED = 11
#: A plausible inspection rig: 4112 px wide, f = 3300 px, 0.35 m baseline (1 m at 1155 px).
_DEMO_F, _DEMO_BASELINE = 3300.0, 0.35


def errors_against(d, gt):
    """valid % (of the pixels with ground truth; result.json's valid_pct is of all pixels), bad1/bad2 % (own valid), bad2 % counting invalid as bad, avgErr; gt NaN = unknown.

    From the Middlebury definitions (:func:`hrstereo.eval.metrics.disparity_metrics`): valid is
    100 - invalid, bad2 with invalid is totbad2, and the own-valid bads divide by the predicted.
    """
    if not np.isfinite(gt).any():
        return {"valid_gt_pct": 0.0, "bad1_pct": None, "bad2_pct": None, "bad2_all_pct": 0.0,
                "avg_err_px": None}
    m = disparity_metrics(d, gt)
    valid = 100.0 - m["invalid"]
    own = (lambda k: round(100 * m[k] / valid, 3)) if valid > 0 else (lambda k: None)
    return {"valid_gt_pct": round(valid, 3), "bad1_pct": own("bad1"), "bad2_pct": own("bad2"),
            "bad2_all_pct": round(m["totbad2"], 3),
            "avg_err_px": round(m["avgErr"], 4) if valid > 0 else None}


def run_demo(out, size=DEMO_SIZE, seed=DEMO_SEED, model=None, guide="auto", ply=True,
             outputs=None, **params):
    """Generate the scene, run the pipeline, write every output; returns the summary dict.

    Parameters
    ----------
    guide : {"auto", "psmnu", "coarse", "fused", "model", "simulated"}
        "auto": the pipeline's default guide (``--model`` given: psmnu); "model" is "psmnu";
        "simulated": the ground truth spoiled like an up-sampled network output.
    """
    if guide not in DEMO_GUIDES:
        raise ValueError(f"guide must be one of {', '.join(DEMO_GUIDES)}, got {guide!r}")
    name = {"auto": DEFAULT_GUIDE, "model": "psmnu"}.get(guide, guide)
    out = Path(out)
    w, h = size
    t0 = time.perf_counter()
    scene = make_scene(h, w, seed=seed)  # a bad size fails here, before a folder is made
    t_scene = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    _log.info("generated a %dx%d scene (seed %d) in %.1f s", w, h, seed, t_scene)
    pipe, kind = None, "simulated"
    if guide != "simulated":
        try:
            pipe = Pipeline(model=model, guide=None if guide == "auto" else name, **params)
            kind = pipe.describe()["guide"]
        except ModelError as e:
            if guide != "auto":
                raise
            _log.warning("%s; the demo uses a simulated guide instead (ground truth spoiled like an "
                         "up-sampled network output)", e)
    if pipe is None:
        y, sigma = simulated_guide(scene.disparity_visible, seed=seed)
        pipe = Pipeline(guide=FixedGuide(y, sigma), **params)
    calib = Calibration(f=_DEMO_F * w / DEMO_SIZE[0], cx0=(w - 1) / 2, cy=(h - 1) / 2,
                        cx1=(w - 1) / 2, baseline=_DEMO_BASELINE, width=w, height=h)
    r = pipe.process(scene.left, scene.right, calib)
    errs = errors_against(r.disparity, scene.disparity)
    errs_dense = errors_against(r.disparity_dense, scene.disparity)
    errs_guide = errors_against(r.y, scene.disparity)
    write_rgb_png(out / "left.png", scene.left)
    write_rgb_png(out / "right.png", scene.right)
    write_pfm(out / "disp0GT.pfm", scene.disparity)
    if ply:  # the exact scene as a reference scan: every surface point the left view sees
        write_ply(out / "cloud0GT.ply",
                  *point_cloud(depth(scene.disparity_visible, calib), calib, scene.left))
    summary = {"size": [w, h], "seed": seed, "guide": kind, "scene_s": round(t_scene, 3),
               "seconds": round(r.timings["total"], 3), **errs,
               "min_confidence": r.meta["min_confidence"], "dense_errors": errs_dense,
               "guide_errors": errs_guide,
               "timings_s": {k: round(v, 4) for k, v in r.timings.items()}}
    side = write_outputs(out, r, scene.left, params=pipe.describe(), ply=ply,
                         inputs={"scene": f"make_scene({h}, {w}, seed={seed})", "guide": kind},
                         extra={"ground_truth": summary},
                         spec=outputs if outputs is not None else OutputSpec())
    summary["write_s"] = side["write_s"]
    with atomic_write(out / "summary.json", "w") as f:
        json.dump(summary, f, indent=2)
    return summary
