"""Every calibration format against a known depth; raw pairs, bad and inconsistent files."""
import cv2
import numpy as np
import pytest

from hrstereo.io import Calibration, read_opencv_yaml
from hrstereo.synthetic import make_scene
from hrstereo.pipeline import DepthParams, depth, point_cloud, read_calibration

F, CX0, CX1, CY, B = 1000.0, 300.0, 320.0, 200.0, 0.1   # px, px, px, px, m
W, H = 640, 400


def write_middlebury(path):
    path.write_text(f"cam0=[{F} 0 {CX0}; 0 {F} {CY}; 0 0 1]\ncam1=[{F} 0 {CX1}; 0 {F} {CY}; 0 0 1]\n"
                    f"doffs={CX1 - CX0}\nbaseline={B * 1000}\nwidth={W}\nheight={H}\nndisp=256\n")
    return path


def write_q(path):
    q = Calibration(F, CX0, CY, CX1, B).Q
    path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in q))
    return path


def write_yaml(path, **mats):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    for k, v in mats.items():
        fs.write(k, v)
    fs.release()
    return path


def raw_rig():
    K1 = np.array([[F, 0, CX0], [0, F, CY], [0, 0, 1]])
    K2 = np.array([[F * 1.01, 0, CX1], [0, F * 1.01, CY + 3], [0, 0, 1]])
    D1 = np.array([[-0.05, 0.01, 0.001, -0.001, 0.0]])
    D2 = np.array([[-0.04, 0.02, 0.0, 0.001, 0.0]])
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    T = np.array([[-B], [0.002], [0.001]])
    return dict(K1=K1, D1=D1, K2=K2, D2=D2, R=R, T=T)


def yaml_p(path):
    P1 = np.array([[F, 0, CX0, 0], [0, F, CY, 0], [0, 0, 1, 0]])
    P2 = np.array([[F, 0, CX1, -F * B], [0, F, CY, 0], [0, 0, 1, 0]])
    return write_yaml(path, K1=P1[:, :3].copy(), D1=np.zeros((1, 5)), K2=P2[:, :3].copy(),
                      D2=np.zeros((1, 5)), R1=np.eye(3), R2=np.eye(3), P1=P1, P2=P2,
                      image_width=W, image_height=H)


class TestFormats:
    @pytest.mark.parametrize("fmt", ["middlebury", "q", "yaml_p"])
    def test_known_depth(self, tmp_path, fmt):
        path = {"middlebury": lambda: write_middlebury(tmp_path / "calib.txt"),
                "q": lambda: write_q(tmp_path / "Q.dat"),
                "yaml_p": lambda: yaml_p(tmp_path / "stereo.yaml")}[fmt]()
        calib, _ = read_calibration(path)
        d = np.array([[80.0, 180.0, np.nan, -20.0]], np.float32)
        z = depth(d, calib)
        # Z = f B / (d + doffs): 1000 * 0.1 / 100 = 1 m, / 200 = 0.5 m; d + doffs <= 0 -> invalid
        np.testing.assert_allclose(z[0, :2], [1.0, 0.5], rtol=1e-6)
        assert np.isnan(z[0, 2:]).all() and z.dtype == np.float32

    def test_yaml_raw_pair_known_depth(self, tmp_path):
        rig = raw_rig()
        rect = read_opencv_yaml(write_yaml(tmp_path / "raw.yaml", image_width=W, image_height=H, **rig))
        # An independent route to the rectified pixels: project a 3-D point into the raw cameras,
        # then undistort/rectify the points as OpenCV does with the same convention.
        R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(rig["K1"], rig["D1"], rig["K2"], rig["D2"], (W, H),
                                                    rig["R"], rig["T"], flags=cv2.CALIB_ZERO_DISPARITY,
                                                    alpha=0)
        pts = np.array([[0.05, -0.02, 2.5], [-0.1, 0.05, 1.2], [0.0, 0.0, 4.0]])
        zero = np.zeros(3)
        pl = cv2.projectPoints(pts, zero, zero, rig["K1"], rig["D1"])[0]
        pr = cv2.projectPoints(pts, cv2.Rodrigues(rig["R"])[0], rig["T"], rig["K2"], rig["D2"])[0]
        ql = cv2.undistortPoints(pl, rig["K1"], rig["D1"], R=R1, P=P1)[:, 0]
        qr = cv2.undistortPoints(pr, rig["K2"], rig["D2"], R=R2, P=P2)[:, 0]
        assert np.abs(ql[:, 1] - qr[:, 1]).max() < 1e-3  # rectified: same row
        calib = rect.calibration
        z = depth((ql[:, 0] - qr[:, 0])[None].astype(np.float32), calib)
        z_true = (R1 @ pts.T)[2]  # depth along the rectified left camera's axis
        np.testing.assert_allclose(z[0], z_true, rtol=1e-4)
        assert abs(calib.baseline - np.linalg.norm(rig["T"])) < 1e-9

    def test_yaml_as_stereo_calibrate_saves_it(self, tmp_path):
        # what a cv2.FileStorage dump after stereoCalibrate holds: E, F and the rms too, and
        # OpenCV's stereo_calib sample names the intrinsics M1, M2; the same rig either way
        rig = raw_rig()
        plain = read_opencv_yaml(write_yaml(tmp_path / "plain.yaml", image_width=W,
                                            image_height=H, **rig)).calibration
        E = np.cross(np.eye(3), rig["T"].ravel()) @ rig["R"]
        full = dict(rig, E=E, F=np.eye(3), rms=0.31)
        full["M1"], full["M2"] = full.pop("K1"), full.pop("K2")
        got = read_opencv_yaml(write_yaml(tmp_path / "full.yaml", image_width=W,
                                          image_height=H, **full)).calibration
        assert got == plain
        with pytest.raises(ValueError, match="invalid field 'Kx'"):  # unknown keys still fail
            read_opencv_yaml(write_yaml(tmp_path / "typo.yaml", image_width=W, image_height=H,
                                        Kx=np.eye(3), **rig))
        with pytest.raises(ValueError, match="both M1 and K1"):
            read_opencv_yaml(write_yaml(tmp_path / "both.yaml", image_width=W, image_height=H,
                                        M1=rig["K1"], **rig))

    def test_yaml_maps_are_cached_and_rectify(self, tmp_path):
        path = write_yaml(tmp_path / "raw.yaml", image_width=W, image_height=H, **raw_rig())
        assert read_opencv_yaml(path) is read_opencv_yaml(path)
        rect = read_opencv_yaml(path)
        img = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
        a, b = rect.apply(img, img)
        assert a.shape == img.shape and a.dtype == np.uint8 and not np.array_equal(a, b)
        with pytest.raises(ValueError, match="calibration is for 640x400"):
            rect.apply(img[:100], img[:100])

    def test_point_cloud(self):
        calib = Calibration(F, CX0, CY, CX1, B)
        d = np.full((2, 3), np.nan, np.float32)
        d[1, 2] = 80.0
        z = depth(d, calib)
        img = np.zeros((2, 3, 3), np.uint8)
        img[1, 2] = (10, 20, 30)
        pts, cols = point_cloud(z, calib, img)
        np.testing.assert_allclose(pts, [[(2 - CX0) / F, (1 - CY) / F, 1.0]], rtol=1e-6)
        np.testing.assert_array_equal(cols, [[10, 20, 30]])

    def test_sixteen_bit_colours_keep_one_scale(self):
        # a 12-bit camera's frames: a pixel of value 2048 is the same grey whatever the frame's
        # own maximum (4095 or 2500), the full 12-bit range mapped to 255
        calib = Calibration(F, CX0, CY, CX1, B)
        z = depth(np.full((1, 2), 80.0, np.float32), calib)
        colours = []
        for top in (4095, 2500):
            img = np.array([[2048, top]], np.uint16)
            colours.append(point_cloud(z, calib, img)[1][0, 0])
        assert colours[0] == colours[1] == round(2048 * 255 / 4095)

    def test_max_depth(self):
        z = depth(np.array([[80.0, 1.0]], np.float32), Calibration(F, CX0, CY, CX1, B),
                  DepthParams(max_depth=2.0))
        assert z[0, 0] == pytest.approx(1.0) and np.isnan(z[0, 1])


class TestRealFiles:
    def test_middlebury_calib(self, middlebury_q):
        from hrstereo.io import read_pfm
        scene = middlebury_q / "Adirondack"
        calib, rect = read_calibration(scene / "calib.txt")
        gt = read_pfm(scene / "disp0GT.pfm")
        text = dict(ln.split("=", 1) for ln in (scene / "calib.txt").read_text().splitlines() if "=" in ln)
        f = float(text["cam0"].strip("[").split()[0])
        assert rect is None and calib.width == gt.shape[1]
        z = depth(np.where(np.isfinite(gt), gt, np.nan).astype(np.float32), calib)
        ok = np.isfinite(z)
        ref = calib.f * calib.baseline / (gt[ok] + float(text["doffs"]))
        np.testing.assert_allclose(z[ok], ref, rtol=1e-5)
        assert f == calib.f and calib.baseline == pytest.approx(float(text["baseline"]) / 1000)

    def test_q_dat(self, shared_data):
        path = shared_data / "MiddEval3" / "trainingH" / "Teddy" / "Q.dat"
        if not path.exists():
            pytest.skip(f"{path} not found")
        q = np.loadtxt(path).reshape(4, 4)
        calib, _ = read_calibration(path)
        # through Q directly: [X Y Z W] = Q [x y d 1]
        v = q @ np.array([100.0, 50.0, 40.0, 1.0])
        assert depth(np.array([[40.0]], np.float32), calib)[0, 0] == pytest.approx(v[2] / v[3], rel=1e-6)


class TestErrors:
    def test_error_missing_file(self, tmp_path):
        with pytest.raises(ValueError, match="cannot read calibration"):
            read_calibration(tmp_path / "none.txt")

    def test_error_garbage(self, tmp_path):
        p = tmp_path / "x.dat"
        p.write_text("1 2 3")
        with pytest.raises(ValueError, match="not a calib.txt, Q matrix or OpenCV YAML"):
            read_calibration(p)

    def test_error_inconsistent_middlebury(self, tmp_path):
        p = write_middlebury(tmp_path / "calib.txt")
        p.write_text(p.read_text().replace("doffs=20.0", "doffs=35"))
        with pytest.raises(ValueError, match="doffs"):
            read_calibration(p)

    def test_error_yaml_missing_field(self, tmp_path):
        rig = raw_rig()
        del rig["T"]
        with pytest.raises(ValueError, match="needs either R and T"):
            read_calibration(write_yaml(tmp_path / "a.yaml", image_width=W, image_height=H, **rig))

    def test_error_yaml_unknown_field(self, tmp_path):
        with pytest.raises(ValueError, match="invalid field 'Rx'"):
            read_calibration(write_yaml(tmp_path / "a.yaml", image_width=W, image_height=H,
                                        Rx=np.eye(3), **raw_rig()))

    def test_error_yaml_bad_shape(self, tmp_path):
        rig = raw_rig()
        rig["K1"] = np.eye(4)
        with pytest.raises(ValueError, match="K1 must be 3x3"):
            read_calibration(write_yaml(tmp_path / "a.yaml", image_width=W, image_height=H, **rig))

    def test_error_yaml_vertical_rig(self, tmp_path):
        rig = raw_rig()
        rig["T"] = np.array([[0.0], [-B], [0.0]])
        with pytest.raises(ValueError, match="vertically"):
            read_calibration(write_yaml(tmp_path / "a.yaml", image_width=W, image_height=H, **rig))

    def test_error_yaml_p_sign(self, tmp_path):
        p = yaml_p(tmp_path / "s.yaml")
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        mats = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R1", "R2", "P1", "P2")}
        fs.release()
        mats["P2"][0, 3] *= -1
        with pytest.raises(ValueError, match="right camera on the right"):
            read_calibration(write_yaml(tmp_path / "b.yaml", image_width=W, image_height=H, **mats))


class TestYamlFaults:
    """What a field engineer's broken calibration file does: one ValueError naming the file,
    before anything large is allocated (before: cv2.error, SystemError, or 40 GB of maps)."""

    def test_zero_baseline(self, tmp_path):
        rig = raw_rig()
        rig["T"] = np.zeros((3, 1))
        p = write_yaml(tmp_path / "a.yaml", image_width=W, image_height=H, **rig)
        with pytest.raises(ValueError, match=r"a\.yaml: field T is zero"):
            read_calibration(p)

    @pytest.mark.parametrize("text", [
        b"%YAML:1.0\n---\n",                                   # header only
        b"%YAML:1.0\n---\nK1: [1, 2\n  : : ]]\n",              # malformed
        b"%YAML:1.0\n" + bytes(range(256)) * 4,                # binary after the header
        b"%YAML:1.0\n---\n- 1\n- 2\n",                         # a list, not named fields
    ], ids=["header-only", "malformed", "binary", "list"])
    def test_unreadable_file(self, tmp_path, text):
        p = tmp_path / "bad.yaml"
        p.write_bytes(text)
        with pytest.raises(ValueError, match=r"bad\.yaml"):
            read_calibration(p)

    def test_huge_size_is_refused(self, tmp_path):
        p = write_yaml(tmp_path / "a.yaml", image_width=100000, image_height=100000, **raw_rig())
        with pytest.raises(ValueError, match="100000x100000 is beyond 32767 px"):
            read_calibration(p)

    def test_maps_wait_for_a_pair_of_the_right_size(self, tmp_path):
        # a plausible but wrong size: nothing is built until a pair of that size comes
        p = write_yaml(tmp_path / "a.yaml", image_width=20000, image_height=15000, **raw_rig())
        _, rect = read_calibration(p)
        img = np.zeros((H, W, 3), np.uint8)
        with pytest.raises(ValueError, match="calibration is for 20000x15000"):
            rect.apply(img, img)
        assert "maps" not in rect.__dict__

    @pytest.mark.parametrize("key", ["R", "R1"])
    def test_not_a_rotation(self, tmp_path, key):
        if key == "R":
            rig = raw_rig()
            rig["R"] = np.ones((3, 3))
            p = write_yaml(tmp_path / "a.yaml", image_width=W, image_height=H, **rig)
        else:
            fs = cv2.FileStorage(str(yaml_p(tmp_path / "s.yaml")), cv2.FILE_STORAGE_READ)
            mats = {k: fs.getNode(k).mat() for k in ("K1", "D1", "K2", "D2", "R1", "R2", "P1",
                                                      "P2")}
            fs.release()
            mats["R1"] = mats["R1"] * 2
            p = write_yaml(tmp_path / "a.yaml", image_width=W, image_height=H, **mats)
        with pytest.raises(ValueError, match=f"field {key} is not a rotation"):
            read_calibration(p)


def test_a_ros_camera_info_file_without_its_partner_gets_a_clear_error(tmp_path):
    # it once failed as "Q matrix holds a non-numeric entry"
    path = tmp_path / "left.yaml"
    path.write_text("image_width: 640\nimage_height: 480\ncamera_name: left\n"
                    "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n"
                    "distortion_model: plumb_bob\n"
                    "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [500, 0, 320, 0, 0, 500, 240, 0, 0, 0, 1, 0]\n")
    with pytest.raises(ValueError, match="ROS camera_info of one camera; its partner .*right.yaml"):
        read_calibration(path)


def test_the_calibrations_ndisp_sets_the_range(tmp_path):
    # hrstereo run once searched 192 where calib.txt said 73; eval used 73 (rounded to 80)
    from hrstereo.guidance import FixedGuide
    from hrstereo.pipeline import Pipeline
    s = make_scene(96, 128, seed=4, max_disparity=30)
    g = FixedGuide(s.disparity_visible, np.ones_like(s.disparity_visible))
    calib = Calibration(100.0, 63.5, 47.5, 63.5, 0.1, width=128, height=96, ndisp=73)
    assert Pipeline(guide=g).process(s.left, s.right, calib).num_disparities == 80
    assert Pipeline(guide=g).process(s.left, s.right).num_disparities != 80
    assert Pipeline(guide=g, num_disparities=32).process(s.left, s.right,
                                                         calib).num_disparities == 32


def test_a_raw_pair_run_is_traceable_to_the_rig(tmp_path):
    # raw pair + OpenCV YAML: result.json holds R1, R2, P1, P2 and Q (a cloud goes back into the
    # raw left camera with R1^T), and the rectified left image is written when asked for
    import json

    import cv2

    from hrstereo.guidance import FixedGuide
    from hrstereo.pipeline import OutputSpec, Pipeline
    from hrstereo.pipeline.files import PairSpec, process_pair
    from hrstereo.pipeline.load import load_pair
    rig = raw_rig()
    yaml = write_yaml(tmp_path / "rig.yaml", image_width=W, image_height=H, **rig)
    rng = np.random.default_rng(5)
    for name in ("l.png", "r.png"):
        cv2.imwrite(str(tmp_path / name), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    spec = PairSpec("p", tmp_path / "l.png", tmp_path / "r.png", yaml)
    g = FixedGuide(np.full((H, W), 20, np.float32), np.full((H, W), 4, np.float32))
    outputs = OutputSpec(("disparity", "rectified_left"))
    side = process_pair(Pipeline(guide=g, num_disparities=64), spec, tmp_path / "o",
                        outputs=outputs)
    rect = side["rectification"]
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(rig["K1"], rig["D1"], rig["K2"], rig["D2"],
                                                (W, H), rig["R"], rig["T"],
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    np.testing.assert_allclose(rect["R1"], R1, atol=1e-9)
    np.testing.assert_allclose(rect["P2"], P2, atol=1e-6)
    assert np.array(rect["Q"]).shape == (4, 4)
    assert json.loads((tmp_path / "o" / "result.json").read_text())["rectification"] == rect
    pair = load_pair(spec.left, spec.right, yaml)
    saved = cv2.imread(str(tmp_path / "o" / "left_rectified.png"))[..., ::-1]
    np.testing.assert_array_equal(saved, pair.left)
    # "every file" leaves the rectified image out: it is written only when named
    side = process_pair(Pipeline(guide=g, num_disparities=64), spec, tmp_path / "o2")
    assert "rectified_left" not in side["files"]


def _camera_info(path, size, K, D, R, P):
    fmt = lambda a: ", ".join(repr(float(v)) for v in np.ravel(a))  # noqa: E731
    mats = {"camera_matrix": K, "distortion_coefficients": np.atleast_2d(D),
            "rectification_matrix": R, "projection_matrix": P}
    text = f"image_width: {size[0]}\nimage_height: {size[1]}\ncamera_name: cam\n"
    for key, a in mats.items():
        text += f"{key}:\n  rows: {a.shape[0]}\n  cols: {a.shape[1]}\n  data: [{fmt(a)}]\n"
        if key == "camera_matrix":
            text += "distortion_model: plumb_bob\n"
    path.write_text(text)
    return path


def test_a_ros_camera_info_pair_is_the_same_rig_as_its_opencv_yaml(tmp_path):
    # cameracalibrator's left.yaml + right.yaml, from the same stereoRectify as an OpenCV YAML
    # with R1, R2, P1, P2: the same rectified calibration
    rig = raw_rig()
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(rig["K1"], rig["D1"], rig["K2"], rig["D2"], (W, H),
                                                rig["R"], rig["T"], flags=cv2.CALIB_ZERO_DISPARITY,
                                                alpha=0)
    left = _camera_info(tmp_path / "left.yaml", (W, H), rig["K1"], rig["D1"], R1, P1)
    _camera_info(tmp_path / "right.yaml", (W, H), rig["K2"], rig["D2"], R2, P2)
    yaml = write_yaml(tmp_path / "rp.yaml", image_width=W, image_height=H, K1=rig["K1"],
                      D1=rig["D1"], K2=rig["K2"], D2=rig["D2"], R1=R1, R2=R2, P1=P1, P2=P2)
    ros, rect = read_calibration(left)
    want, _ = read_calibration(yaml)
    assert rect is not None
    np.testing.assert_allclose([ros.f, ros.cx0, ros.cy, ros.cx1, ros.baseline],
                               [want.f, want.cx0, want.cy, want.cx1, want.baseline], rtol=1e-9)
    assert abs(ros.baseline - np.linalg.norm(rig["T"])) < 1e-6
    assert (ros.width, ros.height) == (W, H)
