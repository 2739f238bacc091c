"""``psmnu adapt``: self-supervised fine-tuning of a trained PSMNU on rectified pairs that have
no ground truth (a user's own flights).

Each pair is read as ``hrstereo run`` reads it (rectified when its folder holds a rig
calibration, 16-bit views scaled by their common maximum) and brought to the scale the runtime
feeds the network (shrunk with its aspect kept to fit the model's input, never enlarged). Each
iteration takes one crop of one pair and adds:
- the paper's Eq. 2 on proxy labels (:mod:`psmnu.proxy`: the confident, left-right consistent
  pixels of the classical matcher), over the three hourglass outputs, so the uncertainty head
  keeps learning;
- the photometric loss of the last output (SSIM + L1 between the left view and the right one
  warped by the predicted disparity) and its edge-aware smoothness (:mod:`psmnu.photometric`).

Batch norms stay frozen: one crop per step is too few for batch statistics, and a model read
back from ONNX has its batch norms folded. The sample of iteration ``k`` depends on (seed, k)
only, so a resumed run sees exactly the stream an uninterrupted one would. ``RUN/last.pt`` is a
``psmnu train`` checkpoint (``psmnu export --checkpoint RUN/last.pt`` reads it), written every
few minutes, on SIGTERM/SIGINT and at the end; ``RUN/adapt.csv`` logs the loss terms.
"""
from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from .export import DEFAULT_INPUT_SIZE as INPUT_SIZE
from .export import load_source
from .loss import psmnu_loss
from .normalise import denormalise, normalise
from .photometric import photometric_loss, smoothness_loss
from .proxy import DEFAULT_LABEL_CONFIDENCE, proxy_labels
from .train import _csv_writer, _StopFlag, save_checkpoint

__all__ = ["AdaptPair", "adapt", "find_pairs", "load_source", "prepare_pairs", "sample"]

_log = logging.getLogger(__name__)


@dataclass
class AdaptPair:
    """One pair at the network's scale: RGB uint8 views and its proxy labels (NaN = none)."""

    name: str
    left: np.ndarray
    right: np.ndarray
    labels: np.ndarray


def find_pairs(dirs):
    """``[(name, PairSpec)]`` of every stereo pair in ``dirs``: each DIR is a pair folder itself
    (im0/im1, left/right or _L_/_R_ names, its calibration file if any) or holds pair folders.

    Raises
    ------
    ValueError
        If a DIR does not exist or holds no pair.
    """
    from hrstereo.errors import ConfigError
    from hrstereo.eval.realworld import find_pair
    out = []
    for d in map(Path, dirs):
        if not d.is_dir():
            raise ValueError(f"--pairs {d}: no such folder")
        folders = [d] + sorted(p for p in d.iterdir() if p.is_dir())
        found = []
        for f in folders:
            try:
                spec = find_pair(f)
            except ConfigError:
                continue
            found.append((f"{d.name}/{spec.name}" if f != d else spec.name, spec))
            if f == d:
                break
        if not found:
            raise ValueError(f"--pairs {d}: no stereo pair in it or in its sub-folders")
        out += found
    return out


def fit_input(img, size=INPUT_SIZE):
    """``img`` at the size the runtime's guide gives the network (shrunk to fit ``size``, never
    enlarged: :func:`hrstereo.guidance.onnx_guide.working_size`)."""
    from hrstereo.guidance.onnx_guide import working_size
    nh, nw = working_size(*img.shape[:2], size)
    return img if (nh, nw) == img.shape[:2] else cv2.resize(img, (nw, nh),
                                                             interpolation=cv2.INTER_AREA)


def prepare_pairs(found, num_disparities, min_confidence=DEFAULT_LABEL_CONFIDENCE,
                  size=INPUT_SIZE, progress=None, agree_with_sgbm=False):
    """:class:`AdaptPair` of each found pair: read, fitted to the input ``size``, labelled."""
    from hrstereo.pipeline.load import load_pair
    from hrstereo.sgbmp import as_8bit
    pairs = []
    items = progress(found) if progress is not None else found
    for name, spec in items:
        pair = load_pair(spec.left, spec.right, spec.calib)
        views = []
        for img in as_8bit(pair.left, pair.right):
            views.append(fit_input(np.repeat(img[..., None], 3, 2) if img.ndim == 2 else img, size))
        labels = proxy_labels(views[0], views[1], num_disparities, min_confidence,
                              agree_with_sgbm)
        _log.debug("%s: %dx%d, %.1f%% labelled", name, views[0].shape[1], views[0].shape[0],
                   100 * np.isfinite(labels).mean())
        pairs.append(AdaptPair(name, views[0], views[1], labels))
    return pairs


def sample(pairs, k, seed, crop):
    """The crop of iteration ``k``: (left, right) normalised (1, 3, h, w) tensors and labels
    (1, h, w), drawn from (seed, k) alone. A pair smaller than the crop is edge-padded, its
    padding unlabelled."""
    rng = np.random.default_rng([int(seed), int(k), 3])
    p = pairs[int(rng.integers(len(pairs)))]
    ch, cw = crop
    h, w = p.labels.shape
    ph, pw = max(0, ch - h), max(0, cw - w)
    views = [cv2.copyMakeBorder(v, 0, ph, 0, pw, cv2.BORDER_REPLICATE) for v in (p.left, p.right)]
    labels = np.pad(p.labels, ((0, ph), (0, pw)), constant_values=np.nan)
    y = int(rng.integers(labels.shape[0] - ch + 1))
    x = int(rng.integers(labels.shape[1] - cw + 1))
    cut = lambda a: a[y:y + ch, x:x + cw]  # noqa: E731
    left, right = (torch.from_numpy(normalise(cut(v)))[None] for v in views)
    return left, right, torch.from_numpy(np.ascontiguousarray(cut(labels)))[None]


def _step_loss(model, left, right, labels, weights, proxy_loss="gaussian"):
    from .from_onnx import freeze_batch_norm
    model.train()
    freeze_batch_norm(model)
    disps, deltas = model(left, right)
    proxy = psmnu_loss(disps, deltas, labels, model.cfg.max_disparity, proxy_loss)
    left01, right01 = denormalise(left), denormalise(right)  # the range SSIM is defined for
    photo = photometric_loss(left01, right01, disps[-1])
    smooth = smoothness_loss(disps[-1], left01)
    total = weights[0] * proxy + weights[1] * photo + weights[2] * smooth
    return total, (float(proxy.detach()), float(photo.detach()), float(smooth.detach()))


def adapt(opts):
    """Run ``psmnu adapt`` as parsed by :mod:`psmnu.cli`; returns the iterations done."""
    torch.manual_seed(opts.seed)
    torch.set_num_threads(opts.threads)
    torch.set_flush_denormal(True)
    last = os.path.join(opts.out, "last.pt")
    resumed = opts.resume and os.path.exists(last)
    model, state = load_source(last if resumed else opts.source)
    side = model.cfg.min_input
    if min(opts.crop) < side or any(c % 32 for c in opts.crop):
        raise ValueError(f"--crop {opts.crop[0]} {opts.crop[1]}: each side must be a multiple of "
                         f"32 and at least {side} px for the {model.cfg.name} config")
    params = [p for p in model.parameters()]
    optimizer = torch.optim.Adam(params, lr=opts.lr)
    start = 0
    if resumed:
        if "adapt_iteration" not in state:
            raise ValueError(f"{last} is not a psmnu adapt checkpoint (a psmnu train one?): "
                             "give another --out, or --from it without --resume")
        saved = state.get("meta", {})
        for key, now in (("crop", list(opts.crop)), ("seed", opts.seed),
                         ("label_confidence", opts.label_confidence),
                         ("sgbm_agreement", getattr(opts, "sgbm_agreement", False)),
                         ("proxy_loss", getattr(opts, "proxy_loss", "gaussian"))):
            if key in saved and saved[key] != now:
                raise ValueError(f"--resume: {last} was run with {key} {saved[key]}, not {now}; "
                                 "the sample stream would change (give the same options)")
        optimizer.load_state_dict(state["optimizer"])
        start = int(state["adapt_iteration"])
        _log.info("resumed %s at adaptation iteration %d", last, start)
    for g in optimizer.param_groups:
        g["lr"] = opts.lr
    found = find_pairs(opts.pairs)
    _log.info("labelling %d pairs with the classical matcher", len(found))
    source_meta = state.get("meta", {})
    size = tuple(source_meta.get("input_size", INPUT_SIZE))
    pairs = prepare_pairs(found, model.cfg.max_disparity, opts.label_confidence, size,
                          progress=lambda it: tqdm(it, desc="labels", file=sys.stderr,
                                                   disable=not opts.progress),
                          agree_with_sgbm=getattr(opts, "sgbm_agreement", False))
    names = sorted({n.split("/")[0] for n, _ in found})
    if resumed and source_meta.get("pairs") not in (None, [n for n, _ in found]):
        raise ValueError(f"--resume: {last} was run on other pairs than --pairs gives now; the "
                         "sample stream would change")
    os.makedirs(opts.out, exist_ok=True)
    meta = {**source_meta, "adapted_on": names, "pairs": [n for n, _ in found],
            "adapt_source": Path(str(opts.source)).name,
            "label_confidence": opts.label_confidence, "adapt_weights": list(opts.weights),
            "sgbm_agreement": getattr(opts, "sgbm_agreement", False),
            "proxy_loss": getattr(opts, "proxy_loss", "gaussian"),
            "crop": list(opts.crop), "seed": opts.seed,
            # adapt trains with frozen batch norms; psmnu train --init keeps them frozen
            "batch_norm_frozen": True}
    base_iteration = int(state.get("iteration", 0)) - (start if resumed else 0)
    f, w = _csv_writer(os.path.join(opts.out, "adapt.csv"),
                       ["iteration", "loss", "proxy", "photometric", "smoothness", "s_per_it"])
    stop = _StopFlag()
    t_ckpt = time.monotonic()

    def save(it):
        extra = {"adapt_iteration": it}
        if state.get("sigma_scale") is not None:
            extra["sigma_scale"] = state["sigma_scale"]
        save_checkpoint(last, model, optimizer, None, base_iteration + it, meta, **extra)

    it = start
    bar = tqdm(range(start, opts.iters), initial=start, total=opts.iters, file=sys.stderr,
               desc="adapt", disable=not opts.progress, dynamic_ncols=True,
               mininterval=1.0 if sys.stderr.isatty() else 60.0)
    for it in bar:
        t_it = time.monotonic()
        left, right, labels = sample(pairs, it, opts.seed, tuple(opts.crop))
        loss, parts = _step_loss(model, left, right, labels, opts.weights,
                                 getattr(opts, "proxy_loss", "gaussian"))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        optimizer.step()
        loss_value = float(loss.detach())
        bar.set_postfix(loss=f"{loss_value:.3f}", refresh=False)
        w.writerow({"iteration": it, "loss": f"{loss_value:.5f}", "proxy": f"{parts[0]:.5f}",
                    "photometric": f"{parts[1]:.5f}", "smoothness": f"{parts[2]:.5f}",
                    "s_per_it": f"{time.monotonic() - t_it:.3f}"})
        f.flush()
        if stop.set or time.monotonic() - t_ckpt > 60 * opts.ckpt_minutes:
            save(it + 1)
            t_ckpt = time.monotonic()
            if stop.set:
                break
    else:
        it = opts.iters - 1
    save(it + 1)
    bar.close()
    f.close()
    model.eval()
    _log.info("adaptation stopped at iteration %d; export it with: psmnu export --checkpoint %s "
              "--out MODEL.onnx", it + 1, last)
    return it + 1

