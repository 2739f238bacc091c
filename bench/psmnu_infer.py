"""PSMNU inference benchmark: onnxruntime (CPU EP) vs torch eager, per configuration, size and precision.

Each measurement runs in its own child process so its peak resident memory (VmHWM) is its own;
onnxruntime uses 2 intra-op threads with spinning off, torch eager 2 threads, same input. Training
(runs/train.pid) is paused with SIGSTOP for the duration and resumed with SIGCONT.

    python bench/psmnu_infer.py --checkpoint runs/small/last.pt --sizes 384x512 768x1024 --precisions fp32 int8

The paper configuration runs with random weights (its speed does not depend on them).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from _record import commit, machine, peak_rss_mb, training_paused, write_json

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")


def _child(engine, path, h, w, repeats, threads):
    rng = np.random.default_rng(0)
    left, right = (rng.standard_normal((1, 3, h, w)).astype(np.float32) for _ in range(2))
    if engine == "torch":
        import torch
        torch.set_num_threads(threads)
        torch.set_flush_denormal(True)
        from psmnu.export import load_trained
        from psmnu.model import build_model
        model = load_trained(path)[0] if path.endswith(".pt") else build_model(path).eval()
        tl, tr = torch.from_numpy(left), torch.from_numpy(right)

        def run():
            with torch.no_grad():
                model(tl, tr)
    else:
        from psmnu.export import ort_session
        sess = ort_session(path, threads)

        def run():
            sess.run(None, {"left": left, "right": right})
    run()  # warm-up: first-run allocations and kernel selection
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        run()
        times.append(time.perf_counter() - t)
    print(json.dumps({"seconds": float(np.median(times)), "peak_rss_mb": peak_rss_mb()}))


def _measure(engine, path, h, w, repeats, threads):
    cmd = [sys.executable, __file__, "--child", engine, path, str(h), str(w), str(repeats), str(threads)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        return {"error": res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "failed"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def _onnx_for(config, source, h, w, precision, cache):
    """Export (once per run) the ONNX file for this configuration/size/precision; returns its path."""
    import torch
    from psmnu.export import export_onnx, load_trained
    from psmnu.model import build_model
    base = os.path.join(cache, f"{config}_{h}x{w}.onnx")
    if not os.path.exists(base):
        torch.set_num_threads(2)
        model = load_trained(source)[0] if source.endswith(".pt") else build_model(source).eval()
        export_onnx(model, base, (h, w), 18, {"config": config})
    if precision == "fp32":
        return base
    from psmnu import quantize
    out = base[:-5] + f".{precision}.onnx"
    if not os.path.exists(out):
        if precision == "int8":
            quantize.to_int8(base, out, quantize.calibration_pairs((h, w), n=2))
        else:
            quantize.to_fp16(base, out)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    p.add_argument("--checkpoint", default=None, help="trained small checkpoint (else random weights)")
    p.add_argument("--configs", nargs="+", default=["small", "paper"])
    p.add_argument("--sizes", nargs="+", default=["384x512", "768x1024"])
    p.add_argument("--precisions", nargs="+", default=["fp32", "int8"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--pause-pid-file", default=os.path.join(HERE, "..", "runs", "train.pid"))
    p.add_argument("--json", default=os.path.join(RESULTS, "psmnu.json"))
    opts = p.parse_args(argv)
    if opts.child:
        e, path, h, w, r, t = opts.child
        return _child(e, path, int(h), int(w), int(r), int(t))
    rows = []
    # A fresh export each run: a cached file would hide changes to the model or the exporter.
    with tempfile.TemporaryDirectory() as cache, training_paused(opts.pause_pid_file) as paused:
        if paused:
            print("paused the training process", file=sys.stderr)
        for config in opts.configs:
            source = opts.checkpoint if (config == "small" and opts.checkpoint) else config
            for size in opts.sizes:
                h, w = (int(v) for v in size.split("x"))
                r = _measure("torch", source, h, w, opts.repeats, opts.threads)
                rows.append({"config": config, "size": size, "engine": "torch", "precision": "fp32", **r})
                for prec in opts.precisions:
                    try:
                        path = _onnx_for(config, source, h, w, prec, cache)
                        r = _measure("onnxruntime", path, h, w, opts.repeats, opts.threads)
                    except Exception as exc:  # a precision that does not convert is a result too
                        r = {"error": f"{type(exc).__name__}: {str(exc)[:200]}"}
                    rows.append({"config": config, "size": size, "engine": "onnxruntime", "precision": prec, **r})
                    print(rows[-1], file=sys.stderr)
    torch_s = {(r["config"], r["size"]): r.get("seconds") for r in rows if r["engine"] == "torch"}
    for r in rows:  # the peer is torch eager on the same configuration and input, same run
        peer = torch_s.get((r["config"], r["size"]))
        if "seconds" in r and peer:
            r["x_torch"] = r["seconds"] / peer
    print(f"{'config':7s} {'size':9s} {'engine':12s} {'prec':5s} {'seconds':>8s} {'x torch':>8s} {'peak MB':>8s}")
    for r in rows:
        if "error" in r:
            print(f"{r['config']:7s} {r['size']:9s} {r['engine']:12s} {r['precision']:5s}  error: {r['error']}")
        else:
            ratio = f"{r['x_torch']:8.2f}" if "x_torch" in r else f"{'-':>8s}"
            print(f"{r['config']:7s} {r['size']:9s} {r['engine']:12s} {r['precision']:5s} "
                  f"{r['seconds']:8.3f} {ratio} {r['peak_rss_mb']:8.0f}")
    write_json(opts.json, {"threads": opts.threads, "spinning": False,
                           "checkpoint": opts.checkpoint, "training_paused": paused,
                           "commit": commit(), "machine": machine(), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
