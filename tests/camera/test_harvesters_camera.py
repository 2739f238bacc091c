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


# The real open / configure / grab code against a fake GenTL (fake_gentl.py), which follows the
# harvesters 1.4 API: what the skips above leave untested without a producer.

def _rig(monkeypatch, tmp_path, *images):
    import fake_gentl
    devices = [fake_gentl.FakeDevice(fake_gentl.DeviceInfo(f"SN{i}"), img)
               for i, img in enumerate(images)]
    fake_gentl.install(monkeypatch, devices)
    cti = tmp_path / "vendor.cti"
    cti.write_bytes(b"")
    return devices, cti


class TestAgainstAFakeGenTL:
    def test_open_by_serial_configure_and_grab(self, monkeypatch, tmp_path):
        import numpy as np
        from hrstereo.camera import TriggerConfig
        rng = np.random.default_rng(0)
        bgr = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
        devices, cti = _rig(monkeypatch, tmp_path, np.zeros((24, 32, 3), np.uint8), bgr)
        cam = HarvestersCamera(serial="SN1", cti=cti, nodes={"Width": 32})
        cam.open()
        try:
            assert cam.name == "SN1" and devices[1].opened and not devices[0].opened
            assert cam.image_size() == (32, 24)
            cam.configure(TriggerConfig(mode="On", source="Software", exposure_us=5000.04,
                                        gain_db=3.0))
            nm = cam._ia.remote_device.node_map
            assert (nm.TriggerMode.value, nm.TriggerSource.value) == ("On", "Software")
            assert nm.ExposureAuto.value == "Off" and nm.ExposureTime.value == 5000.0
            cam.software_trigger()
            f = cam.grab(1.0)
            # RGB8 on the wire, BGR (OpenCV order) in the frame, bit for bit
            np.testing.assert_array_equal(f.image, bgr)
            assert f.camera == "SN1" and f.frame_id == 1 and f.camera_time_ns == 100_000_000
            assert f.exposure_us == 5000.0 and f.gain_db == 3.0  # what the camera took
        finally:
            cam.close()
        assert not devices[1].opened

    def test_index_mono12_and_a_timeout(self, monkeypatch, tmp_path):
        import numpy as np
        from hrstereo.camera import TriggerConfig
        from hrstereo.errors import CameraTimeout
        mono = (np.arange(24 * 32).reshape(24, 32) * 5 % 4096).astype(np.uint16)
        _, cti = _rig(monkeypatch, tmp_path, mono)
        with HarvestersCamera(index=0, cti=cti) as cam:
            cam.configure(TriggerConfig(mode="On", source="Software"))
            with pytest.raises(CameraTimeout, match="no frame within 0.2 s"):
                cam.grab(0.2)
            cam.software_trigger()
            f = cam.grab(1.0)
            assert f.image.dtype == np.uint16
            np.testing.assert_array_equal(f.image, mono)

    def test_an_incomplete_buffer_is_an_error_and_the_next_frame_is_kept(self, monkeypatch,
                                                                        tmp_path):
        import numpy as np
        from hrstereo.camera import TriggerConfig
        img = np.full((24, 32), 7, np.uint8)
        devices, cti = _rig(monkeypatch, tmp_path, img)
        with HarvestersCamera(serial="SN0", cti=cti) as cam:
            cam.configure(TriggerConfig(mode="On", source="Software"))
            devices[0].queued += [False, True]  # a lost transfer, then a good frame
            with pytest.raises(CameraError, match="1 incomplete frame"):
                cam.grab(1.0)
            f = cam.grab(1.0)  # the good one, not lost with the error
            assert f.frame_id == 2 and (f.image == 7).all()

    def test_errors_name_what_was_found(self, monkeypatch, tmp_path):
        import numpy as np
        _, cti = _rig(monkeypatch, tmp_path, np.zeros((24, 32), np.uint8))
        with pytest.raises(CameraError, match=r"no GenTL camera with serial 'SN9'; found: SN0 "
                                              r"\(FakeVendor FakeCam\)"):
            HarvestersCamera(serial="SN9", cti=cti).open()
        with pytest.raises(CameraError, match="no GenTL camera at index 3"):
            HarvestersCamera(index=3, cti=cti).open()
        with pytest.raises(CameraError, match="has no node 'Binning'"):
            HarvestersCamera(index=0, cti=cti, nodes={"Binning": 2}).open()
        cam = HarvestersCamera(index=0, cti=cti, nodes={"PixelFormat": "Mono10p"})
        cam.open()
        try:
            from hrstereo.camera import TriggerConfig
            cam.configure(TriggerConfig(mode="On", source="Software"))
            cam.software_trigger()
            with pytest.raises(CameraError, match="pixel format Mono10p is not supported"):
                cam.grab(1.0)
        finally:
            cam.close()
