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
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import __version__
from ..checks import check_choice
from ..errors import ConfigError
from ..io import (atomic_write, write_depth_png, write_disparity_preview, write_float_tiff,
                  write_pfm, write_ply)
from ..io.atomic import discard_written
from ..io.images import depth_png_mm, write_png
from .depth import CLOUD_FRAME, point_cloud_pixels

_log = logging.getLogger(__name__)

#: Mask PNGs: 255 where the property holds, 0 elsewhere.
MASK_ON = 255
SIDECAR = "result.json"
#: result.json's layout version: 2 added created_utc, the depth entry and the resolved matcher
SCHEMA_VERSION = 2
FILES = {"disparity": "disparity.pfm", "preview": "disparity.png", "sigma": "sigma.pfm",
         "valid": "valid.png", "occlusion": "occlusion.png", "confidence": "confidence.pfm",
         "confidence_preview": "confidence.png", "dense": "disparity_dense.pfm",
         "depth_png": "depth.png", "depth": "depth.pfm", "cloud": "cloud.ply",
         "rectified_left": "left_rectified.png"}
#: Written only when asked for by name (not in "every file")
ON_REQUEST = ("rectified_left",)
#: The float maps, written as PFM or as LZW float TIFF (``float_format``).
FLOAT_MAPS = ("disparity", "sigma", "confidence", "dense", "depth")
FLOAT_FORMATS = ("pfm", "tiff")


@dataclass(frozen=True)
class OutputSpec:
    """What :func:`write_outputs` writes: ``files``, keys of :data:`FILES` (None: every one
    that applies; ``result.json`` always; the cloud whenever ``ply`` asks for it), and ``float_format``, "pfm" (Middlebury, inf =
    invalid disparity) or "tiff" (float32 LZW, lossless, NaN = invalid, about a tenth of the
    bytes)."""

    files: tuple | None = None
    float_format: str = "pfm"

    def __post_init__(self):
        if self.files is not None:
            files = (self.files,) if isinstance(self.files, str) else tuple(self.files)
            unknown = [f for f in files if f not in FILES]
            if unknown:
                raise ConfigError(f"unknown output {unknown[0]!r}; choose from "
                                  f"{', '.join(FILES)}")
            object.__setattr__(self, "files", files)
        check_choice("OutputSpec.float_format", self.float_format, FLOAT_FORMATS)

    def name(self, key):
        """The file name of product ``key`` in this format."""
        if key in FLOAT_MAPS and self.float_format == "tiff":
            return FILES[key][:-len(".pfm")] + ".tiff"
        return FILES[key]

    def wants(self, key):
        return key in self.files if self.files is not None else key not in ON_REQUEST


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


def _remove_stale(out, written, spec):
    """Remove the products of an earlier run (in either float format) not written again."""
    keep = {spec.name(k) for k in written}
    every = {n for f in FLOAT_FORMATS for n in map(OutputSpec(float_format=f).name, FILES)}
    for name in every - keep:
        (out / name).unlink(missing_ok=True)


def _write_products(out, result, left, ply, written, spec, rectified=False):
    """Every product file ``spec`` wants; appends each one's key to ``written`` as soon as it
    exists."""
    d = result.disparity
    valid = np.isfinite(d)
    tiff = spec.float_format == "tiff"
    ply = ply or (spec.files is not None and "cloud" in spec.files)  # named: asked for

    def put(key, write, *args):
        if not spec.wants(key) and key != "cloud":  # ply asks for the cloud itself
            return
        try:
            write(out / spec.name(key), *args)
        except OSError as e:
            e.filename = e.filename or str(out / spec.name(key))
            raise
        written.append(key)

    def put_map(key, array, invalid=np.inf):  # TIFF stores NaN as it is; PFM as ``invalid``
        put(key, write_float_tiff, array) if tiff else put(key, write_pfm, array, invalid)

    put_map("disparity", d)
    put("preview", write_disparity_preview, d, result.num_disparities)
    put_map("sigma", result.sigma)
    put("valid", _write_mask, valid)
    put("occlusion", _write_mask, result.occlusion)
    if result.confidence is not None:
        put_map("confidence", result.confidence)
        put("confidence_preview", write_disparity_preview, result.confidence, 1.0)
    dense = result.disparity_dense
    if dense is not None and np.count_nonzero(np.isfinite(dense)) > np.count_nonzero(valid):
        put_map("dense", dense)
    if result.depth is not None:
        put("depth_png", write_depth_png, result.depth)
        put_map("depth", result.depth, np.nan)  # NaN = invalid (REP 117), not inf
        if ply:
            pts, cols, pix = point_cloud_pixels(result.depth, result.calibration, left)
            put("cloud", write_ply, pts, cols, None,
                (CLOUD_FRAME, f"software: hrstereo {__version__}",
                 "u, v: the point's pixel (column, row) in the rectified left image"), pix)
    elif ply:
        _log.warning("no calibration: no depth and no point cloud for %s", out)
    if rectified and left is not None:  # the raw pair was rectified here: what was matched
        put("rectified_left", write_png,
            left if left.ndim == 2 else np.ascontiguousarray(left[..., ::-1]))


def write_outputs(folder, result, left=None, *, params=None, inputs=None, ply=False, extra=None,
                  spec=OutputSpec(), rectified=False):
    """Write a :class:`Result` as files in ``folder`` (created); returns the sidecar dict.

    Files: ``disparity.pfm`` (inf = invalid), ``disparity.png`` (preview), ``sigma.pfm``,
    ``valid.png`` and ``occlusion.png`` (255 = yes), ``confidence.pfm`` (every matched pixel,
    inf where none) and its preview ``confidence.png``, ``disparity_dense.pfm`` (every matched
    pixel, only when the confidence threshold removed some), and with a calibration ``depth.png``
    (uint16 mm, 0 = invalid), ``depth.pfm`` (float32 m, NaN = invalid) and, if ``ply``, ``cloud.ply`` (valid
    pixels, coloured from ``left``); ``left_rectified.png`` when ``spec`` names it and the raw
    pair was ``rectified`` here; then ``result.json``.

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
        _write_products(out, result, left, ply, written, spec, rectified)
    except OSError as e:  # a full or read-only disk: leave nothing of this run behind
        _undo(out, written, e, spec)
    d = result.disparity
    valid = np.isfinite(d)
    dense = result.disparity_dense
    calib = result.calibration
    z = result.depth
    depth_entry = None if z is None else {
        "max_depth_m": result.meta.get("max_depth_m"),  # null: no limit
        "valid_pct": round(100.0 * float(np.isfinite(z).mean()), 3),
        "png_clipped_pixels": depth_png_mm(z)[1],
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
                       "disparity_floor_px": result.meta.get("disparity_floor"),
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
        "params_sha256": params_digest(params, spec, ply) if params else None,
        "files": {k: spec.name(k) for k in written},
        **(extra or {}),
    }
    sidecar["write_s"] = round(time.perf_counter() - t0, 4)
    sidecar = _jsonable(sidecar)
    try:
        with atomic_write(out / SIDECAR, "w") as f:
            json.dump(sidecar, f, indent=2)
    except OSError as e:
        e.filename = e.filename or str(out / SIDECAR)
        _undo(out, written, e, spec)
    _remove_stale(out, written, spec)
    return sidecar


def params_digest(params, spec=None, ply=False):
    """SHA-256 of what decides a pair's files: the resolved parameters (:meth:`Pipeline.describe`)
    and the model's hash, the files and format chosen, ``ply`` and the hrstereo version; not
    where or how fast it ran (threads, execution providers, the model's path). Resuming a batch
    skips a pair only when its digest is the same."""
    import hashlib
    kept = {k: v for k, v in params.items() if k not in ("providers", "guidance")}
    kept["model"] = {"sha256": (params.get("model") or {}).get("sha256")}
    spec = spec or OutputSpec()
    kept["outputs"] = {"files": list(spec.files) if spec.files is not None else None,
                       "float_format": spec.float_format, "ply": bool(ply)}
    kept["hrstereo"] = __version__
    text = json.dumps(_jsonable(kept), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _undo(out, written, e, spec):
    discard_written([out / spec.name(key) for key in written], e, "this pair", out)
