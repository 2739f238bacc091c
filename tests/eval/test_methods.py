"""The method registry and the OpenCV methods' parameters."""
import cv2
import numpy as np
import pytest

from hrstereo.eval import methods as reg
from hrstereo.synthetic import make_scene


@pytest.fixture(scope="module")
def scene():
    return make_scene(96, 160, seed=7, min_disparity=4, max_disparity=40)


def test_sgbm_is_opencv_with_the_papers_parameters(scene):
    d = reg.sgbm_disparity(scene.left, scene.right, 41)
    ref = cv2.StereoSGBM_create(0, 48, 7, P1=1000, P2=4000, disp12MaxDiff=2, preFilterCap=31,
                                uniquenessRatio=10, speckleWindowSize=39,
                                speckleRange=4).compute(scene.left, scene.right)
    assert d.dtype == np.float32 and d.shape == scene.disparity.shape
    assert np.array_equal(np.isnan(d), ref < 0)
    assert np.array_equal(d[ref >= 0], ref[ref >= 0] / 16.0)


def test_sgbmur_keeps_more(scene):
    built = reg.build("sgbm,sgbmur")
    d10 = built["sgbm"][1](scene.left, scene.right, 48)
    d0 = built["sgbmur"][1](scene.left, scene.right, 48)
    assert np.isfinite(d0).sum() > np.isfinite(d10).sum()


def test_gt_methods(scene):
    built = reg.build(["gt", "gt-noisy"])
    gt = scene.disparity_visible
    assert np.array_equal(built["gt"][1](None, None, 48, gt=gt), gt)
    noisy = built["gt-noisy"][1](None, None, 48, gt=gt)
    assert 0.02 < np.isnan(noisy).mean() < 0.08
    assert np.nanstd(noisy - gt) == pytest.approx(1.0, rel=0.1)
    assert built["gt"][0].needs_gt and built["gt"][0].dense


def test_registry_extends():
    @reg.register("test-const", "a constant disparity")
    def _const(**_):
        return lambda left, right, num_disparities: np.full(left.shape[:2], 3, np.float32)
    try:
        (m, run), = reg.build("test-const", model=None, threads=None).values()
        assert m.description == "a constant disparity" and not m.dense
        assert run(np.zeros((4, 5), np.uint8), None, 16).shape == (4, 5)
        with pytest.raises(ValueError, match="already registered"):
            reg.register("test-const", "again")(_const)
    finally:
        del reg.METHODS["test-const"]


def test_paper_methods_registered():
    assert {"sgbm", "sgbmur", "psmnu", "sgbmp", "sgbmp-noprior"} <= set(reg.METHODS)
    assert reg.METHODS["psmnu"].dense and not reg.METHODS["sgbmp"].dense


def test_error_unknown_method():
    with pytest.raises(ValueError, match="unknown method 'sgmb'; known: sgbm"):
        reg.build("sgmb")


def test_error_repeated_method():
    with pytest.raises(ValueError, match="given twice"):
        reg.build("sgbm,sgbm")


def test_error_no_method():
    with pytest.raises(ValueError, match="no method"):
        reg.build(" , ")


def test_error_unknown_opencv_parameter(scene):
    with pytest.raises(ValueError, match="uniqueness"):
        reg.sgbm_disparity(scene.left, scene.right, 48, uniqueness=0)


def test_error_range_too_wide(scene):
    with pytest.raises(ValueError, match="cannot search 160 disparities"):
        reg.sgbm_disparity(scene.left, scene.right, 150)


@pytest.mark.parametrize("n,expected", [(1, 16), (16, 16), (17, 32), (73, 80), (272, 272)])
def test_search_range_as_opencv_and_the_pipeline(n, expected):
    from hrstereo.pipeline.ppsr import num_disparities
    assert reg.search_range(n) == expected == num_disparities(n - 1)


def test_sgbmp_searches_the_cases_range(scene):
    from hrstereo.guidance import FixedGuide
    # a guide whose bands (30..90 px) cross the range's end: answers stay inside [0, 48)
    y = np.full(scene.disparity.shape, 60, np.float32)
    run = reg.build("sgbmp", guide=FixedGuide(y, np.full_like(y, 10)))["sgbmp"][1]
    p = run(scene.left, scene.right, 41)
    assert isinstance(p, reg.Prediction)
    d = p.dense
    assert np.isfinite(d).any() and np.nanmax(d) < reg.search_range(41) == 48


def test_sgbmp_methods_threshold_and_dense(scene):
    # sgbmp-fused is scored at the default threshold, sgbmp-dense on every matched pixel of the
    # same run: same dense map and confidence, and the thresholded map is the dense one less the
    # pixels below the default
    from hrstereo.guidance import FixedGuide
    from hrstereo.pipeline.confidence import DEFAULT_MIN_CONFIDENCE
    from hrstereo.synthetic import make_scene
    s = make_scene(96, 160, seed=7, max_disparity=40.0, style="flying")
    y = np.nan_to_num(s.disparity_visible) + 0.3
    guide = FixedGuide(y, np.full_like(y, 2.0))
    built = reg.build("sgbmp-fused,sgbmp-dense", guide=guide)
    a = built["sgbmp-fused"][1](s.left, s.right, 41)
    b = built["sgbmp-dense"][1](s.left, s.right, 41)
    np.testing.assert_array_equal(a.dense, b.dense)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    assert b.disparity is b.dense
    keep = np.isfinite(a.dense) & (a.confidence >= DEFAULT_MIN_CONFIDENCE)
    np.testing.assert_array_equal(np.isfinite(a.disparity), keep)
    assert 0 < keep.sum() < np.isfinite(a.dense).sum()
