"""Middlebury v3 metrics on hand-built arrays; every expected value is worked out by hand."""
import math

import numpy as np
import pytest

from hrstereo.eval.metrics import METRIC_KEYS, disparity_metrics, evaluation_mask
from hrstereo.synthetic import make_scene

INF, NAN = np.inf, np.nan
# 8 pixels with ground truth (one inf); 6 predicted, |err| = 0, .6, 1.5, 3, 5, .2
GT = np.array([[10, 10, 10], [10, 10, INF], [10, 10, 10]], np.float64)
D = np.array([[10, 10.6, 11.5], [13, NAN, 5], [15, 10.2, NAN]], np.float64)
MASK = np.array([[255, 255, 128], [255, 255, 0], [128, 255, 255]], np.uint8)


class TestDisparityMetrics:
    def test_all_by_hand(self):
        m = disparity_metrics(D, GT)
        assert m["n"] == 8 and m["coverage"] == pytest.approx(100 * 8 / 9)
        # bad: % of all 8 evaluated pixels, predicted and over the threshold
        assert m["bad0.5"] == pytest.approx(50.0)     # .6 1.5 3 5
        assert m["bad1"] == pytest.approx(37.5)       # 1.5 3 5
        assert m["bad2"] == pytest.approx(25.0)       # 3 5
        assert m["bad4"] == pytest.approx(12.5)       # 5
        assert m["invalid"] == pytest.approx(25.0)    # 2 of 8
        assert m["totbad1"] == pytest.approx(62.5)
        assert m["totbad0.5"] == pytest.approx(75.0)
        # over the 6 predicted pixels
        assert m["avgErr"] == pytest.approx(10.3 / 6)
        assert m["rms"] == pytest.approx(math.sqrt(36.65 / 6))
        assert m["stdErr"] == pytest.approx(math.sqrt(36.65 / 6 - (10.3 / 6) ** 2))
        # sorted 0 .2 .6 1.5 3 5, linear interpolation at q * (6 - 1)
        assert m["A50"] == pytest.approx(1.05)
        assert m["A90"] == pytest.approx(4.0)
        assert m["A99"] == pytest.approx(4.9)
        assert set(METRIC_KEYS) <= set(m)
        assert all(type(m[k]) is float for k in METRIC_KEYS)

    def test_nonocc_by_hand(self):
        m = disparity_metrics(D, GT, MASK, "nonocc")
        # mask 255 at (0,0) (0,1) (1,0) (1,1) (2,1) (2,2): |err| 0 .6 3 - .2 -
        assert m["n"] == 6
        assert m["invalid"] == pytest.approx(100 * 2 / 6)
        assert m["bad1"] == pytest.approx(100 * 1 / 6)
        assert m["bad0.5"] == pytest.approx(100 * 2 / 6)
        assert m["avgErr"] == pytest.approx(3.8 / 4)

    def test_all_with_mask_drops_mask_zero(self):
        m = disparity_metrics(D, GT, MASK, "all")
        assert m["n"] == 8  # the mask's 0 is where the ground truth is inf anyway
        mask = MASK.copy()
        mask[2, 0] = 0      # drop the |err| = 5 pixel
        m = disparity_metrics(D, GT, mask, "all")
        assert m["n"] == 7 and m["bad4"] == 0.0 and m["avgErr"] == pytest.approx(5.3 / 5)

    def test_clipping_to_range_as_the_sdk(self):
        m = disparity_metrics(D, GT, max_disparity=12)
        # 13 and 15 become 12: |err| 0 .6 1.5 2 2 .2
        assert m["bad2"] == 0.0 and m["bad1"] == pytest.approx(37.5)
        assert m["avgErr"] == pytest.approx(6.3 / 6)
        d = np.full_like(GT, -3.0)
        assert disparity_metrics(d, GT, max_disparity=12)["avgErr"] == pytest.approx(10.0)

    @pytest.mark.parametrize("dtype", [np.float32, np.float64])
    def test_ground_truth_scores_zero(self, dtype):
        s = make_scene(64, 96, seed=3)
        mask = np.where(s.occlusion, 128, 255).astype(np.uint8)
        for which in ("all", "nonocc"):
            m = disparity_metrics(s.disparity_visible.astype(dtype), s.disparity_visible, mask,
                                  which)
            assert all(m[k] == 0.0 for k in METRIC_KEYS), m
            assert m["n"] == (mask == 255).sum() if which == "nonocc" else m["n"] == mask.size

    def test_nothing_predicted(self):
        m = disparity_metrics(np.full_like(GT, NAN), GT)
        assert m["invalid"] == 100.0 and m["bad1"] == 0.0 and m["totbad1"] == 100.0
        assert math.isnan(m["avgErr"]) and math.isnan(m["A50"])

    def test_inf_prediction_is_invalid(self):
        d = D.copy()
        d[np.isnan(d)] = INF
        assert disparity_metrics(d, GT)["invalid"] == pytest.approx(25.0)

    def test_error_no_pixel(self):
        with pytest.raises(ValueError, match="no pixel to evaluate"):
            disparity_metrics(D, np.full_like(GT, INF))

    def test_error_shape(self):
        with pytest.raises(ValueError, match="shape"):
            disparity_metrics(D[:2], GT)


class TestEvaluationMask:
    def test_masks(self):
        assert evaluation_mask(GT).sum() == 8
        assert evaluation_mask(GT, MASK, "nonocc").sum() == 6
        assert evaluation_mask(GT, None, "nonocc").sum() == 8  # no mask: nothing to tell apart

    def test_error_which(self):
        with pytest.raises(ValueError, match="which must be one of"):
            evaluation_mask(GT, MASK, "occ")

    def test_error_mask_shape(self):
        with pytest.raises(ValueError, match="mask has shape"):
            evaluation_mask(GT, MASK[:2])

    def test_error_gt_ndim(self):
        with pytest.raises(ValueError, match=r"gt must be \(H, W\)"):
            evaluation_mask(np.zeros((2, 2, 3)))


def _evaldisp(disp, gt, mask, badthresh, maxdisp):
    """A per-pixel transcription of the MiddEval3 SDK's evaldisp.cpp (scale 1, no rounding)."""
    n = bad = invalid = 0
    serr = 0.0
    for y in range(gt.shape[0]):
        for x in range(gt.shape[1]):
            g = gt[y, x]
            if g == np.inf:
                continue
            d = disp[y, x]
            valid = d != np.inf
            if valid:
                d = max(0.0, min(maxdisp, d))
            err = abs(d - g)
            if mask is not None and mask[y, x] != 255:
                continue
            n += 1
            if valid:
                serr += err
                bad += err > badthresh
            else:
                invalid += 1
    return 100.0 * bad / n, 100.0 * invalid / n, 100.0 * (bad + invalid) / n, serr / (n - invalid)


def test_matches_the_sdk_on_middlebury(middlebury_q):
    """SGBM on a crop of Teddy, scored by the SDK's loop and by ours (nonocc as the SDK's mask)."""
    from hrstereo.eval.datasets import open_cases
    from hrstereo.eval.methods import sgbm_disparity
    from hrstereo.io import read_pfm
    case = open_cases(middlebury_q).load("Teddy")
    d = sgbm_disparity(case.left, case.right, case.num_disparities)[150:230, 200:300]
    gt_inf = read_pfm(middlebury_q / "Teddy" / "disp0GT.pfm")[150:230, 200:300]
    mask = case.mask[150:230, 200:300]
    d_inf = np.where(np.isfinite(d), d, np.inf).astype(np.float64)
    for t in (0.5, 1.0, 2.0, 4.0):
        bad, inv, tot, avg = _evaldisp(d_inf, gt_inf.astype(np.float64), mask, t,
                                       case.num_disparities)
        m = disparity_metrics(d, case.gt[150:230, 200:300], mask, "nonocc",
                              max_disparity=case.num_disparities)
        assert m[f"bad{t:g}"] == pytest.approx(bad) and m["invalid"] == pytest.approx(inv)
        assert m[f"totbad{t:g}"] == pytest.approx(tot) and m["avgErr"] == pytest.approx(avg)
    assert 0 < inv < 100 and bad > 0  # the crop exercises both


def test_inf_predictions_are_invalid_even_with_max_disparity():
    # clipping before testing which pixels are predicted would turn inf into max_disparity
    from hrstereo.eval.metrics import disparity_metrics
    gt = np.full((1, 4), 5.0)
    d = np.array([[5.0, np.inf, -np.inf, np.nan]])
    m = disparity_metrics(d, gt, max_disparity=10)
    assert m["invalid"] == 75.0 and m["avgErr"] == 0.0 and m["bad2"] == 0.0


def test_kitti_d1_by_hand():
    # D1: |err| > 3 px AND > 5% of the truth; a missing prediction counts as an error
    gt = np.array([[10.0, 100.0, 100.0, 40.0, 50.0]])
    d = np.array([[14.0, 104.0, 106.0, 43.5, np.nan]])
    # errors 4 (> 3, > 0.5: bad), 4 (> 3, < 5: good), 6 (> 5: bad), 3.5 (> 3, > 2: bad), missing
    m = disparity_metrics(d, gt)
    assert m["D1"] == pytest.approx(100 * 4 / 5)
