"""Digests of SGBMP's results on the bench's cases, to show that a speed change left them alone.

For the full-range 1028x752 case and the guided 4K case of ``bench/sgbmp.py``, in RGB and in
grey, it hashes the disparity and the aggregated cost's evidence (``SGBMP.compute_evidence``:
the winner, its cost, the runner-up, the curvature and the left-right disagreement), which
change with any entry of the block cost or of the aggregated cost that reaches a winner.
The ``pipeline`` case is the whole pipeline on the demo's 4112x3008 pair of
``bench/pipeline.py`` (the default guide), twice in one process, so that the second pair writes
into what the first kept: its guide, occlusion proposal, dense and thresholded disparity,
confidence, and the band budget and disparity floor it chose (its ``disparity`` digest covers
the three outputs, its ``evidence`` the rest).

    python bench/sgbmp_digest.py --save bench/results/sgbmp_digest.json    # record
    python bench/sgbmp_digest.py --compare bench/results/sgbmp_digest.json # exit 1 if any differs

Run it with ``PYTHONPATH`` pointing at another build's ``runtime/`` to digest that build, and
with ``--threads`` to show that the results do not depend on how many threads the kernels use.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from _record import build, commit, machine, write_json
from sgbmp import PAPER, make_case

CASES = ("hh", "hh-grey", "4k", "4k-grey", "pipeline")


def _sha(arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def pipeline_digest(cache):
    from pipeline import make_case as make_demo
    from hrstereo.pipeline import Pipeline
    data = np.load(make_demo((4112, 3008), 11, cache))
    pipe = Pipeline(num_disparities=1024)
    # twice: the second pair writes into what the first kept and handed back
    runs = [pipe.process(data["left"], data["right"]) for _ in range(2)]
    meta = [json.dumps({k: r.meta[k] for k in ("mean_band", "max_band", "disparity_floor")})
            for r in runs]
    return {"disparity": _sha(a for r in runs for a in (r.disparity_dense, r.disparity,
                                                         r.confidence)),
            "evidence": _sha([a for r in runs for a in (r.y, r.sigma, r.occlusion)]
                             + [m.encode() for m in meta])}


def digest(case, cache):
    from hrstereo.sgbmp import SGBMP
    if case == "pipeline":
        return pipeline_digest(cache)
    name = case.split("-")[0]
    data = np.load(make_case(name, cache))
    left, right = data["left"], data["right"]
    if case.endswith("-grey"):
        left, right = (cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) for a in (left, right))
    if name == "hh":
        m, kw = SGBMP(num_disparities=256, cost_scale=1, **PAPER), {}
    else:
        m, kw = SGBMP(num_disparities=1024, **PAPER), dict(y=data["y"], sigma=data["sigma"])
    disp, ev = m.compute_evidence(left, right, **kw)
    return {"disparity": hashlib.sha256(disp.tobytes()).hexdigest(),
            "evidence": _sha(ev[k] for k in ("best", "best_cost", "second_cost", "curvature",
                                             "lr_diff"))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--save", help="write the digests to this JSON file")
    ap.add_argument("--compare", help="compare with the digests in this JSON file")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "hrstereo-bench"))
    ap.add_argument("--threads", type=int, help="threads for the kernels (default: all cores)")
    args = ap.parse_args(argv)
    if args.threads:
        from hrstereo.sgbmp import set_num_threads
        set_num_threads(args.threads)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    got = {}
    for case in CASES:
        got[case] = digest(case, cache)
        print(f"{case:<8} disparity {got[case]['disparity'][:16]}  evidence {got[case]['evidence'][:16]}",
              flush=True)
    status = 0
    if args.compare:  # before --save, which may name the same file
        want = json.loads(Path(args.compare).read_text())["digests"]
        differ = [c for c in CASES if got[c] != want.get(c)]
        print("identical to " + args.compare if not differ else f"differ from {args.compare}: {differ}")
        status = 1 if differ else 0
    if args.save:  # the build digested, which PYTHONPATH may point elsewhere than here
        write_json(args.save, {"commit": commit(), "hrstereo": build(), "machine": machine(),
                               "digests": got})
    return status


if __name__ == "__main__":
    sys.exit(main())
