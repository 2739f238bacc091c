"""File formats: PFM, images and 16-bit PNGs, calibration files (calib.txt, Q, OpenCV YAML), PLY and atomic writes."""

from .atomic import atomic_write
from .calib import Calibration, read_middlebury_calib, read_q_matrix
from .opencv_yaml import Rectification, read_opencv_yaml
from .ply import read_ply, write_ply
from .points import read_points
from .images import (read_depth_png, read_float_tiff, read_image, read_kitti_disparity,
                     write_depth_png, write_disparity_preview, write_float_tiff)
from .pfm import read_pfm, write_pfm

__all__ = [
    "Calibration", "atomic_write", "read_depth_png", "read_float_tiff", "read_image",
    "read_kitti_disparity", "write_float_tiff",
    "read_middlebury_calib", "read_opencv_yaml", "read_pfm", "read_ply", "read_points",
    "read_q_matrix", "Rectification", "write_depth_png", "write_disparity_preview", "write_pfm", "write_ply",
]
