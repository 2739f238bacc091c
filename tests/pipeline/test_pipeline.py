"""The Pipeline API end to end on small generated scenes, and each bad input's one clear error."""
import cv2
import numpy as np
import pytest

from hrstereo.errors import ConfigError, ModelError
from hrstereo.guidance import FixedGuide, simulated_guide
from hrstereo.io import Calibration
from hrstereo.pipeline import Pipeline, PPSRParams, load_pair, ppsr_sigma
from hrstereo.pipeline.ppsr import band_cap
from hrstereo.sgbmp import SGBMP
from hrstereo.synthetic import make_scene


def errors(d, gt):
    vis = np.isfinite(gt)
    est = vis & np.isfinite(d)
    err = np.abs(d - gt)[est]
    return est.sum() / vis.sum(), float((err > 2).mean()), float(err.mean())


@pytest.fixture(scope="module")
def small_scene():
    return make_scene(192, 256, seed=7)


class TestEndToEnd:
    def test_simulated_guide(self, small_scene):
        s = small_scene
        y, sigma = simulated_guide(s.disparity_visible, seed=7)
        r = Pipeline(guide=FixedGuide(y, sigma)).process(s.left, s.right)
        valid, bad2, avg = errors(r.disparity, s.disparity)
        assert valid > 0.9 and bad2 < 0.03 and avg < 0.6
        assert r.disparity.dtype == r.y.dtype == r.sigma.dtype == np.float32
        assert r.occlusion.dtype == bool and r.disparity.shape == (192, 256)
        assert set(r.timings) == {"check", "guidance", "upsample", "occlusion", "guided_filter",
                                  "ppsr", "sgbmp", "confidence", "total"}
        # the proposal finds most of the true occlusion
        assert (r.occlusion & s.occlusion).sum() > 0.7 * s.occlusion.sum()

    def test_onnx_model_with_depth(self, small_scene, tiny_model):
        # A constant guide at the middle of the range with a wide sigma: the pipeline's
        # plumbing (resize, pad, crop, scale, PPSR) must still let SGBMP find the truth.
        s = small_scene
        W = 256
        w_low = round(W * min(64 / 192, 96 / 256))  # 85 -> scale 256/85... computed as the guide does
        scale = W / w_low
        mid = float(np.nanmean(s.disparity))
        model = tiny_model(disparity=mid / scale, log_variance=2 * np.log(14 / scale), max_disparity=32)
        calib = Calibration(f=500.0, cx0=128.0, cy=96.0, cx1=130.0, baseline=0.2, width=256, height=192)
        r = Pipeline(model=model, threads=1, max_mean_band=None).process(s.left, s.right, calib)
        valid, bad2, avg = errors(r.disparity, s.disparity)
        assert valid > 0.85 and bad2 < 0.05 and avg < 0.8
        np.testing.assert_allclose(np.nanmedian(r.y), mid, rtol=1e-4)
        ok = np.isfinite(r.disparity)
        np.testing.assert_allclose(r.depth[ok], 500 * 0.2 / (r.disparity[ok] + 2), rtol=1e-5)
        assert "depth" in r.timings

    def test_params_reach_their_stage(self, small_scene):
        s = small_scene
        y, sigma = simulated_guide(s.disparity_visible)
        p = Pipeline(guide=FixedGuide(y, sigma), occlusion_sigma=4.0, lambda_b=2.0, guided_filter=False)
        resolved = p.describe()["sgbmp"]
        assert p.params["ppsr"].occlusion_sigma == 4.0 and resolved["lambda_b"] == 2.0
        assert resolved["P1"] == SGBMP().P1 and resolved["num_disparities"] is None
        assert p.params["guided_filter"].guided_filter is False


class TestPPSR:
    def test_occlusion_widens_sigma(self):
        sigma = np.array([[0.1, 2.0, 30.0, np.nan]], np.float32)
        occ = np.array([[False, True, True, False]])
        out = ppsr_sigma(sigma, occ, PPSRParams(occlusion_sigma=16.0, min_sigma=0.5))
        np.testing.assert_array_equal(out[0, :3], [0.5, 16.0, 30.0])
        assert np.isnan(out[0, 3])  # NaN keeps meaning "no guide: full range"

    @pytest.mark.parametrize("budget", [3, 10, 20.5, 40, 200, None])
    def test_band_cap_meets_the_budget(self, budget):
        w = np.random.default_rng(0).integers(0, 129, (50, 60)).astype(np.int32)
        cap = band_cap(np.bincount(w.ravel(), minlength=129), budget, 128)
        with pytest.raises(ValueError, match="129 entries"):  # widths, not their counts
            band_cap(w.ravel(), budget, 128)
        means = {c: np.minimum(w, c).mean() for c in range(3, 129)}
        if budget is None or budget >= 128:
            assert cap == 128
        else:  # the largest cap within the budget (3 at the least)
            assert cap == max([c for c, m in means.items() if m <= budget], default=3)

    def test_unsure_guide_is_capped(self, small_scene):
        s = small_scene
        y = np.full(s.disparity.shape, 40, np.float32)
        p = Pipeline(guide=FixedGuide(y, np.full_like(y, 30)), max_mean_band=20)
        r = p.process(s.left, s.right)
        assert r.meta["mean_band"] > 20 and r.meta["max_band"] <= 21
        # the budget judged the bands SGBMP would have searched uncapped, to the last digit
        lo, hi = SGBMP(num_disparities=r.num_disparities).ranges(*y.shape, r.y, r.sigma)
        assert r.meta["mean_band"] == (hi - lo).mean()

    def test_error_params(self):
        with pytest.raises(ConfigError, match="occlusion_sigma"):
            PPSRParams(occlusion_sigma=-1)
        with pytest.raises(ConfigError, match="max_mean_band"):
            PPSRParams(max_mean_band=1)


class TestErrors:
    @pytest.fixture
    def pipe(self):
        return Pipeline(guide=FixedGuide(np.full((32, 48), 5, np.float32), np.ones((32, 48), np.float32)))

    def test_error_unknown_parameter(self):
        with pytest.raises(ConfigError, match="Invalid field 'lamda_b'"):
            Pipeline(guide=FixedGuide(np.zeros((4, 4)), np.ones((4, 4))), lamda_b=3)

    def test_error_bad_matcher_value(self):
        with pytest.raises(ConfigError, match="block_size must be odd"):
            Pipeline(guide=FixedGuide(np.zeros((4, 4)), np.ones((4, 4))), block_size=4)

    def test_error_missing_builtin_model(self, monkeypatch, tmp_path):
        import hrstereo.guidance.onnx_guide as og
        monkeypatch.setattr(og, "DEFAULT_MODEL", tmp_path / "psmnu_small.onnx")
        with pytest.raises(ModelError, match="built-in model has not been installed"):
            Pipeline(guide="psmnu")

    def test_error_mismatched_arrays(self, pipe):
        a = np.zeros((32, 48, 3), np.uint8)
        with pytest.raises(ValueError, match="left is 48x32x3 but right is 40x32x3"):
            pipe.process(a, a[:, :40])
        with pytest.raises(TypeError, match="convert the image to uint8 or uint16"):
            pipe.process(a.astype(np.float32), a.astype(np.float32))

    def test_error_calibration_size(self, pipe):
        a = np.zeros((32, 48), np.uint8)
        calib = Calibration(f=1.0, cx0=0, cy=0, cx1=0, baseline=1, width=64, height=48)
        with pytest.raises(ValueError, match="calibration is for 64x48 images, the pair is 48x32"):
            pipe.process(a, a, calib)


class TestLoad:
    def test_loads_and_checks(self, tmp_path, small_scene):
        cv2.imwrite(str(tmp_path / "l.png"), small_scene.left[:, :, ::-1])
        cv2.imwrite(str(tmp_path / "r.tiff"), small_scene.right[:, :, ::-1])
        pair = load_pair(tmp_path / "l.png", tmp_path / "r.tiff")
        np.testing.assert_array_equal(pair.left, small_scene.left)
        assert pair.calibration is None and not pair.rectified_here

    def test_error_corrupt_image(self, tmp_path):
        (tmp_path / "l.png").write_bytes(b"\x89PNG garbage")
        cv2.imwrite(str(tmp_path / "r.png"), np.zeros((8, 8), np.uint8))
        with pytest.raises(ValueError, match=r"cannot read image .*l\.png"):
            load_pair(tmp_path / "l.png", tmp_path / "r.png")

    def test_error_mismatched_files(self, tmp_path):
        cv2.imwrite(str(tmp_path / "l.png"), np.zeros((8, 8), np.uint8))
        cv2.imwrite(str(tmp_path / "r.png"), np.zeros((8, 9), np.uint8))
        with pytest.raises(ValueError, match=r"l\.png is 8x8 but .*r\.png is 9x8"):
            load_pair(tmp_path / "l.png", tmp_path / "r.png")
        cv2.imwrite(str(tmp_path / "r16.png"), np.zeros((8, 8), np.uint16))
        with pytest.raises(TypeError, match="uint8 but .* uint16"):
            load_pair(tmp_path / "l.png", tmp_path / "r16.png")

    def test_error_wrong_calibration(self, tmp_path):
        cv2.imwrite(str(tmp_path / "l.png"), np.zeros((8, 8), np.uint8))
        (tmp_path / "calib.txt").write_text("cam0=[1 0 0; 0 1 0; 0 0 1]\ncam1=[1 0 0; 0 1 0; 0 0 1]\n"
                                            "baseline=100\nwidth=640\nheight=480\n")
        with pytest.raises(ValueError, match="calibration is for 640x480 images, the pair is 8x8"):
            load_pair(tmp_path / "l.png", tmp_path / "l.png", tmp_path / "calib.txt")



def test_load_raw_pair_with_yaml_is_rectified(tmp_path):
    from test_calibration import H, W, raw_rig, write_yaml
    img = np.random.default_rng(1).integers(0, 255, (H, W), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "l.png"), img)
    cv2.imwrite(str(tmp_path / "r.png"), img)
    calib = write_yaml(tmp_path / "rig.yaml", image_width=W, image_height=H, **raw_rig())
    pair = load_pair(tmp_path / "l.png", tmp_path / "r.png", calib)
    assert pair.rectified_here and pair.left.shape == (H, W) and pair.calibration.width == W
    assert not np.array_equal(pair.left, img)


@pytest.fixture(scope="module")
def run():
    s = make_scene(160, 240, seed=4, max_disparity=48)
    y, sigma = simulated_guide(s.disparity_visible, seed=4)
    p = Pipeline(guide=FixedGuide(y, sigma), num_disparities=64, occlusion_sigma=8.0,
                 min_confidence=0)
    return s, y, sigma, p, p.process(s.left, s.right)


class TestWiring:
    """Each stage gets what the one before it made (bugs that passed every test before: the
    guided filter's y thrown away, the occlusion mask not passed to PPSR)."""

    def test_y_is_the_guided_filters_output(self, run):
        from hrstereo.pipeline import guided_filter, occlusion_proposal
        s, y, sigma, p, r = run
        occ = occlusion_proposal(y, p.params["occlusion"])
        filtered, occ_f = guided_filter(y, occ, p.params["guided_filter"])
        np.testing.assert_array_equal(r.y, filtered)
        np.testing.assert_array_equal(r.occlusion, occ_f)
        assert not np.array_equal(filtered, y)  # the filter did change something here

    def test_sigma_is_raised_inside_the_occlusion_proposal(self, run):
        s, y, sigma, p, r = run
        assert r.occlusion.sum() > 100
        assert (r.sigma[r.occlusion] >= 8.0).all()
        assert (r.sigma[~r.occlusion] == np.maximum(sigma, 0.5)[~r.occlusion]).all()

    def test_the_matcher_gets_left_as_left_and_the_filtered_guide(self, run):
        s, y, sigma, p, r = run
        m = SGBMP(num_disparities=64)
        np.testing.assert_array_equal(m.compute(s.left, s.right, y=r.y, sigma=r.sigma),
                                      r.disparity)
        assert not np.array_equal(m.compute(s.right, s.left, y=r.y, sigma=r.sigma), r.disparity)


def test_the_threads_parameter_sets_the_matcher_too():
    # [pipeline.params] threads in the service: one budget for onnxruntime and OpenMP
    from hrstereo import _sgbmp, sgbmp
    before = sgbmp.get_num_threads()
    try:
        Pipeline(guide=FixedGuide(np.zeros((4, 4)), np.ones((4, 4))), threads=1)
        assert sgbmp.get_num_threads() == 1 and _sgbmp.parallel_threads() == 1
    finally:
        sgbmp.set_num_threads(before)


def test_max_depth_inf_from_the_command_line_keeps_every_depth():
    from hrstereo.pipeline import DepthParams
    assert DepthParams(max_depth="inf").max_depth == float("inf")  # --param max_depth=inf
    assert DepthParams().max_depth is None  # the default: derived from the rig and the guide
    with pytest.raises(ConfigError, match="max_depth"):
        DepthParams(max_depth="far")
