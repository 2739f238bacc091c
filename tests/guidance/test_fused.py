"""The fusion rule on hand-built arrays, and the fused guide's grids and units."""
import numpy as np
import pytest

from hrstereo.guidance import FixedGuide, FusedGuide, LowResGuide, fuse
from hrstereo.guidance.fused import K, resample

nan = np.nan


def arr(*v):
    return np.array(v, np.float32)


def test_agreement_centres_on_the_weighted_mean_with_the_lower_sigma():
    y, s, src = fuse(arr(10.0), arr(1.0), arr(12.0), arr(2.0))
    assert y[0] == pytest.approx((10 / 1 + 12 / 4) / (1 + 1 / 4))
    # correlated errors: not the independent-errors sigma (0.89), the lower of the two
    assert s[0] == pytest.approx(1.0)
    assert src[0] == 3
    # the sharper one may be the second source: its sigma is kept
    y, s, src = fuse(arr(20.0), arr(3.0), arr(21.0), arr(0.5))
    assert src[0] == 3 and s[0] == pytest.approx(0.5)
    assert y[0] == pytest.approx((20 / 9 + 21 / 0.25) / (1 / 9 + 1 / 0.25))


def test_agreement_at_the_threshold():
    # |dy| = K * sqrt(1 + 1) exactly: still agree; a little more: disagree
    d = np.float32(K * np.sqrt(2.0))
    y, s, src = fuse(arr(0.0), arr(1.0), arr(d), arr(1.0))
    assert K == 2.0 and src[0] == 3 and y[0] == pytest.approx(d / 2)
    y, s, src = fuse(arr(0.0), arr(1.0), arr(d * 1.01), arr(1.0))
    assert src[0] == 1 and y[0] == 0
    # the threshold is a parameter
    assert fuse(arr(0.0), arr(1.0), arr(d * 1.01), arr(1.0), k=3)[2][0] == 3


def test_disagreement_keeps_the_preferred_source_as_it_is():
    # whichever has the lower sigma, source 1 is kept, with its own sigma
    y, s, src = fuse(arr(10.0, 10.0), arr(1.0, 4.0), arr(40.0, 40.0), arr(3.0, 2.0))
    assert list(src) == [1, 1]
    assert list(y) == [10, 10] and list(s) == [1, 4]
    # 100 px apart but within 2 combined sigmas (1 and 50): they agree, the sharp one sets y
    y, s, src = fuse(arr(0.0), arr(1.0), arr(100.0), arr(50.0))
    assert src[0] == 3 and abs(y[0]) < 0.05 and s[0] == pytest.approx(1.0)


def test_one_source_missing():
    y, s, src = fuse(arr(nan, 5.0, nan, 7.0), arr(1.0, nan, nan, 2.0),
                     arr(20.0, 21.0, nan, nan), arr(3.0, 4.0, 1.0, nan))
    assert y[0] == 20 and s[0] == 3 and src[0] == 2
    assert y[1] == 21 and s[1] == 4 and src[1] == 2
    assert np.isnan(y[2]) and np.isnan(s[2]) and src[2] == 0
    assert y[3] == 7 and s[3] == 2 and src[3] == 1


def test_zero_sigma_is_very_confident():
    y, s, src = fuse(arr(10.0), arr(0.0), arr(10.5), arr(1.0))
    assert src[0] == 3 and y[0] == pytest.approx(10.0) and s[0] < 1e-3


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
    # 20 +- 2 (full px) and 21 +- 2 agree: weighted mean 20.5, the lower sigma 2 (1 of the
    # half grid's px would be wrong units)
    assert np.allclose(low.y, 20.5) and np.allclose(low.sigma, 2.0)
    assert low.max_disparity == 60.0


def test_resample_keeps_full_resolution_units():
    low = LowResGuide(np.full((4, 6), 3, np.float32), np.full((4, 6), 1, np.float32), 4.0, 90.0)
    r = resample(low, (8, 12))
    assert r.scale == pytest.approx(2.0)
    assert np.allclose(r.y * r.scale, 12) and np.allclose(r.sigma * r.scale, 4)
