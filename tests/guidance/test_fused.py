"""The fusion rule on hand-built arrays, and the fused guide's grids and units."""
import numpy as np
import pytest

from hrstereo.guidance import FixedGuide, FusedGuide, LowResGuide, fuse
from hrstereo.guidance.fused import K, resample

nan = np.nan


def arr(*v):
    return np.array(v, np.float32)


def test_agreement_centres_on_the_weighted_mean_and_reaches_both():
    y, s, src = fuse(arr(10.0), arr(1.0), arr(12.0), arr(2.0))
    mean = (10 / 1 + 12 / 4) / (1 + 1 / 4)                      # 10.4
    assert src[0] == 3 and y[0] == pytest.approx(mean)
    # the inverse-variance sigma (0.894) already reaches both: 3 * 0.894 > 12 - 10.4
    assert s[0] == pytest.approx((1 + 1 / 4) ** -0.5)
    # a sharp wrong-looking guide beside a wide one: the band is widened to reach the wide one's y
    y, s, src = fuse(arr(30.0), arr(1.0), arr(50.0), arr(8.0))
    mean = (30 + 50 / 64) / (1 + 1 / 64)
    assert src[0] == 3 and y[0] == pytest.approx(mean)
    assert s[0] == pytest.approx((50 - mean) / 3)
    assert y[0] + 3 * s[0] == pytest.approx(50) and y[0] - 3 * s[0] < 30


def test_agreement_at_the_threshold():
    # |dy| = K * sqrt(1 + 1) exactly: still agree; a little more: disagree
    d = np.float32(K * np.sqrt(2.0))
    y, s, src = fuse(arr(0.0), arr(1.0), arr(d), arr(1.0))
    assert K == 3.0 and src[0] == 3 and y[0] == pytest.approx(d / 2)
    assert s[0] == pytest.approx(max(2 ** -0.5, d / 2 / 3))
    y, s, src = fuse(arr(0.0), arr(1.0), arr(d * 1.01), arr(1.0))
    assert src[0] == 1
    # the threshold is a parameter
    assert fuse(arr(0.0), arr(1.0), arr(d * 1.01), arr(1.0), k=4)[2][0] == 3


def test_disagreement_takes_the_lower_sigma_widened():
    y, s, src = fuse(arr(10.0, 10.0), arr(1.0, 4.0), arr(40.0, 40.0), arr(3.0, 2.0))
    assert list(src) == [1, 2]
    assert y[0] == 10 and s[0] == pytest.approx(30 / 3)      # widened to reach the other y
    assert y[1] == 40 and s[1] == pytest.approx(30 / 3)
    # a wide pair still disagreeing: the widened sigma is above both
    y, s, src = fuse(arr(0.0), arr(40.0), arr(200.0), arr(45.0))
    assert src[0] == 1 and s[0] == pytest.approx(200 / 3) and s[0] > 45
    # 100 px apart but within 3 combined sigmas (1 and 50): they agree, the sharp one sets y,
    # and the band still reaches the other
    y, s, src = fuse(arr(0.0), arr(1.0), arr(100.0), arr(50.0))
    assert src[0] == 3 and abs(y[0]) < 0.05 and y[0] + 3 * s[0] == pytest.approx(100, rel=1e-4)


def test_the_band_always_reaches_both_ys():
    rng = np.random.default_rng(0)
    y1, y2 = rng.uniform(0, 200, 1000).astype(np.float32), rng.uniform(0, 200, 1000).astype(np.float32)
    s1, s2 = rng.uniform(0.1, 20, 1000).astype(np.float32), rng.uniform(0.1, 20, 1000).astype(np.float32)
    y, s, src = fuse(y1, s1, y2, s2)
    assert set(np.unique(src)) == {1, 2, 3}
    tol = 1e-3 * (1 + np.abs(y))
    for other in (y1, y2):
        assert np.all(np.abs(other - y) <= 3 * s + tol)
    # where they agree, never narrower than the inverse-variance sigma
    ag = src == 3
    assert np.all(s[ag] >= ((1 / s1 ** 2 + 1 / s2 ** 2) ** -0.5)[ag] * (1 - 1e-6))


def test_one_source_missing():
    y, s, src = fuse(arr(nan, 5.0, nan, 7.0), arr(1.0, nan, nan, 2.0),
                     arr(20.0, 21.0, nan, nan), arr(3.0, 4.0, 1.0, nan))
    assert y[0] == 20 and s[0] == 3 and src[0] == 2
    assert y[1] == 21 and s[1] == 4 and src[1] == 2
    assert np.isnan(y[2]) and np.isnan(s[2]) and src[2] == 0
    assert y[3] == 7 and s[3] == 2 and src[3] == 1


def test_zero_sigma_is_very_confident():
    y, s, src = fuse(arr(10.0), arr(0.0), arr(10.5), arr(1.0))
    # it sets y; the band is only as wide as reaching the other y needs
    assert src[0] == 3 and y[0] == pytest.approx(10.0) and s[0] == pytest.approx(0.5 / 3)


def test_shapes_must_agree():
    with pytest.raises(ValueError, match="four maps of one shape"):
        fuse(arr(1.0), arr(1.0), arr(1.0, 2.0), arr(1.0, 2.0))


class _Half:
    """A guide at half resolution (scale 2) reporting y = 10 half-res px (20 full-res px)."""

    name, path, sha256 = "half", None, None

    def predict(self, left, right):
        h, w = left.shape[0] // 2, left.shape[1] // 2
        return LowResGuide(np.full((h, w), 10, np.float32), np.full((h, w), 1, np.float32), 2.0, 60.0)


def test_fused_guide_brings_both_to_the_finer_grid_in_its_pixels():
    left = np.zeros((16, 24, 3), np.uint8)
    full = FixedGuide(np.full((16, 24), 21, np.float32), np.full((16, 24), 2, np.float32))
    low = FusedGuide(_Half(), full).predict(left, left)
    assert low.y.shape == (16, 24) and low.scale == pytest.approx(1.0)
    # 20 +- 2 (full px) and 21 +- 2 agree: weighted mean 20.5, sigma 2/sqrt(2)
    assert np.allclose(low.y, 20.5) and np.allclose(low.sigma, np.sqrt(2.0))
    assert low.max_disparity == 60.0


def test_resample_keeps_full_resolution_units():
    low = LowResGuide(np.full((4, 6), 3, np.float32), np.full((4, 6), 1, np.float32), 4.0, 90.0)
    r = resample(low, (8, 12))
    assert r.scale == pytest.approx(2.0)
    assert np.allclose(r.y * r.scale, 12) and np.allclose(r.sigma * r.scale, 4)


@pytest.mark.parametrize("lambda_b", [1.5, 2.0, 4.0])
def test_the_band_reaches_both_ys_at_the_matchers_lambda_b(lambda_b):
    # the rule used a constant 3: with Pipeline(guide="fused", lambda_b=2) the band silently
    # fell short of the other guide's y
    rng = np.random.default_rng(1)
    y1, y2 = rng.uniform(0, 200, 1000).astype(np.float32), rng.uniform(0, 200, 1000).astype(np.float32)
    s1, s2 = rng.uniform(0.1, 20, 1000).astype(np.float32), rng.uniform(0.1, 20, 1000).astype(np.float32)
    y, s, _ = fuse(y1, s1, y2, s2, k=lambda_b, lambda_b=lambda_b)
    tol = 1e-3 * (1 + np.abs(y))
    for other in (y1, y2):
        assert np.all(np.abs(other - y) <= lambda_b * s + tol)


def test_the_pipeline_passes_its_lambda_b_to_the_fused_guide():
    from hrstereo.pipeline import Pipeline
    assert Pipeline(guide="fused", lambda_b=2.0).guide.lambda_b == 2.0
    assert Pipeline(guide="fused").guide.lambda_b == 3.0
