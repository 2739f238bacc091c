import cv2
import numpy as np
import pytest

from hrstereo.io import read_depth_png, read_image, read_kitti_disparity, write_depth_png


class TestReadImage:
    @pytest.mark.parametrize("ext", [".png", ".tif"])
    @pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
    def test_colour_is_rgb(self, tmp_path, ext, dtype):
        bgr = np.zeros((4, 5, 3), dtype)
        bgr[..., 0] = 7  # blue in OpenCV order
        cv2.imwrite(str(tmp_path / f"a{ext}"), bgr)
        img = read_image(tmp_path / f"a{ext}")
        assert img.dtype == dtype and img.shape == (4, 5, 3)
        assert (img[..., 2] == 7).all() and (img[..., 0] == 0).all()

    @pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
    def test_grey(self, tmp_path, dtype):
        g = np.arange(20, dtype=dtype).reshape(4, 5)
        cv2.imwrite(str(tmp_path / "g.png"), g)
        img = read_image(tmp_path / "g.png")
        assert img.dtype == dtype
        np.testing.assert_array_equal(img, g)

    def test_jpeg(self, tmp_path):
        # flat colour blocks survive JPEG within a few levels; red must come out first (RGB)
        bgr = np.zeros((16, 16, 3), np.uint8)
        bgr[..., 2] = 200  # red in OpenCV order
        cv2.imwrite(str(tmp_path / "a.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
        img = read_image(tmp_path / "a.jpg")
        assert img.shape == (16, 16, 3) and img.dtype == np.uint8
        assert np.abs(img[..., 0].astype(int) - 200).max() <= 3 and img[..., 2].max() <= 3

    def test_real_middlebury(self, shared_data):
        # against OpenCV's own reader, flipped to RGB by indexing (not by the code under test)
        path = shared_data / "MiddEval3/trainingQ/Teddy/im0.png"
        img = read_image(path)
        assert img.shape == (375, 450, 3) and img.dtype == np.uint8
        np.testing.assert_array_equal(img, cv2.imread(str(path))[..., ::-1])

    @pytest.mark.parametrize("content", [None, b"not an image"])
    def test_error_unreadable(self, tmp_path, content):
        p = tmp_path / "x.png"
        if content is not None:
            p.write_bytes(content)
        with pytest.raises(ValueError, match="cannot read image"):
            read_image(p)


class TestKittiDisparity:
    def test_scale_and_invalid(self, tmp_path):
        raw = np.array([[0, 256], [512 + 128, 65535]], np.uint16)
        cv2.imwrite(str(tmp_path / "d.png"), raw)
        d = read_kitti_disparity(tmp_path / "d.png")
        assert d.dtype == np.float32 and np.isnan(d[0, 0])
        np.testing.assert_allclose(d.ravel()[1:], [1.0, 2.5, 65535 / 256])

    def test_real_kitti(self, shared_data):
        d = read_kitti_disparity(shared_data / "kitti2015/training/disp_occ_0/000000_10.png")
        assert d.shape == (375, 1242)
        valid = np.isfinite(d)
        assert 0.05 < valid.mean() < 0.9 and 0 < np.nanmax(d) < 256

    def test_error_not_uint16(self, tmp_path):
        cv2.imwrite(str(tmp_path / "d.png"), np.zeros((2, 2), np.uint8))
        with pytest.raises(ValueError, match="uint16"):
            read_kitti_disparity(tmp_path / "d.png")


class TestDepthPng:
    def test_round_trip(self, tmp_path):
        z = np.array([[1.2341, np.nan, np.inf], [-1.0, 0.0, 70.0], [65.535, 0.0004, 3.0]],
                     np.float32)
        write_depth_png(tmp_path / "z.png", z)
        raw = cv2.imread(str(tmp_path / "z.png"), cv2.IMREAD_UNCHANGED)
        assert raw.dtype == np.uint16
        np.testing.assert_array_equal(raw, [[1234, 0, 0], [0, 0, 0], [65535, 0, 3000]])
        back = read_depth_png(tmp_path / "z.png")
        assert back.dtype == np.float32
        np.testing.assert_allclose(back[0, 0], 1.234, atol=1e-6)
        assert np.isnan(back[raw == 0]).all()

    def test_error_shape(self, tmp_path):
        with pytest.raises(ValueError, match="shape"):
            write_depth_png(tmp_path / "z.png", np.zeros((2, 2, 3), np.float32))

    def test_error_dtype(self, tmp_path):
        with pytest.raises(ValueError, match="float"):
            write_depth_png(tmp_path / "z.png", np.zeros((2, 2), np.uint16))

    def test_error_read_not_uint16(self, tmp_path):
        cv2.imwrite(str(tmp_path / "z.png"), np.zeros((2, 2, 3), np.uint8))
        with pytest.raises(ValueError, match="uint16"):
            read_depth_png(tmp_path / "z.png")


def test_a_huge_png_is_refused_before_decoding(tmp_path):
    # before: a 425 KB PNG of 20000x20000 was decoded (1.2 GB) and then ran out of memory
    import struct
    import zlib
    from hrstereo.io import read_image
    w = h = 20000
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = lambda kind, data: (struct.pack(">I", len(data)) + kind + data  # noqa: E731
                                + struct.pack(">I", zlib.crc32(kind + data)))
    p = tmp_path / "huge.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b""))
    with pytest.raises(ValueError, match=r"huge\.png is 20000x20000: more than 67108864 pixels"):
        read_image(p)
