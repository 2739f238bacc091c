"""Stage 1, load and check: the image pair and its calibration, rectified when it is raw.

Calibration formats, told apart by content: Middlebury ``calib.txt`` (``key=value`` lines),
an OpenCV 4x4 ``Q`` matrix as 16 numbers (``Q.dat``), or OpenCV YAML (``%YAML`` header) with
K, D and R, T or P for a raw pair, which is then rectified with cached maps.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..checks import check_choice
from ..io import Calibration, read_image, read_middlebury_calib, read_opencv_yaml, read_q_matrix
from ..io.camera_info import is_camera_info, read_camera_info_pair
from ..sgbmp import check_pair
from ._params import INTERPOLATION, StageParams

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoadParams(StageParams):
    """``rectify_interpolation``: how raw pairs are resampled (a name in ``INTERPOLATION``)."""

    rectify_interpolation: str = "linear"

    def __post_init__(self):
        check_choice("LoadParams.rectify_interpolation", self.rectify_interpolation,
                     tuple(INTERPOLATION))


@dataclass(frozen=True)
class LoadedPair:
    left: np.ndarray
    right: np.ndarray
    calibration: Calibration | None
    rectified_here: bool
    #: the rectification applied (raw pair + OpenCV YAML), None for a rectified pair
    rectification: object = None

    def rectification_record(self):
        """R1, R2, P1, P2 and Q as nested lists (for result.json): what takes a cloud from the
        rectified left camera back into the raw left camera's frame (R1 transposed), and so on
        into the rig's or the IMU's; None when the pair came rectified."""
        if self.rectification is None:
            return None
        (_, _, r1, p1), (_, _, r2, p2) = self.rectification.cameras
        as_list = lambda a: np.asarray(a, float).tolist()  # noqa: E731
        return {"R1": as_list(r1), "R2": as_list(r2), "P1": as_list(p1), "P2": as_list(p2),
                "Q": as_list(self.calibration.Q)}


def read_calibration(path):
    """Read any supported calibration file.

    Returns
    -------
    (Calibration, Rectification or None)
        The rectified calibration, and the maps when the file describes a raw pair.

    Raises
    ------
    ValueError
        If the file cannot be read or is malformed or inconsistent (message names the file).
    """
    try:
        with open(path, "rb") as f:
            head = f.read(4096).decode("ascii", errors="replace")
    except OSError as e:
        raise ValueError(f"cannot read calibration {path}: {e.strerror}") from e
    if is_camera_info(head):  # ROS: the left camera's file, the right one beside it
        rect = read_camera_info_pair(path)
        return rect.calibration, rect
    if head.lstrip().startswith("%YAML"):
        rect = read_opencv_yaml(path)
        return rect.calibration, rect
    if "=" in head:
        return read_middlebury_calib(path), None
    try:
        return Calibration.from_q(read_q_matrix(path)), None
    except ValueError as e:
        raise ValueError(f"{path}: not a calib.txt, Q matrix or OpenCV YAML calibration: {e}") from e


def check_calibration(calib, shape):
    """Raise ValueError if the calibration states an image size other than ``shape``."""
    if calib is None or calib.width is None:
        return
    if (calib.height, calib.width) != tuple(shape[:2]):
        raise ValueError(f"the calibration is for {calib.width}x{calib.height} images, "
                         f"the pair is {shape[1]}x{shape[0]}")


def load_pair(left_path, right_path, calib_path=None, params=LoadParams()):
    """Read, check and (for raw pairs) rectify one stereo pair.

    Parameters
    ----------
    left_path, right_path : str or os.PathLike
        PNG, JPEG or TIFF, 8 or 16 bit, grey or colour.
    calib_path : str or os.PathLike, optional
        calib.txt, Q.dat or OpenCV YAML.

    Returns
    -------
    LoadedPair

    Raises
    ------
    ValueError
        One clear message for an unreadable file, mismatched images or an inconsistent
        calibration.
    """
    left, right = read_image(left_path), read_image(right_path)
    check_pair(left, right, (str(left_path), str(right_path)))
    calib, rect = read_calibration(calib_path) if calib_path is not None else (None, None)
    check_calibration(calib, left.shape)
    if rect is not None:
        left, right = rect.apply(left, right, INTERPOLATION[params.rectify_interpolation])
    return LoadedPair(left, right, calib, rect is not None, rect)
