"""Fit the coarse guide's sigma model (hrstereo.guidance.coarse) on generated scenes.

The scenes: :func:`hrstereo.synthetic.make_scene`, six seeds at each of 1028x752, 2056x1504 and
4112x3008 (coarse factors 2, 4, 8), seeds 1000-1017, apart from the tests' (2001-2003) and the
evaluations' (0-99). Their views go through independent random cameras (the training's camera
model, ``psmnu.synth.photometric``: gain, bias, gamma, vignetting, blur, noise) of strength 0,
0.5 and 1 in turn, because clean renderings are easier than any real pair: fitted on clean scenes
alone, sigma covered 96% of them but only 72% of MiddEval3 trainingQ.

1. Least squares of log(|err| + 0.1) at the coarse scale on [1, log1p(curvature), log1p(gap),
   log1p(lr), log1p(edge)] over the pixels the coarse matcher calls valid, err against the ground
   truth sampled at the coarse pixels: the b coefficients (SIGMA_COEF).
2. At full resolution (the guide up-sampled as the pipeline does, filled pixels included), the
   smallest SIGMA_SCALE for which |err| <= 3 sigma holds on --coverage (92.5%) of the pixels
   with ground truth. The contract asks for 90%; fitted to exactly 90% here, sigma covered only
   81% of MiddEval3 trainingQ's non-occluded pixels (scale 0.49), at 92% 87% (0.69), at 92.5%
   91.6% (1.20). That choice of target is the only thing trainingQ was used for.

Prints the constants to paste into runtime/hrstereo/guidance/coarse.py, and how coverage grows
with the scale; writes bench/results/coarse_sigma_fit.json.

    python bench/fit_coarse_sigma.py                                       # about 5 minutes
    python bench/fit_coarse_sigma.py --sizes 1028x752 --seeds 1000-1002    # quick
"""
from __future__ import annotations

import argparse
import sys
import time

import cv2
import numpy as np

from hrstereo.guidance.coarse import SIGMA_FLOOR, CoarseGuide, sigma_from_features
from hrstereo.guidance.fused import full_resolution
from hrstereo.guidance.base import LowResGuide
from hrstereo.synthetic import make_scene
from _record import write_json
from psmnu.synth import photometric  # the training's camera model (numpy and OpenCV only)

_EPS = 0.1
#: full-resolution pixels kept for the coverage step: every STRIDE-th row and column
_STRIDE = 3


def _seeds(text):
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def collect(size, seed, strength=0.0):
    """Coarse features and errors, and a full-resolution sample, for one generated scene whose
    views went through independent random cameras of ``strength`` (psmnu.synth.photometric)."""
    w, h = size
    s = make_scene(h, w, seed=seed)
    left, right = s.left, s.right
    if strength > 0:
        rng = np.random.default_rng(seed)
        left, right = photometric(left, rng, strength), photometric(right, rng, strength)
    low, d, feats = CoarseGuide().predict_with_evidence(left, right)
    ch, cw = d.shape
    gt_c = cv2.resize(np.nan_to_num(s.disparity, nan=-1), (cw, ch),
                      interpolation=cv2.INTER_NEAREST) / low.scale
    ok = np.isfinite(d) & (gt_c >= 0)
    X = np.stack([np.ones(ok.sum(), np.float32)] + [np.log1p(f[ok]) for f in feats], 1)
    t = np.log(np.abs(d[ok] - gt_c[ok]) + _EPS)
    # the unit-scale sigma (b's applied later), with the filled pixels' sigma kept aside
    filled = ~np.isfinite(d)
    return {"X": X, "t": t, "feats": feats, "filled": filled, "low": low, "gt": s.disparity}


def coverage_terms(case, coef):
    """(|err| / 3, unscaled sigma, fixed sigma or NaN) at sampled full-resolution pixels."""
    low, gt = case["low"], case["gt"]
    unit = sigma_from_features(case["feats"], coef, 1.0, 0.0)
    shape = gt.shape
    y_full, u_full = full_resolution(LowResGuide(low.y, unit, low.scale, low.max_disparity), shape)
    fixed = np.where(case["filled"], low.sigma, np.nan).astype(np.float32)
    _, fixed_full = full_resolution(LowResGuide(low.y, fixed, low.scale, low.max_disparity), shape)
    sub = (slice(None, None, _STRIDE), slice(None, None, _STRIDE))
    ok = np.isfinite(gt[sub])
    err3 = np.abs(y_full[sub] - gt[sub])[ok] / 3
    return err3, u_full[sub][ok], fixed_full[sub][ok], np.float32(low.scale)


def fit(cases, coverage):
    X = np.concatenate([c["X"] for c in cases])
    t = np.concatenate([c["t"] for c in cases])
    coef, *_ = np.linalg.lstsq(X.astype(np.float64), t.astype(np.float64), rcond=None)
    terms = [coverage_terms(c, coef) for c in cases]

    def covered(scale):
        hit = n = 0
        for err3, unit, fixed, px in terms:
            sig = np.maximum(scale * unit, SIGMA_FLOOR * px)
            sig = np.where(np.isfinite(fixed), np.maximum(sig, fixed), sig)
            hit += int((err3 <= sig).sum())
            n += err3.size
        return hit / max(n, 1)

    lo, hi = 1e-3, 1e3
    for _ in range(60):  # bisection in log space; coverage grows with the scale
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if covered(mid) < coverage else (lo, mid)
    for scale in (0.25, 0.5, 1, 2, 4):  # how coverage trades against band width
        print(f"  scale {scale:5.2f}: coverage {100 * covered(scale):.2f}%", file=sys.stderr)
    return coef, hi, covered(hi)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1028x752,2056x1504,4112x3008")
    ap.add_argument("--seeds", default="1000-1005", help="per size; sizes get successive seeds")
    ap.add_argument("--coverage", type=float, default=0.925)
    ap.add_argument("--photometric", default="0,0.5,1",
                    help="camera-difference strengths, cycled over the scenes of each size")
    ap.add_argument("--json", default="bench/results/coarse_sigma_fit.json")
    args = ap.parse_args(argv)
    seeds = _seeds(args.seeds)
    strengths = [float(v) for v in args.photometric.split(",")]
    cases, used = [], []
    t0 = time.perf_counter()
    for i, size in enumerate(args.sizes.split(",")):
        w, h = (int(v) for v in size.lower().split("x"))
        for j, seed in enumerate(seeds):
            seed, strength = seed + i * len(seeds), strengths[j % len(strengths)]
            print(f"scene {w}x{h} seed {seed} photometric {strength} ...", file=sys.stderr,
                  flush=True)
            cases.append(collect((w, h), seed, strength))
            used.append([w, h, seed, strength])
    coef, scale, cov = fit(cases, args.coverage)
    names = ("b0", "curvature", "gap", "lr", "edge")
    print(f"{len(cases)} scenes, {sum(c['t'].size for c in cases)} coarse pixels, "
          f"{time.perf_counter() - t0:.0f} s")
    print("SIGMA_COEF = (" + ", ".join(f"{b:.4f}" for b in coef) + ")  # " + ", ".join(names))
    print(f"SIGMA_SCALE = {scale:.4f}  # coverage {100 * cov:.2f}% on the fitting scenes")
    write_json(args.json, {"scenes": used, "coef": dict(zip(names, coef.tolist())),
                           "scale": scale, "coverage": cov})
    return 0


if __name__ == "__main__":
    sys.exit(main())
