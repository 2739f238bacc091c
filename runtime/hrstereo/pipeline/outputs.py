"""One folder per pair: every product written atomically, the JSON sidecar last.

The sidecar (``result.json``) is written only after every other file, so its presence means the
pair is complete; ``hrstereo batch`` resumes on that.
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import logging
import platform
import time
from pathlib import Path

import cv2
import numpy as np

from .. import __version__
from ..io import atomic_write, write_depth_png, write_disparity_preview, write_pfm, write_ply
from ..io.atomic import discard_written
from ..io.images import write_png
from .depth import CLOUD_FRAME, point_cloud_pixels

_log = logging.getLogger(__name__)

#: Mask PNGs: 255 where the property holds, 0 elsewhere.
MASK_ON = 255
SIDECAR = "result.json"
#: result.json's layout version: 2 added created_utc, the depth entry and the resolved matcher
SCHEMA_VERSION = 2
#: depth.png holds uint16 millimetres: deeper valid pixels are stored as 0 (invalid)
DEPTH_PNG_MAX_M = 65.535
FILES = {"disparity": "disparity.pfm", "preview": "disparity.png", "sigma": "sigma.pfm",
         "valid": "valid.png", "occlusion": "occlusion.png", "confidence": "confidence.pfm",
         "confidence_preview": "confidence.png", "dense": "disparity_dense.pfm",
         "depth_png": "depth.png", "depth": "depth.pfm", "cloud": "cloud.ply"}


def _write_mask(path, mask):
    write_png(path, np.where(mask, MASK_ON, 0).astype(np.uint8))


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if not np.isfinite(v) else float(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def _remove_stale(out, written):
    """Remove the products of an earlier run that this one did not write again."""
    keep = {FILES[k] for k in written}
    for name in FILES.values():
        if name not in keep:
            (out / name).unlink(missing_ok=True)


def _write_products(out, result, left, ply, written):
    """Every product file; appends each one's key to ``written`` as soon as it exists."""
    d = result.disparity
    valid = np.isfinite(d)

    def put(key, write, *args):
        try:
            write(out / FILES[key], *args)
        except OSError as e:
            e.filename = e.filename or str(out / FILES[key])
            raise
        written.append(key)

    put("disparity", write_pfm, d)
    put("preview", write_disparity_preview, d, result.num_disparities)
    put("sigma", write_pfm, result.sigma)
    put("valid", _write_mask, valid)
    put("occlusion", _write_mask, result.occlusion)
    if result.confidence is not None:
        put("confidence", write_pfm, result.confidence)
        put("confidence_preview", write_disparity_preview, result.confidence, 1.0)
    dense = result.disparity_dense
    if dense is not None and np.count_nonzero(np.isfinite(dense)) > np.count_nonzero(valid):
        put("dense", write_pfm, dense)
    if result.depth is not None:
        put("depth_png", write_depth_png, result.depth)
        put("depth", write_pfm, result.depth, np.nan)  # NaN = invalid (REP 117), not inf
        if ply:
            pts, cols, pix = point_cloud_pixels(result.depth, result.calibration, left)
            put("cloud", write_ply, pts, cols, None,
                (CLOUD_FRAME, f"software: hrstereo {__version__}",
                 "u, v: the point's pixel (column, row) in the rectified left image"), pix)
    elif ply:
        _log.warning("no calibration: no depth and no point cloud for %s", out)


def write_outputs(folder, result, left=None, *, params=None, inputs=None, ply=False, extra=None):
    """Write a :class:`Result` as files in ``folder`` (created); returns the sidecar dict.

    Files: ``disparity.pfm`` (inf = invalid), ``disparity.png`` (preview), ``sigma.pfm``,
    ``valid.png`` and ``occlusion.png`` (255 = yes), ``confidence.pfm`` (every matched pixel,
    inf where none) and its preview ``confidence.png``, ``disparity_dense.pfm`` (every matched
    pixel, only when the confidence threshold removed some), and with a calibration ``depth.png``
    (uint16 mm, 0 = invalid), ``depth.pfm`` (float32 m, NaN = invalid) and, if ``ply``, ``cloud.ply`` (valid
    pixels, coloured from ``left``); then ``result.json``.

    Parameters
    ----------
    folder : str or os.PathLike
    result : Result
    left : (H, W[, 3]) ndarray, optional
        Left view, for the point cloud's colours.
    params : dict, optional
        The pipeline's parameters (:meth:`Pipeline.describe`).
    inputs : dict, optional
        Input file names, recorded in the sidecar.
    ply : bool
        Also write the point cloud (needs a calibration).
    extra : dict, optional
        More sidecar entries (for example errors against a ground truth).
    """
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # the folder stops claiming to be complete, but an earlier run's products stay until this
    # run's are all written (a re-run that hits a full disk does not lose them)
    (out / SIDECAR).unlink(missing_ok=True)
    written = []
    try:
        _write_products(out, result, left, ply, written)
    except OSError as e:  # a full or read-only disk: leave nothing of this run behind
        _undo(out, written, e)
    d = result.disparity
    valid = np.isfinite(d)
    dense = result.disparity_dense
    calib = result.calibration
    z = result.depth
    depth_entry = None if z is None else {
        "max_depth_m": result.meta.get("max_depth_m"),
        "disparity_floor_px": result.meta.get("disparity_floor"),
        "valid_pct": round(100.0 * float(np.isfinite(z).mean()), 3),
        "png_clipped_pixels": int(np.count_nonzero(np.isfinite(z) & (z > DEPTH_PNG_MAX_M))),
    }
    sidecar = {
        "schema_version": SCHEMA_VERSION,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "software": {"hrstereo": __version__, "python": platform.python_version(),
                     "numpy": np.__version__, "opencv": cv2.__version__},
        "inputs": inputs or {},
        "size": [int(d.shape[1]), int(d.shape[0])],
        "num_disparities": result.num_disparities,
        "valid_pct": round(100.0 * float(valid.mean()), 3),
        "confidence": {"min_confidence": result.meta.get("min_confidence"),
                       "kept_pct": round(100.0 * result.meta.get("confidence_kept", 1.0), 3),
                       "dense_valid_pct": round(100.0 * float(np.isfinite(
                           d if dense is None else dense).mean()), 3)},
        "occlusion_pct": round(100.0 * float(result.occlusion.mean()), 3),
        "timings_s": {k: round(v, 4) for k, v in result.timings.items()},
        "guide": {k: v for k, v in result.meta.items()
                  if k not in ("min_confidence", "confidence_kept", "max_depth_m",
                               "disparity_floor")},
        "depth": depth_entry,
        "write_s": None,
        "calibration": dataclasses.asdict(calib) if calib is not None else None,
        "params": params or {},
        "params_sha256": params_digest(params) if params else None,
        "files": {k: FILES[k] for k in written},
        **(extra or {}),
    }
    sidecar["write_s"] = round(time.perf_counter() - t0, 4)
    sidecar = _jsonable(sidecar)
    try:
        with atomic_write(out / SIDECAR, "w") as f:
            json.dump(sidecar, f, indent=2)
    except OSError as e:
        e.filename = e.filename or str(out / SIDECAR)
        _undo(out, written, e)
    _remove_stale(out, written)
    return sidecar


def params_digest(params):
    """SHA-256 of the resolved parameters (:meth:`Pipeline.describe`, the model's hash in it),
    without the execution providers (where it ran, not what it computed): two runs with the same
    digest give the same outputs, which is what resuming a batch relies on."""
    import hashlib
    kept = {k: v for k, v in params.items() if k != "providers"}
    text = json.dumps(_jsonable(kept), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _undo(out, written, e):
    discard_written([out / FILES[key] for key in written], e, "this pair", out)
