"""Camera fixtures: the pylon camera emulator and small generated stereo images on disk."""

import os

import cv2
import pytest

from hrstereo.camera.pylon import list_pylon_cameras
from hrstereo.errors import CameraError
from hrstereo.synthetic import make_scene

# pylon reads PYLON_CAMEMU when it enumerates; set it before anything imports pypylon.
if int(os.environ.get("PYLON_CAMEMU", "0") or 0) < 2:
    os.environ["PYLON_CAMEMU"] = "2"


@pytest.fixture(scope="session")
def pylon_serials():
    """Serial numbers of two emulated pylon cameras; skips where pypylon is missing."""
    try:
        cameras = list_pylon_cameras()
    except CameraError as e:
        pytest.skip(f"pypylon cannot be imported: {e}")
    serials = [serial for serial, _, kind in cameras if kind == "BaslerCamEmu"]
    if len(serials) < 2:
        pytest.skip("the pylon camera emulator did not enumerate two cameras")
    return serials[:2]


@pytest.fixture(scope="session")
def scene():
    return make_scene(96, 128, seed=5)


@pytest.fixture
def pair_files(tmp_path, scene):
    """The scene's left and right views as colour PNGs."""
    left, right = tmp_path / "left.png", tmp_path / "right.png"
    cv2.imwrite(str(left), scene.left)
    cv2.imwrite(str(right), scene.right)
    return left, right


@pytest.fixture(scope="session")
def emulator_nodes():
    """``nodes(image_file, width, height, pixel_format)``: what makes an emulated camera serve a
    file instead of its test pattern."""
    return _emulator_nodes


def _emulator_nodes(image_file, width, height, pixel_format="BGR8Packed"):
    return {"Width": width, "Height": height, "PixelFormat": pixel_format,
            "TestImageSelector": "Off", "ImageFileMode": "On", "ImageFilename": str(image_file)}
