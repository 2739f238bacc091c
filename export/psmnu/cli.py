"""``psmnu`` command line: ``train``, ``export``, ``evaluate``, ``adapt``. Options are defined once, here."""
from __future__ import annotations

import argparse
import logging
import sys

__all__ = ["main", "build_parser"]


def _add_train(sub):
    p = sub.add_parser("train", help="train PSMNU (CPU or CUDA, AMP on CUDA); never downloads")
    p.add_argument("--data", default="synth",
                   help="synth | sceneflow:PATH | middlebury:PATH | eth3d:PATH | kitti:PATH, joined by '+'; "
                        "'@w' sets a mixture weight, '%%s' a resize factor (e.g. synth@9+sceneflow:D%%0.5)")
    p.add_argument("--config", default="small", help="model configuration (small, paper)")
    p.add_argument("--iters", type=int, default=3000)
    p.add_argument("--crop", type=int, nargs=2, default=(256, 320), metavar=("H", "W"))
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (overrides a resumed one)")
    p.add_argument("--loss", default="gaussian", choices=("gaussian", "laplace", "smoothl1"),
                   help="loss after the warm-up; gaussian is the paper's Eq. 2")
    p.add_argument("--warmup-iters", type=int, default=0, help="iterations of the warm-up loss first (smooth-L1 + Eq. 2 on a detached error)")
    p.add_argument("--grad-clip", type=float, default=10.0, help="gradient norm clip (0: off)")
    p.add_argument("--synth-max-disparity", type=float, default=120.0,
                   help="largest disparity of generated scenes and validation scenes (px)")
    p.add_argument("--out", required=True, help="run folder (checkpoints, CSV logs)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if present")
    p.add_argument("--init", default=None, metavar="MODEL",
                   help="start from this model's weights (an ONNX file psmnu export wrote, or a "
                        "checkpoint) instead of random ones, unless OUT/last.pt is resumed")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop (with a checkpoint) after this many minutes of wall time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--val-scenes", type=int, default=12)
    p.add_argument("--ckpt-minutes", type=float, default=5.0)
    p.add_argument("--threads", type=int, default=2,
                   help="intra-op threads; negative -N: up to N, dropping to 1 while others load the CPU")
    p.add_argument("--device", default="auto")


def _add_export(sub):
    p = sub.add_parser("export", help="write ONNX and check it against torch")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True, help="ONNX file to write")
    p.add_argument("--size", type=int, nargs=2, default=(384, 512), metavar=("H", "W"))
    p.add_argument("--opset", type=int, default=18,
                   help="ONNX opset (>= 17; torch's exporter writes 18 and cannot down-convert Pad to 17)")
    p.add_argument("--sigma-scale", type=float, default=None,
                   help="sigma calibration factor to store (default: from the checkpoint if fitted)")
    p.add_argument("--real-pair", default=None,
                   help="MiddEval3 scene folder for the parity check (default: shared data if present)")
    p.add_argument("--fp16", action="store_true", help="also write <out>.fp16.onnx and report it")
    p.add_argument("--int8", action="store_true", help="also write <out>.int8.onnx (static QDQ) and report it")


def _add_evaluate(sub):
    p = sub.add_parser("evaluate", help="metrics on MiddEval3 and synthetic validation; sigma calibration")
    p.add_argument("--model", required=True, help="checkpoint (.pt) or ONNX file")
    p.add_argument("--middlebury", default=None, help="MiddEval3 trainingQ folder")
    p.add_argument("--size", type=int, nargs=2, default=(384, 512), metavar=("H", "W"))
    p.add_argument("--synth-scenes", type=int, default=24)
    p.add_argument("--fit-sigma", action="store_true",
                   help="fit a sigma scale and store it in <model>.calibrated.pt")
    p.add_argument("--fit-coverage", type=float, default=0.95,
                   help="share of calibration pixels to bring within 3 sigma (default 0.95)")
    p.add_argument("--fit-sigma-on", default="synth", metavar="synth|kitti:PATH",
                   help="calibration data for --fit-sigma: synthetic scenes (seed 998) or a KITTI 2015 folder")
    p.add_argument("--json", default=None, help="write the metrics here")
    p.add_argument("--threads", type=int, default=2)


def _add_adapt(sub):
    from .proxy import DEFAULT_LABEL_CONFIDENCE
    p = sub.add_parser("adapt", help="self-supervised fine-tuning on rectified pairs without "
                       "ground truth (proxy labels of the classical matcher + photometric loss)")
    p.add_argument("--pairs", nargs="+", required=True, metavar="DIR",
                   help="pair folders, or folders of pair folders (im0/im1, left/right, _L_/_R_)")
    p.add_argument("--from", dest="source", required=True, metavar="MODEL",
                   help="the model to adapt: an ONNX file psmnu export wrote (e.g. the built-in "
                        "one) or a psmnu train/adapt checkpoint")
    p.add_argument("--out", required=True, help="run folder (last.pt, adapt.csv)")
    p.add_argument("--iters", type=int, default=1200,
                   help="iterations (default 1200: under an hour on 2 cores)")
    p.add_argument("--crop", type=int, nargs=2, default=(256, 320), metavar=("H", "W"),
                   help="crop at the network's scale (default 256 320)")
    p.add_argument("--lr", type=float, default=1e-5,
                   help="Adam learning rate (default 1e-5; 1e-4 made the shipped model worse)")
    p.add_argument("--weights", type=float, nargs=3, default=(1.0, 1.0, 0.1),
                   metavar=("PROXY", "PHOTO", "SMOOTH"),
                   help="weights of Eq. 2 on the proxy labels, the photometric loss and the "
                        "smoothness (default 1 1 0.1)")
    p.add_argument("--label-confidence", type=float, default=DEFAULT_LABEL_CONFIDENCE,
                   help="the matcher's confidence a proxy label needs (default %(default)s)")
    p.add_argument("--proxy-loss", default="gaussian", choices=("gaussian", "laplace"),
                   help="the proxy term: the paper's Eq. 2 (gaussian, default) or its Laplacian "
                        "form, which weighs a wrong label's error linearly, not squared")
    p.add_argument("--sgbm-agreement", action="store_true",
                   help="keep only labels within 1 px of OpenCV StereoSGBM (paper's parameters)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if present")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt-minutes", type=float, default=5.0,
                   help="minutes between checkpoints (default 5)")
    p.add_argument("--threads", type=int, default=2, help="intra-op threads (default 2)")


def build_parser():
    from . import __version__
    parser = argparse.ArgumentParser(prog="psmnu", description=__doc__)
    parser.add_argument("--version", action="version", version=f"psmnu {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_export(sub)
    _add_evaluate(sub)
    _add_adapt(sub)
    return parser


def main(argv=None):
    opts = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if opts.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("onnx_ir").setLevel(logging.WARNING)  # one INFO line per folded initializer
    if opts.command == "train":
        from .model.config import get_config
        side = get_config(opts.config).min_input
        h, w = opts.crop
        if min(h, w) < side or h % 32 or w % 32:  # before torch fails deep in the network
            raise SystemExit(f"psmnu train: --crop {h} {w}: each side must be a multiple of 32 "
                             f"and at least {side} px for the {opts.config} config")
        from .train import train
        try:
            train(opts)
        except ValueError as e:  # a model --init cannot start this run from
            raise SystemExit(f"psmnu train: {e}") from None
    elif opts.command == "adapt":
        from .adapt import adapt
        if opts.iters < 1 or opts.lr <= 0 or not 0 < opts.label_confidence <= 1:
            raise SystemExit("psmnu adapt: --iters must be >= 1, --lr > 0 and "
                             "--label-confidence in (0, 1]")
        opts.progress = True
        try:
            adapt(opts)
        except (ValueError, FileNotFoundError) as e:
            raise SystemExit(f"psmnu adapt: {e}") from None
    elif opts.command == "export":
        from .export import export_cli
        export_cli(opts)
    else:
        from .evaluate import evaluate_cli
        evaluate_cli(opts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
