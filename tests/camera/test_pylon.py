"""PylonCamera against the real pylon camera emulator (PYLON_CAMEMU, set in conftest.py)."""

import time

import cv2
import numpy as np
import pytest

from hrstereo.camera import TriggerConfig
from hrstereo.camera.genicam import apply_trigger
from hrstereo.camera.pairing import FramePairer
from hrstereo.camera.pylon import PylonCamera, _PylonNodes, _pylon, list_pylon_cameras
from hrstereo.errors import CameraError, CameraTimeout

SOFTWARE = TriggerConfig(mode="On", source="Software")


@pytest.fixture
def stereo(pylon_serials, pair_files, scene, emulator_nodes):
    """Two emulated cameras serving the scene's left and right files, software-triggered."""
    h, w = scene.left.shape[:2]
    cams = [PylonCamera(serial, nodes=emulator_nodes(path, w, h))
            for serial, path in zip(pylon_serials, pair_files)]
    for cam in cams:
        cam.open()
        cam.configure(SOFTWARE)
    yield cams
    for cam in cams:
        cam.close()


class TestPylonCamera:
    def test_one_frame_per_trigger_bit_exact_from_files(self, stereo, scene, pylon_serials):
        left, right = stereo
        for i in range(3):
            left.software_trigger()
            right.software_trigger()
            fl, fr = left.grab(2.0), right.grab(2.0)
            assert (fl.frame_id, fr.frame_id) == (i, i)
            assert (fl.camera, fr.camera) == tuple(pylon_serials)
            assert fl.image.dtype == np.uint8 and fl.image.shape == scene.left.shape
            np.testing.assert_array_equal(fl.image, scene.left)
            np.testing.assert_array_equal(fr.image, scene.right)
            assert not np.array_equal(fl.image, fr.image)  # two files, two views
            assert abs(fl.host_time - time.time()) < 5
        # exactly one frame per trigger: nothing else is queued
        with pytest.raises(CameraTimeout):
            left.grab(0.2)

    def test_grab_without_trigger_times_out(self, stereo):
        t0 = time.monotonic()
        with pytest.raises(CameraTimeout, match="no frame within 0.3 s"):
            stereo[0].grab(0.3)
        assert 0.25 <= time.monotonic() - t0 < 1.5

    def test_grey_file_as_mono8(self, pylon_serials, tmp_path, scene, emulator_nodes):
        grey = cv2.cvtColor(scene.left, cv2.COLOR_BGR2GRAY)
        cv2.imwrite(str(tmp_path / "g.png"), grey)
        nodes = emulator_nodes(tmp_path / "g.png", grey.shape[1], grey.shape[0], "Mono8")
        with PylonCamera(pylon_serials[0], nodes=nodes) as cam:
            cam.configure(SOFTWARE)
            cam.software_trigger()
            frame = cam.grab(2.0)
        assert frame.image.shape == grey.shape
        np.testing.assert_array_equal(frame.image, grey)

    def test_free_run(self, pylon_serials):
        with PylonCamera(index=0, nodes={"Width": 64, "Height": 48}) as cam:
            cam.configure(TriggerConfig(mode="Off"))
            ids = [cam.grab(2.0).frame_id for _ in range(3)]
        assert ids == sorted(ids) and len(set(ids)) == 3

    def test_exposure_and_gain_recorded_on_frames(self, stereo):
        cam = stereo[0]
        cam.configure(TriggerConfig(mode="On", source="Software", exposure_us=5000.0,
                                    gain_db=3.0))
        cam.software_trigger()
        frame = cam.grab(2.0)
        assert frame.exposure_us == pytest.approx(5000.0, abs=1.0)
        assert frame.gain_db == pytest.approx(3.0, abs=0.1)
        assert cam.sdk.TriggerSelector.Value == "FrameStart"
        assert cam.sdk.ExposureTime.Value == pytest.approx(5000.0, abs=1.0)

    def test_other_trigger_selectors_switched_off(self, stereo):
        # a FrameBurstStart trigger left On (e.g. by pylon Viewer) would hold every frame back
        cam = stereo[0].sdk
        cam.StopGrabbing()
        cam.TriggerSelector.Value = "FrameBurstStart"
        cam.TriggerMode.Value = "On"
        stereo[0].configure(SOFTWARE)
        cam.TriggerSelector.Value = "FrameBurstStart"
        assert cam.TriggerMode.Value == "Off"
        cam.TriggerSelector.Value = "FrameStart"
        assert (cam.TriggerMode.Value, cam.TriggerSource.Value) == ("On", "Software")

    def test_failed_grab_is_camera_error_then_recovers(self, stereo):
        cam = stereo[1]
        cam.sdk.ForceFailedBufferCount.Value = 1
        cam.sdk.ForceFailedBuffer.Execute()
        cam.software_trigger()
        with pytest.raises(CameraError, match="incompletely grabbed") as info:
            cam.grab(2.0)
        assert not isinstance(info.value, CameraTimeout)
        cam.software_trigger()
        assert cam.grab(2.0).frame_id == 1

    def test_corrupt_frame_on_one_side_pairs_the_rest_by_block_id(self, stereo, caplog):
        left, right = stereo
        pairer, pairs, failed = FramePairer(), [], 0
        for shot in range(5):
            if shot == 2:  # the right camera's buffer for this pulse arrives incomplete
                right.sdk.ForceFailedBufferCount.Value = 1
                right.sdk.ForceFailedBuffer.Execute()
            left.software_trigger()
            right.software_trigger()
            pairs += pairer.push("left", left.grab(2.0))
            try:
                pairs += pairer.push("right", right.grab(2.0))
            except CameraError:
                failed += 1
        assert failed == 1
        assert [(l.frame_id, r.frame_id) for l, r in pairs] == [(0, 0), (1, 1), (3, 3), (4, 4)]
        assert pairer.unmatched_by_side == {"left": 1, "right": 0}
        assert "unmatched left frame 2" in caplog.text

    def test_feature_file(self, pylon_serials, tmp_path):
        pylon, _ = _pylon()
        with PylonCamera(pylon_serials[0], nodes={"Width": 72}) as cam:
            pylon.FeaturePersistence.Save(str(tmp_path / "cam.pfs"), cam.sdk.GetNodeMap())
        with PylonCamera(pylon_serials[1], nodes={"Width": 40},
                         feature_file=tmp_path / "cam.pfs") as cam:
            assert cam.sdk.Width.Value == 40  # nodes come after the feature file
        with PylonCamera(pylon_serials[1], feature_file=tmp_path / "cam.pfs") as cam:
            assert cam.sdk.Width.Value == 72

    def test_error_bad_feature_file(self, pylon_serials, tmp_path):
        (tmp_path / "bad.pfs").write_text("not a feature file\n")
        with pytest.raises(CameraError, match="cannot load feature file .*bad.pfs"):
            PylonCamera(pylon_serials[0], feature_file=tmp_path / "bad.pfs").open()
        with PylonCamera(pylon_serials[0]) as cam:  # closed again: it opens afterwards
            assert cam.name == pylon_serials[0]

    def test_list_cameras(self, pylon_serials):
        serials = [s for s, _, _ in list_pylon_cameras()]
        assert set(pylon_serials) <= set(serials)

    def test_error_missing_serial_lists_cameras(self, pylon_serials):
        with pytest.raises(CameraError, match="no pylon camera with serial 'nope'") as info:
            PylonCamera(serial="nope").open()
        assert pylon_serials[0] in str(info.value)

    def test_error_index_out_of_range(self, pylon_serials):
        with pytest.raises(CameraError, match="no pylon camera at index 99"):
            PylonCamera(index=99).open()

    def test_error_unsupported_trigger_source(self, stereo):
        with pytest.raises(CameraError, match="TriggerSource 'Line4' is not supported.*Line1"):
            stereo[0].configure(TriggerConfig(source="Line4"))

    def test_error_exposure_out_of_range(self, stereo):
        with pytest.raises(CameraError, match="exposure_us 1e\\+08 is outside"):
            stereo[0].configure(TriggerConfig(source="Software", exposure_us=1e8))

    def test_error_unknown_node(self, pylon_serials):
        with pytest.raises(CameraError, match="no node 'Widht'"):
            PylonCamera(pylon_serials[0], nodes={"Widht": 10}).open()

    def test_error_not_open(self):
        with pytest.raises(CameraError, match="not open"):
            PylonCamera(index=0).grab(1.0)

    def test_error_arguments(self):
        with pytest.raises(ValueError, match="not both"):
            PylonCamera("a", 1)
        with pytest.raises(ValueError, match="timeout"):
            PylonCamera(index=0).grab(0)


class _Hiding(_PylonNodes):
    """The emulator's real node map with some nodes hidden, like an older camera model."""

    def __init__(self, nodes, hidden):
        super().__init__(nodes._nm, nodes._g)
        self.hidden = set(hidden)

    def available(self, name):
        return name not in self.hidden and super().available(name)


class TestNodeNames:
    """Camera models name exposure and gain differently (SFNC 2 vs older Basler GigE)."""

    def test_exposure_time_abs_when_no_exposure_time(self, stereo):
        cam = stereo[0]
        cam.sdk.StopGrabbing()
        nm = _Hiding(cam._nm, {"ExposureTime"})
        exposure, _ = apply_trigger(nm, cam.name, TriggerConfig(source="Software",
                                                                exposure_us=2000.0))
        assert exposure == 2000.0 and cam.sdk.ExposureTimeAbs.Value == 2000.0

    @pytest.mark.parametrize("hidden, trigger, msg", [
        ({"Gain", "GainAbs"}, TriggerConfig(source="Software", gain_db=1.0),
         "no gain in dB.*only GainRaw"),
        ({"ExposureTime", "ExposureTimeAbs"}, TriggerConfig(source="Software", exposure_us=100.0),
         "none of ExposureTime, ExposureTimeAbs")])
    def test_error_missing_node(self, stereo, hidden, trigger, msg):
        cam = stereo[0]
        cam.sdk.StopGrabbing()
        with pytest.raises(CameraError, match=msg):
            apply_trigger(_Hiding(cam._nm, hidden), cam.name, trigger)


class TestCounters:
    """GigE Vision 1.x block IDs (16 bit, 0 reserved) and GigE timestamp ticks."""

    def test_block_id_unwrap(self):
        cam = PylonCamera(index=0)
        cam._gige = True
        assert [cam._unwrap(b) for b in (65533, 65535, 1, 2)] == [65533, 65535, 65536, 65537]
        assert cam._unwrap(0xFFFFFFFFFFFFFFFF) is None

    def test_block_id_64bit_no_wrap(self):
        cam = PylonCamera(index=0)
        assert [cam._unwrap(b) for b in (65535, 0, 1)] == [65535, 0, 1]  # USB3: a restart
        cam._gige = True
        assert [cam._unwrap(b) for b in (70000, 70001, 70002)] == [70000, 70001, 70002]
