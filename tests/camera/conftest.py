"""Camera fixtures (pylon_serials is in tests/conftest.py): small generated stereo images on disk."""

import cv2
import pytest

from hrstereo.synthetic import make_scene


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
