"""Occlusion proposal against a plain-Python transcription of its definition."""
import numpy as np
import pytest

from hrstereo.errors import ConfigError
from hrstereo.pipeline import OcclusionParams, occlusion_proposal


def reference(y, tol=0.5):
    """Pixel x is occluded if some x' > x lands at x' - y[x'] < x - y[x] + tol, or x - y[x] < -0.5."""
    h, w = y.shape
    out = np.zeros((h, w), bool)
    for j in range(h):
        for x in range(w):
            if np.isnan(y[j, x]):
                continue
            t = x - y[j, x]
            if t < -0.5:
                out[j, x] = True
                continue
            for x2 in range(x + 1, w):
                if not np.isnan(y[j, x2]) and x2 - y[j, x2] < t + tol:
                    out[j, x] = True
                    break
    return out


class TestOcclusionProposal:
    @pytest.mark.parametrize("seed", range(4))
    def test_matches_reference(self, seed):
        rng = np.random.default_rng(seed)
        y = np.repeat(rng.uniform(0, 12, (6, 1)), 40, 1).astype(np.float32)
        y[:, 15:25] += rng.uniform(3, 9, (6, 1)).astype(np.float32)  # a nearer block
        y += rng.normal(0, 0.4, y.shape).astype(np.float32)
        y[rng.random(y.shape) < 0.05] = np.nan
        for tol in (0.0, 0.5, 1.0):
            got = occlusion_proposal(y, OcclusionParams(occlusion_tolerance=tol))
            np.testing.assert_array_equal(got, reference(y, tol))
            assert got.dtype == bool

    def test_foreground_step(self):
        # background 4 px, foreground 10 px from column 20: the 6 px left of it are hidden.
        y = np.full((1, 40), 4.0, np.float32)
        y[0, 20:] = 10.0
        occ = occlusion_proposal(y)
        assert occ[0, 14:20].all() and not occ[0, 4:14].any()
        # background columns 0..3 land left of the right image; the foreground is all visible
        assert occ[0, :4].all() and not occ[0, 20:].any()

    @pytest.mark.parametrize("slope", [-0.25, 0.25, 0.4])
    def test_slanted_plane_is_not_occluded(self, slope):
        x = np.arange(200, dtype=np.float32)
        y = (60 + slope * (x - 100))[None].repeat(3, 0)
        occ = occlusion_proposal(y)
        assert not occ[:, x - y[0] >= -0.5].any()

    def test_float64_accepted(self):
        # the same step edge as float32 and float64: the same occluded columns
        y = np.where(np.arange(30) < 15, 4.0, 10.0)[None].repeat(3, 0)
        occ32 = occlusion_proposal(y.astype(np.float32))
        occ64 = occlusion_proposal(y)
        assert occ32.any() and occ64.dtype == occ32.dtype
        np.testing.assert_array_equal(occ64, occ32)

    def test_error_ndim(self):
        with pytest.raises(ValueError, match=r"\(H, W\)"):
            occlusion_proposal(np.zeros(5, np.float32))

    def test_error_dtype(self):
        with pytest.raises(TypeError, match="float32"):
            occlusion_proposal(np.zeros((3, 3), np.int32))

    def test_error_params(self):
        with pytest.raises(ConfigError, match="occlusion_tolerance"):
            OcclusionParams(occlusion_tolerance=2.0)
        with pytest.raises(ConfigError, match="Invalid field 'tolerance'"):
            OcclusionParams.from_dict({"tolerance": 0.5})
