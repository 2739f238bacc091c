"""The coarse guide: factor rule, contract, filling, evidence, and its sigma's calibration."""
import numpy as np
import pytest

from hrstereo.guidance import CoarseGuide, LowResGuide, full_resolution
from hrstereo.guidance.coarse import FILL_SIGMA, SIGMA_FLOOR, coarse_factor, fill_invalid
from hrstereo.sgbmp import SGBMP
from hrstereo.synthetic import make_scene


@pytest.fixture(scope="module")
def scene():
    return make_scene(192, 320, seed=7)


@pytest.mark.parametrize("width, num, factor", [
    (4112, 1024, 8), (2056, 512, 4), (1028, 256, 2), (700, 190, 2), (347, 100, 1),
    (4112, 128, 1), (200, 1024, 1),  # never narrower than 128 px
])
def test_factor_rule(width, num, factor):
    assert coarse_factor(width, num) == factor


def test_contract_shapes_dtype_no_holes(scene):
    g = CoarseGuide(num_disparities=96, factor=2)
    low = g.predict(scene.left, scene.right)
    assert isinstance(low, LowResGuide)
    assert low.y.shape == low.sigma.shape == (96, 160)
    assert low.y.dtype == low.sigma.dtype == np.float32
    assert np.isfinite(low.y).all() and np.isfinite(low.sigma).all()
    assert (low.sigma >= SIGMA_FLOOR).all()
    assert low.scale == pytest.approx(2.0) and low.max_disparity == 95
    y, sigma = full_resolution(low, scene.left.shape[:2])
    assert y.shape == sigma.shape == (192, 320) and y.dtype == sigma.dtype == np.float32
    ok = np.isfinite(scene.disparity)
    assert np.median(np.abs(y - scene.disparity)[ok]) < 1.0


def test_grey_and_16_bit_pairs(scene):
    grey = [np.ascontiguousarray(a[..., 1]).astype(np.uint16) * 257 for a in (scene.left, scene.right)]
    low = CoarseGuide(num_disparities=96).predict(*grey)
    ok = np.isfinite(scene.disparity)
    y, _ = full_resolution(low, grey[0].shape)
    assert np.median(np.abs(y - scene.disparity)[ok]) < 1.0


def test_sigma_scales_with_the_factor(scene):
    """sigma is in coarse px: at full resolution it is multiplied by the factor, like y."""
    lows = {f: CoarseGuide(num_disparities=96, factor=f).predict(scene.left, scene.right)
            for f in (1, 2, 4)}
    for f, low in lows.items():
        assert low.scale == pytest.approx(f)
        y, sigma = full_resolution(low, scene.left.shape[:2])
        assert sigma.min() >= SIGMA_FLOOR * f * 0.999
        # the coarse disparity is in coarse px: its full-resolution value matches the truth
        ok = np.isfinite(scene.disparity)
        assert np.median(np.abs(y - scene.disparity)[ok]) < 0.5 * f + 0.5
    # full_resolution multiplies by the scale exactly
    y, s = full_resolution(LowResGuide(np.full((4, 5), 3, np.float32), np.ones((4, 5), np.float32),
                                       4.0, 100.0), (16, 20))
    assert np.allclose(y, 12) and np.allclose(s, 4)


def test_fill_from_neighbours_with_a_large_sigma():
    y = np.array([[5, np.nan, np.nan, 20, 21],
                  [np.nan, 7, 8, np.nan, np.nan],
                  [np.nan] * 5], np.float32)
    s = np.full(y.shape, 0.2, np.float32)
    fy, fs = fill_invalid(y, s, num_disparities=64)
    assert np.isfinite(fy).all() and np.isfinite(fs).all()
    assert fy[0, 1] == 5 and fs[0, 1] == pytest.approx(15 / 3)   # the background side, reaching 20
    assert fy[1, 0] == 7 and fs[1, 0] == FILL_SIGMA                 # one side only
    assert fy[1, 4] == 8
    assert fy[2, 0] == 32 and fs[2, 0] == pytest.approx(64 / 6)     # no valid pixel in the row
    assert fy[0, 0] == 5 and fs[0, 0] == pytest.approx(0.2)         # valid pixels untouched


def test_evidence_is_consistent_with_compute(scene):
    m = SGBMP(num_disparities=96, block_size=3, P1=216, P2=864, cost_scale=1.0)
    d, ev = m.compute_evidence(scene.left, scene.right)
    np.testing.assert_array_equal(d, m.compute(scene.left, scene.right))
    assert set(ev) == {"best", "best_cost", "second_cost", "curvature", "lr_diff", "lo", "hi"}
    np.testing.assert_array_equal(np.stack([ev["lo"], ev["hi"]]), np.stack(m.ranges(*d.shape)))
    assert (ev["second_cost"] >= ev["best_cost"]).all()
    assert (ev["curvature"] >= 0).all() and (ev["lr_diff"] >= -1).all()
    ok = np.isfinite(d)
    assert (np.abs(d[ok] - ev["best"][ok]) <= 1).mean() > 0.95     # sub-pixel and median only
    truth = np.isfinite(scene.disparity) & ok
    assert (np.abs(ev["best"][truth] - scene.disparity[truth]) <= 1).mean() > 0.9


def test_bad_parameters():
    with pytest.raises(ValueError, match="num_disparities must be an integer"):
        CoarseGuide(num_disparities=0)
    with pytest.raises(ValueError, match="factor must be an integer"):
        CoarseGuide(factor=2.5)


@pytest.mark.parametrize("size, seed", [((1028, 752), 2001), ((1028, 752), 2002), ((2056, 1504), 2003)])
def test_calibration_on_held_out_scenes(size, seed):
    """|err| <= 3 sigma on >= 90% of the pixels with a true match, full resolution, on seeds the
    fit (1000-1011, bench/fit_coarse_sigma.py) did not see; factors 2 and 4."""
    w, h = size
    s = make_scene(h, w, seed=seed)
    low = CoarseGuide().predict(s.left, s.right)
    y, sigma = full_resolution(low, (h, w))
    ok = np.isfinite(s.disparity)
    coverage = (np.abs(y - s.disparity) <= 3 * sigma)[ok].mean()
    assert coverage >= 0.90, f"coverage {coverage:.3f}"
    # and sigma ranks the errors at least a little (wider where it errs)
    err = np.abs(y - s.disparity)[ok]
    assert sigma[ok][err > 3].mean() > 1.5 * sigma[ok][err < 0.5].mean()


def test_features_in_the_sigma_models_units_by_hand():
    # one pixel of each kind: a right view without a winner (lr_diff -1) counts as a large
    # disagreement (8), not as agreement; NaN evidence is 0; costs are in units of P1
    from hrstereo.guidance.coarse import features
    nan = np.nan
    ev = {"curvature": np.array([[200.0, nan, 50.0]], np.float32),
          "second_cost": np.array([[900.0, nan, 500.0]], np.float32),
          "best_cost": np.array([[500.0, nan, 500.0]], np.float32),
          "lr_diff": np.array([[0.0, nan, -1.0]], np.float32)}
    curv, gap, lr, edge = features(ev, np.array([[10.0, nan, 10.0]], np.float32), p1=100.0)
    np.testing.assert_array_equal(curv, [[2.0, 0.0, 0.5]])
    np.testing.assert_array_equal(gap, [[4.0, 0.0, 0.0]])
    np.testing.assert_array_equal(lr, [[0.0, 0.0, 8.0]])
    np.testing.assert_array_equal(edge, [[10.0, 10.0, 10.0]])  # NaN reads as 0 next to 10
