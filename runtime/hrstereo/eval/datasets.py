"""Evaluation cases with ground truth: a MiddEval3 folder, a KITTI 2015 folder or generated scenes.

Every source gives :class:`Case` objects, loaded one at a time (a 4K case is ~100 MB) and in the
same form: RGB views, float32 ground truth with NaN = unknown, and a Middlebury-style mask
(255 non-occluded, 128 occluded, 0 no ground truth) or None.

    open_cases("…/MiddEval3/trainingQ")      # scene folders: im0, im1, disp0GT.pfm, mask0nocc.png
    open_cases("…/kitti2015/training")       # image_2/, image_3/, disp_occ_0/ [, disp_noc_0/]
    open_cases("synthetic:4:512x384")        # 4 generated scenes (hrstereo.synthetic), exact GT
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import ConfigError
from ..io import read_image, read_kitti_disparity, read_middlebury_calib, read_pfm

__all__ = ["Case", "CaseSource", "KITTI_NUM_DISPARITIES", "open_cases"]

_log = logging.getLogger(__name__)

#: KITTI gives no range; its 2015 ground truth stays below ~230 px at 1242 px wide.
KITTI_NUM_DISPARITIES = 256
#: Mask values, as MiddEval3's mask0nocc.png.
NONOCC, OCCLUDED = 255, 128


@dataclass(frozen=True)
class Case:
    """One rectified pair with ground truth.

    Attributes
    ----------
    name : str
    left, right : (H, W[, 3]) uint8 ndarray
    gt : (H, W) float32 ndarray
        Left disparity, NaN = unknown.
    mask : (H, W) uint8 ndarray or None
        255 non-occluded, 128 occluded, 0 no ground truth; None when the source cannot tell.
    num_disparities : int
        The search range every method gets: ``[0, num_disparities)``.
    """

    name: str
    left: np.ndarray
    right: np.ndarray
    gt: np.ndarray
    mask: np.ndarray | None
    num_disparities: int


@dataclass(frozen=True)
class CaseSource:
    """Names and a loader: ``load(name) -> Case``; ``kind`` says which layout was found."""

    kind: str
    path: str
    names: tuple
    load: Callable[[str], Case]

    def __len__(self):
        return len(self.names)

    def __iter__(self):
        return (self.load(n) for n in self.names)


def _finite_gt(gt):
    gt = np.asarray(gt, np.float32)
    if gt.ndim != 2:
        raise ValueError("ground truth must be a 1-channel disparity map")
    return np.where(np.isfinite(gt), gt, np.float32(np.nan))


def _check_case(name, left, right, gt, mask):
    if left.shape != right.shape or left.shape[:2] != gt.shape:
        raise ConfigError(f"case {name}: left {left.shape}, right {right.shape} and ground truth "
                          f"{gt.shape} disagree in size")
    if mask is not None and mask.shape != gt.shape:
        raise ConfigError(f"case {name}: mask {mask.shape} and ground truth {gt.shape} differ")
    known = gt[np.isfinite(gt)]
    if known.size == 0:
        raise ConfigError(f"case {name}: the ground truth holds no known disparity")
    lo, hi = float(known.min()), float(known.max())
    if lo < 0 or hi >= gt.shape[1]:  # a left disparity lies in [0, width)
        raise ConfigError(f"case {name}: ground-truth disparities {lo:g}..{hi:g} are outside "
                          f"[0, {gt.shape[1]}) px (a corrupt or foreign disp0GT.pfm)")


def _middlebury(root):
    folders = sorted(p for p in root.iterdir() if p.is_dir())
    scenes = tuple(p.name for p in folders if (p / "disp0GT.pfm").is_file())
    skipped = [p.name for p in folders if not (p / "disp0GT.pfm").is_file()]
    if skipped and scenes:
        _log.warning("%s: %d folders without disp0GT.pfm are not evaluated: %s", root,
                     len(skipped), ", ".join(skipped[:8]) + (" ..." if len(skipped) > 8 else ""))

    def load(name):
        d = root / name
        left, right = read_image(d / "im0.png"), read_image(d / "im1.png")
        gt = _finite_gt(read_pfm(d / "disp0GT.pfm"))
        mask = read_image(d / "mask0nocc.png") if (d / "mask0nocc.png").is_file() else None
        calib = read_middlebury_calib(d / "calib.txt") if (d / "calib.txt").is_file() else None
        _check_case(name, left, right, gt, mask)
        if calib is not None and calib.ndisp:
            ndisp = int(calib.ndisp)
        else:  # no calib.txt: cover the ground truth
            ndisp = int(math.ceil(np.nanmax(gt))) + 1
        return Case(name, left, right, gt, mask, ndisp)
    return CaseSource("middlebury", str(root), scenes, load)


def _kitti(root):
    names = tuple(sorted(p.stem for p in (root / "disp_occ_0").glob("*.png")))

    def load(name):
        left = read_image(root / "image_2" / f"{name}.png")
        right = read_image(root / "image_3" / f"{name}.png")
        gt = read_kitti_disparity(root / "disp_occ_0" / f"{name}.png")
        noc = root / "disp_noc_0" / f"{name}.png"
        mask = None
        if noc.is_file():  # occluded = known in disp_occ but not in disp_noc
            known_noc = np.isfinite(read_kitti_disparity(noc))
            mask = np.where(known_noc, NONOCC, np.where(np.isfinite(gt), OCCLUDED, 0))
            mask = mask.astype(np.uint8)
        _check_case(name, left, right, gt, mask)
        return Case(name, left, right, gt, mask, KITTI_NUM_DISPARITIES)
    return CaseSource("kitti", str(root), names, load)


def _parse_synthetic(spec):
    """``synthetic[:COUNT[:WxH]]`` -> (count, width, height)."""
    parts = spec.split(":")
    try:
        count = int(parts[1]) if len(parts) > 1 and parts[1] else 4
        w, h = (int(v) for v in parts[2].lower().split("x")) if len(parts) > 2 else (512, 384)
    except ValueError:
        raise ConfigError(f"generated scenes are 'synthetic[:COUNT[:WxH]]', got {spec!r}") from None
    if len(parts) > 3 or not 1 <= count <= 1000:
        raise ConfigError(f"generated scenes are 'synthetic[:COUNT[:WxH]]' with COUNT 1..1000, "
                          f"got {spec!r}")
    return count, w, h


def _synthetic(spec):
    from ..synthetic import make_scene
    count, w, h = _parse_synthetic(spec)
    names = tuple(f"scene{i:03d}" for i in range(count))

    def load(name):
        try:
            s = make_scene(h, w, seed=int(name[5:]))
        except (TypeError, ValueError) as e:
            raise ConfigError(f"generated scenes: {e}") from e
        # Like Middlebury, the ground truth is known where occluded too; the mask tells them apart.
        mask = np.where(s.occlusion, OCCLUDED, NONOCC).astype(np.uint8)
        ndisp = int(math.ceil(s.params["max_disparity"])) + 1
        return Case(name, s.left, s.right, s.disparity_visible, mask, ndisp)
    return CaseSource("synthetic", spec, names, load)


def open_cases(data):
    """The cases in ``data``: a MiddEval3 folder, a KITTI 2015 folder, or ``synthetic[:N[:WxH]]``.

    Raises
    ------
    ConfigError
        If ``data`` is none of these, or holds no case.
    """
    text = str(data)
    if text == "synthetic" or text.startswith("synthetic:"):
        return _synthetic(text)
    root = Path(data)
    if not root.is_dir():
        raise ConfigError(f"evaluation data {root} is not a folder (or 'synthetic[:N[:WxH]]')")
    if (root / "training" / "disp_occ_0").is_dir():
        root = root / "training"
    if (root / "disp_occ_0").is_dir() and (root / "image_2").is_dir():
        src = _kitti(root)
    else:
        src = _middlebury(root)
    if not src.names:
        raise ConfigError(f"no evaluation cases in {root}: expected MiddEval3 scene folders "
                          "(im0.png, im1.png, disp0GT.pfm) or KITTI's image_2/, image_3/, "
                          "disp_occ_0/")
    return src
