"""The guided filter (Algorithm 1) against a plain-Python transcription."""
import numpy as np
import pytest

from hrstereo.pipeline import GuidedFilterParams, guided_filter


def algorithm1_horizontal(y, m):
    """The paper's Algorithm 1, line by line (zero-based, k from 1 to width - 2, in place)."""
    for j in range(y.shape[0]):
        for k in range(1, y.shape[1] - 1):
            window = [m[j, k - 1], m[j, k], m[j, k + 1]]
            med = sorted(window)[1]
            if m[j, k] != med:
                y[j, k] = 0.5 * y[j, k - 1] + 0.5 * y[j, k + 1]
                m[j, k] = med


def reference(y, m):
    y, m = y.astype(np.float32).copy(), m.copy()
    algorithm1_horizontal(y, m)
    yt, mt = y.T.copy(), m.T.copy()  # the vertical version on the horizontal result
    algorithm1_horizontal(yt, mt)
    return yt.T, mt.T


class TestGuidedFilter:
    @pytest.mark.parametrize("shape", [(7, 9), (33, 300), (3, 3), (1, 8), (8, 1)])
    @pytest.mark.parametrize("seed", range(3))
    def test_matches_transcription(self, shape, seed):
        rng = np.random.default_rng(seed)
        y = rng.uniform(0, 100, shape).astype(np.float32)
        m = rng.random(shape) < 0.4
        got_y, got_m = guided_filter(y, m)
        ref_y, ref_m = reference(y, m)
        np.testing.assert_array_equal(got_m, ref_m)
        np.testing.assert_allclose(got_y, ref_y, rtol=0, atol=1e-5)
        assert got_y.dtype == np.float32 and got_m.dtype == bool

    def test_isolated_pixel_is_filled_and_inputs_kept(self):
        y = np.full((3, 5), 10.0, np.float32)
        y[1, 2] = 99.0
        m = np.zeros((3, 5), bool)
        m[1, 2] = True
        y0, m0 = y.copy(), m.copy()
        gy, gm = guided_filter(y, m)
        assert gy[1, 2] == 10.0 and not gm.any()
        np.testing.assert_array_equal(y, y0)
        np.testing.assert_array_equal(m, m0)

    def test_in_order_propagation(self):
        # In place, in order: the second pixel sees the already-updated first one.
        m = np.array([[0, 1, 0, 1, 0]], bool)
        y = np.array([[0, 4, 8, 12, 16]], np.float32)
        gy, gm = guided_filter(y, m)
        np.testing.assert_array_equal(gm, [[0, 0, 0, 0, 0]])
        np.testing.assert_allclose(gy, [[0, 4, 8, 12, 16]])
        ry, _ = reference(y, m)
        np.testing.assert_allclose(gy, ry)

    def test_disabled_passes_through(self):
        y = np.arange(12, dtype=np.float32).reshape(3, 4)
        m = np.eye(3, 4, dtype=bool)
        gy, gm = guided_filter(y, m, GuidedFilterParams(guided_filter=False))
        np.testing.assert_array_equal(gy, y)
        np.testing.assert_array_equal(gm, m)

    def test_error_ndim(self):
        with pytest.raises(ValueError, match=r"\(H, W\)"):
            guided_filter(np.zeros(4, np.float32), np.zeros(4, bool))

    def test_error_dtype(self):
        with pytest.raises(TypeError, match="float32"):
            guided_filter(np.zeros((2, 2), np.uint8), np.zeros((2, 2), bool))
        with pytest.raises(TypeError, match="bool"):
            guided_filter(np.zeros((2, 2), np.float32), np.zeros((2, 2), np.uint8))

    def test_error_shape(self):
        with pytest.raises(ValueError, match="mask has shape"):
            guided_filter(np.zeros((2, 2), np.float32), np.zeros((2, 3), bool))

    def test_error_params(self):
        with pytest.raises(TypeError, match="True or False"):
            GuidedFilterParams(guided_filter=1)
