"""How the pipeline should treat the occlusion proposal: the alternatives measured side by side.

- ``widen``: sigma raised to 16 px inside the proposal (``occlusion_sigma=16``, the old default);
- ``confidence``: the guide's range unchanged, the occluded pixels left to the confidence stage
  (``occlusion_sigma=0``, the default);
- ``+fill``: then every invalid pixel inside the proposal filled from the background side, the
  lower disparity of the nearest valid pixels outside the proposal to its left and right on its
  row (Hirschmuller 2008, Sec. 3.5).

Each at the default ``min_confidence`` and with every matched pixel (``dense``), with the default
guide and with a guide made from the ground truth (smooth noise of 1 px, sigma 1): the second
shows what is left when the guide is right. OpenCV SGBM (the paper's parameters) on the same case
is the reference: ``wins`` counts the cases where a variant has both a lower invalid and a lower
avgErr ("all" pixels, predictions clipped to the case's range).

    python bench/occlusion.py ../shared/data/MiddEval3/trainingQ     # about 2 minutes
    python bench/occlusion.py ../shared/data/eth3d --num-disparities 96
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from hrstereo.eval.datasets import open_cases
from hrstereo.eval.methods import search_range, sgbm_disparity
from hrstereo.eval.metrics import disparity_metrics
from hrstereo.guidance import FixedGuide, make_guide
from hrstereo.pipeline import Pipeline
from _record import commit, machine, training_paused, write_json

VARIANTS = {"widen": 16.0, "confidence": 0.0}


class _Once:
    """A guide that answers with one stored prediction (the default guide runs once per case)."""

    path = sha256 = None
    name = "stored"

    def __init__(self, low):
        self.low = low

    def predict(self, left, right):
        return self.low


def background_fill(d, occlusion):
    """``d`` with each invalid pixel of ``occlusion`` set to the lower of the nearest valid
    disparities outside the proposal on its row, to the left and to the right."""
    h, w = d.shape
    src = np.isfinite(d) & ~occlusion
    cols = np.broadcast_to(np.arange(w), (h, w))
    left = np.maximum.accumulate(np.where(src, cols, -1), axis=1)
    right = np.minimum.accumulate(np.where(src, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    pad = np.concatenate([d, np.full((h, 1), np.nan, np.float32)], axis=1)  # index -1 / w: NaN
    dl = pad[rows, np.where(left >= 0, left, w)]
    dr = pad[rows, np.where(right < w, right, w)]
    fill = np.fmin(dl, dr)
    out = d.copy()
    todo = occlusion & ~np.isfinite(d)
    out[todo] = fill[todo]
    return out


def oracle_guide(gt, std=1.0, seed=0):
    rng = np.random.default_rng(seed)
    h, w = gt.shape
    noise = cv2.resize(rng.normal(0, std, (h // 8 + 1, w // 8 + 1)).astype(np.float32), (w, h))
    y = np.where(np.isfinite(gt), gt + noise, np.nan).astype(np.float32)
    return FixedGuide(y, np.where(np.isfinite(gt), std, np.nan).astype(np.float32))


def score(d, case, num):
    m = disparity_metrics(d, case.gt, case.mask, "all", max_disparity=num)
    return {k: m[k] for k in ("invalid", "avgErr", "bad2", "stdErr")}


def run_case(case, num_disparities):
    num = search_range(num_disparities)
    out = {"sgbm": score(sgbm_disparity(case.left, case.right, num), case, num_disparities)}
    default = make_guide("fused", num_disparities=num)
    guides = {"fused": _Once(default.predict(case.left, case.right)),
              "oracle": oracle_guide(case.gt)}
    for gname, guide in guides.items():
        for vname, occ_sigma in VARIANTS.items():
            r = Pipeline(guide=guide, num_disparities=num, occlusion_sigma=occ_sigma).process(
                case.left, case.right)
            tag = f"{gname}/{vname}"
            out[tag] = score(r.disparity, case, num_disparities)
            out[tag + " dense"] = score(r.disparity_dense, case, num_disparities)
            out[tag + "+fill"] = score(background_fill(r.disparity, r.occlusion), case,
                                       num_disparities)
            out[tag + " dense+fill"] = score(background_fill(r.disparity_dense, r.occlusion),
                                             case, num_disparities)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="MiddEval3-style folder, or synthetic[:N[:WxH]]")
    ap.add_argument("--num-disparities", type=int, help="cap on each case's range (ETH3D: 96)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "occlusion.json"))
    a = ap.parse_args(argv)
    per_case = {}
    with training_paused():
        for case in open_cases(a.data):
            nd = case.num_disparities if a.num_disparities is None else min(
                case.num_disparities, a.num_disparities)
            per_case[case.name] = run_case(case, nd)
            print(case.name, file=sys.stderr, flush=True)
    names = list(next(iter(per_case.values())))
    table = {}
    print(f"| variant ({a.data}, mean of {len(per_case)}) | invalid % | avgErr px | bad2 % | "
          "stdErr px | lower invalid and avgErr than SGBM |")
    print("|---|---:|---:|---:|---:|---:|")
    for n in names:
        rows = [c[n] for c in per_case.values()]
        wins = sum(c[n]["invalid"] < c["sgbm"]["invalid"] and c[n]["avgErr"] < c["sgbm"]["avgErr"]
                   for c in per_case.values())
        table[n] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"wins": wins}
        t = table[n]
        print(f"| {n} | {t['invalid']:.2f} | {t['avgErr']:.3f} | {t['bad2']:.2f} | "
              f"{t['stdErr']:.2f} | {'' if n == 'sgbm' else f'{wins}/{len(per_case)}'} |")
    write_json(a.out, {"data": a.data, "commit": commit(), "machine": machine(),
                       "mean": table, "cases": per_case})
    return 0


if __name__ == "__main__":
    sys.exit(main())
