"""``hrstereo cloud-eval``: a predicted cloud against a reference scan, from files to a report.

    hrstereo cloud-eval PRED.ply REF.ply [--transform T.txt] [--radius 0.05] [--icp] --report OUT

``OUT/`` receives ``cloud_eval.json`` (every number), ``error_histogram.png``, ``error_cloud.ply``
(the predicted cloud in the reference frame coloured by error) and, with ``--icp``,
``transform_icp.txt`` (the refined transform, reusable as ``--transform``).
"""
from __future__ import annotations

import contextlib
import json
import logging
import platform
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import ConfigError
from ..io import atomic_write, read_points
from ..io.atomic import discard_written, ensure_writable_dir
from .cloud import (FIT_POINTS, MIN_NEIGHBOURS, ReferenceIndex, check_cloud, check_radius,
                    point_to_plane)
from .cloud_icp import apply, read_transform, refine_icp
from .cloud_report import (SATURATE_M, histogram, summarize, write_error_cloud,
                           write_histogram)

_log = logging.getLogger(__name__)

FILES = {"json": "cloud_eval.json", "histogram": "error_histogram.png",
         "cloud": "error_cloud.ply", "transform": "transform_icp.txt"}


def _load(path, role):
    t0 = time.perf_counter()
    pts = check_cloud(read_points(path), f"{role} cloud {path}")
    _log.info("read %d %s points from %s in %.1f s", len(pts), role, path,
              time.perf_counter() - t0)
    return pts


def run_cloud_eval(pred, ref, report, *, transform=None, radius=0.05, icp=False,
                   progress=None):
    """Evaluate ``pred`` against ``ref`` and write the report; returns the JSON record.

    Parameters
    ----------
    pred, ref : str or os.PathLike
        Point cloud files (:func:`hrstereo.io.read_points`: PLY, ``.npy``, ``.xyz``).
    report : str or os.PathLike
        Output folder (created).
    transform : str or os.PathLike, optional
        Text file with the rigid 4x4 taking ``pred`` into the reference frame.
    radius : float
        Neighbourhood radius in metres.
    icp : bool
        Refine the transform by point-to-plane ICP first, and report the correction.
    progress : callable, optional
        Wraps the iterable of batches (``tqdm``).

    Raises
    ------
    ConfigError
        An empty cloud, a non-finite point, a malformed file, a transform that is not rigid, or
        no predicted point with a reference plane within ``radius`` (nothing written then).
    """
    t_start = time.perf_counter()
    radius = check_radius(radius)
    t = read_transform(transform) if transform else np.eye(4)
    p = _load(pred, "predicted")
    index = ReferenceIndex(_load(ref, "reference"), name=f"reference cloud {ref}")
    out = Path(report)
    created = not out.exists()
    ensure_writable_dir(out)  # before minutes of matching, not after them
    try:
        return _evaluate(p, index, t, out, pred, ref, transform, radius, icp, progress, t_start)
    except BaseException:
        if created:  # a failed run leaves no empty report folder either
            with contextlib.suppress(OSError):
                out.rmdir()
        raise


def _evaluate(p, index, t, out, pred, ref, transform, radius, icp, progress, t_start):
    import scipy
    timings = {}
    record_icp = None
    if icp:
        t0 = time.perf_counter()
        r = refine_icp(p, index, t, radius)
        timings["icp"] = time.perf_counter() - t0
        t = r.transform
        record_icp = {"iterations": r.iterations, "converged": r.converged,
                      "rotation_deg": r.angle_deg, "translation_m": r.translation.tolist(),
                      "translation_norm_m": float(np.linalg.norm(r.translation)),
                      "correction": r.correction.tolist(), "rms_before_m": r.rms_before,
                      "rms_after_m": r.rms_after, "sample_matched": r.matched,
                      "constrained_dof": r.rank}
        _log.info("ICP: %d iterations, corrected by %.4f deg and %.2f mm; point-to-plane RMS "
                  "%.2f -> %.2f mm", r.iterations, r.angle_deg,
                  1000 * np.linalg.norm(r.translation), 1000 * r.rms_before, 1000 * r.rms_after)
    p = apply(t, p)
    t0 = time.perf_counter()
    errors = point_to_plane(p, index, radius, progress=progress, name=f"predicted cloud {pred}")
    timings["point_to_plane"] = time.perf_counter() - t0
    stats = summarize(errors)
    if not stats["matched"]:
        raise ConfigError(f"no point of {pred} has {MIN_NEIGHBOURS} points of {ref} within "
                          f"{radius} m: the clouds do not overlap; check --transform")
    hist = histogram(errors, radius)
    files = {k: FILES[k] for k in ("json", "histogram", "cloud")}
    if icp:
        files["transform"] = FILES["transform"]
    timings["total"] = time.perf_counter() - t_start
    record = {"software": {"hrstereo": __version__, "python": platform.python_version(),
                           "numpy": np.__version__, "scipy": scipy.__version__},
              "inputs": {"predicted": str(pred), "reference": str(ref),
                         "transform": str(transform) if transform else None,
                         "reference_points": len(index)},
              "params": {"radius_m": radius, "min_neighbours": MIN_NEIGHBOURS,
                         "fit_points": FIT_POINTS, "color_saturate_m": SATURATE_M, "icp": icp},
              "transform": t.tolist(), "icp": record_icp, "stats": stats, "histogram": hist,
              "timings_s": {k: round(v, 3) for k, v in timings.items()}, "files": files}
    def transform_file(path):
        with atomic_write(path, "w") as f:
            np.savetxt(f, t, fmt="%.12g")

    def json_file(path):
        with atomic_write(path, "w") as f:
            json.dump(record, f, indent=2)

    writes = [("histogram", lambda path: write_histogram(path, hist, stats, radius)),
              ("cloud", lambda path: write_error_cloud(path, p, errors))]
    writes += [("transform", transform_file)] if icp else []
    written = []
    for key, write in writes + [("json", json_file)]:  # the JSON last: it lists the others
        try:
            write(out / FILES[key])
        except OSError as e:  # a full disk: no part of the report is left, the file is named
            e.filename = e.filename or str(out / FILES[key])
            discard_written(written, e, "this report", out)
        written.append(out / FILES[key])
    return record


def add_arguments(p):
    """The ``cloud-eval`` options, on the sub-parser ``p``."""
    p.add_argument("pred", help="predicted cloud: .ply (binary or ASCII), .npy or .xyz")
    p.add_argument("ref", help="reference scan: .ply, .npy or .xyz")
    p.add_argument("--transform", help="text file with the rigid 4x4 taking PRED into REF's frame")
    p.add_argument("--radius", type=float, default=0.05,
                   help="neighbourhood radius for the plane fits, m (default 0.05)")
    p.add_argument("--icp", action="store_true",
                   help="refine the transform by point-to-plane ICP first; reports the correction")
    p.add_argument("--out", "--report", dest="report", required=True,
                   help="output folder (--report: the older name)")


def main(args):
    """Run ``cloud-eval`` from parsed arguments; logs the summary; returns the exit code 0."""
    import sys

    from tqdm import tqdm
    bar = lambda items: tqdm(items, desc="points", unit="batch", file=sys.stderr,  # noqa: E731
                             disable=args.quiet or None)
    rec = run_cloud_eval(args.pred, args.ref, args.report, transform=args.transform,
                         radius=args.radius, icp=args.icp, progress=bar)
    s = rec["stats"]
    _log.info("%d of %d points matched (%.1f%% unmatched): mean %.2f mm, median %.2f mm, RMS "
              "%.2f mm, 95%% %.2f mm, %.1f%% under 10 mm; wrote %s", s["matched"], s["points"],
              100 * s["share_unmatched"], 1000 * s["mean_m"], 1000 * s["median_m"],
              1000 * s["rms_m"], 1000 * s["p95_m"], 100 * s["share_under_0.01m"], args.report)
    return 0
