"""A torch PSMNU from an exported ONNX file, so that a shipped model can be trained further
(``psmnu adapt --from model.onnx``) when its training checkpoint is not at hand.

The exporter folds each batch norm into the convolution before it: the ONNX file holds the
folded weight under the convolution's name and the folded shift as ``<name>_bias``. The torch
model gets the folded weight, and its batch norm becomes the identity plus that shift (weight 1,
running mean 0, running variance ``1 - eps``), which is the same function in eval mode. Batch
statistics of such a model mean nothing, so it is trained with its batch norms frozen
(:func:`freeze_batch_norm`).
"""
from __future__ import annotations

import onnx
import torch
from onnx import numpy_helper

from .model import build_model

__all__ = ["freeze_batch_norm", "load_onnx_model"]

#: The export wrapper's attribute that holds the model (:class:`psmnu.export.ExportWrapper`).
_PREFIX = "model."


def load_onnx_model(path):
    """``(model in eval mode, metadata dict)`` from an ONNX file that ``psmnu export`` wrote.

    Raises
    ------
    ValueError
        If the file is not such a model (no PSMNU metadata, or a weight is missing or has
        another shape than the configuration's).
    """
    proto = onnx.load(str(path))
    meta = {p.key: p.value for p in proto.metadata_props}
    if "config" not in meta:
        raise ValueError(f"{path}: not a PSMNU model written by psmnu export (no 'config' metadata)")
    weights = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    overrides = {"max_disparity": int(meta["max_disparity"])} if "max_disparity" in meta else {}
    model = build_model(meta["config"], **overrides)
    state = model.state_dict()
    modules = dict(model.named_modules())
    out = {}
    for key, value in state.items():
        owner, _, leaf = key.rpartition(".")
        module = modules[owner]
        if isinstance(module, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            conv = owner.rpartition(".")[0] + "." + str(int(owner.rpartition(".")[2]) - 1)
            shift = weights.get(f"{_PREFIX}{conv}.weight_bias")
            if shift is None:
                raise ValueError(f"{path}: no folded shift for {owner}")
            out[key] = {"weight": torch.ones_like(value), "bias": torch.from_numpy(shift.copy()),
                        "running_mean": torch.zeros_like(value),
                        "running_var": torch.full_like(value, 1.0 - module.eps),
                        "num_batches_tracked": value}.get(leaf, value)
            continue
        w = weights.get(_PREFIX + key)
        if w is None or tuple(w.shape) != tuple(value.shape):
            raise ValueError(f"{path}: weight {key} is missing or of another shape "
                             f"({None if w is None else w.shape} against {tuple(value.shape)})")
        out[key] = torch.from_numpy(w.copy())
    model.load_state_dict(out)
    return model.eval(), meta


def freeze_batch_norm(model):
    """Put every batch norm of ``model`` in eval mode with its parameters fixed (call after
    ``model.train()``): the folded model's statistics are not the data's."""
    for m in model.modules():
        if isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            m.eval()
            for p in m.parameters():
                p.requires_grad_(False)
    return model
