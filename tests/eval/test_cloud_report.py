"""cloud-eval's report pieces (hrstereo.eval.cloud_report) on hand-made errors."""
import cv2
import numpy as np
import pytest

from hrstereo.eval.cloud import CloudErrors
from hrstereo.eval.cloud_report import (draw_histogram, error_colors, histogram, summarize,
                                        write_error_cloud, write_histogram)
from hrstereo.io import read_ply


def errors(values):
    e = np.asarray(values, float)
    n = np.where(np.isfinite(e), 50, 1)
    return CloudErrors(e, n, np.minimum(n, 40))


class TestSummarize:
    def test_numbers(self):
        e = np.r_[np.linspace(0.001, 0.02, 100), [np.nan] * 25]
        s = summarize(errors(e))
        m = e[:100]
        assert (s["points"], s["matched"], s["unmatched"]) == (125, 100, 25)
        assert s["share_unmatched"] == pytest.approx(0.2)
        assert s["mean_m"] == pytest.approx(m.mean())
        assert s["median_m"] == pytest.approx(np.median(m))
        assert s["rms_m"] == pytest.approx(np.sqrt(np.mean(m ** 2)))
        for q in (90, 95, 99):
            assert s[f"p{q}_m"] == pytest.approx(np.percentile(m, q))
        assert s["share_under_0.01m"] == pytest.approx((m < 0.01).mean())
        assert s["share_under_0.01m_of_all"] == pytest.approx((m < 0.01).sum() / 125)
        assert s["neighbours_median"] == 50 and s["fitted_median"] == 40

    def test_nothing_matched(self):
        s = summarize(errors([np.nan, np.nan]))
        assert s["matched"] == 0 and s["mean_m"] is None and s["share_unmatched"] == 1


class TestColours:
    def test_ramp_saturates_red(self):
        c = error_colors(np.array([0.0, 0.025, 0.05, 0.3, np.nan]))
        assert c.dtype == np.uint8
        np.testing.assert_array_equal(c, [[0, 255, 0], [255, 255, 0], [255, 0, 0], [255, 0, 0],
                                          [128, 128, 128]])


class TestHistogram:
    def test_bins_cover_the_errors(self):
        e = np.random.default_rng(0).normal(0, 0.004, 10_000).__abs__()
        h = histogram(errors(e), 0.05)
        assert sum(h["counts"]) == len(e) and h["edges_m"][0] == 0
        assert np.percentile(e, 99.5) < h["edges_m"][-1] <= 0.05

    def test_png_marks_the_mean_in_red(self, tmp_path):
        e = np.random.default_rng(1).normal(0, 0.004, 10_000).__abs__()
        err = errors(e)
        s = summarize(err)
        h = histogram(err, 0.05)
        write_histogram(tmp_path / "h.png", h, s, 0.05)
        img = cv2.imread(str(tmp_path / "h.png"))
        assert img.shape == (560, 960, 3)
        np.testing.assert_array_equal(img, draw_histogram(h, s, 0.05))
        red = (img[:, :, 2] > 180) & (img[:, :, 1] < 60) & (img[:, :, 0] < 60)
        cols = np.flatnonzero(red.sum(0) > 300)  # the mean's vertical line
        x0, x1 = 80, 960 - 30
        expect = x0 + (x1 - x0) * s["mean_m"] / h["edges_m"][-1]
        assert len(cols) and abs(cols.mean() - expect) <= 2


def test_error_cloud_colours_and_scalar(tmp_path):
    pts = np.random.default_rng(2).random((4, 3))
    err = errors([0.0, 0.05, np.nan, 0.01])
    write_error_cloud(tmp_path / "e.ply", pts, err)
    p, c = read_ply(tmp_path / "e.ply")
    np.testing.assert_allclose(p, pts, atol=1e-6)
    np.testing.assert_array_equal(c[:3], [[0, 255, 0], [255, 0, 0], [128, 128, 128]])
    raw = (tmp_path / "e.ply").read_bytes()
    body = raw[raw.index(b"end_header\n") + 11:]
    rec = np.frombuffer(body, [("xyz", "<f4", 3), ("rgb", "u1", 3), ("error", "<f4")])
    np.testing.assert_allclose(rec["error"], err.error, atol=1e-7)


def test_error_cloud_keeps_survey_coordinates_to_the_millimetre(tmp_path):
    # the reference frame of a georeferenced scan (UTM): float32 would quantise it to 0.5 m
    pts = np.array([412_345.678, 5_432_109.876, 210.5]) + np.random.default_rng(3).random((4, 3))
    write_error_cloud(tmp_path / "e.ply", pts, errors([0.0, 0.05, np.nan, 0.01]))
    p, _ = read_ply(tmp_path / "e.ply")
    assert np.abs(p - pts).max() < 1e-6
