"""``hrstereo eval``: argument parsing and the run; the work is in the modules beside this one.

    hrstereo eval DATA --methods sgbm,sgbmur,psmnu,sgbmp --report OUT [--realworld DIR]
"""
from __future__ import annotations

import logging
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError

_log = logging.getLogger(__name__)

DEFAULT_METHODS = "sgbm,sgbmur,psmnu,sgbmp"


def add_arguments(p):
    """The ``eval`` subcommand's arguments, on the parser ``p``."""
    p.add_argument("data", nargs="?",
                   help="MiddEval3 folder (scene folders with disp0GT.pfm), KITTI 2015 folder "
                        "(image_2/, image_3/, disp_occ_0/) or synthetic[:COUNT[:WxH]]")
    p.add_argument("--methods", default=DEFAULT_METHODS,
                   help=f"comma-separated (default {DEFAULT_METHODS}); --list-methods lists them")
    p.add_argument("--list-methods", action="store_true", help="list the methods and exit")
    p.add_argument("--out", "--report", dest="report", help="report folder (created; --report: "
                   "the older name)")
    p.add_argument("--cases", help="comma-separated case names (default: all)")
    p.add_argument("--realworld", action="append", default=[], metavar="DIR",
                   help="a folder with a field pair and its calibration (no ground truth): SGBM "
                        "and SGBMP side by side with their valid %% (repeatable)")
    p.add_argument("--model", help="PSMNU ONNX model (default: the built-in one)")
    p.add_argument("--threads", type=int,
                   help="threads of onnxruntime and of the matcher (default: every core)")
    p.add_argument("--tile-width", type=int, default=256,
                   help="figure tile width, px (default 256)")
    p.add_argument("--sdk-layout", action="store_true",
                   help="also write each method's disparity as the MiddEval3 SDK reads it: "
                   "OUT/sdk/<case>/disp0<METHOD>.pfm and time<METHOD>.txt (METHOD without "
                   "its dashes), so the official tools can score them")
    p.add_argument("--no-warmup", action="store_true",
                   help="time the first call too (default: one untimed call per method first)")


def _select(source, cases):
    if not cases:
        return source
    wanted = [c.strip() for c in cases.split(",") if c.strip()]
    missing = [c for c in wanted if c not in source.names]
    if missing:
        raise ConfigError(f"no case {', '.join(missing)} in {source.path}; cases: "
                          f"{', '.join(source.names)}")
    return replace(source, names=tuple(wanted))


def _model_info(model):
    from ..guidance import DEFAULT_MODEL
    from ..guidance.onnx_guide import file_sha256
    path = Path(model) if model else DEFAULT_MODEL
    return {"path": str(path), "sha256": file_sha256(path) if path.is_file() else None}


def bad_chart(rows):
    """The report's bad-T chart from its rows: each method's mean bad % at every threshold."""
    from .figures import plot_bad_against_threshold
    from .metrics import BAD_THRESHOLDS, bad_key
    methods = list(dict.fromkeys(r["method"] for r in rows))
    means = {m: [float(np.mean([r[bad_key(t)] for r in rows
                                if r["method"] == m and r["mask"] == "all"]))
                 for t in BAD_THRESHOLDS] for m in methods}
    return plot_bad_against_threshold(means, list(BAD_THRESHOLDS))


def sdk_name(method):
    """A method's name as the MiddEval3 SDK takes an algorithm's: letters and digits only."""
    return "".join(c for c in method if c.isalnum())


def write_sdk_layout(folder, predictions, case_rows):
    """``disp0<NAME>.pfm`` (inf = invalid, as the SDK reads it) and ``time<NAME>.txt`` (s) of
    each method into the case's ``folder``."""
    from ..io import atomic_write, write_pfm
    folder.mkdir(parents=True, exist_ok=True)
    seconds = {r["method"]: r["time"] for r in case_rows if r["mask"] == "all"}
    for method, pred in predictions.items():
        name = sdk_name(method)
        write_pfm(folder / f"disp0{name}.pfm", pred.disparity)
        with atomic_write(folder / f"time{name}.txt", "w") as f:
            f.write(f"{seconds[method]:.6f}\n")


def main(args):
    """Run ``hrstereo eval``; returns the exit status."""
    from . import methods as registry
    if args.list_methods:
        for name, m in registry.METHODS.items():
            print(f"{name:16s} {m.description}")
        return 0
    if not args.report:
        raise ValueError("--report OUT is required")
    if args.data is None and not args.realworld:
        raise ValueError("give DATA, --realworld DIR, or both")
    from tqdm import tqdm

    from .datasets import open_cases
    from .figures import ERROR_BINS, GridFigure, plot_error_histogram, write_rgb_png
    from .report import FILES, write_report
    from .confidence_report import ConfidenceSummary
    from .runner import evaluate

    out = Path(args.report)
    options = {"model": args.model, "threads": args.threads}
    rows, built, grid, curves, failures = [], {}, None, {}, []
    if args.data is not None:
        source = _select(open_cases(args.data), args.cases)
        built = registry.build(args.methods, **options)
        grid = GridFigure(list(built), args.tile_width)
        (out / "figures").mkdir(parents=True, exist_ok=True)

        confidence = ConfidenceSummary()
        histograms = {}  # method -> |err| counts per ERROR_BINS bin, over every case

        def draw(case, predictions, case_rows):
            notes = {r["method"]: f"{r['method']} b1 {r['bad1']:.1f} inv {r['invalid']:.1f}"
                     for r in case_rows if r["mask"] == "all"}
            disparities = {n: p.disparity for n, p in predictions.items()}
            write_rgb_png(out / "figures" / f"{case.name}.png",
                      grid.row(case.name, case.left, case.gt, disparities, notes))
            confidence.add(case, predictions, case_rows)
            for n, p in predictions.items():
                ok = np.isfinite(case.gt) & np.isfinite(p.disparity)
                err = np.abs(np.clip(p.disparity[ok], 0, case.num_disparities) - case.gt[ok])
                counts = np.histogram(err, ERROR_BINS)[0]
                histograms[n] = histograms.get(n, 0) + counts
            if args.sdk_layout:
                write_sdk_layout(out / "sdk" / case.name, predictions, case_rows)

        _log.info("%s: %d %s cases, methods %s", args.data, len(source), source.kind,
                  ", ".join(built))
        bar = lambda cases: tqdm(cases, desc="cases", unit="case", total=len(source),  # noqa: E731
                                 file=sys.stderr, disable=args.quiet or None)
        def failed(name, message):
            _log.error("%s", message)
            failures.append({"case": name, "error": message})

        rows = evaluate(source, built, progress=bar, warmup=not args.no_warmup, on_case=draw,
                        on_error=failed)
        if rows:
            write_rgb_png(out / FILES["grid"], grid.image())
            write_rgb_png(out / FILES["bad_chart"], bad_chart(rows))
            write_rgb_png(out / FILES["error_histogram"], plot_error_histogram(histograms))
        curves = confidence.write(out)
    realworld = []
    if args.realworld:
        from .methods import make_pipeline
        from .realworld import run_realworld
        pipe = make_pipeline(args.model, args.threads)
        for folder in args.realworld:
            realworld.append(run_realworld(folder, out / "realworld", pipe,
                                           warmup=not args.no_warmup))
    meta = {"data": args.data, "model": _model_info(args.model), "methods_run": list(built),
            "cases": list(dict.fromkeys(r["scene"] for r in rows)), "failed": failures,
            **curves}
    write_report(out, rows, methods={n: m for n, (m, _) in built.items()}, meta=meta,
                 grid_written=grid is not None and bool(rows), realworld=realworld)
    _log.info("report in %s (open %s)", out, out / FILES["html"])
    if failures:
        _log.error("%d of %d cases failed and are not in the report: %s", len(failures),
                   len(failures) + len(meta["cases"]), ", ".join(f["case"] for f in failures))
        return 1
    return 0
