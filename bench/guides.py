"""Compare the guides (psmnu, coarse, fused) through the whole pipeline on cases with ground truth.

For each case and guide, in the same run:

- the guide alone, up-sampled to full resolution (:func:`hrstereo.guidance.full_resolution`):
  its avgErr, the coverage of ``|err| <= 3 sigma`` (over all evaluated pixels, and over the
  non-occluded ones) and the Spearman rank correlation of sigma
  against ``|err|``, and its time;
- the whole pipeline with that guide (the case's disparity range for every guide): Middlebury
  avgErr, invalid %, bad2 % (of evaluated pixels, as the SDK counts) and its time.

Pixels evaluated: ground truth known (``all``; MiddEval3's occluded pixels included, as the SDK's
"all"). Figures are means over the cases. Prints a table per data set and writes
``bench/results/guides.json``.

    python bench/guides.py                                     # trainingQ + 8 generated scenes
    python bench/guides.py --data synthetic:2:512x384          # quick
    python bench/guides.py --guides fused --reuse bench/results/guides.json
                                  # re-measure fused only; psmnu and coarse rows from an earlier run

Errors are deterministic (times are not), so rows reused from an earlier run of the same data,
code and model are what a new run would give; the JSON says which guides were reused.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from hrstereo.eval.datasets import open_cases
from hrstereo.eval.metrics import disparity_metrics, evaluation_mask
from hrstereo.guidance import CoarseGuide, FusedGuide, full_resolution, make_guide
from hrstereo.pipeline import Pipeline

from _record import commit, machine, write_json

GUIDE_NAMES = ("psmnu", "coarse", "fused")
_DEFAULT_DATA = ("../shared/data/MiddEval3/trainingQ", "synthetic:8:1028x752")


def spearman(a, b):
    """Spearman's rank correlation (average ranks for ties)."""
    from scipy.stats import spearmanr  # test extra; only the benchmark needs it
    return float(spearmanr(a, b)[0]) if a.size > 2 else float("nan")


def guide_for(name, psmnu, num):
    if name == "psmnu":
        return psmnu
    coarse = CoarseGuide(int(num))
    return coarse if name == "coarse" else FusedGuide(psmnu, coarse)


def evaluate_case(case, name, psmnu):
    guide = guide_for(name, psmnu, case.num_disparities)
    ev = evaluation_mask(case.gt, case.mask, "all")
    t0 = time.perf_counter()
    low = guide.predict(case.left, case.right)
    t_guide = time.perf_counter() - t0
    y, sigma = full_resolution(low, case.gt.shape)
    ok = ev & np.isfinite(y) & np.isfinite(sigma)
    err = np.abs(y - case.gt)[ok]
    hit = np.abs(y - case.gt) <= 3 * sigma
    nonocc = evaluation_mask(case.gt, case.mask, "nonocc") & ok
    row = {"guide_s": t_guide, "guide_avgErr": float(err.mean()),
           "coverage": float(100 * hit[ok].mean()),
           "coverage_nonocc": float(100 * hit[nonocc].mean()),
           "spearman": spearman(sigma[ok][::3], err[::3])}
    pipe = Pipeline(guide=guide, num_disparities=int(-(-case.num_disparities // 16) * 16))
    t0 = time.perf_counter()
    r = pipe.process(case.left, case.right)
    row["pipeline_s"] = time.perf_counter() - t0
    m = disparity_metrics(r.disparity, case.gt, case.mask, "all",
                          max_disparity=case.num_disparities)
    row.update(avgErr=m["avgErr"], invalid=m["invalid"], bad2=m["bad2"], totbad2=m["totbad2"],
               mean_band=r.meta["mean_band"])
    return row


def reused_rows(path, data, case_names, skip):
    """Per-case rows of the guides not in ``skip`` from an earlier output of this benchmark, for
    the same data and cases."""
    for res in json.loads(Path(path).read_text())["results"]:
        if res["data"] == str(data):
            rows = {n: r for n, r in res["per_case"].items() if n not in skip}
            for n, r in rows.items():
                if [c["case"] for c in r] != list(case_names):
                    raise SystemExit(f"{path}: guide {n} on {data} has other cases than this run")
            return rows
    raise SystemExit(f"{path} has no results for {data}")


def run(data, names, model, reuse=None):
    src = open_cases(data)
    psmnu = make_guide("psmnu", model=model) if {"psmnu", "fused"} & set(names) else None
    per = {n: [] for n in names}
    for cname in src.names:
        case = src.load(cname)
        for n in names:
            row = evaluate_case(case, n, psmnu)
            row["case"] = cname
            per[n].append(row)
        print(f"  {cname}: " + ", ".join(f"{n} {per[n][-1]['avgErr']:.2f}" for n in names),
              file=sys.stderr, flush=True)
    if reuse:
        old = reused_rows(reuse, data, src.names, names)
        per = {n: per.get(n) or old[n] for n in GUIDE_NAMES if n in per or n in old}
    keys = ("avgErr", "invalid", "bad2", "totbad2", "pipeline_s", "guide_avgErr", "coverage",
            "coverage_nonocc", "spearman", "guide_s", "mean_band")
    mean = {n: {k: float(np.nanmean([r[k] for r in rows])) for k in keys}
            for n, rows in per.items()}
    return {"data": str(data), "cases": len(src.names), "mean": mean, "per_case": per}


def print_table(res):
    print(f"\n{res['data']} ({res['cases']} cases; means over cases)")
    head = (f"{'guide':<8}{'avgErr':>8}{'invalid %':>10}{'bad2 %':>8}{'time s':>8}"
            f"{'guide avgErr':>13}{'cover 3s %':>11}{'nonocc %':>9}{'Spearman':>9}{'guide s':>8}"
            f"{'band':>6}")
    print(head + "\n" + "-" * len(head))
    for n, m in res["mean"].items():
        print(f"{n:<8}{m['avgErr']:>8.3f}{m['invalid']:>10.2f}{m['bad2']:>8.2f}{m['pipeline_s']:>8.2f}"
              f"{m['guide_avgErr']:>13.3f}{m['coverage']:>11.2f}{m['coverage_nonocc']:>9.2f}"
              f"{m['spearman']:>9.3f}"
              f"{m['guide_s']:>8.2f}{m['mean_band']:>6.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", action="append", help="MiddEval3/KITTI folder or synthetic:N:WxH "
                    "(repeatable; default trainingQ and 8 generated 1028x752 scenes)")
    ap.add_argument("--guides", default=",".join(GUIDE_NAMES))
    ap.add_argument("--model", help="PSMNU ONNX model (default: the built-in one)")
    ap.add_argument("--reuse", metavar="JSON", help="take the rows of the guides not in --guides "
                    "from this earlier output (same data, code and model)")
    ap.add_argument("--json", default="bench/results/guides.json")
    args = ap.parse_args(argv)
    names = [n for n in args.guides.split(",") if n]
    out = {"guides": names, "reused_from": args.reuse, "commit": commit(), "machine": machine(),
           "results": []}
    for data in args.data or _DEFAULT_DATA:
        res = run(data, names, args.model, args.reuse)
        print_table(res)
        out["results"].append(res)
    write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
