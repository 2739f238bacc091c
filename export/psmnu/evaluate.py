"""Evaluation on MiddEval3 and synthetic validation scenes, and the sigma calibration fit.

Protocol (as the runtime uses the model): each pair is resized with its aspect ratio kept so it
fits the network input (384x512 by default), padded bottom/right by edge replication, predicted,
cropped, and the disparity (divided by the resize factor) and sigma are up-sampled bilinearly back
to the ground-truth resolution. Every pixel with finite ground truth is evaluated (no invalid
pixels are allowed to the network). ``sigma = sigma_scale * exp(delta / 2)``.
"""
from __future__ import annotations

import json
import logging
import os

import cv2
import numpy as np
import torch

from .data import KITTI2015, Middlebury, Synthetic
from .metrics import fit_sigma_scale, stereo_metrics, summarise
from .normalise import normalise

__all__ = ["Predictor", "evaluate_middlebury", "evaluate_synthetic", "evaluate_cli"]

_log = logging.getLogger(__name__)
CALIB_SEED = 998  # sigma is fitted on these scenes; reported synthetic metrics use VAL_SEED


class Predictor:
    """Runs a checkpoint (torch) or an ONNX file (onnxruntime) at a fixed input size."""

    def __init__(self, path, size=(384, 512), threads=2):
        self.size, self.path = tuple(size), path
        if path.endswith(".onnx"):
            import onnx

            from .export import ort_session
            self.sess = ort_session(path, threads)
            meta = {p.key: p.value for p in onnx.load(path, load_external_data=False).metadata_props}
            self.size = (int(meta["input_height"]), int(meta["input_width"]))
            self.sigma_scale = float(meta.get("sigma_scale", 1.0))
            self.model, self.state = None, {"meta": meta}
        else:
            from .export import load_trained
            torch.set_num_threads(threads)
            torch.set_flush_denormal(True)
            self.model, self.state = load_trained(path)
            self.sigma_scale = float(self.state.get("sigma_scale", 1.0))
            self.sess = None

    def raw(self, left, right):
        """Network outputs (disparity, delta) for normalised (1, 3, H, W) arrays at ``self.size``."""
        if self.sess is not None:
            d, u = self.sess.run(["disparity", "log_variance"], {"left": left, "right": right})
            return d[0], u[0]
        with torch.no_grad():
            d, u = self.model(torch.from_numpy(left), torch.from_numpy(right))
        return d[0].numpy(), u[0].numpy()

    def __call__(self, left, right, sigma_scale=None):
        """(disparity, sigma) at the resolution of the uint8 RGB inputs."""
        h, w = left.shape[:2]
        hi, wi = self.size
        s = min(hi / h, wi / w)
        nh, nw = min(hi, round(h * s)), min(wi, round(w * s))
        interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
        ins = []
        for img in (left, right):
            small = cv2.resize(img, (nw, nh), interpolation=interp)
            small = cv2.copyMakeBorder(small, 0, hi - nh, 0, wi - nw, cv2.BORDER_REPLICATE)
            ins.append(normalise(small)[None])
        d, u = self.raw(*ins)
        d, u = d[:nh, :nw], u[:nh, :nw]
        scale = self.sigma_scale if sigma_scale is None else sigma_scale
        # x scales by nw / w; disparity is an x distance, so divide by that factor.
        sx = nw / w
        disp = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR) / sx
        sigma = cv2.resize(np.exp(0.5 * u), (w, h), interpolation=cv2.INTER_LINEAR) * (scale / sx)
        return disp.astype(np.float32), sigma.astype(np.float32)


def evaluate_middlebury(pred, root):
    """Per-scene metrics on a MiddEval3 folder and their summary."""
    ds = Middlebury(root)
    rows, per_scene = [], {}
    for k, name in enumerate(ds.scene_names()):
        left, right, gt = ds.read(k)
        disp, sigma = pred(left, right)
        m = stereo_metrics(disp, sigma, gt)
        rows.append(m)
        per_scene[name] = {key: m[key] for key in ("epe", "bad2", "cov3", "spearman")}
        _log.info("%-12s avgErr %.2f bad2 %.1f%% cov3 %.1f%% spearman %.3f", name, m["epe"], m["bad2"],
                  m["cov3"], m["spearman"])
    return {"summary": summarise(rows), "scenes": per_scene}


def synthetic_rows(pred, n, seed, size, max_disparity=120.0, sigma_scale=None):
    ds = Synthetic(size=size, max_disparity=max_disparity, seed=seed)
    rows = []
    for k in range(n):
        left, right, gt = ds.read(k)
        disp, sigma = pred(left, right, sigma_scale)
        rows.append(stereo_metrics(disp, sigma, gt))
    return rows


def evaluate_synthetic(pred, n=24, size=(384, 512)):
    from .train import VAL_SEED
    return summarise(synthetic_rows(pred, n, VAL_SEED, size))


def fit_scale(pred, n=24, size=(384, 512), coverage=0.95, kitti=None):
    """Sigma factor so that |err| <= 3 sigma on ``coverage`` of calibration pixels.

    The calibration pixels are ``n`` synthetic scenes (seed CALIB_SEED), or, with ``kitti`` (a KITTI
    2015 folder), every frame there: real data in neither training nor the Middlebury evaluation.
    The shipped model uses KITTI because a synthetic fit under-covers real scenes.
    """
    if kitti:
        ds, rows = KITTI2015(kitti), []
        for k in range(len(ds)):
            left, right, gt = ds.read(k)
            rows.append(stereo_metrics(*pred(left, right, sigma_scale=1.0), gt))
    else:
        rows = synthetic_rows(pred, n, CALIB_SEED, size, sigma_scale=1.0)
    err = np.concatenate([r["err"] for r in rows])
    sig = np.concatenate([r["sig"] for r in rows])
    return fit_sigma_scale(err, sig, coverage=coverage)


def evaluate_cli(opts):
    pred = Predictor(opts.model, tuple(opts.size), opts.threads)
    result = {"model": os.path.abspath(opts.model)}
    if opts.fit_sigma:
        if pred.model is None:
            raise ValueError("--fit-sigma needs a checkpoint (.pt), not an ONNX file")
        kitti = opts.fit_sigma_on[len("kitti:"):] if opts.fit_sigma_on.startswith("kitti:") else None
        if not kitti and opts.fit_sigma_on != "synth":
            raise ValueError(f"--fit-sigma-on must be synth or kitti:PATH, got {opts.fit_sigma_on!r}")
        scale = fit_scale(pred, max(opts.synth_scenes, 1), tuple(opts.size), opts.fit_coverage, kitti)
        pred.sigma_scale = scale
        pred.state["sigma_scale"] = scale
        out = opts.model[:-3] + ".calibrated.pt"
        torch.save(pred.state, out)
        result["sigma_scale"] = scale
        result["sigma_fit_on"], result["sigma_fit_coverage"] = opts.fit_sigma_on, opts.fit_coverage
        print(f"sigma scale {scale:.4f} -> {out}")
    if opts.synth_scenes > 0:
        result["synthetic"] = evaluate_synthetic(pred, opts.synth_scenes, tuple(opts.size))
    if opts.middlebury:
        result["middlebury"] = evaluate_middlebury(pred, opts.middlebury)
    for key in ("synthetic", "middlebury"):
        if key in result:
            s = result[key].get("summary", result[key])
            print(f"{key:11s} avgErr {s['epe']:.3f} px  bad2 {s['bad2']:.1f}%  cov3 {s['cov3']:.1f}% "
                  f"(pooled {s['cov3_pooled']:.1f}%)  spearman {s['spearman']:.3f} "
                  f"(pooled {s['spearman_pooled']:.3f})")
    if opts.json:
        with open(opts.json, "w") as f:
            json.dump(result, f, indent=2)
    return result
