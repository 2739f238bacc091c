"""ReplayCamera and find_pairs over the folder layouts it reads."""

import json
import time

import cv2
import numpy as np
import pytest

from hrstereo.camera import TriggerConfig
from hrstereo.camera.pairing import FramePairer
from hrstereo.camera.replay import ReplayCamera, find_pairs
from hrstereo.errors import CameraError, CameraTimeout


def views(n, grey=False):
    """``n`` (left, right) images; each holds its pair index and side, so a test can tell them
    apart."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        shape = (24, 32) if grey else (24, 32, 3)
        left = rng.integers(0, 256, shape, dtype=np.uint8)
        right = rng.integers(0, 256, shape, dtype=np.uint8)
        left.flat[0], right.flat[0] = i, 100 + i
        out.append((left, right))
    return out


def write(path, image):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


@pytest.fixture
def subfolders(tmp_path):
    pairs = views(11)
    for i, (left, right) in enumerate(pairs):  # not zero-padded: 10 must come after 9
        write(tmp_path / "left" / f"frame{i}.png", left)
        write(tmp_path / "right" / f"frame{i}.png", right)
    return tmp_path, pairs


def grab_all(cam, n):
    return [cam.grab(1.0) for _ in range(n)]


class TestFindPairs:
    def test_subfolders_in_natural_order(self, subfolders):
        root, _ = subfolders
        pairs = find_pairs(root)
        assert [p[0].name for p in pairs] == [f"frame{i}.png" for i in range(11)]
        assert all(l.parent.name == "left" and r.parent.name == "right" for l, r in pairs)

    def test_suffix_layout_skips_orphans(self, tmp_path, caplog):
        for i, (left, right) in enumerate(views(3)):
            write(tmp_path / f"{i:03d}_left.png", left)
            write(tmp_path / f"{i:03d}_right.tiff", right)
        write(tmp_path / "003_left.png", views(1)[0][0])  # no right partner
        pairs = find_pairs(tmp_path)
        assert [(l.name, r.name) for l, r in pairs] == [
            (f"{i:03d}_left.png", f"{i:03d}_right.tiff") for i in range(3)]
        assert "1 left images have no partner" in caplog.text

    def test_scene_folders(self, tmp_path):
        for name in ("b", "a"):
            write(tmp_path / name / "im0.png", views(1)[0][0])
            write(tmp_path / name / "im1.png", views(1)[0][1])
        (tmp_path / "a" / "disp0GT.pfm").write_bytes(b"")
        assert [l.parent.name for l, _ in find_pairs(tmp_path)] == ["a", "b"]

    def test_pattern(self, tmp_path):
        write(tmp_path / "cam_left" / "x.bmp", views(1)[0][0])
        write(tmp_path / "cam_right" / "x.bmp", views(1)[0][1])
        assert len(find_pairs(tmp_path, "cam_{side}/*.bmp")) == 1

    def test_error_no_pairs(self, tmp_path):
        with pytest.raises(CameraError, match="no stereo pairs in .*left/ and right/"):
            find_pairs(tmp_path)
        with pytest.raises(CameraError, match="does not exist"):
            find_pairs(tmp_path / "missing")


class TestReplayCamera:
    def test_free_run_both_sides_same_ids_then_timeout(self, subfolders):
        root, pairs = subfolders
        left, right = ReplayCamera(root, "left"), ReplayCamera(root, "right")
        with left, right:
            left.configure(TriggerConfig(mode="Off"))
            fl, fr = grab_all(left, 11), grab_all(right, 11)
            for i, (a, b) in enumerate(zip(fl, fr)):
                assert a.frame_id == b.frame_id == i
                np.testing.assert_array_equal(a.image, pairs[i][0])
                np.testing.assert_array_equal(b.image, pairs[i][1])
            t0 = time.monotonic()
            with pytest.raises(CameraTimeout, match="all 11 frames served"):
                left.grab(0.2)
            assert time.monotonic() - t0 >= 0.19

    def test_pairs_through_pairer(self, subfolders):
        root, _ = subfolders
        pairer = FramePairer()
        with ReplayCamera(root, "left") as left, ReplayCamera(root, "right") as right:
            out = []
            for _ in range(4):
                out += pairer.push("right", right.grab(1.0)) + pairer.push("left", left.grab(1.0))
        assert [(l.image.flat[0], r.image.flat[0]) for l, r in out] == [(i, 100 + i)
                                                                        for i in range(4)]

    def test_software_trigger(self, subfolders):
        root, _ = subfolders
        with ReplayCamera(root, "right") as cam:
            cam.configure(TriggerConfig(mode="On", source="Software"))
            with pytest.raises(CameraTimeout, match="no software trigger"):
                cam.grab(0.05)
            cam.software_trigger()
            cam.software_trigger()
            assert [f.frame_id for f in grab_all(cam, 2)] == [0, 1]
            with pytest.raises(CameraTimeout):
                cam.grab(0.05)

    def test_rate(self, subfolders):
        root, _ = subfolders
        with ReplayCamera(root, "left", rate_hz=20.0) as cam:
            t0 = time.monotonic()
            grab_all(cam, 5)
            assert time.monotonic() - t0 >= 4 / 20.0 - 0.01
            with pytest.raises(CameraTimeout, match="due after"):
                cam.grab(0.001)

    def test_loop_keeps_counting(self, tmp_path):
        for i, (left, right) in enumerate(views(2, grey=True)):
            write(tmp_path / f"{i}_left.png", left)
            write(tmp_path / f"{i}_right.png", right)
        with ReplayCamera(tmp_path, "left", loop=True) as cam:
            frames = grab_all(cam, 5)
        assert [f.frame_id for f in frames] == [0, 1, 2, 3, 4]
        assert [int(f.image.flat[0]) for f in frames] == [0, 1, 0, 1, 0]
        assert frames[0].image.ndim == 2

    def test_recorded_metadata_of_raw_pairs(self, tmp_path):
        left, right = views(1)[0]
        write(tmp_path / "p0" / "im0.png", left)
        write(tmp_path / "p0" / "im1.png", right)
        meta = {"left": {"camera_time_ns": 123, "exposure_us": 900.0, "gain_db": 1.5},
                "right": {"camera_time_ns": 456, "exposure_us": 910.0, "gain_db": None}}
        (tmp_path / "p0" / "meta.json").write_text(json.dumps(meta))
        with ReplayCamera(tmp_path, "right") as cam:
            f = cam.grab(1.0)
        assert (f.camera_time_ns, f.exposure_us, f.gain_db) == (456, 910.0, None)

    def test_replays_the_services_raw_store(self, tmp_path):
        from hrstereo.camera import Frame
        from hrstereo.service.raw_store import RawStore
        store = RawStore(tmp_path / "raw")
        pairs = views(3)
        for i, (left, right) in enumerate(pairs):
            frames = [Frame(img, cam, 40 + i, 10**9 * i + k, 1000.0 + i, 800.0 + k)
                      for k, (img, cam) in enumerate(((left, "L"), (right, "R")))]
            store.save(f"pair{i:06d}", *frames)
        with ReplayCamera(tmp_path / "raw", "left") as lc, \
                ReplayCamera(tmp_path / "raw", "right") as rc:
            got = [(lc.grab(1.0), rc.grab(1.0)) for _ in pairs]
        for i, (fl, fr) in enumerate(got):
            np.testing.assert_array_equal(fl.image, pairs[i][0])
            np.testing.assert_array_equal(fr.image, pairs[i][1])
            assert (fl.frame_id, fl.camera_time_ns, fr.camera_time_ns) == (i, 10**9 * i,
                                                                           10**9 * i + 1)
            assert (fl.exposure_us, fr.exposure_us) == (800.0, 801.0)

    def test_corrupt_file_is_camera_error_then_goes_on(self, subfolders):
        root, pairs = subfolders
        (root / "left" / "frame1.png").write_bytes(b"\x89PNG broken")
        with ReplayCamera(root, "left") as cam:
            assert cam.grab(1.0).frame_id == 0
            with pytest.raises(CameraError, match="frame 1: cannot read"):
                cam.grab(1.0)
            f = cam.grab(1.0)
        assert f.frame_id == 2
        np.testing.assert_array_equal(f.image, pairs[2][0])

    def test_error_trigger_line(self, subfolders):
        with ReplayCamera(subfolders[0]) as cam, pytest.raises(CameraError, match="Line1"):
            cam.configure(TriggerConfig())

    def test_error_software_trigger_in_free_run(self, subfolders):
        with ReplayCamera(subfolders[0]) as cam, pytest.raises(CameraError, match="mode='On'"):
            cam.software_trigger()

    def test_error_not_open(self, subfolders):
        with pytest.raises(CameraError, match="not open"):
            ReplayCamera(subfolders[0]).grab(1.0)

    @pytest.mark.parametrize("kw, msg", [({"side": "centre"}, "side"),
                                         ({"pattern": "*.png"}, "{side}"),
                                         ({"rate_hz": 0}, "rate_hz")])
    def test_error_arguments(self, tmp_path, kw, msg):
        with pytest.raises(ValueError, match=msg):
            ReplayCamera(tmp_path, **kw)
