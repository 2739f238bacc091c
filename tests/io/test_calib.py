import cv2
import numpy as np
import pytest

from hrstereo.io import Calibration, read_middlebury_calib, read_pfm, read_q_matrix

TEDDY = """cam0=[1500 0 199; 0 1500 187; 0 0 1]
cam1=[1500 0 251; 0 1500 187; 0 0 1]
doffs=52
baseline=80
width=450
height=375
ndisp=64
isint=0
vmin=12
vmax=55
dyavg=0
dymax=0
"""


def _write(tmp_path, text):
    p = tmp_path / "calib.txt"
    p.write_text(text)
    return p


class TestMiddlebury:
    def test_parse(self, tmp_path):
        c = read_middlebury_calib(_write(tmp_path, TEDDY))
        assert (c.f, c.cx0, c.cy, c.cx1, c.doffs) == (1500, 199, 187, 251, 52)
        assert c.baseline == pytest.approx(0.08)
        assert (c.width, c.height, c.ndisp) == (450, 375, 64)

    def test_depth_formula(self, tmp_path):
        c = read_middlebury_calib(_write(tmp_path, TEDDY))
        z = c.depth(np.array([[30.0, np.nan], [-52.0, np.inf]]))
        assert z.dtype == np.float32
        assert z[0, 0] == pytest.approx(80 * 1500 / (30 + 52) / 1000, rel=1e-6)
        assert np.isnan(z[0, 1]) and np.isnan(z[1, 0]) and np.isnan(z[1, 1])

    def test_q_matches_cv2_reproject(self, tmp_path):
        import cv2

        c = read_middlebury_calib(_write(tmp_path, TEDDY))
        d = np.full((3, 4), 30.0, np.float32)
        xyz = cv2.reprojectImageTo3D(d, c.Q)
        np.testing.assert_allclose(xyz[..., 2], c.depth(d), rtol=1e-5)
        back = Calibration.from_q(c.Q, width=450, height=375, ndisp=64)
        assert back == c or np.allclose(
            [back.f, back.cx0, back.cy, back.cx1, back.baseline],
            [c.f, c.cx0, c.cy, c.cx1, c.baseline])

    def test_real_data_pixel_depth(self, shared_data):
        scene = shared_data / "MiddEval3/trainingQ/Teddy"
        c = read_middlebury_calib(scene / "calib.txt")
        d = read_pfm(scene / "disp0GT.pfm")
        assert d.shape == (c.height, c.width)
        # an independent oracle: triangulate the left pixel and its match in the right view
        # (x - d) with the two cameras' projection matrices, as the calibration file gives them
        K0 = np.array([[c.f, 0, c.cx0], [0, c.f, c.cy], [0, 0, 1]])
        K1 = np.array([[c.f, 0, c.cx1], [0, c.f, c.cy], [0, 0, 1]])
        P0 = K0 @ np.hstack([np.eye(3), np.zeros((3, 1))])
        P1 = K1 @ np.hstack([np.eye(3), [[-c.baseline], [0], [0]]])
        z = c.depth(d)
        for y, x in ((200, 225), (50, 400), (300, 100)):
            assert np.isfinite(d[y, x])
            X = cv2.triangulatePoints(P0, P1, np.array([[x], [y]], float),
                                      np.array([[x - d[y, x]], [y]], float))
            assert z[y, x] == pytest.approx(X[2, 0] / X[3, 0], rel=1e-5)

    def test_all_training_scenes(self, shared_data):
        files = sorted((shared_data / "MiddEval3/trainingQ").glob("*/calib.txt"))
        assert len(files) == 15
        for p in files:
            c = read_middlebury_calib(p)
            assert c.baseline > 0 and c.ndisp > 0

    @pytest.mark.parametrize("edit, match", [
        (("cam1=[1500 0 251; 0 1500 187;", "cam1=[1400 0 251; 0 1400 187;"), "cam1 focal"),
        (("0 1500 187; 0 0 1]\ndoffs", "0 1500 190; 0 0 1]\ndoffs"), "cam1 cy"),
        (("baseline=80", "baseline=-80"), "baseline"),
        (("doffs=52", "doffs=50"), "doffs"),
        (("width=450", "width=45.5"), "width"),
        (("width=450", "widht=450"), "invalid field 'widht'"),
        (("height=375\n", ""), "missing field height"),
        (("vmin=12", "vmin 12"), "malformed line"),
        (("cam0=[1500 0 199;", "cam0=[1500 1 199;"), "cam0"),
        (("cam0=[1500 0 199;", "cam0=[1500 0 x;"), "cam0"),
        (("ndisp=64", "ndisp=0"), "ndisp"),
    ])
    def test_error_fields(self, tmp_path, edit, match):
        with pytest.raises(ValueError, match=match):
            read_middlebury_calib(_write(tmp_path, TEDDY.replace(*edit)))


class TestQMatrix:
    def test_real_teddy_half(self, shared_data):
        q = read_q_matrix(shared_data / "MiddEval3/trainingH/Teddy/Q.dat")
        c = Calibration.from_q(q)
        assert (c.f, c.cx0, c.cy) == (3000, 398, 375)
        assert c.baseline == pytest.approx(0.08)
        np.testing.assert_allclose(c.Q, q)
        d = read_pfm(shared_data / "MiddEval3/trainingH/Teddy/disp0GT.pfm")
        z = c.depth(d)
        y, x = np.argwhere(np.isfinite(d))[1000]
        assert z[y, x] == pytest.approx(3000 * 0.08 / (d[y, x] + c.doffs), rel=1e-6)

    def test_real_shimizu(self, shared_data):
        c = Calibration.from_q(read_q_matrix(shared_data / "realworld/ShimizuBeam08/Q.dat"))
        assert 0.1 < c.baseline < 1.0 and c.f > 0

    def test_error_count(self, tmp_path):
        p = tmp_path / "Q.dat"
        p.write_text("1 0 0\n")
        with pytest.raises(ValueError, match="16 numbers"):
            read_q_matrix(p)

    def test_error_non_numeric(self, tmp_path):
        p = tmp_path / "Q.dat"
        p.write_text(" ".join(["1"] * 15 + ["x"]))
        with pytest.raises(ValueError, match="non-numeric"):
            read_q_matrix(p)

    def test_error_not_rectified(self):
        q = Calibration(1000, 300, 200, 300, 0.1).Q
        q[0, 1] = 0.5
        with pytest.raises(ValueError, match=r"Q\[0,1\]"):
            Calibration.from_q(q)

    def test_error_negative_baseline(self):
        q = Calibration(1000, 300, 200, 300, 0.1).Q
        q[3, 2] = -10
        with pytest.raises(ValueError, match=r"Q\[3,2\]"):
            Calibration.from_q(q)

    def test_error_shape(self):
        with pytest.raises(ValueError, match="4x4"):
            Calibration.from_q(np.eye(3))


class TestCalibration:
    @pytest.mark.parametrize("kwargs, match", [
        ({"f": 0}, "field f"), ({"baseline": 0}, "baseline"), ({"cx0": np.nan}, "cx0"),
        ({"width": -3}, "width"),
    ])
    def test_error_fields(self, kwargs, match):
        args = {"f": 1000.0, "cx0": 300.0, "cy": 200.0, "cx1": 310.0, "baseline": 0.1, **kwargs}
        with pytest.raises(ValueError, match=match):
            Calibration(**args)
