"""The ``hrstereo`` command: argument parsing only; the work lives in the modules it calls.

    hrstereo demo  [--out DIR]                          the pipeline on a generated 4K scene
    hrstereo run   LEFT RIGHT --calib F --out DIR       the pipeline on one pair
    hrstereo batch INPUT --out DIR                      the pipeline on many pairs, resumable
    hrstereo match LEFT RIGHT -o OUT.pfm                SGBMP alone on a rectified pair
    hrstereo eval  DATA --methods M,... --report OUT    methods vs ground truth: tables, figures
    hrstereo cloud-eval PRED REF --report OUT           point cloud vs a reference scan (Fig. 7)
    hrstereo serve --config FILE                        the onboard service (systemd)
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__
from .io import read_image, read_pfm, write_disparity_preview, write_pfm
from .io.atomic import ensure_writable_dir
from .errors import HRStereoError
from .log import setup_logging

_log = logging.getLogger("hrstereo.cli")

#: SGBMP parameters the command line exposes, with OpenCV's names in snake case.
_MATCHER_OPTIONS = {
    "min_disparity": int, "num_disparities": int, "block_size": int, "P1": int, "P2": int,
    "disp12_max_diff": int, "pre_filter_cap": int, "uniqueness_ratio": int,
    "speckle_window_size": int, "speckle_range": int, "paths": int, "lambda_b": float,
    "lambda_s": float, "lambda_d": float, "cost_scale": float, "max_band": int,
}


def _add_matcher_options(p):
    import dataclasses

    from .sgbmp import SGBMP
    fields = {f.name: f.default for f in dataclasses.fields(SGBMP)}
    g = p.add_argument_group("matcher (SGBMP; names as OpenCV StereoSGBM)")
    for name, kind in _MATCHER_OPTIONS.items():
        default = fields.get(name)
        shown = f"{default}; run, batch, demo: the calibration's ndisp or the guide's range" \
            if name == "num_disparities" else default
        g.add_argument("--" + name.replace("_", "-"), dest=name, type=kind, default=None,
                       help=f"(default {shown})")
    g.add_argument("--no-prior", action="store_true", help="restrict the range only; no prior weight")


def _matcher_kw(args):
    """The matcher options given on the command line, as SGBMP keywords."""
    kw = {k: getattr(args, k) for k in _MATCHER_OPTIONS if getattr(args, k) is not None}
    if args.no_prior:
        kw["prior"] = False
    return kw


def _matcher(args, **defaults):
    from .sgbmp import SGBMP
    return SGBMP(**{**defaults, **_matcher_kw(args)})


def _parse_size(text):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}") from None
    return w, h


def _param(text):
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--param must be KEY=VALUE, got {text!r}")
    try:
        value = json.loads(value)
    except json.JSONDecodeError:
        pass  # a bare word stays a string: --param upsample_interpolation=cubic
    return key, value


def _add_pipeline_options(p, guide=True):
    from .guidance import DEFAULT_GUIDE, GUIDES
    g = p.add_argument_group("pipeline")
    if guide:
        g.add_argument("--guide", choices=GUIDES, default=None,
                       help=f"guidance source (default: psmnu with --model, else {DEFAULT_GUIDE}, or "
                       "coarse where the built-in model is missing)")
    g.add_argument("--model", help="PSMNU ONNX model for the psmnu and fused guides (default: "
                   "the built-in one)")
    g.add_argument("--threads", type=int, help="threads of the model (onnxruntime) and of the "
                   "matcher (OpenMP) (default: every core this process may use)")
    g.add_argument("--param", type=_param, action="append", default=[], metavar="KEY=VALUE",
                   help="any stage parameter, e.g. occlusion_sigma=12 (repeatable)")
    from .pipeline.confidence import DEFAULT_MIN_CONFIDENCE
    g.add_argument("--min-confidence", type=float, default=None, metavar="P",
                   help="pixels whose confidence P(|err| <= 1 px) is below P are invalid "
                   f"(default {DEFAULT_MIN_CONFIDENCE:g}; 0 keeps every matched pixel)")
    g.add_argument("--ply", action="store_true", help="also write a coloured point cloud")
    from .pipeline.outputs import FILES, FLOAT_FORMATS
    g.add_argument("--outputs", type=lambda t: tuple(x for x in t.split(",") if x), default=None,
                   metavar="LIST", help=f"the files to write, comma-separated, of {', '.join(FILES)} "
                   "(default: every one but rectified_left; result.json always; cloud means "
                   "--ply)")
    g.add_argument("--float-format", choices=FLOAT_FORMATS, default=None,
                   help="float maps as Middlebury PFM (default) or LZW float32 TIFF (lossless, "
                   "NaN = invalid, about a tenth of the bytes)")
    _add_matcher_options(p)


def _pipeline_params(args):
    params = _matcher_kw(args)
    if args.threads is not None:
        params["threads"] = args.threads
    if args.min_confidence is not None:
        params["min_confidence"] = args.min_confidence
    params.update(dict(args.param))
    return params


def _recipe(args):
    """The options as :class:`~hrstereo.pipeline.Pipeline` keywords."""
    return dict(model=args.model, guide=args.guide, **_pipeline_params(args))


def _pipeline(args):
    from .pipeline import Pipeline
    return Pipeline(**_recipe(args))


@contextlib.contextmanager
def _threads(args):
    """``--threads`` sets the matcher's OpenMP threads as well as onnxruntime's (on a Jetson
    that shares its cores with flight software, OMP_NUM_THREADS is no interface), for the
    command; the setting before it comes back afterwards (``main`` may be called in-process)."""
    from .sgbmp import get_num_threads, set_num_threads
    before = get_num_threads()
    try:
        if getattr(args, "threads", None) is not None:
            set_num_threads(args.threads)
        yield
    finally:
        set_num_threads(before)


def cmd_demo(args):
    from .demo import run_demo
    s = run_demo(args.out, size=args.size, seed=args.seed, model=args.model, guide=args.guide,
                 ply=not args.no_ply, outputs=_output_spec(args), **_pipeline_params(args))
    for stage, sec in s["timings_s"].items():
        _log.info("  %-14s %8.3f s", stage, sec)
    dense = s["dense_errors"]
    _log.info("%dx%d with a %s guide: %.1f s; at min_confidence %g: %.2f%% valid, bad2 %.2f%%, "
              "avgErr %.3f px (every match: %.2f%% valid, bad2 %.2f%%, avgErr %.3f px); wrote %s",
              *s["size"], s["guide"], s["seconds"], s["min_confidence"], s["valid_gt_pct"],
              s["bad2_pct"] or 0, s["avg_err_px"] or 0, dense["valid_gt_pct"],
              dense["bad2_pct"] or 0, dense["avg_err_px"] or 0, args.out)
    return 0


def cmd_run(args):
    from .pipeline.files import PairSpec, process_pair
    if args.ply and not args.calib:  # before the computation, not a warning after it
        raise ValueError("--ply needs --calib: a point cloud needs the rig's calibration")
    spec = PairSpec(Path(args.left).stem, Path(args.left), Path(args.right),
                    Path(args.calib) if args.calib else None)
    side = process_pair(_pipeline(args), spec, args.out, ply=args.ply,
                        outputs=_output_spec(args))
    _log.info("%dx%d in %.2f s, %.1f%% valid; wrote %s", *side["size"], side["timings_s"]["total"],
              side["valid_pct"], args.out)
    return 0


def _output_spec(args, outputs=None, float_format="pfm"):
    """The options' OutputSpec; ``outputs`` and ``float_format``: what applies without them."""
    from .pipeline.outputs import OutputSpec
    return OutputSpec(args.outputs if args.outputs is not None else outputs,
                      args.float_format or float_format)


def _batch_setup(args):
    """(pipeline keywords, calibration, fallback calibration, ply, outputs) of a batch: the
    options; with ``--config``, the service's ``[pipeline]`` (guide, model, parameters, ply,
    outputs and float format; its calibration for pairs without their own) with the options on
    top, so the ground reproduces what ran on board."""
    if args.config is None:
        return _recipe(args), args.calib, None, args.ply, _output_spec(args)
    from .service.config import load_config
    cfg = load_config(args.config).pipeline
    recipe = dict(model=args.model or cfg.model, guide=args.guide or cfg.guide,
                  **{**cfg.params, **_pipeline_params(args)})
    # each raw pair keeps the calibration saved beside it at capture, as the service used it;
    # the config's only serves pairs without one, and --calib overrides both
    return (recipe, args.calib, cfg.calibration, args.ply or cfg.ply,
            _output_spec(args, cfg.outputs, cfg.float_format))


def cmd_batch(args):
    from functools import partial

    from tqdm import tqdm

    from .pipeline.files import find_pairs, run_batch
    recipe, calib, fallback, ply, outputs = _batch_setup(args)
    pairs = find_pairs(args.input, calib, fallback)
    bar = partial(tqdm, desc="pairs", unit="pair", file=sys.stderr, disable=args.quiet or None)
    common = dict(ply=ply, resume=not args.force, progress=lambda n: bar(total=n),
                  outputs=outputs)
    if args.workers is None and args.scheduler is None:  # in this process: no Dask imported
        from .pipeline import Pipeline
        summary = run_batch(Pipeline(**recipe), pairs, args.out, **common)
    else:
        from .cluster import run_batch_on_cluster
        summary = run_batch_on_cluster(recipe, pairs, args.out, workers=args.workers,
                                       scheduler=args.scheduler, **common)
    (_log.error if summary.failed or summary.not_run else _log.info)("%s", summary.line())
    return 1 if summary.failed or summary.not_run else 0


def cmd_match(args):
    left, right = read_image(args.left), read_image(args.right)
    guide = {}
    if (args.y is None) != (args.sigma is None):
        raise ValueError("--y and --sigma must be given together")
    if args.y:
        guide = dict(y=read_pfm(args.y), sigma=read_pfm(args.sigma))
        for k, v in guide.items():
            if v.ndim != 2:
                raise ValueError(f"--{k} must be a 1-channel PFM")
            v[~np.isfinite(v)] = np.nan
    m = _matcher(args)
    for target in filter(None, (args.output, args.preview)):  # before the computation
        ensure_writable_dir(Path(target).resolve().parent)
    t0 = time.perf_counter()
    d = m.compute(left, right, **guide)
    _log.info("matched %dx%d in %.2f s, %.1f%% valid", d.shape[1], d.shape[0],
              time.perf_counter() - t0, 100 * np.isfinite(d).mean())
    write_pfm(args.output, d)
    if args.preview:
        try:
            write_disparity_preview(args.preview, d, m.max_disparity)
        except OSError:
            Path(args.output).unlink(missing_ok=True)  # all of this run's files, or none
            raise
    return 0


def cmd_info(args):
    """What this installation is: versions, onnxruntime providers, threads, kernels, model."""
    import platform

    import cv2
    import onnxruntime as ort

    from . import _sgbmp
    from .guidance.onnx_guide import DEFAULT_MODEL, PREFERRED_PROVIDERS, file_sha256
    from .sgbmp import get_num_threads
    build = Path(__file__).resolve().parent / "_build.json"
    info = {
        "hrstereo": __version__, "python": platform.python_version(),
        "machine": platform.machine(), "numpy": np.__version__, "opencv": cv2.__version__,
        "onnxruntime": ort.__version__,
        "providers": [p for p in PREFERRED_PROVIDERS if p in ort.get_available_providers()],
        "matcher_threads": get_num_threads(), "openmp_threads": _sgbmp.parallel_threads(),
        "kernels": json.loads(build.read_text()) if build.is_file() else None,
        "model": {"path": str(DEFAULT_MODEL), "present": DEFAULT_MODEL.is_file(),
                  "sha256": file_sha256(DEFAULT_MODEL) if DEFAULT_MODEL.is_file() else None},
    }
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    k = info["kernels"]
    rows = [("hrstereo", info["hrstereo"]), ("python", f"{info['python']} ({info['machine']})"),
            ("numpy / opencv", f"{info['numpy']} / {info['opencv']}"),
            ("onnxruntime", f"{info['onnxruntime']}, providers {', '.join(info['providers'])}"),
            ("threads", f"matcher {info['matcher_threads']}, OpenMP {info['openmp_threads']} "
                        "(--threads sets both)"),
            ("kernels", " ".join(k["compile_flags"]) if k else "build flags not recorded"),
            ("model", f"{info['model']['path']}" + (f" (sha256 {info['model']['sha256'][:12]}…)"
                                                   if info["model"]["present"] else " (missing)"))]
    for key, value in rows:
        print(f"{key:<16}{value}")
    return 0


def bash_completion(parser):
    """A bash completion script for ``parser``: the subcommands, then each one's options (files
    complete as bash does for everything else)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    top = [o for a in parser._actions for o in a.option_strings]
    lines = ["_hrstereo() {", '    local cur="${COMP_WORDS[COMP_CWORD]}"',
             '    if [ "$COMP_CWORD" -eq 1 ]; then',
             f'        COMPREPLY=($(compgen -W "{" ".join(list(sub.choices) + top)}" -- "$cur"))',
             "        return", "    fi", '    case "${COMP_WORDS[1]}" in']
    for name, p in sub.choices.items():
        opts = " ".join(o for a in p._actions for o in a.option_strings)
        lines.append(f'        {name}) COMPREPLY=($(compgen -W "{opts}" -- "$cur") '
                     '$(compgen -f -- "$cur"));;')
    lines += ["    esac", "}", "complete -F _hrstereo hrstereo"]
    return "\n".join(lines) + "\n"


def cmd_completion(args):
    print(bash_completion(build_parser()), end="")
    return 0


def cmd_eval(args):
    from .eval.command import main as eval_main
    return eval_main(args)


def build_parser():
    ap = argparse.ArgumentParser(prog="hrstereo", description="Onboard high-resolution stereo depth.")
    ap.add_argument("--version", action="version", version=f"hrstereo {__version__}")
    ap.add_argument("-v", "--verbose", action="count", default=0,
                    help="more log lines (-vv: debug)")
    ap.add_argument("-q", "--quiet", action="store_true", help="errors only")
    sub = ap.add_subparsers(dest="command", required=True)
    # -v and -q after the subcommand too ("hrstereo run ... -v"); SUPPRESS keeps the ones given
    # before it when they are not repeated after
    _add_parser = sub.add_parser
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more log lines (-vv: debug)")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="errors only")
    sub.add_parser = lambda *a, **k: _add_parser(*a, parents=[common], **k)

    from .demo import DEMO_GUIDES
    p = sub.add_parser("demo", help="the whole pipeline on a generated 4K scene with exact ground truth")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--size", type=_parse_size, default=(4112, 3008),
                   help="WIDTHxHEIGHT (default 4112x3008)")
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--guide", choices=DEMO_GUIDES,
                   default="auto", help="auto (default): the pipeline's default guide; "
                   "model = psmnu; simulated: spoiled ground truth")
    p.add_argument("--no-ply", action="store_true", help="skip the point cloud")
    _add_pipeline_options(p, guide=False)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("run", help="the whole pipeline on one rectified (or raw + YAML) pair")
    p.add_argument("left")
    p.add_argument("right")
    p.add_argument("--calib", help="calib.txt, Q.dat, OpenCV YAML or a ROS camera_info left.yaml (with right.yaml beside it; raw pairs are rectified)")
    p.add_argument("--out", required=True, help="output folder")
    _add_pipeline_options(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("batch", help="the whole pipeline on a folder or list of pairs")
    p.add_argument("input", help="Middlebury-style folder, folder with left/ and right/, or list file")
    p.add_argument("--out", required=True, help="output folder (one sub-folder per pair)")
    p.add_argument("--calib", help="one calibration for every pair")
    p.add_argument("--force", action="store_true", help="redo finished pairs (default: resume "
                   "those done with the same parameters)")
    p.add_argument("--config", help="the service's configuration: its [pipeline] section "
                   "(guide, model, parameters, ply, outputs, float format; its calibration for "
                   "pairs without their own), the options on top")
    scale = p.add_mutually_exclusive_group()
    scale.add_argument("--workers", type=int, metavar="N", help="run on a Dask LocalCluster of "
                       "N worker processes on this machine (needs hrstereo[cluster])")
    scale.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask "
                       "cluster: its scheduler's address (tcp://HOST:8786) or scheduler file "
                       "(needs hrstereo[cluster])")
    _add_pipeline_options(p)
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("match", help="SGBMP on one rectified pair")
    p.add_argument("left")
    p.add_argument("right")
    p.add_argument("--out", "-o", "--output", dest="output", required=True,
                   help="disparity PFM (inf = invalid)")
    p.add_argument("--y", "--guide", dest="y", metavar="PFM",
                   help="guide disparity y (PFM, full resolution; --guide, its older name, "
                   "names a guide on the other commands)")
    p.add_argument("--sigma", metavar="PFM", help="guide standard deviation (PFM)")
    p.add_argument("--preview", help="also write a colour PNG")
    _add_matcher_options(p)
    p.set_defaults(func=cmd_match)

    from .eval.command import add_arguments as eval_arguments
    p = sub.add_parser("eval", help="methods against ground truth: Table I, figures, HTML report")
    eval_arguments(p)
    p.set_defaults(func=cmd_eval)

    from .eval.cloud_command import add_arguments as cloud_eval_arguments
    from .eval.cloud_command import main as cloud_eval_main
    p = sub.add_parser("cloud-eval", help="point-to-plane error of a cloud against a reference scan")
    cloud_eval_arguments(p)
    p.set_defaults(func=cloud_eval_main)

    from .service.command import add_parser as add_serve_parser
    add_serve_parser(sub)

    p = sub.add_parser("completion", help="a bash completion script: "
                                          "source <(hrstereo completion)")
    p.set_defaults(func=cmd_completion)

    p = sub.add_parser("info", help="versions, onnxruntime providers, threads, the kernels' build "
                                    "flags and the model")
    p.add_argument("--json", action="store_true", help="as JSON")
    p.set_defaults(func=cmd_info)
    return ap


def main(argv=None):
    args = build_parser().parse_args(argv)
    setup_logging(-1 if args.quiet else args.verbose)
    try:
        from tqdm.contrib.logging import logging_redirect_tqdm
        # log lines go above a progress bar instead of tearing it
        with _threads(args), logging_redirect_tqdm(loggers=[logging.getLogger("hrstereo")]):
            return args.func(args)
    except (ValueError, TypeError, OSError, HRStereoError) as e:
        _log.error("%s", e)
        return 2
    except MemoryError as e:  # an input too large for this machine: one line, not a traceback
        detail = f" ({e})" if str(e) else ""
        _log.error("out of memory in hrstereo %s%s: the input is too large for this machine's "
                   "memory (or its ulimit)", args.command, detail)
        return 2
    except KeyboardInterrupt:
        _log.warning("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
