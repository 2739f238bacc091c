"""The real-world check: a field pair with no ground truth, SGBM and SGBMP side by side.

The pair goes through exactly what ``hrstereo run`` does (:func:`hrstereo.pipeline.files.
process_pair`, with the folder's calibration), into ``OUT/realworld/<name>/sgbmp/``; SGBM then
runs on the same rectified views over the same range (the pipeline's ``num_disparities``). The
paper's field figures give each method's share of valid pixels, and so does this. Where the
folder has a calibration, SGBMP's depth is drawn beside them.
"""
from __future__ import annotations

import logging
import re
import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..io import read_pfm, write_disparity_preview, write_pfm
from ..pipeline.files import _IMAGE_EXT, PairSpec, _folder_calib, process_pair
from ..pipeline.load import load_pair
from .figures import (as_rgb, colour_disparity, disparity_key, fit_width, label_tile,
                      write_rgb_png)
from .methods import sgbm_disparity

_log = logging.getLogger(__name__)

#: Left/right name pairs, tried in order on the file's stem: im0/im1, left/right, _L_/_R_.
_SIDES = ((r"im0", "im1"), (r"(?i)left", "right"), (r"(?<![A-Za-z])L(?![a-z])", "R"))


def find_pair(folder):
    """``PairSpec`` of the one stereo pair in ``folder`` (with its calibration file if any).

    Raises
    ------
    ConfigError
        If the folder holds no left/right pair (im0/im1, left/right or ``_L_``/``_R_`` names).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"real-world folder {folder} does not exist")
    images = sorted(p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_EXT)
    names = {p.name: p for p in images}
    for pattern, right_word in _SIDES:
        for p in images:
            if re.search(pattern, p.stem):
                other = p.parent / (re.sub(pattern, right_word, p.stem, count=1) + p.suffix)
                if other.name in names and other != p:
                    return PairSpec(folder.name, p, other, _folder_calib(folder))
    raise ConfigError(f"no stereo pair in {folder}: expected im0/im1, left/right or _L_/_R_ "
                      "image names")


def run_realworld(folder, out, pipeline, tile_width=512, warmup=True):
    """Process the pair in ``folder`` with the pipeline and with SGBM; returns a summary dict.

    Writes ``OUT/<name>/sgbmp/`` (``hrstereo run``'s files), ``OUT/<name>/sgbm/disparity.pfm``
    (+ preview) and ``OUT/<name>/side_by_side.png`` (left, SGBM, SGBMP on one colour scale,
    and with a calibration SGBMP's depth on its own log scale, near in red as a large disparity
    is).
    With ``warmup``, the pipeline runs once untimed first, so the model session's start-up
    stays out of its time (as in the Middlebury table).
    """
    spec = find_pair(folder)
    base = Path(out) / spec.name
    pair = load_pair(spec.left, spec.right, spec.calib)
    if warmup:
        pipeline.process(pair.left, pair.right)
    side = process_pair(pipeline, spec, base / "sgbmp", pair=pair)
    t_sgbmp = side["timings_s"]["total"]  # the pipeline itself, not its file reads and writes
    num = int(side["num_disparities"])
    t0 = time.perf_counter()
    d_sgbm = sgbm_disparity(pair.left, pair.right, num)
    t_sgbm = time.perf_counter() - t0
    (base / "sgbm").mkdir(parents=True, exist_ok=True)
    write_pfm(base / "sgbm" / "disparity.pfm", d_sgbm)
    write_disparity_preview(base / "sgbm" / "disparity.png", d_sgbm, num)
    d_sgbmp = read_pfm(base / "sgbmp" / "disparity.pfm")  # inf = invalid; all below tests isfinite
    valid = {"sgbm": 100.0 * float(np.isfinite(d_sgbm).mean()),
             "sgbmp": 100.0 * float(np.isfinite(d_sgbmp).mean())}
    # One scale for the row ("disparity predictions inside a row are normalized"): the 1st..99th
    # percentile of both, so a few wild values do not wash the colours out.
    both = np.concatenate([d[np.isfinite(d)] for d in (d_sgbm, d_sgbmp)])
    lo, hi = (np.percentile(both, (1, 99)) if both.size else (0.0, float(num)))
    tiles = []
    for img, text in ((as_rgb(pair.left), spec.name),
                      (colour_disparity(d_sgbm, lo, hi), f"SGBM {valid['sgbm']:.1f}% valid"),
                      (colour_disparity(d_sgbmp, lo, hi), f"SGBMP {valid['sgbmp']:.1f}% valid")):
        t = fit_width(img, tile_width)
        label_tile(t, text, 0.6)
        tiles.append(t)
    keys = [disparity_key(sum(t.shape[1] for t in tiles), lo, hi)]
    depth_scale = None
    if pair.calibration is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            z = pair.calibration.depth(np.where(np.isfinite(d_sgbmp), d_sgbmp, np.nan))
        finite = z[np.isfinite(z) & (z > 0)]
        if finite.size:
            near, far = (float(v) for v in np.percentile(finite, (1, 99)))
            # colours by -log z: near red and far blue, as in the disparity tiles, and a log
            # scale, since a linear one spends its colours on the few far pixels
            with np.errstate(invalid="ignore", divide="ignore"):
                t = fit_width(colour_disparity(-np.log(z), -np.log(far), -np.log(near)),
                              tile_width)
            label_tile(t, "SGBMP depth", 0.6)
            tiles.append(t)
            keys.append(disparity_key(t.shape[1], far, near, "m (log)"))
            depth_scale = [near, far]
    row = np.concatenate(tiles, axis=1)
    write_rgb_png(base / "side_by_side.png",
                  np.concatenate([row, np.concatenate(keys, axis=1)], axis=0))
    _log.info("%s: SGBM %.1f%% valid in %.2f s, SGBMP %.1f%% valid in %.2f s (whole pipeline)",
              spec.name, valid["sgbm"], t_sgbm, valid["sgbmp"], t_sgbmp)
    return {"name": spec.name, "left": str(spec.left), "right": str(spec.right),
            "calibration": str(spec.calib) if spec.calib else None,
            "size": side["size"], "num_disparities": num,
            "valid_pct": valid, "time": {"sgbm": t_sgbm, "sgbmp": t_sgbmp},
            "scale": [float(lo), float(hi)], "depth_scale_m": depth_scale,
            "figure": f"{spec.name}/side_by_side.png"}
