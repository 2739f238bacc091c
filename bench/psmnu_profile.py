"""Where PSMNU's inference time goes: per-operator time in onnxruntime (CPU EP) and torch eager.

Answers the issue's question of what, if anything, makes the exported graph slower than torch. Both
engines run the same model (random weights unless a checkpoint is given) on the same input with 2
threads; each engine's operators are put in the same few groups (3-D convolution, transposed 3-D
convolution, 2-D convolution, cost-volume construction, resize, softmax/regression, the rest) and
the table gives seconds per forward pass in each, side by side, with the onnxruntime/torch ratio.
Training (runs/train.pid) is paused for the duration.

    python bench/psmnu_profile.py --config paper --size 384x512
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from _record import commit, machine, training_paused, write_json

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
# 3-D convolutions include the transposed ones: torch's profiler names both the same way.
GROUPS = ("conv3d", "conv2d", "cost_volume", "resize", "regression", "other")
_REGRESSION_ONNX = ("Softmax", "ReduceSum", "ReduceMax", "Mul", "Exp", "Sub", "Div")
_REGRESSION_TORCH = ("softmax", "aten::sum", "aten::mul", "aten::amax", "aten::exp", "aten::sub", "aten::div")


def _group_onnx(op, rank):
    if op in ("Conv", "FusedConv", "ConvTranspose"):
        return "conv3d" if rank == 5 else "conv2d"
    if op in ("Pad", "Slice", "Concat", "Unsqueeze"):
        return "cost_volume"
    if op == "Resize":
        return "resize"
    if op in _REGRESSION_ONNX:
        return "regression"
    return "other"


def _group_torch(name, rank):
    n = name.lower()
    if "conv" in n:
        return "conv3d" if rank == 5 else "conv2d"
    if any(k in n for k in ("aten::pad", "constant_pad", "aten::slice", "aten::cat", "aten::stack")):
        return "cost_volume"
    if "upsample" in n or "interpolate" in n:
        return "resize"
    if any(k in n for k in _REGRESSION_TORCH):
        return "regression"
    return "other"


def _onnx_profile(path, left, right, repeats, threads):
    from psmnu.export import ort_session
    feeds = {"left": left, "right": right}
    with tempfile.TemporaryDirectory() as tmp:
        sess = ort_session(path, threads, profile_prefix=os.path.join(tmp, "ort"))
        sess.run(None, feeds)  # warm-up: profiled too, and counted in the per-run average below
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            sess.run(None, feeds)
            runs.append(time.perf_counter() - t)
        with open(sess.end_profiling()) as f:
            events = json.load(f)
    per = collections.Counter()
    ops = collections.Counter()
    for e in events:
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
            continue
        args = e.get("args", {})
        op = args.get("op_name", "?")
        shapes = args.get("output_type_shape") or [{}]
        rank = len(next(iter(shapes[0].values()), [])) if shapes and shapes[0] else 0
        per[_group_onnx(op, rank)] += e["dur"] * 1e-6
        ops[op] += e["dur"] * 1e-6
    n = repeats + 1
    return {k: v / n for k, v in per.items()}, {k: v / n for k, v in ops.most_common(8)}, float(np.median(runs))


def _torch_profile(model, left, right, repeats, threads):
    import torch
    from torch.profiler import ProfilerActivity, profile
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    tl, tr = torch.from_numpy(left), torch.from_numpy(right)
    with torch.no_grad():
        model(tl, tr)
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            model(tl, tr)
            runs.append(time.perf_counter() - t)
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            for _ in range(repeats):
                model(tl, tr)
    per = collections.Counter()
    ops = collections.Counter()
    for ev in prof.key_averages(group_by_input_shape=True):
        shapes = [s for s in (ev.input_shapes or []) if s]
        rank = len(shapes[0]) if shapes else 0
        # Self time, so nested aten calls are not counted twice.
        per[_group_torch(ev.key, rank)] += ev.self_cpu_time_total * 1e-6
        ops[ev.key] += ev.self_cpu_time_total * 1e-6
    return {k: v / repeats for k, v in per.items()}, {k: v / repeats for k, v in ops.most_common(8)}, float(np.median(runs))


def _child(config, checkpoint, h, w, repeats, threads):
    import torch
    from psmnu.export import export_onnx, load_trained
    from psmnu.model import build_model
    torch.manual_seed(0)
    model = load_trained(checkpoint)[0] if checkpoint else build_model(config).eval()
    rng = np.random.default_rng(0)
    left, right = (rng.standard_normal((1, 3, h, w)).astype(np.float32) for _ in range(2))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "m.onnx")
        torch.set_num_threads(threads)
        export_onnx(model, path, (h, w), 18, {"config": config})
        onnx_groups, onnx_ops, onnx_s = _onnx_profile(path, left, right, repeats, threads)
    torch_groups, torch_ops, torch_s = _torch_profile(model, left, right, repeats, threads)
    print(json.dumps({"onnxruntime": {"groups": onnx_groups, "top_ops": onnx_ops, "seconds": onnx_s},
                      "torch": {"groups": torch_groups, "top_ops": torch_ops, "seconds": torch_s}}))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--config", default="small")
    p.add_argument("--checkpoint", default="", help="trained checkpoint (else random weights)")
    p.add_argument("--size", default="384x512")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--pause-pid-file", default=os.path.join(HERE, "..", "runs", "train.pid"))
    p.add_argument("--json", default=None, help="default: bench/results/psmnu_profile_<config>_<size>.json")
    opts = p.parse_args(argv)
    h, w = (int(v) for v in opts.size.split("x"))
    if opts.child:
        return _child(opts.config, opts.checkpoint, h, w, opts.repeats, opts.threads)
    cmd = [sys.executable, __file__, "--child", "--config", opts.config, "--checkpoint", opts.checkpoint,
           "--size", opts.size, "--repeats", str(opts.repeats), "--threads", str(opts.threads)]
    with training_paused(opts.pause_pid_file) as paused:
        res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        print(res.stderr, file=sys.stderr)
        return 1
    out = json.loads(res.stdout.strip().splitlines()[-1])
    o, t = out["onnxruntime"]["groups"], out["torch"]["groups"]
    print(f"PSMNU {opts.config} at {opts.size}, {opts.threads} threads (seconds per forward pass)")
    print(f"{'group':16s} {'onnxruntime':>12s} {'torch':>8s} {'ratio':>7s}")
    for g in GROUPS:
        a, b = o.get(g, 0.0), t.get(g, 0.0)
        print(f"{g:16s} {a:12.3f} {b:8.3f} {(a / b if b else float('nan')):7.2f}")
    a, b = out["onnxruntime"]["seconds"], out["torch"]["seconds"]
    print(f"{'wall (median)':16s} {a:12.3f} {b:8.3f} {a / b:7.2f}")
    for eng in ("onnxruntime", "torch"):
        print(f"top {eng} ops: " + ", ".join(f"{k} {v:.3f}" for k, v in out[eng]["top_ops"].items()))
    path = opts.json or os.path.join(RESULTS, f"psmnu_profile_{opts.config}_{opts.size}.json")
    write_json(path, {"config": opts.config, "size": opts.size, "threads": opts.threads,
                      "checkpoint": opts.checkpoint or None, "training_paused": paused,
                      "commit": commit(), "machine": machine(), **out})
    return 0


if __name__ == "__main__":
    sys.exit(main())
