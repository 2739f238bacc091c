"""fp16 conversion and int8 static QDQ quantisation of an exported PSMNU, each measured.

Both are reported against the fp32 ONNX model on the same real pair (disparity difference and
median time with 2 threads on the CPU execution provider), or reported as not working with the
error onnxruntime gives. fp16 targets GPU execution providers; on the CPU provider it is measured
only to say whether it runs at all.
"""
from __future__ import annotations

import logging
import time

import numpy as np
import onnx

from .export import ort_session

__all__ = ["to_fp16", "to_int8", "measure", "report_variants"]

_log = logging.getLogger(__name__)


def to_fp16(path, out):
    from onnxruntime.transformers.float16 import convert_float_to_float16

    model = convert_float_to_float16(onnx.load(path), keep_io_types=True)
    onnx.save(model, out)
    return out


class _Reader:
    """Calibration feed for onnxruntime's static quantiser: a list of (left, right) pairs."""

    def __init__(self, pairs):
        self._it = iter([{"left": l, "right": r} for l, r in pairs])

    def get_next(self):
        return next(self._it, None)

    def rewind(self):  # pragma: no cover - called by some onnxruntime versions only
        pass


def calibration_pairs(size, n=4):
    """Synthetic training-style pairs (never evaluation data) for int8 calibration."""
    from .data import Synthetic
    ds = Synthetic(size=size, seed=4242)
    out = []
    for k in range(n):
        s = ds.get(k)
        out.append((s["left"][None].numpy(), s["right"][None].numpy()))
    return out


def to_int8(path, out, pairs, conv_only=True):
    """Static QDQ int8 (per-channel weights, MinMax calibration).

    ``conv_only`` quantises only the 2D/3D (transposed) convolutions and keeps the soft-argmin and
    resizes in float: the regression multiplies probabilities by disparity indices, which a uint8
    activation grid cannot resolve to 1e-1 px.
    """
    from onnxruntime.quantization import (CalibrationMethod, QuantFormat, QuantType,
                                          quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    pre = out + ".pre.onnx"
    quant_pre_process(path, pre, skip_symbolic_shape=True)
    quantize_static(pre, out, _Reader(pairs), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    calibrate_method=CalibrationMethod.MinMax,
                    op_types_to_quantize=["Conv", "ConvTranspose"] if conv_only else None)
    return out


def measure(path, pair, reference=None, threads=2, repeats=3):
    """(median seconds, outputs, max and mean |disparity - reference|) for one ONNX file."""
    sess = ort_session(path, threads)
    feed = {"left": pair[0], "right": pair[1]}
    outs = sess.run(["disparity", "log_variance"], feed)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        sess.run(["disparity", "log_variance"], feed)
        times.append(time.perf_counter() - t)
    diff = (None, None)
    if reference is not None:
        e = np.abs(outs[0].astype(np.float64) - reference)
        diff = (float(e.max()), float(e.mean()))
    return float(np.median(times)), outs, diff


def report_variants(path, pair, fp16=True, int8=True, threads=2):
    """Print and return fp32 / fp16 / int8 accuracy and speed; failures are reported, not hidden."""
    t32, outs, _ = measure(path, pair, threads=threads)
    ref = outs[0].astype(np.float64)
    rows = {"fp32": {"seconds": t32, "max_abs_px": 0.0, "mean_abs_px": 0.0}}
    variants = []
    if fp16:
        variants.append(("fp16", lambda: to_fp16(path, path[:-5] + ".fp16.onnx")))
    if int8:
        size = pair[0].shape[-2:]
        variants.append(("int8", lambda: to_int8(path, path[:-5] + ".int8.onnx", calibration_pairs(size))))
    for name, make in variants:
        try:
            out = make()
            t, _, (mx, mean) = measure(out, pair, ref, threads)
            rows[name] = {"seconds": t, "max_abs_px": mx, "mean_abs_px": mean, "path": out}
        except Exception as e:  # report any conversion/runtime failure plainly
            _log.warning("%s variant does not work: %s", name, e)
            rows[name] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
    for name, r in rows.items():
        if "error" in r:
            print(f"{name:5s} does not work: {r['error']}")
        else:
            print(f"{name:5s} {r['seconds']:.3f} s  |disp - fp32| max {r['max_abs_px']:.3f} px, "
                  f"mean {r['mean_abs_px']:.4f} px")
    return rows
