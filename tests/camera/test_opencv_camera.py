"""OpenCVCamera on a small generated video file (OpenCV's own writer; lossless FFV1 if present)."""

import time

import cv2
import numpy as np
import pytest

from hrstereo.camera import TriggerConfig
from hrstereo.camera.opencv import OpenCVCamera
from hrstereo.errors import CameraError, CameraTimeout

FPS = 10.0


@pytest.fixture
def video(tmp_path, scene):
    """A 4-frame video of the scene's left view shifted by 0..3 px; (path, frames, exact)."""
    frames = [np.ascontiguousarray(np.roll(scene.left, i, axis=1)) for i in range(4)]
    h, w = frames[0].shape[:2]
    for fourcc, exact in (("FFV1", True), ("MJPG", False)):
        path = tmp_path / f"clip_{fourcc}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), FPS, (w, h))
        if writer.isOpened():
            for f in frames:
                writer.write(f)
            writer.release()
            return path, frames, exact
    pytest.skip("this OpenCV build can write neither FFV1 nor MJPG video")


class TestOpenCVCamera:
    def test_frames_from_video_file(self, video):
        path, frames, exact = video
        with OpenCVCamera(path) as cam:
            cam.configure(TriggerConfig(mode="Off"))
            got = [cam.grab(2.0) for _ in frames]
        for i, (f, ref) in enumerate(zip(got, frames)):
            assert f.frame_id == i
            assert f.camera_time_ns == pytest.approx(i / FPS * 1e9, abs=1e6)
            assert f.image.shape == ref.shape and f.image.dtype == np.uint8
            assert abs(f.host_time - time.time()) < 5
            if exact:
                np.testing.assert_array_equal(f.image, ref)
            else:  # MJPG is lossy: close, and nearer its own frame than its neighbour
                err = np.abs(f.image.astype(int) - ref).mean()
                assert err < 8 and err < np.abs(f.image.astype(int) - frames[i - 1]).mean()

    def test_end_of_file_times_out(self, video):
        path, frames, _ = video
        with OpenCVCamera(str(path)) as cam:
            for _ in frames:
                cam.grab(2.0)
            t0 = time.monotonic()
            with pytest.raises(CameraTimeout, match="end of the video file"):
                cam.grab(0.2)
            assert time.monotonic() - t0 >= 0.19

    def test_error_trigger_mode_on(self, video):
        with OpenCVCamera(video[0]) as cam:
            with pytest.raises(CameraError, match="free-run only"):
                cam.configure(TriggerConfig(mode="On", source="Software"))
            with pytest.raises(CameraError, match="no software trigger"):
                cam.software_trigger()

    def test_error_gain_and_exposure(self, video):
        with OpenCVCamera(video[0]) as cam:
            with pytest.raises(CameraError, match="not dB"):
                cam.configure(TriggerConfig(mode="Off", gain_db=1.0))
            with pytest.raises(CameraError, match="V4L2 devices only"):
                cam.configure(TriggerConfig(mode="Off", exposure_us=1000.0))

    def test_error_missing_device(self, tmp_path):
        with pytest.raises(CameraError, match="cannot open video device .*nothing.avi"):
            OpenCVCamera(str(tmp_path / "nothing.avi")).open()

    def test_error_not_open(self):
        with pytest.raises(CameraError, match="not open"):
            OpenCVCamera(0).grab(1.0)

    @pytest.mark.parametrize("kw, exc", [({"device": -1}, ValueError), ({"device": 1.5}, TypeError),
                                         ({"api": "dshow"}, ValueError),
                                         ({"fourcc": "MJPEG"}, ValueError),
                                         ({"width": 0}, ValueError)])
    def test_error_arguments(self, kw, exc):
        with pytest.raises(exc):
            OpenCVCamera(**kw)
