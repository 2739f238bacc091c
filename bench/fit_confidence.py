"""Fit the confidence model (hrstereo.pipeline.confidence) on ETH3D and generated scenes.

The fitting pairs, never MiddEval3 (the evaluation):
- the 27 ETH3D two-view training pairs (``../shared/data/eth3d``), searched over 96 disparities
  (their ``calib.txt`` gives the image width; the ground truth stays below 61 px);
- generated scenes (:func:`hrstereo.synthetic.make_scene`), seeds 1000 onwards, apart from the
  tests' (2001-2003) and the evaluations' (0-99): at 640x480 alternately the inspection and the
  flying style, each with its own disparity range (a maximum of 60-200 px); and inspection scenes
  at the appliance's own scales, 1028x752 and 2056x1504 with the demo's disparity span (a tenth
  to a quarter of the width), because the features' typical values change with the resolution
  (texture per pixel, slopes, cost levels): fitted at 640x480 alone, a confidence of 0.45 on the
  4K demo scene kept pixels of which 0.41% were off by more than 2 px.

Every pair goes through the whole pipeline with the default guide and ``min_confidence`` 0. With
``--spoiled`` the ETH3D and 640x480 pairs go through it a second time with that guide spoiled
(:class:`Spoiled`): blobs over a tenth of the image moved by a few to a few tens of pixels while
sigma stays as confident as it was, since the fitting data hardly holds a guide that is sure and
wrong. It was tried and not kept (docs/confidence.md). Each
matched pixel with ground truth is a sample: the features of :func:`confidence.features`, labelled
``|d - gt| <= 1`` ("all" pixels, the evaluation's). Each pair gives the same number of samples,
so that large pairs do not outweigh small ones. A logistic regression (Newton's method, a small
L2 penalty) gives the weights.

The default threshold comes from a rule on the same pixels: keep a pixel when it is at least as
likely right as wrong. On a grid of 0.05, it is the lowest ``t`` whose fitting pixels with a
confidence in ``[t, t + 0.05)`` are observed within 1 px at least half the time.

Prints WEIGHTS to paste into runtime/hrstereo/pipeline/confidence.py, the reliability table and the
rule's grid; writes bench/results/confidence_fit.json.

    python bench/fit_confidence.py                  # about 8 minutes
    python bench/fit_confidence.py --scenes 4 --no-eth3d   # quick
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from hrstereo.eval.datasets import NONOCC, OCCLUDED, Case, open_cases
from hrstereo.eval.methods import search_range
from hrstereo.eval.metrics import evaluation_mask
from hrstereo.eval.sparsification import reliability
from hrstereo.guidance.base import LowResGuide
from hrstereo.pipeline import Pipeline
from hrstereo.pipeline import confidence as stage
from hrstereo.pipeline.confidence import FEATURES, features, logistic
from hrstereo.sgbmp import as_8bit
from hrstereo.synthetic import make_scene
from _record import write_json

ETH3D = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "eth3d"
ETH3D_NUM_DISPARITIES = 96
SAMPLES_PER_PAIR = 20000
L2 = 1e-2
GRID = np.round(np.arange(0.05, 0.951, 0.05), 2)


def generated(count, first_seed=1000, size=(640, 480)):
    """``count`` generated Cases, alternately inspection and flying, each with its own range."""
    w, h = size
    for i in range(count):
        seed = first_seed + i
        style = "flying" if i % 2 else "inspection"
        rng = np.random.default_rng(seed)
        top = float(rng.uniform(60, 200))
        s = make_scene(h, w, seed=seed, style=style, min_disparity=float(rng.uniform(2, top / 4)),
                       max_disparity=top)
        mask = np.where(s.occlusion, OCCLUDED, NONOCC).astype(np.uint8)
        yield Case(f"gen{seed}_{style}", s.left, s.right, s.disparity_visible, mask,
                   int(math.ceil(top)) + 1)


def large(sizes=((1028, 752, 4), (2056, 1504, 2)), first_seed=1100):
    """Inspection scenes at the appliance's scales, the demo's disparity span."""
    seed = first_seed
    for w, h, count in sizes:
        for _ in range(count):
            s = make_scene(h, w, seed=seed)
            mask = np.where(s.occlusion, OCCLUDED, NONOCC).astype(np.uint8)
            yield Case(f"gen{seed}_{w}x{h}", s.left, s.right, s.disparity_visible, mask,
                       int(math.ceil(s.params["max_disparity"])) + 1)
            seed += 1


class Spoiled:
    """A guide that is confidently wrong in places: the default guide's y moved in blobs that
    cover ``fraction`` of the image by 2-24 px at its own resolution, its sigma unchanged."""

    def __init__(self, guide, seed, fraction=0.1):
        self.guide, self.seed, self.fraction = guide, seed, fraction

    def __getattr__(self, name):
        return getattr(self.guide, name)

    def predict(self, left, right):
        low = self.guide.predict(left, right)
        rng = np.random.default_rng(self.seed)
        h, w = low.y.shape
        blobs = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), max(2, w / 80))
        inside = blobs > np.quantile(blobs, 1 - self.fraction)
        n, labels = cv2.connectedComponents(inside.astype(np.uint8))
        offset = (rng.uniform(2, 24, n) * rng.choice([-1, 1], n)).astype(np.float32)
        offset[0] = 0
        y = np.clip(low.y + offset[labels], 0, low.max_disparity / low.scale).astype(np.float32)
        return LowResGuide(y, low.sigma, low.scale, low.max_disparity)


def collect(case, num_disparities, spoil=None):
    """Features and |err| of one pair's matched pixels with ground truth, and its pixel count;
    ``spoil``: a seed for :class:`Spoiled`, None for the default guide as it is."""
    num = search_range(num_disparities)
    pipeline = Pipeline(num_disparities=num, min_confidence=0)
    if spoil is not None:
        pipeline.guide = Spoiled(pipeline.guide, spoil)
    r = pipeline.process(case.left, case.right, keep_evidence=True)
    d = r.disparity_dense
    X, keep = features(as_8bit(case.left, case.right)[0], d, r.evidence, r.y, r.sigma,
                       r.occlusion)
    ev = evaluation_mask(case.gt, case.mask, "all")
    err = np.abs(np.clip(d, 0, num_disparities) - case.gt)[keep]
    inside = ev[keep]
    return X[inside], err[inside], int(ev.sum())


def fit_logistic(X, y, w, l2=L2, iters=50):
    """Weights (features, then intercept) of a weighted, L2-penalised logistic regression."""
    A = np.hstack([X, np.ones((len(X), 1), X.dtype)]).astype(np.float64)
    b = np.zeros(A.shape[1])
    penalty = l2 * np.r_[np.ones(A.shape[1] - 1), 0.0]
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-np.clip(A @ b, -30, 30)))
        grad = A.T @ (w * (y - p)) - penalty * b
        hess = (A * (w * p * (1 - p) + 1e-9)[:, None]).T @ A + np.diag(penalty)
        step = np.linalg.solve(hess, grad)
        b += step
        if np.abs(step).max() < 1e-7:
            break
    return b.astype(np.float32)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=24, help="generated scenes (default 24)")
    ap.add_argument("--no-eth3d", action="store_true", help="generated scenes only")
    ap.add_argument("--no-large", action="store_true",
                    help="leave out the 1028x752 and 2056x1504 scenes")
    ap.add_argument("--spoiled", action="store_true",
                    help="add a second pass of the ETH3D and 640x480 pairs with a spoiled guide")
    ap.add_argument("--eth3d", default=str(ETH3D))
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    # the pipeline computes a confidence on the way; the weights in force do not enter the fit,
    # and zeros of the current feature count let a changed feature set be fitted
    stage.WEIGHTS = np.zeros(len(FEATURES) + 1, np.float32)
    pairs = []
    if not a.no_eth3d:
        if not Path(a.eth3d).is_dir():
            sys.exit(f"no ETH3D at {a.eth3d} (give --eth3d PATH or --no-eth3d)")
        pairs += [(c, min(c.num_disparities, ETH3D_NUM_DISPARITIES), None)
                  for c in open_cases(a.eth3d)]
    pairs += [(c, c.num_disparities, None) for c in generated(a.scenes)]
    if a.spoiled:
        pairs += [(c, num, i) for i, (c, num, _) in enumerate(list(pairs))]
    if not a.no_large:
        pairs += [(c, c.num_disparities, None) for c in large()]
    data, rng = [], np.random.default_rng(0)
    for case, num, spoil in pairs:
        X, err, n = collect(case, num, spoil)
        name = case.name if spoil is None else f"{case.name}+spoiled"
        data.append((name, X, err, n))
        print(f"{name:32s} {len(err):7d} matched, {100 * np.mean(err <= 1):5.1f}% within 1 px",
              file=sys.stderr, flush=True)
    Xs, ys, ws = [], [], []
    for _, X, err, _ in data:
        k = min(SAMPLES_PER_PAIR, len(err))
        idx = rng.choice(len(err), k, replace=False)
        Xs.append(X[idx]); ys.append(err[idx] <= 1); ws.append(np.full(k, 1.0 / k))
    w = np.concatenate(ws)
    weights = fit_logistic(np.vstack(Xs), np.concatenate(ys).astype(np.float64),
                           w * len(w) / w.sum())
    p = np.concatenate([logistic(X, weights) for _, X, _, _ in data])
    ok = np.concatenate([err <= 1 for _, _, err, _ in data])
    rel = reliability(p, ok)
    grid = []
    for t in GRID:
        inside = (p >= t) & (p < t + 0.05)
        grid.append((float(t), float(ok[inside].mean()) if inside.any() else float("nan")))
    best = next((t for t, obs in grid if obs >= 0.5), 0.5)
    print("WEIGHTS = np.array([" + ", ".join(f"{v:.4f}" for v in weights) + "], np.float32)")
    print("#", ", ".join(FEATURES), ", intercept")
    print("reliability on the fitting pixels (bin, share, predicted, observed):")
    for b in rel:
        print(f"  {b['lo']:.1f}-{b['hi']:.1f} {100 * b['share']:5.1f}% {b['predicted']:.3f} "
              f"{b['observed']:.3f}")
    print("observed P(|err| <= 1) of the pixels in [t, t + 0.05):",
          " ".join(f"{t:.2f}:{v:.3f}" for t, v in grid))
    print(f"rule (lowest t observed right at least half the time): min_confidence = {best:.2f}")
    write_json(Path(__file__).parent / "results" / "confidence_fit.json", {
        "weights": [float(v) for v in weights], "features": list(FEATURES),
        "pairs": [n for n, *_ in data], "reliability": rel, "threshold_grid": grid,
        "min_confidence": best, "seconds": round(time.perf_counter() - t0, 1)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
