"""HarvestersCamera: what can be checked without a GenTL producer (no producer ships on PyPI).

The trigger/exposure/gain node logic it shares with the pylon backend is tested against the pylon
emulator in test_pylon.py.
"""

import sys

import pytest

from hrstereo.camera.harvesters import HarvestersCamera, find_producers
from hrstereo.errors import CameraError


@pytest.fixture
def no_harvesters(monkeypatch):
    """Make ``import harvesters`` fail, as on a machine without the extra."""
    for name in ("harvesters", "harvesters.core", "genicam", "genicam.genapi", "genicam.gentl"):
        monkeypatch.setitem(sys.modules, name, None)


class TestHarvestersCamera:
    def test_error_names_the_extra_when_harvesters_missing(self, no_harvesters, tmp_path):
        cti = tmp_path / "producer.cti"
        cti.write_bytes(b"")
        with pytest.raises(CameraError, match=r"pip install 'hrstereo\[gentl\]'"):
            HarvestersCamera(serial="123", cti=cti).open()

    def test_error_missing_producer_file(self, tmp_path):
        with pytest.raises(CameraError, match="GenTL producer not found: .*vendor.cti"):
            HarvestersCamera(cti=tmp_path / "vendor.cti").open()

    def test_error_no_producer_anywhere(self, monkeypatch, tmp_path):
        monkeypatch.setenv("GENICAM_GENTL64_PATH", str(tmp_path))
        with pytest.raises(CameraError, match="no GenTL producer.*GENICAM_GENTL64_PATH"):
            HarvestersCamera().open()

    def test_producers_from_environment(self, monkeypatch, tmp_path):
        (tmp_path / "b.cti").write_bytes(b"")
        (tmp_path / "a.cti").write_bytes(b"")
        monkeypatch.setenv("GENICAM_GENTL64_PATH", f"{tmp_path}:/nonexistent")
        assert [p.name for p in find_producers()] == ["a.cti", "b.cti"]

    def test_error_not_open(self):
        with pytest.raises(CameraError, match="not open"):
            HarvestersCamera().grab(1.0)

    def test_error_arguments(self):
        with pytest.raises(ValueError, match="not both"):
            HarvestersCamera("1", 0)
        with pytest.raises(ValueError, match="num_buffers"):
            HarvestersCamera(num_buffers=0)

    def test_error_no_camera_lists_found(self, tmp_path):
        pytest.importorskip("harvesters.core", reason="harvesters not installed (hrstereo[gentl])")
        cti = tmp_path / "empty.cti"  # not a real producer: it offers no camera
        cti.write_bytes(b"")
        with pytest.raises(CameraError, match="no GenTL camera with serial 'X1'; found: none"):
            HarvestersCamera(serial="X1", cti=cti).open()
