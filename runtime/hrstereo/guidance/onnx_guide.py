"""PSMNU guidance through onnxruntime: the exported model, configured from its own metadata.

The model (``psmnu export``) takes ``left``/``right`` ``(N, 3, H, W)`` float32 at a fixed size and
returns ``disparity`` (px at that size) and ``log_variance`` (delta = log sigma^2), ``(N, H, W)``.
Its metadata gives the input size, the normalisation (values scaled to 0..1, then mean/std per
channel, in ``channel_order``), the largest disparity and, once calibrated, ``sigma_scale``
(``sigma = sigma_scale * exp(delta / 2)``). No torch here.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

import cv2
import numpy as np

from ..errors import ModelError
from .base import LowResGuide

_log = logging.getLogger(__name__)

#: The model shipped in the package (committed by the PSMNU work); ``--model`` overrides it.
DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "models" / "psmnu_small.onnx"
#: Execution providers in order of preference; those onnxruntime lacks are skipped.
PREFERRED_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
_REQUIRED_META = ("input_height", "input_width", "mean", "std")
#: delta is clipped to this range before exp(): sigma from 2e-7 to 5e6 px, never inf.
_DELTA_CLIP = 30.0


def available_providers(preferred=PREFERRED_PROVIDERS):
    """The preferred onnxruntime execution providers that this installation has, in order."""
    import onnxruntime as ort
    have = set(ort.get_available_providers())
    return [p for p in preferred if p in have]


def file_sha256(path):
    """Hex SHA-256 of a file (the model hash in the sidecar)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()



def working_size(height, width, input_size):
    """(h, w) an image of (height, width) is shrunk to so that it fits a network input of
    ``input_size`` (H, W) with its aspect kept; never enlarged (the rest is padding)."""
    s = min(input_size[0] / height, input_size[1] / width, 1.0)
    return (max(1, min(input_size[0], round(height * s))),
            max(1, min(input_size[1], round(width * s))))

class OnnxGuide:
    """PSMNU in an onnxruntime session.

    Parameters
    ----------
    model : str or os.PathLike, optional
        ONNX file; the built-in :data:`DEFAULT_MODEL` when None.
    threads : int, optional
        Intra-op threads (default: the cores this process may use). Spinning is off, so the
        threads sleep when idle and SGBMP keeps its cores.
    providers : sequence of str, optional
        Execution providers; default TensorRT, CUDA, CPU, whichever are present.

    Raises
    ------
    ModelError
        If the file is missing or unreadable, or its inputs, outputs or metadata do not follow
        the PSMNU interface; the message names the file and what is wrong.
    """

    name = "psmnu"  # the guide's name in the registry and in describe()

    def __init__(self, model=None, threads=None, providers=None):
        import onnxruntime as ort
        self.path = Path(model) if model is not None else DEFAULT_MODEL
        if not self.path.is_file():
            hint = ("the built-in model has not been installed; pass model=PATH (--model)"
                    if model is None else "check the path")
            raise ModelError(f"no PSMNU model at {self.path}: {hint}")
        so = ort.SessionOptions()
        if threads is not None:
            so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.providers = list(providers) if providers is not None else available_providers()
        try:
            self.session = ort.InferenceSession(os.fspath(self.path), so, providers=self.providers)
        except Exception as e:  # onnxruntime raises its own untyped errors
            raise ModelError(f"cannot load the PSMNU model {self.path}: {e}") from e
        self.meta = dict(self.session.get_modelmeta().custom_metadata_map)
        self._configure()
        self.sha256 = file_sha256(self.path)
        _log.debug("PSMNU %s: %dx%d input, providers %s", self.path, self.height, self.width,
                   self.session.get_providers())

    def _configure(self):
        ins = {i.name: i for i in self.session.get_inputs()}
        outs = {o.name for o in self.session.get_outputs()}
        if set(ins) != {"left", "right"} or not {"disparity", "log_variance"} <= outs:
            raise ModelError(f"{self.path}: expected inputs left, right and outputs disparity, "
                             f"log_variance; got {sorted(ins)} -> {sorted(outs)}")
        missing = [k for k in _REQUIRED_META if k not in self.meta]
        if missing:
            raise ModelError(f"{self.path}: metadata lacks {', '.join(missing)} (export it with "
                             "psmnu export)")
        try:
            self.height, self.width = int(self.meta["input_height"]), int(self.meta["input_width"])
            self.mean = np.asarray(json.loads(self.meta["mean"]), np.float32)
            self.std = np.asarray(json.loads(self.meta["std"]), np.float32)
            self.sigma_scale = float(self.meta.get("sigma_scale", 1.0))
            self.max_disparity = float(self.meta.get("max_disparity", self.width))
        except (ValueError, TypeError) as e:
            raise ModelError(f"{self.path}: malformed metadata: {e}") from e
        self.channel_order = self.meta.get("channel_order", "RGB")
        if self.mean.shape != (3,) or self.std.shape != (3,) or np.any(self.std <= 0):
            raise ModelError(f"{self.path}: metadata mean/std must be 3 values, std > 0")
        if self.channel_order not in ("RGB", "BGR"):
            raise ModelError(f"{self.path}: channel_order must be RGB or BGR, "
                             f"got {self.channel_order!r}")
        shape = ins["left"].shape
        if len(shape) != 4 or (isinstance(shape[2], int) and shape[2] != self.height) or \
                (isinstance(shape[3], int) and shape[3] != self.width):
            raise ModelError(f"{self.path}: input shape {shape} disagrees with the metadata's "
                             f"{self.height}x{self.width}")
        if self.height <= 0 or self.width <= 0 or self.sigma_scale <= 0:
            raise ModelError(f"{self.path}: input size and sigma_scale must be positive")

    def working_size(self, height, width):
        """(h, w) an image of (height, width) is resized to: fits the input, keeps the aspect."""
        return working_size(height, width, (self.height, self.width))

    def _prepare(self, img, top, h, w):
        small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        if small.ndim == 2:  # grey: three channels after the resize, not before (same values)
            small = np.repeat(small[:, :, None], 3, axis=2)
        small = small.astype(np.float32)
        small *= np.float32(1.0 / top)
        if self.channel_order == "BGR":
            small = small[:, :, ::-1]
        small = (small - self.mean) / self.std
        padded = cv2.copyMakeBorder(small, 0, self.height - h, 0, self.width - w,
                                    cv2.BORDER_REPLICATE)
        return np.ascontiguousarray(padded.transpose(2, 0, 1))[None]

    def predict(self, left, right):
        """Run the model on a rectified pair.

        Parameters
        ----------
        left, right : (H, W[, 3]) uint8 or uint16 ndarray
            RGB or grey views of the same shape (checked by the caller).

        Returns
        -------
        LowResGuide
            Disparity and sigma at the working size, cropped back from the padding.

        References
        ----------
        Hu et al., Sec. "Deep-learning model with uncertainty": delta = log sigma^2.
        """
        H, W = left.shape[:2]
        h, w = self.working_size(H, W)
        # 16-bit pairs share one scale so the photometric relation between the views survives.
        top = 255.0 if left.dtype == np.uint8 else float(max(left.max(), right.max(), 1))
        feeds = {"left": self._prepare(left, top, h, w), "right": self._prepare(right, top, h, w)}
        try:
            disp, delta = self.session.run(["disparity", "log_variance"], feeds)
        except Exception as e:
            raise ModelError(f"PSMNU inference failed on {self.path}: {e}") from e
        if disp.shape != (1, self.height, self.width) or delta.shape != disp.shape:
            raise ModelError(f"{self.path}: outputs have shape {disp.shape}/{delta.shape}, "
                             f"expected (1, {self.height}, {self.width})")
        y = np.ascontiguousarray(disp[0, :h, :w], np.float32)
        sigma = np.exp(0.5 * np.clip(delta[0, :h, :w], -_DELTA_CLIP, _DELTA_CLIP))
        sigma = (sigma * self.sigma_scale).astype(np.float32)
        scale = W / w
        return LowResGuide(y, sigma, scale, self.max_disparity * scale)
