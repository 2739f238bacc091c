"""make_camera / open_camera from configuration tables."""

import numpy as np
import pytest

from hrstereo.camera import (HarvestersCamera, OpenCVCamera, PylonCamera, ReplayCamera,
                             TriggerConfig, make_camera, open_camera)
from hrstereo.errors import CameraError, ConfigError


class TestMakeCamera:
    def test_each_backend(self, tmp_path):
        # each table's keys reach the backend's own attributes, not only its class
        cam = make_camera({"backend": "pylon", "serial": "123", "nodes": {"Width": 64}})
        assert isinstance(cam, PylonCamera) and cam.serial == "123" and cam.nodes == {"Width": 64}
        cam = make_camera({"backend": "harvesters", "index": 1})
        assert isinstance(cam, HarvestersCamera) and cam.index == 1 and cam.serial is None
        cam = make_camera({"backend": "opencv", "device": 2, "width": 640})
        assert isinstance(cam, OpenCVCamera) and cam.device == 2 and cam.width == 640
        cam = make_camera({"backend": "replay", "path": str(tmp_path)}, side="right")
        assert isinstance(cam, ReplayCamera) and cam.side == "right" and \
            str(cam.path) == str(tmp_path)

    def test_serial_written_as_a_number(self):
        assert make_camera({"backend": "pylon", "serial": 40000001}).serial == "40000001"

    def test_open_pylon_emulator_with_nodes(self, pylon_serials):
        spec = {"backend": "pylon", "serial": pylon_serials[0],
                "nodes": {"Width": 48, "Height": 32}}
        with open_camera(spec) as cam:
            cam.configure(TriggerConfig(mode="On", source="Software"))
            cam.software_trigger()
            assert cam.grab(2.0).image.shape == (32, 48)

    def test_open_replay(self, tmp_path):
        import cv2
        for side in ("left", "right"):
            (tmp_path / side).mkdir()
            cv2.imwrite(str(tmp_path / side / "0.png"), np.zeros((8, 8), np.uint8))
        cam = open_camera({"backend": "replay", "path": str(tmp_path), "side": "left"})
        assert len(cam) == 1
        cam.close()

    @pytest.mark.parametrize("spec, side, msg", [
        ({"backend": "gopro"}, "left", r"\[camera.left\] backend must be one of"),
        ({"serial": "1"}, None, "backend must be one of"),
        ({"backend": "pylon", "serail": "1"}, "left", "invalid field 'serail'.*takes serial"),
        ({"backend": "replay", "path": "x"}, None, "needs side"),
        ({"backend": "replay", "side": "left"}, None, "needs the path"),
        ({"backend": "opencv", "device": -2}, "right", r"\[camera.right\] \(opencv\): device"),
        ({"backend": "pylon", "serial": "1", "index": 0}, None, "not both"),
    ])
    def test_error_bad_tables(self, spec, side, msg):
        with pytest.raises(ConfigError, match=msg):
            make_camera(spec, side=side)

    def test_error_not_a_table(self):
        with pytest.raises(ConfigError, match="table"):
            make_camera("pylon")

    def test_error_open_failure_is_camera_error(self, pylon_serials):
        with pytest.raises(CameraError, match="no pylon camera with serial 'absent'"):
            open_camera({"backend": "pylon", "serial": "absent"})


@pytest.mark.parametrize("backend", ["pylon", "harvesters"])
def test_nodes_must_be_a_table(backend):
    # before: a string for nodes gave a Python error from deep in the backend
    from hrstereo.camera.factory import make_camera
    from hrstereo.errors import ConfigError
    with pytest.raises(ConfigError, match=r"\[camera.left\] \(" + backend + r"\): nodes must be "
                                          r"a table of GenICam node names"):
        make_camera({"backend": backend, "serial": "1", "nodes": "Width=100"}, side="left")
