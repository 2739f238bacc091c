"""Evaluation protocol: resize-to-fit, padding, and the scaling of disparity and sigma back."""
import numpy as np
import pytest

pytest.importorskip("torch")

from psmnu.evaluate import Predictor  # noqa: E402
from psmnu.metrics import fit_sigma_scale, stereo_metrics  # noqa: E402


class _Constant(Predictor):
    """Predictor whose network answers 10 px and delta = ln 4 (sigma 2 px) everywhere."""

    def __init__(self, size):
        self.size, self.sigma_scale, self.seen = size, 1.5, None

    def raw(self, left, right):
        self.seen = left.shape
        h, w = self.size
        return np.full((h, w), 10.0, np.float32), np.full((h, w), np.log(4.0), np.float32)


def test_disparity_and_sigma_scale_with_the_resize():
    pred = _Constant((64, 96))
    left = np.zeros((128, 160, 3), np.uint8)  # fits by height: factor min(64/128, 96/160) = 0.5
    disp, sigma = pred(left, left)
    assert pred.seen == (1, 3, 64, 96)
    assert disp.shape == sigma.shape == (128, 160)
    assert np.allclose(disp, 10.0 / 0.5, atol=1e-4)
    assert np.allclose(sigma, 1.5 * 2.0 / 0.5, atol=1e-4)
    _, sigma1 = pred(left, left, sigma_scale=1.0)
    assert np.allclose(sigma1, 2.0 / 0.5, atol=1e-4)


def test_metrics_and_sigma_fit():
    gt = np.array([[1.0, 2.0, np.nan, 4.0]])
    pred = np.array([[1.5, 2.0, 9.0, 1.0]])
    sigma = np.array([[1.0, 1.0, 1.0, 0.5]])
    m = stereo_metrics(pred, sigma, gt)
    assert m["n"] == 3 and m["epe"] == pytest.approx(3.5 / 3)
    assert m["bad2"] == pytest.approx(100 / 3) and m["cov3"] == pytest.approx(200 / 3)
    s = fit_sigma_scale(m["err"], m["sig"], coverage=0.99)
    assert np.mean(m["err"] <= 3 * s * m["sig"]) >= 0.99


def test_sigma_fit_on_kitti_frames(shared_data):
    """The KITTI calibration fit equals the coverage quantile of |err| / (3 sigma) over its frames."""
    from psmnu.data import KITTI2015
    from psmnu.evaluate import fit_scale
    root = shared_data / "kitti2015"
    pred = _Constant((64, 192))
    scale = fit_scale(pred, kitti=str(root), coverage=0.92)
    ds = KITTI2015(str(root))
    ratios = []
    for k in range(len(ds)):
        left, right, gt = ds.read(k)
        disp, sigma = pred(left, right, sigma_scale=1.0)
        ok = np.isfinite(gt)
        ratios.append(np.abs(disp[ok] - gt[ok]) / (3 * sigma[ok]))
    assert scale == pytest.approx(np.quantile(np.concatenate(ratios), 0.92, method="higher"))
    assert pred.sigma_scale == 1.5  # the fit itself does not change the predictor
