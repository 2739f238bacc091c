"""ONNX export of a trained PSMNU, with metadata and a loud torch-vs-onnxruntime parity check.

The graph has a fixed input size (the runtime feeds one size; fixed shapes let onnxruntime plan
memory and fold the cost-volume shifts). Inputs ``left``/``right`` are ``(N, 3, H, W)`` float32,
normalised as in :mod:`psmnu.normalise`; outputs are ``disparity`` and ``log_variance``
(delta = log sigma^2), ``(N, H, W)``. The runtime reads the metadata to configure itself.
"""
from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import re
import time
import warnings

import numpy as np
import onnx
import torch

from . import __version__
from .model import ModelConfig, build_model
from .normalise import CHANNEL_ORDER, MEAN, STD, normalise

__all__ = ["ExportError", "ExportWrapper", "load_source", "load_trained", "export_onnx", "ort_session",
           "parity_check", "real_pair", "export_cli", "DEFAULT_REAL_PAIR"]

_log = logging.getLogger(__name__)
PARITY_TOL_PX = 1e-2
DEFAULT_REAL_PAIR = os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared", "data",
                                 "MiddEval3", "trainingQ", "Teddy")


#: The network's input (H, W) the runtime feeds the shipped model.
DEFAULT_INPUT_SIZE = (384, 512)


class ExportError(RuntimeError):
    """The exported model disagrees with torch or could not be written."""


class ExportWrapper(torch.nn.Module):
    """Eval-mode PSMNU with the output names and order of the exported graph."""

    def __init__(self, model):
        super().__init__()
        self.model = model.eval()

    def forward(self, left, right):
        disparity, delta = self.model(left, right)
        return disparity, delta


def load_trained(checkpoint):
    """(model in eval mode, checkpoint dict) from a ``psmnu train`` checkpoint."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    fields = state.get("model_config")
    model = build_model(ModelConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
                        if fields else state["config"])
    model.load_state_dict(state["model"])
    return model.eval(), state


def load_source(path):
    """``(model, state)`` to train or adapt further: a ``psmnu train``/``adapt`` checkpoint, or
    an ONNX file that ``psmnu export`` wrote (read back by :mod:`psmnu.from_onnx`; its sigma
    scale, input size and training record carried over)."""
    if str(path).endswith(".onnx"):
        from .from_onnx import load_onnx_model
        model, meta = load_onnx_model(path)
        state = {"iteration": int(meta.get("training_iterations", 0)),
                 "meta": {"data": meta.get("training_data", "unknown"),
                          "loss": meta.get("training_loss", "unknown"),
                          "input_size": [int(meta.get("input_height", DEFAULT_INPUT_SIZE[0])),
                                         int(meta.get("input_width", DEFAULT_INPUT_SIZE[1]))]}}
        if "sigma_scale" in meta:
            state["sigma_scale"] = float(meta["sigma_scale"])
        return model, state
    return load_trained(path)



#: Node metadata the exporter records about the Python source (stack traces with this machine's
#: absolute paths): nothing onnxruntime reads, and no build path belongs in a shipped model.
_SOURCE_KEYS = ("pkg.torch.onnx.stack_trace",)


def strip_build_paths(proto):
    """Remove the exporter's source stack traces from every node (in place); returns ``proto``."""
    for node in proto.graph.node:
        keep = [(p.key, p.value) for p in node.metadata_props if p.key not in _SOURCE_KEYS]
        del node.metadata_props[:]
        for k, v in keep:
            entry = node.metadata_props.add()
            entry.key, entry.value = k, v
    return proto


def _data_spec_by_name(spec):
    """A training-data spec with each folder named by its last part, not its absolute path."""
    return re.sub(r"(?<=:)(/[^%+,]*/)([^/%+,]+)", r"\2", str(spec))


def export_onnx(model, path, size=(384, 512), opset=18, metadata=None):
    """Write ``model`` as ONNX for ``size`` (multiples of 32) and attach ``metadata`` (str values)."""
    h, w = size
    if h % 32 or w % 32:
        raise ValueError(f"input size must be multiples of 32, got {h}x{w}; pad with psmnu.padding")
    if opset < 17:
        raise ValueError(f"opset must be >= 17, got {opset}")
    dummy = (torch.zeros(1, 3, h, w), torch.zeros(1, 3, h, w))
    wrapper = ExportWrapper(model).eval()
    chatter = io.StringIO()  # the exporter prints its steps even with verbose=False
    with torch.no_grad(), warnings.catch_warnings(), contextlib.redirect_stdout(chatter):
        # torch's own exporter trips its own pytree deprecation (torch 2.13); not actionable here.
        warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)", category=FutureWarning)
        program = torch.onnx.export(wrapper, dummy, dynamo=True, opset_version=opset,
                                    input_names=["left", "right"],
                                    output_names=["disparity", "log_variance"], optimize=True,
                                    verbose=False)
    for line in chatter.getvalue().splitlines():
        _log.debug("torch.onnx: %s", line)
    program.save(path)
    proto = onnx.load(path)
    strip_build_paths(proto)
    for k, v in (metadata or {}).items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = str(k), str(v)
    onnx.save(proto, path)
    onnx.checker.check_model(path)
    return path


def ort_session(path, threads=2, providers=("CPUExecutionProvider",), profile_prefix=None):
    """An onnxruntime session with ``threads`` intra-op threads and spinning off (shared CPU);
    with ``profile_prefix`` it records a per-node profile (``end_profiling()`` gives its file)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if profile_prefix:
        so.enable_profiling = True
        so.profile_file_prefix = profile_prefix
    return ort.InferenceSession(path, so, providers=list(providers))


def real_pair(scene_dir, size):
    """A Middlebury pair resized to ``size`` and normalised: (left, right) (1, 3, H, W) float32."""
    import cv2

    from hrstereo.io import read_image

    out = []
    for name in ("im0.png", "im1.png"):
        img = read_image(os.path.join(scene_dir, name))
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
        out.append(normalise(img)[None])
    return tuple(out)


def parity_check(model, path, pairs, tol=PARITY_TOL_PX, threads=2):
    """Max |disparity| difference torch vs onnxruntime per pair; raises ExportError above ``tol``."""
    sess = ort_session(path, threads)
    diffs = []
    for left, right in pairs:
        with torch.no_grad():
            ref, ref_delta = model(torch.from_numpy(left), torch.from_numpy(right))
        disp, delta = sess.run(["disparity", "log_variance"], {"left": left, "right": right})
        d = float(np.abs(disp - ref.numpy()).max())
        dd = float(np.abs(delta - ref_delta.numpy()).max())
        diffs.append({"disparity_max_abs": d, "log_variance_max_abs": dd})
        if not np.isfinite(d) or d > tol:
            raise ExportError(f"onnxruntime disparity differs from torch by {d:.4g} px (> {tol} px) "
                              f"in {path}; the export is wrong, do not ship it")
    return diffs


def time_both(model, path, pair, threads=2, repeats=3):
    """Median seconds of torch eager and onnxruntime on the same input (same thread count)."""
    torch.set_num_threads(threads)
    sess = ort_session(path, threads)
    left, right = pair
    tl, tr = torch.from_numpy(left), torch.from_numpy(right)
    t_torch, t_ort = [], []
    with torch.no_grad():
        model(tl, tr)
        sess.run(None, {"left": left, "right": right})
        for _ in range(repeats):
            t = time.perf_counter(); model(tl, tr); t_torch.append(time.perf_counter() - t)
            t = time.perf_counter(); sess.run(None, {"left": left, "right": right})
            t_ort.append(time.perf_counter() - t)
    return float(np.median(t_torch)), float(np.median(t_ort))


def model_metadata(model, state, size, sigma_scale=None):
    meta = state.get("meta", {})
    out = {"psmnu_version": __version__, "config": model.cfg.name, "input_height": size[0],
           "input_width": size[1], "max_disparity": model.cfg.max_disparity,
           "mean": json.dumps(list(MEAN)), "std": json.dumps(list(STD)), "channel_order": CHANNEL_ORDER,
           "value_range": "0..1 before normalisation", "outputs": "disparity (px at input), log_variance",
           "training_data": _data_spec_by_name(meta.get("data", "unknown")), "training_iterations": state.get("iteration", 0),
           "training_loss": meta.get("loss", "unknown")}
    if meta.get("adapted_on"):  # psmnu adapt: the unlabeled sets by name, and for how long
        out["adapted_on"] = ",".join(meta["adapted_on"])
        out["adapt_iterations"] = int(state.get("adapt_iteration", 0))
    scale = sigma_scale if sigma_scale is not None else state.get("sigma_scale")
    if scale is not None:
        out["sigma_scale"] = f"{float(scale):.6g}"
    return out


def export_cli(opts):
    torch.set_num_threads(2)
    torch.set_flush_denormal(True)
    model, state = load_trained(opts.checkpoint)
    size = tuple(opts.size)
    meta = model_metadata(model, state, size, opts.sigma_scale)
    export_onnx(model, opts.out, size, opts.opset, meta)
    rng = np.random.default_rng(0)
    pairs = [tuple(rng.standard_normal((1, 3) + size).astype(np.float32) for _ in range(2))]
    scene = opts.real_pair or DEFAULT_REAL_PAIR
    if os.path.isdir(scene):
        pairs.append(real_pair(scene, size))
    else:
        _log.warning("no real pair at %s: parity checked on a random pair only", scene)
    diffs = parity_check(model, opts.out, pairs)
    t_torch, t_ort = time_both(model, opts.out, pairs[-1])
    print(f"wrote {opts.out} ({os.path.getsize(opts.out) / 1e6:.2f} MB); parity {diffs}")
    print(f"2 threads at {size[0]}x{size[1]}: torch {t_torch:.3f} s, onnxruntime {t_ort:.3f} s")
    if opts.fp16 or opts.int8:
        from .quantize import report_variants
        report_variants(opts.out, pairs[-1], fp16=opts.fp16, int8=opts.int8)
