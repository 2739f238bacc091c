import numpy as np
import pytest

from hrstereo.io import read_pfm, write_pfm


class TestPfm:
    @pytest.mark.parametrize("shape", [(5, 7), (4, 6, 3)])
    @pytest.mark.parametrize("dtype", [np.float32, np.float64])
    def test_round_trip(self, tmp_path, shape, dtype):
        a = np.random.default_rng(0).normal(size=shape).astype(dtype)
        write_pfm(tmp_path / "a.pfm", a)
        b = read_pfm(tmp_path / "a.pfm")
        assert b.dtype == np.float32 and b.shape == shape
        np.testing.assert_array_equal(b, a.astype(np.float32))

    def test_nan_written_as_inf(self, tmp_path):
        a = np.array([[1.0, np.nan], [np.inf, 2.0]], np.float32)
        write_pfm(tmp_path / "a.pfm", a)
        b = read_pfm(tmp_path / "a.pfm")
        np.testing.assert_array_equal(b, [[1.0, np.inf], [np.inf, 2.0]])

    def test_rows_bottom_to_top_little_endian(self, tmp_path):
        write_pfm(tmp_path / "a.pfm", np.array([[1.0], [2.0]], np.float32))
        raw = (tmp_path / "a.pfm").read_bytes()
        assert raw.startswith(b"Pf\n1 2\n-1.0\n")
        np.testing.assert_array_equal(np.frombuffer(raw[-8:], "<f4"), [2.0, 1.0])

    def test_big_endian(self, tmp_path):
        data = np.array([[3.0, 4.0, 5.0], [0.0, 1.0, 2.0]], ">f4")  # bottom row first
        (tmp_path / "b.pfm").write_bytes(b"PF\n1 2\n1.0\n" + data.tobytes())
        b = read_pfm(tmp_path / "b.pfm")
        np.testing.assert_array_equal(b, [[[0, 1, 2]], [[3, 4, 5]]])

    def test_middlebury_gt(self, shared_data):
        d = read_pfm(shared_data / "MiddEval3/trainingQ/Teddy/disp0GT.pfm")
        assert d.shape == (375, 450) and d.dtype == np.float32
        finite = d[np.isfinite(d)]
        assert finite.size > 0.8 * d.size and 10 < np.median(finite) < 64

    def test_sceneflow(self, shared_data):
        files = sorted((shared_data / "sceneflow/disparity").rglob("*.pfm"))
        if not files:
            pytest.skip("no Scene Flow PFM files in shared data")
        d = read_pfm(files[0])
        assert d.shape == (540, 960) and np.isfinite(d).all() and (d > 0).all()

    @pytest.mark.parametrize("content, match", [
        (b"P5\n1 1\n-1.0\n\0\0\0\0", "header"),
        (b"Pf\n0 1\n-1.0\n", "header"),
        (b"Pf\n1 1\n0\n\0\0\0\0", "header"),
        (b"Pf\n2 2\n-1.0\n\0\0\0\0", "truncated"),
    ])
    def test_error_malformed(self, tmp_path, content, match):
        p = tmp_path / "bad.pfm"
        p.write_bytes(content)
        with pytest.raises(ValueError, match=match) as e:
            read_pfm(p)
        assert "bad.pfm" in str(e.value)

    def test_error_write_shape(self, tmp_path):
        with pytest.raises(ValueError, match="array"):
            write_pfm(tmp_path / "a.pfm", np.zeros((2, 2, 2), np.float32))

    def test_error_write_dtype(self, tmp_path):
        with pytest.raises(ValueError, match="float"):
            write_pfm(tmp_path / "a.pfm", np.zeros((2, 2), np.uint8))
