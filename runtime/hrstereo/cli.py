"""The ``hrstereo`` command: argument parsing only; the work lives in the modules it calls.

    hrstereo demo  [--out DIR]               SGBMP on a generated scene, with its ground truth
    hrstereo match LEFT RIGHT -o OUT.pfm     SGBMP on a rectified pair (optionally guided)
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from . import __version__
from .io import read_image, read_pfm, write_disparity_preview, write_pfm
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
    g = p.add_argument_group("matcher (SGBMP; names as OpenCV StereoSGBM)")
    for name, kind in _MATCHER_OPTIONS.items():
        g.add_argument("--" + name.replace("_", "-"), dest=name, type=kind, default=None)
    g.add_argument("--no-prior", action="store_true", help="restrict the range only; no prior weight")


def _matcher(args, **defaults):
    from .sgbmp import SGBMP
    kw = dict(defaults)
    kw.update({k: getattr(args, k) for k in _MATCHER_OPTIONS if getattr(args, k) is not None})
    if args.no_prior:
        kw["prior"] = False
    return SGBMP(**kw)


def _parse_size(text):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}") from None
    return w, h


def cmd_demo(args):
    from .guidance import simulated_guide
    from .synthetic import make_scene
    w, h = args.size
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _log.info("generating a %dx%d scene (seed %d)", w, h, args.seed)
    scene = make_scene(h, w, seed=args.seed)
    dmax = int(np.nanmax(scene.disparity_visible)) + 1
    num = max(16, -(-dmax // 16) * 16)
    y, sigma = simulated_guide(scene.disparity_visible, seed=args.seed)
    m = _matcher(args, num_disparities=num)
    _log.info("SGBMP over y +- %.1f sigma of a simulated guide, %d disparities", m.lambda_b, m.num_disparities)
    t0 = time.perf_counter()
    d = m.compute(scene.left, scene.right, y=y, sigma=sigma)
    wall = time.perf_counter() - t0
    cv2.imwrite(str(out / "left.png"), cv2.cvtColor(scene.left, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(out / "right.png"), cv2.cvtColor(scene.right, cv2.COLOR_RGB2BGR))
    write_pfm(out / "disp0GT.pfm", scene.disparity)
    write_pfm(out / "disparity.pfm", d)
    write_disparity_preview(out / "disparity.png", d, num)
    gt = scene.disparity
    vis = np.isfinite(gt)
    est = vis & np.isfinite(d)
    err = np.abs(d - gt)[est]
    summary = {"size": [w, h], "seconds": round(wall, 3), "valid_pct": round(100 * est.sum() / vis.sum(), 2),
               "bad2_pct": round(100 * float((err > 2).mean()), 2), "avg_err_px": round(float(err.mean()), 3)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    _log.info("done in %.2f s: %.1f%% valid, bad2 %.2f%%, avgErr %.3f px; wrote %s",
              wall, summary["valid_pct"], summary["bad2_pct"], summary["avg_err_px"], out)
    return 0


def cmd_match(args):
    left, right = read_image(args.left), read_image(args.right)
    guide = {}
    if (args.guide is None) != (args.sigma is None):
        raise ValueError("--guide and --sigma must be given together")
    if args.guide:
        guide = dict(y=read_pfm(args.guide), sigma=read_pfm(args.sigma))
        for k, v in guide.items():
            if v.ndim != 2:
                raise ValueError(f"--{'guide' if k == 'y' else 'sigma'} must be a 1-channel PFM")
            v[~np.isfinite(v)] = np.nan
    m = _matcher(args)
    t0 = time.perf_counter()
    d = m.compute(left, right, **guide)
    _log.info("matched %dx%d in %.2f s, %.1f%% valid", d.shape[1], d.shape[0],
              time.perf_counter() - t0, 100 * np.isfinite(d).mean())
    write_pfm(args.output, d)
    if args.preview:
        write_disparity_preview(args.preview, d, m.max_disparity)
    return 0


def build_parser():
    ap = argparse.ArgumentParser(prog="hrstereo", description="Onboard high-resolution stereo depth.")
    ap.add_argument("--version", action="version", version=f"hrstereo {__version__}")
    ap.add_argument("-v", "--verbose", action="count", default=0)
    ap.add_argument("-q", "--quiet", action="store_true")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="run on a generated scene with exact ground truth")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--size", type=_parse_size, default=(1028, 752), help="WIDTHxHEIGHT (default 1028x752)")
    p.add_argument("--seed", type=int, default=0)
    _add_matcher_options(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("match", help="SGBMP on one rectified pair")
    p.add_argument("left")
    p.add_argument("right")
    p.add_argument("-o", "--output", required=True, help="disparity PFM (inf = invalid)")
    p.add_argument("--guide", help="guide disparity y (PFM, full resolution)")
    p.add_argument("--sigma", help="guide standard deviation (PFM)")
    p.add_argument("--preview", help="also write a colour PNG")
    _add_matcher_options(p)
    p.set_defaults(func=cmd_match)
    return ap


def main(argv=None):
    args = build_parser().parse_args(argv)
    setup_logging(-1 if args.quiet else args.verbose)
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError) as e:
        _log.error("%s", e)
        return 2
    except KeyboardInterrupt:
        _log.warning("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
