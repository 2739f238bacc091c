"""Sparsification curves, their areas, reliability bins and the report's confidence part."""
import json

import numpy as np
import pytest

from hrstereo.cli import main
from hrstereo.eval import methods as reg
from hrstereo.eval.sparsification import (COVERAGE_K, DENSITIES, auc, coverage_counts, curve,
                                          gaussian_coverage, mean_curve, plot_coverage,
                                          plot_curves, plot_reliability, reliability)


def _case(n=400, seed=0):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(5, 50, (20, n // 20)).astype(np.float32)
    err = rng.exponential(1.0, gt.shape).astype(np.float32)
    return gt, gt + err, err


def test_curve_by_hand():
    gt = np.zeros((1, 4), np.float32)
    d = np.array([[1.0, 3.0, 0.5, np.nan]], np.float32)   # errors 1, 3, 0.5; one unmatched
    c = np.array([[0.9, 0.1, 0.5, np.nan]], np.float32)
    out = curve(d, c, gt)
    assert out["dense_density"] == 75.0
    assert out["density"] == [x for x in DENSITIES.tolist() if x <= 75]
    i25, i50, i75 = (out["density"].index(v) for v in (25.0, 50.0, 75.0))
    # by confidence: 1 (0.9), then 0.5 (0.5), then 3 (0.1)
    assert out["avgErr"][i25] == 1.0 and out["avgErr"][i50] == 0.75
    assert out["avgErr"][i75] == pytest.approx(1.5)
    assert out["bad2"][i50] == 0 and out["bad2"][i75] == pytest.approx(100 / 3)
    # the oracle: 0.5, then 1, then 3
    assert out["oracle_avgErr"][i25] == 0.5 and out["oracle_avgErr"][i50] == 0.75


def test_oracle_bounds_any_confidence_and_a_good_one_beats_a_random_one():
    gt, d, err = _case()
    good = curve(d, -err + np.random.default_rng(1).normal(0, 0.3, err.shape), gt)
    rand = curve(d, np.random.default_rng(2).random(err.shape), gt)
    for c in (good, rand):
        assert np.all(np.array(c["oracle_avgErr"]) <= np.array(c["avgErr"]) + 1e-9)
    assert auc(good["oracle_avgErr"]) < auc(good["avgErr"]) < auc(rand["avgErr"])
    # a random ranking keeps the mean error at every density (within sampling noise)
    assert np.allclose(rand["avgErr"][4:], err.mean(), rtol=0.15)
    # every curve ends at the dense error
    assert good["avgErr"][-1] == pytest.approx(err.mean()) == rand["avgErr"][-1]


def test_mean_curve_stops_at_the_densities_every_case_reaches():
    gt, d, err = _case()
    a = curve(d, -err, gt)
    d2 = d.copy()
    d2[:, :5] = np.nan  # 75% matched
    b = curve(d2, -err, gt)
    m = mean_curve([a, b])
    assert len(m["density"]) == len(b["density"]) < len(a["density"])
    assert m["avgErr"][3] == pytest.approx((a["avgErr"][3] + b["avgErr"][3]) / 2)


def test_reliability_bins():
    p = np.array([0.05, 0.05, 0.95, 0.95, 0.95, 0.95, np.nan])
    ok = np.array([False, True, True, True, True, False, True])
    bins = reliability(p, ok)
    assert [(b["lo"], b["n"]) for b in bins] == [(0.0, 2), (0.9, 4)]
    assert bins[0]["observed"] == 0.5 and bins[1]["observed"] == 0.75
    assert bins[1]["predicted"] == pytest.approx(0.95) and bins[1]["share"] == pytest.approx(4 / 6)


def test_coverage_by_hand_and_a_gaussian_error_matches_erf():
    gt = np.array([[10.0, 10.0, 10.0, np.nan]], np.float32)
    y = np.array([[10.4, 11.0, 20.0, 10.0]], np.float32)   # 0.4, 1 and 10 px off; no gt
    sigma = np.array([[1.0, 1.0, np.nan, 1.0]], np.float32)
    counts, n = coverage_counts(y, sigma, gt, ks=(0.5, 1.0, 50.0))
    assert n == 3 and counts.tolist() == [1, 2, 2]  # k is inclusive; NaN sigma never covers
    rng = np.random.default_rng(0)
    gt = rng.uniform(10, 50, (200, 200))
    sigma = rng.uniform(0.5, 4, gt.shape)
    counts, n = coverage_counts(gt + rng.normal(0, 1, gt.shape) * sigma, sigma, gt)
    np.testing.assert_allclose(counts / n, gaussian_coverage(), atol=0.006)


def test_plots_are_images():
    gt, d, err = _case()
    c = curve(d, -err, gt)
    img = plot_curves([("mean", {"m": c}, {"sgbm": (70.0, 1.0, 5.0)})])
    assert img.ndim == 3 and img.dtype == np.uint8 and (img < 255).any()
    rel = plot_reliability(reliability(np.clip(1 - err / 4, 0, 1), err <= 1))
    assert rel.shape[2] == 3 and (rel < 255).any()
    cov = plot_coverage({"m": [50.0] * len(COVERAGE_K)})
    assert cov.shape[2] == 3 and (cov < 255).any()


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["-q", "eval", "synthetic:2:160x120", "--methods",
                 "sgbm,psmnu,sgbmp-fused,sgbmp-dense",
                 "--report", str(out), "--tile-width", "64", "--no-warmup"]) == 0
    return out


def test_report_has_curves_reliability_and_areas(report):
    for f in ("figures/sparsification.png", "figures/reliability.png"):
        assert (report / f).is_file()
    r = json.loads((report / "results.json").read_text())
    sp = r["sparsification"]
    assert set(sp) == {"sgbmp-fused", "sgbmp-dense"}  # sgbm has no confidence
    for m in sp.values():
        assert set(m["cases"]) == {"scene000", "scene001"}
        mean = m["mean"]
        assert mean["oracle_auc_avgErr"] <= mean["auc_avgErr"]
        assert len(mean["curve"]["density"]) == len(mean["curve"]["avgErr"]) > 5
    # both methods are one run with and without the threshold: the same curves
    assert sp["sgbmp-fused"]["mean"] == sp["sgbmp-dense"]["mean"]
    bins = r["reliability"]["sgbmp-dense"]
    assert sum(b["n"] for b in bins) > 1000 and abs(sum(b["share"] for b in bins) - 1) < 1e-9
    page = (report / "index.html").read_text()
    assert "figures/sparsification.png" in page and "figures/reliability.png" in page
    rows = {(x["scene"], x["method"], x["mask"]): x for x in r["results"]}
    for s in ("scene000", "scene001"):
        dense, kept = rows[(s, "sgbmp-dense", "all")], rows[(s, "sgbmp-fused", "all")]
        assert kept["invalid"] > dense["invalid"] and kept["avgErr"] < dense["avgErr"]


def test_report_has_each_guides_sigma_coverage(report):
    from hrstereo.eval.datasets import open_cases
    r = json.loads((report / "results.json").read_text())
    cov = r["sigma_coverage"]
    assert cov["k"] == list(COVERAGE_K) and (report / r["sigma_coverage_figure"]).is_file()
    assert set(cov["percent"]) == {"psmnu", "sgbmp-fused", "sgbmp-dense"}  # sgbm has no guide
    # one fused run with and without the threshold: the same guide
    assert cov["percent"]["sgbmp-fused"] == cov["percent"]["sgbmp-dense"]
    # the psmnu method's own up-sampled guide, recomputed: the report pools the pixels
    run = reg.build("psmnu")["psmnu"][1]
    counts, total = np.zeros(len(COVERAGE_K)), 0
    for case in open_cases("synthetic:2:160x120"):
        p = run(case.left, case.right, case.num_disparities)
        c, n = coverage_counts(p.y, p.sigma, case.gt, case.mask)
        counts, total = counts + c, total + n
    np.testing.assert_allclose(cov["percent"]["psmnu"], 100 * counts / total)
    assert "figures/sigma_coverage.png" in (report / "index.html").read_text()


def test_a_method_returning_a_bad_confidence_is_refused():
    from hrstereo.eval.datasets import open_cases
    from hrstereo.eval.runner import run_method
    case = next(iter(open_cases("synthetic:1:64x48")))
    m = reg.Method("bad", "", None)
    bad = lambda left, right, n: reg.Prediction(case.gt.copy(), np.zeros((2, 2), np.float32))  # noqa: E731
    with pytest.raises(ValueError, match="confidence"):
        run_method(m, bad, case)


def test_report_reads_the_curve_at_sgbms_density(report):
    r = json.loads((report / "results.json").read_text())
    at = r["at_sgbm_density"]["sgbmp-dense"]
    rows = {(x["scene"], x["method"]): x for x in r["results"] if x["mask"] == "all"}
    assert at["of"] == 2 and at["sgbm_mean"] == pytest.approx(
        np.mean([rows[(s, "sgbm")]["avgErr"] for s in ("scene000", "scene001")]))
    # SGBM keeps fewer pixels than SGBMP matches: SGBMP's most confident pixels at that density
    # are more accurate than all of its own
    for s, v in at["cases"].items():
        assert v < rows[(s, "sgbmp-dense")]["avgErr"]
