"""ROS ``camera_info`` calibration files (``camera_calibration_parsers`` YAML), read in pairs.

``cameracalibrator`` saves one file per camera (``left.yaml``, ``right.yaml``) with the image
size, ``camera_matrix`` K, ``distortion_coefficients`` D, ``rectification_matrix`` R and
``projection_matrix`` P, each as ``rows``, ``cols``, ``data``. A stereo calibration is the two
files: given the left one, the right one is found beside it (``left`` -> ``right`` in its name).
The right P holds ``Tx = -fx * B`` (B in metres), which gives the baseline.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .opencv_yaml import rectification_from_projections

__all__ = ["is_camera_info", "partner", "read_camera_info_pair"]

_MATRICES = {"camera_matrix": (3, 3), "distortion_coefficients": None,
             "rectification_matrix": (3, 3), "projection_matrix": (3, 4)}


def is_camera_info(text):
    """Whether ``text`` (a file's first few KB) is a ROS camera_info file."""
    return "camera_matrix" in text and "projection_matrix" in text


def partner(path):
    """The right camera's file of a left camera's ``path`` (``left`` -> ``right`` in the name)."""
    path = Path(path)
    if "left" not in path.name:
        raise ValueError(f"{path} is a ROS camera_info file (one camera): give the left camera's "
                         "file, named like left.yaml, with the right camera's beside it")
    return path.with_name(path.name.replace("left", "right", 1))


def _read(path):
    text = Path(path).read_text()
    out = {}
    for key in ("image_width", "image_height"):
        m = re.search(rf"^{key}:\s*(\d+)\s*$", text, re.M)
        if not m:
            raise ValueError(f"{path}: ROS camera_info without {key}")
        out[key] = int(m.group(1))
    for key, shape in _MATRICES.items():
        m = re.search(rf"^{key}:\s*\n\s+rows:\s*(\d+)\s*\n\s+cols:\s*(\d+)\s*\n\s+data:\s*"
                      r"\[([^\]]*)\]", text, re.M)
        if not m:
            raise ValueError(f"{path}: ROS camera_info without a readable {key}")
        rows, cols = int(m.group(1)), int(m.group(2))
        try:
            data = np.array([float(v) for v in m.group(3).replace("\n", " ").split(",")
                             if v.strip()])
        except ValueError:
            raise ValueError(f"{path}: {key} holds a non-numeric entry") from None
        if data.size != rows * cols or (shape is not None and (rows, cols) != shape):
            raise ValueError(f"{path}: {key} must be {shape or 'rows x cols'} with rows*cols "
                             f"values, got {rows}x{cols} with {data.size}")
        out[key] = data.reshape(rows, cols)
    return out


def read_camera_info_pair(left_path):
    """The Rectification of a ROS stereo calibration, from the left camera's file (the right
    one beside it). ValueError naming the file for a missing partner, a malformed matrix or a
    pair that is not rectified side by side."""
    right_path = partner(left_path)
    if not right_path.is_file():
        raise ValueError(f"{left_path}: ROS camera_info of one camera; its partner {right_path} "
                         "is missing")
    a, b = _read(left_path), _read(right_path)
    size = (a["image_width"], a["image_height"])
    if (b["image_width"], b["image_height"]) != size:
        raise ValueError(f"{left_path} and {right_path} are for different image sizes")
    cams = [(c["camera_matrix"], c["distortion_coefficients"], c["rectification_matrix"],
             c["projection_matrix"]) for c in (a, b)]
    return rectification_from_projections(f"{left_path} (+ {right_path.name})", size, *cams)
