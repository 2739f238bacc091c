"""Bytes and write time per pair of each output file and format, on the 4K demo scene (issue 16:
a 4K pair wrote about 300 MB, against 35 MB of raw images).

One pipeline run (the demo's scene and rig, default guide), then ``write_outputs`` into a fresh
folder per choice, timed; each file's size is listed. The peer is the raw pair itself, as the
service stores it (two lossless PNGs).

    python bench/outputs.py                 # about a minute
    python bench/outputs.py --size 1028x752
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from _record import commit, machine, training_paused, write_json

def choices():
    from hrstereo.service.config import PipelineSection
    onboard = PipelineSection()  # the service's default, whatever it is today
    return {
        "every file, PFM (run's and batch's default)": dict(files=None, float_format="pfm",
                                                             ply=True),
        "every file, TIFF": dict(files=None, float_format="tiff", ply=True),
        "every file but the cloud, TIFF": dict(files=None, float_format="tiff", ply=False),
        f"the service's default: {', '.join(onboard.outputs)} ({onboard.float_format})": dict(
            files=tuple(onboard.outputs), float_format=onboard.float_format, ply=onboard.ply),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="4112x3008")
    ap.add_argument("--json", default="bench/results/outputs.json")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))
    from hrstereo.demo import _DEMO_BASELINE, _DEMO_F, DEMO_SEED
    from hrstereo.io import Calibration
    from hrstereo.pipeline import OutputSpec, Pipeline, write_outputs
    from hrstereo.synthetic import make_scene
    scene = make_scene(h, w, seed=DEMO_SEED)
    calib = Calibration(_DEMO_F * w / 4112, (w - 1) / 2, (h - 1) / 2, (w - 1) / 2, _DEMO_BASELINE)
    rows = {}
    with training_paused(), tempfile.TemporaryDirectory() as tmp:
        r = Pipeline().process(scene.left, scene.right, calib)
        raw = 0
        for name, img in (("im0.png", scene.left), ("im1.png", scene.right)):
            ok, buf = cv2.imencode(".png", img[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                                          cv2.IMWRITE_PNG_STRATEGY,
                                                          cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY])
            raw += buf.size
        for label, c in choices().items():
            out = Path(tmp) / label.split(":")[0].replace(" ", "_").replace(",", "")
            spec = OutputSpec(c["files"], c["float_format"])
            t0 = time.perf_counter()
            side = write_outputs(out, r, scene.left, ply=c["ply"], spec=spec)
            dt = time.perf_counter() - t0
            sizes = {f.name: f.stat().st_size for f in sorted(out.iterdir())}
            rows[label] = {"write_s": round(dt, 3), "total_mb": round(sum(sizes.values()) / 1e6, 2),
                           "x_raw": round(sum(sizes.values()) / raw, 2),
                           "files_mb": {k: round(v / 1e6, 2) for k, v in sizes.items()},
                           "written": side["files"]}
            print(f"  {label}: {rows[label]['total_mb']} MB in {dt:.2f} s", file=sys.stderr)
    print(f"\n{w}x{h}; the raw pair as the service stores it: {raw / 1e6:.1f} MB\n")
    print("| outputs | MB per pair | x raw pair | write s |")
    print("|---|---:|---:|---:|")
    for label, row in rows.items():
        print(f"| {label} | {row['total_mb']} | {row['x_raw']} | {row['write_s']} |")
    print("\nper file (MB):")
    for label, row in rows.items():
        print(f"  {label}: " + ", ".join(f"{k} {v}" for k, v in row["files_mb"].items()))
    write_json(args.json, {"size": [w, h], "raw_pair_mb": round(raw / 1e6, 2), "rows": rows,
                           "commit": commit(), "machine": machine(opencv=cv2.__version__,
                                                                  numpy=np.__version__)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
