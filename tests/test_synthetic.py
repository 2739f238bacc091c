import cv2
import numpy as np
import pytest

from hrstereo.synthetic import Scene, make_scene


def _photometric_error(s):
    """|left - bilinear right at x - d| in grey levels, and where x - d lies in the image."""
    h, w = s.disparity.shape
    left = cv2.cvtColor(s.left, cv2.COLOR_RGB2GRAY).astype(np.float32)
    right = cv2.cvtColor(s.right, cv2.COLOR_RGB2GRAY).astype(np.float32)
    mapx = (np.arange(w, dtype=np.float32)[None, :] - s.disparity_visible).astype(np.float32)
    mapy = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
    warped = cv2.remap(right, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.abs(warped - left), mapx >= 0


@pytest.fixture(scope="module")
def scene():
    return make_scene(188, 257, seed=4)


class TestMakeScene:
    def test_fields(self, scene):
        assert isinstance(scene, Scene)
        assert scene.left.shape == scene.right.shape == (188, 257, 3)
        assert scene.left.dtype == scene.right.dtype == np.uint8
        assert scene.disparity.dtype == scene.disparity_visible.dtype == np.float32
        assert scene.occlusion.dtype == bool
        assert not np.isnan(scene.disparity_visible).any()
        np.testing.assert_array_equal(scene.occlusion, np.isnan(scene.disparity))
        ok = ~scene.occlusion
        np.testing.assert_array_equal(scene.disparity[ok], scene.disparity_visible[ok])
        assert scene.seed == 4 and scene.params["width"] == 257

    def test_deterministic(self):
        a, b = make_scene(96, 128, seed=7), make_scene(96, 128, seed=7)
        for name in ("left", "right", "disparity_visible", "occlusion"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(a.disparity, b.disparity)  # NaN compare equal here
        c = make_scene(96, 128, seed=8)
        assert not np.array_equal(a.left, c.left)

    @pytest.mark.parametrize("style", ["inspection", "flying"])
    def test_photometric_consistency(self, style):
        s = make_scene(188, 257, seed=11, style=style)
        err, inview = _photometric_error(s)
        visible = ~s.occlusion
        occluded = s.occlusion & inview
        assert np.median(err[visible]) < 3
        assert occluded.sum() > 100
        assert (err[occluded] > 10).mean() > 3 * (err[visible] > 10).mean()

    def test_out_of_view_is_nan(self, scene):
        xr = np.arange(scene.disparity.shape[1])[None, :] - scene.disparity_visible
        assert np.isnan(scene.disparity[xr < -0.5]).all()
        assert (xr < -0.5).any()

    @pytest.mark.parametrize("width", [1028, 4112])
    def test_default_range_scales_with_width(self, width):
        # Only the defaults are checked here; a small height keeps the 4112 case cheap.
        s = make_scene(64, width, seed=2)
        assert s.params["min_disparity"] == pytest.approx(width * 100 / 4112)
        assert s.params["max_disparity"] == pytest.approx(width * 1000 / 4112)
        lo, hi = s.disparity_visible.min(), s.disparity_visible.max()
        assert lo == pytest.approx(width * 100 / 4112, abs=1e-3)
        assert width * 800 / 4112 < hi <= width * 1000 / 4112 + 1e-3

    def test_range_override(self):
        s = make_scene(96, 128, seed=3, min_disparity=5, max_disparity=20)
        assert 5 - 1e-4 <= s.disparity_visible.min() and s.disparity_visible.max() <= 20 + 1e-4

    def test_planes_are_exact(self, scene):
        # The background is the first surface; where it is visible the GT equals its plane.
        a, b, c = scene.params["surfaces"][0]["plane"]
        y, x = np.mgrid[:188, :257]
        plane = (a * x + b * y + c).astype(np.float32)
        on_bg = np.isclose(scene.disparity_visible, plane, atol=1e-4)
        assert on_bg.mean() > 0.2
        assert (scene.disparity_visible >= plane - 1e-3).all()  # nothing lies behind the wall

    def test_user_textures(self):
        rng = np.random.default_rng(0)
        tex = [rng.integers(0, 255, (40, 50), dtype=np.uint8),
               rng.integers(0, 255, (30, 30, 3), dtype=np.uint8)]
        s = make_scene(64, 96, seed=1, textures=tex, style="flying")
        assert s.left.shape == (64, 96, 3) and s.params["textures"] == "user (2)"

    def test_tiny(self):
        s = make_scene(64, 64, seed=0, n_objects=0)
        assert s.left.shape == (64, 64, 3)

    @pytest.mark.parametrize("kwargs", [
        {"height": 10}, {"width": 20000}, {"min_disparity": -1},
        {"min_disparity": 30, "max_disparity": 20}, {"max_disparity": 2000},
        {"min_disparity": float("nan")}, {"style": "cartoon"}, {"n_objects": -1},
    ])
    def test_error_bad_arguments(self, kwargs):
        with pytest.raises(ValueError):
            make_scene(**{"height": 96, "width": 128, **kwargs})

    def test_error_non_integer_size(self):
        with pytest.raises(TypeError, match="height"):
            make_scene(96.5, 128)

    @pytest.mark.parametrize("textures, match", [
        ([], "non-empty"), ([np.zeros((20, 20), np.float32)], "uint8"),
        ([np.zeros((4, 20), np.uint8)], "shape"), ([np.zeros((20, 20, 2), np.uint8)], "shape"),
    ])
    def test_error_textures(self, textures, match):
        with pytest.raises(ValueError, match=match):
            make_scene(96, 128, textures=textures)
