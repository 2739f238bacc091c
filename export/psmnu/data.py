"""Stereo datasets: one base class, one subclass per source that only lists its files.

Every sample is ``{"left", "right"}`` normalised ``(3, H, W)`` float tensors and ``"disparity"``
``(H, W)`` float32 with NaN where there is no ground truth. File formats are read by
:mod:`hrstereo.io` (PFM, KITTI PNG); nothing is ever downloaded.

``dataset.get(k)`` accepts any k >= 0: file ``k % len`` with augmentation drawn from ``(seed, k)``,
so a training run is reproducible by seed and resumes at the same sample stream.
"""
from __future__ import annotations

import glob
import logging
import os

import cv2
import numpy as np
import torch

from hrstereo.io import read_image, read_kitti_disparity, read_pfm

from .normalise import normalise
from .synth import training_scene

__all__ = ["StereoDataset", "SceneFlow", "Middlebury", "ETH3D", "KITTI2015", "Synthetic",
           "Mixture", "parse_data_spec"]

_log = logging.getLogger(__name__)


def _rgb(img):
    img = np.asarray(img)
    if img.dtype != np.uint8:  # 16-bit captures: keep the top 8 bits
        img = (img >> 8).astype(np.uint8) if img.dtype == np.uint16 else img.astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2) if img.ndim == 2 else img


class StereoDataset(torch.utils.data.Dataset):
    """Base: ``self.samples`` is a list of (left, right, disparity) paths set by the subclass.

    Parameters
    ----------
    augment : callable, optional
        ``augment(rng, left, right, disp) -> (left, right, disp)`` on uint8/float arrays.
    scale : float
        Resize factor applied before augmentation; disparities are multiplied by it.
    seed : int
    """

    name = "base"

    def __init__(self, augment=None, scale=1.0, seed=0):
        if scale <= 0:
            raise ValueError(f"scale must be > 0, got {scale}")
        self.augment, self.scale, self.seed = augment, float(scale), int(seed)
        self.samples = []

    def _require(self, root):
        if not self.samples:
            raise FileNotFoundError(f"no {self.name} samples found under {root}")
        _log.info("%s: %d samples under %s", self.name, len(self.samples), root)

    def __len__(self):
        return len(self.samples)

    def read_disparity(self, path):
        return read_pfm(path)

    def read(self, k):
        """Raw (left, right, disparity) of file ``k % len``: RGB uint8 and float32 with NaN."""
        lp, rp, dp = self.samples[k % len(self.samples)]
        disp = np.array(self.read_disparity(dp), np.float32)
        disp[~np.isfinite(disp)] = np.nan
        return _rgb(read_image(lp)), _rgb(read_image(rp)), disp

    def get(self, k):
        left, right, disp = self.read(k)
        if self.scale != 1.0:
            h, w = disp.shape
            size = (max(1, round(w * self.scale)), max(1, round(h * self.scale)))
            left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
            right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
            disp = cv2.resize(disp, size, interpolation=cv2.INTER_NEAREST) * np.float32(self.scale)
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, int(k), 1])
            left, right, disp = self.augment(rng, left, right, disp)
        return {"left": torch.from_numpy(normalise(left)), "right": torch.from_numpy(normalise(right)),
                "disparity": torch.from_numpy(np.ascontiguousarray(disp, np.float32))}

    def __getitem__(self, k):
        return self.get(k)


class SceneFlow(StereoDataset):
    """FlyingThings3D (``frames_*pass/{TRAIN,TEST}/A/0000/left``) and Monkaa (``frames_*pass/<scene>/left``).

    Both layouts mirror the image tree under ``disparity/`` with ``.pfm`` files, so one rule covers
    them: replace the pass folder by ``disparity``. ``split`` keeps paths containing that folder name.
    """

    name = "sceneflow"

    def __init__(self, root, split=None, passname="frames_cleanpass", **kw):
        super().__init__(**kw)
        lefts = sorted(glob.glob(os.path.join(root, "**", passname, "**", "left", "*.png"), recursive=True))
        for lp in lefts:
            if split is not None and f"{os.sep}{split}{os.sep}" not in lp:
                continue
            rp = lp.replace(f"{os.sep}left{os.sep}", f"{os.sep}right{os.sep}")
            dp = lp.replace(passname, "disparity")[:-4] + ".pfm"
            if os.path.exists(rp) and os.path.exists(dp):
                self.samples.append((lp, rp, dp))
        self._require(root)


class Middlebury(StereoDataset):
    """MiddEval3 (``<root>/<Scene>/im0.png, im1.png, disp0GT.pfm``); ``inf`` means unknown."""

    name = "middlebury"

    def __init__(self, root, **kw):
        super().__init__(**kw)
        for d in sorted(glob.glob(os.path.join(root, "*", ""))):
            files = [os.path.join(d, f) for f in ("im0.png", "im1.png", "disp0GT.pfm")]
            if all(os.path.exists(f) for f in files):
                self.samples.append(tuple(files))
        self._require(root)

    def scene_names(self):
        return [os.path.basename(os.path.dirname(s[0])) for s in self.samples]


class ETH3D(Middlebury):
    """ETH3D two-view (``<root>/<scene>/im0.png, im1.png, disp0GT.pfm``, the Middlebury layout;
    grey views stored as RGB, ground truth where the laser scan saw the surface)."""

    name = "eth3d"


class KITTI2015(StereoDataset):
    """KITTI 2015 training (``image_2``/``image_3``/``disp_occ_0``, uint16 PNG / 256, 0 = none)."""

    name = "kitti2015"

    def __init__(self, root, disp_folder="disp_occ_0", **kw):
        super().__init__(**kw)
        base = os.path.join(root, "training") if os.path.isdir(os.path.join(root, "training")) else root
        for lp in sorted(glob.glob(os.path.join(base, "image_2", "*_10.png"))):
            name = os.path.basename(lp)
            rp = os.path.join(base, "image_3", name)
            dp = os.path.join(base, disp_folder, name)
            if os.path.exists(rp) and os.path.exists(dp):
                self.samples.append((lp, rp, dp))
        self._require(root)

    def read_disparity(self, path):
        return read_kitti_disparity(path)


class Synthetic(StereoDataset):
    """On-the-fly scenes from :func:`psmnu.synth.training_scene`; sample k is scene ``seed + k``.

    ``size`` is the generated (height, width); ``length`` only sets ``len()`` (scenes are endless).
    """

    name = "synth"

    def __init__(self, size=(256, 320), max_disparity=120.0, length=100_000, photometric=1.0, **kw):
        super().__init__(**kw)
        self.size, self.max_disparity = tuple(size), float(max_disparity)
        self.length, self.photometric = int(length), float(photometric)

    def __len__(self):
        return self.length

    def read(self, k):
        return training_scene(self.seed * 1_000_003 + int(k), *self.size, self.max_disparity,
                              self.photometric)


class Mixture(torch.utils.data.Dataset):
    """Draws each sample from one of several datasets with the given weights (by seed and k)."""

    def __init__(self, datasets, weights=None, seed=0):
        self.datasets = list(datasets)
        w = np.ones(len(self.datasets)) if weights is None else np.asarray(weights, np.float64)
        if len(w) != len(self.datasets) or (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"weights {weights} do not match {len(self.datasets)} datasets")
        self.p, self.seed = w / w.sum(), int(seed)

    def __len__(self):
        return sum(len(d) for d in self.datasets)

    def get(self, k):
        i = int(np.random.default_rng([self.seed, int(k), 2]).choice(len(self.datasets), p=self.p))
        return self.datasets[i].get(k)

    def __getitem__(self, k):
        return self.get(k)


def parse_data_spec(spec, augment=None, crop=(256, 320), max_disparity=120.0, seed=0):
    """Datasets from ``synth``, ``sceneflow:PATH``, ``middlebury:PATH``, ``eth3d:PATH``,
    ``kitti:PATH``, joined by
    ``+``, each with an optional ``@weight`` and (for files) ``%scale``: ``synth@0.9+sceneflow:/d%0.5@0.1``.
    """
    parts, weights = [], []
    for item in spec.split("+"):
        item, _, weight = item.partition("@")
        kind, _, path = item.partition(":")
        path, _, scale = path.partition("%")
        kw = {"augment": augment, "seed": seed, "scale": float(scale or 1.0)}
        if kind == "synth":
            # Generated a little larger than the crop so cropping also shifts the image borders.
            size = (crop[0] + 32, crop[1] + 64) if crop else (384, 512)
            parts.append(Synthetic(size=size, max_disparity=max_disparity, **kw))
        elif kind in ("sceneflow", "middlebury", "eth3d", "kitti") and path:
            cls = {"sceneflow": SceneFlow, "middlebury": Middlebury, "eth3d": ETH3D,
                   "kitti": KITTI2015}[kind]
            parts.append(cls(path, **kw))
        else:
            raise ValueError(f"unknown data source {item!r}; use synth, sceneflow:PATH, "
                             "middlebury:PATH, eth3d:PATH or kitti:PATH")
        weights.append(float(weight or 1.0))
    return parts[0] if len(parts) == 1 else Mixture(parts, weights, seed)
