"""The confidence stage: its range and NaN pattern, that it ranks, the threshold in every output,
min_confidence 0 as SGBMP's own output, and its wiring."""
import json

import numpy as np
import pytest

from hrstereo import _confidence
from hrstereo.errors import ConfigError
from hrstereo.guidance import FixedGuide, simulated_guide
from hrstereo.io import Calibration, read_depth_png, read_pfm, read_ply
from hrstereo.pipeline import Pipeline, write_outputs
from hrstereo.pipeline.confidence import (FEATURES, ConfidenceParams, apply_threshold,
                                          confidence, disparity_floor, features, logistic,
                                          percentile_between)
from hrstereo.sgbmp import SGBMP, get_num_threads, set_num_threads
from hrstereo.synthetic import make_scene

THRESHOLDS = (0.0, 0.3, 0.5, 0.7, 0.9)


@pytest.fixture(scope="module")
def scene():
    return make_scene(240, 320, seed=2003, max_disparity=60.0, style="flying")


@pytest.fixture(scope="module")
def guided(scene):
    """A pipeline with a simulated guide (outliers included) and its dense result."""
    y, sigma = simulated_guide(scene.disparity_visible, seed=3)
    p = Pipeline(guide=FixedGuide(y, sigma), num_disparities=64, min_confidence=0)
    return p, p.process(scene.left, scene.right, keep_evidence=True)


def test_range_and_nan_pattern(guided):
    _, r = guided
    c = r.confidence
    assert c.dtype == np.float32 and c.shape == r.disparity.shape
    np.testing.assert_array_equal(np.isnan(c), np.isnan(r.disparity_dense))
    ok = c[np.isfinite(c)]
    assert ok.min() >= 0 and ok.max() <= 1
    # it spans the range: measured 0.0004 to 0.99996 on this scene
    assert ok.min() < 0.05 and ok.max() > 0.95 and ok.std() > 0.1


def test_kept_error_falls_as_the_threshold_rises(scene, guided):
    _, r = guided
    err = np.abs(r.disparity_dense - scene.disparity_visible)  # occluded pixels too ("all")
    avg, kept = [], []
    for t in THRESHOLDS:
        k = np.isfinite(err) & (r.confidence >= t)
        avg.append(err[k].mean())
        kept.append(k.sum())
    assert all(a > b for a, b in zip(avg, avg[1:])), avg
    assert all(a > b for a, b in zip(kept, kept[1:])), kept
    # measured: 0.438 px dense -> 0.242 px at 0.9; a confidence that did not rank stays near 0.44
    assert avg[-1] < 0.62 * avg[0]
    # measured: the most confident tenth is all within 1 px, the least confident tenth 63%
    # (95% over all pixels: what a confidence that did not rank would give)
    ok = np.isfinite(err)
    e = err[ok][np.argsort(-r.confidence[ok])]
    tenth = len(e) // 10
    assert np.mean(e[:tenth] <= 1) > 0.99 and np.mean(e[-tenth:] <= 1) < 0.72


def test_min_confidence_zero_is_sgbmps_output(scene, guided):
    p, r = guided
    assert r.disparity is r.disparity_dense
    m = SGBMP(num_disparities=64)
    d = m.compute(scene.left, scene.right, y=r.y, sigma=r.sigma)
    np.testing.assert_array_equal(d, r.disparity)


def test_threshold_removes_exactly_the_pixels_below_it(scene, guided):
    _, dense = guided
    y, sigma = simulated_guide(scene.disparity_visible, seed=3)
    r = Pipeline(guide=FixedGuide(y, sigma), num_disparities=64,
                 min_confidence=0.7).process(scene.left, scene.right)
    np.testing.assert_array_equal(r.disparity_dense, dense.disparity_dense)
    np.testing.assert_array_equal(r.confidence, dense.confidence)
    keep = np.isfinite(dense.disparity_dense) & (dense.confidence >= 0.7)
    np.testing.assert_array_equal(np.isfinite(r.disparity), keep)
    np.testing.assert_array_equal(r.disparity[keep], dense.disparity_dense[keep])
    assert r.meta["confidence_kept"] == pytest.approx(keep.sum() / np.isfinite(
        dense.disparity_dense).sum())


def test_confidence_is_computed_from_what_sgbmp_was_given(scene):
    # recomputing from the evidence and the guide the pipeline returns gives the same map, and
    # the guide before PPSR (which widens sigma inside the occlusion proposal here) or another
    # occlusion proposal gives another: the stage reads what SGBMP was given
    y, sigma = simulated_guide(scene.disparity_visible, seed=3)
    r = Pipeline(guide=FixedGuide(y, sigma), num_disparities=64, min_confidence=0,
                 occlusion_sigma=16).process(scene.left, scene.right, keep_evidence=True)
    before = confidence(scene.left, r.disparity_dense, r.evidence, r.y, np.maximum(sigma, 0.5),
                        r.occlusion)
    matched = np.isfinite(r.disparity_dense)
    assert np.mean(before[matched] != r.confidence[matched]) > 0.1
    floor = r.meta["disparity_floor"] if r.meta["disparity_floor"] is not None else -np.inf
    again = confidence(scene.left, r.disparity_dense, r.evidence, r.y, r.sigma, r.occlusion,
                       floor=floor)
    np.testing.assert_array_equal(again, r.confidence)
    other = confidence(scene.left, r.disparity_dense, r.evidence, r.y, r.sigma, ~r.occlusion)
    assert not np.array_equal(other, r.confidence)
    wider = confidence(scene.left, r.disparity_dense, r.evidence, r.y, r.sigma * 4, r.occlusion)
    assert not np.array_equal(wider, r.confidence)


def test_features_mark_a_guide_outside_the_band(scene, guided):
    _, r = guided
    d = r.disparity_dense
    ev = dict(r.evidence)
    X, keep = features(scene.left, d, ev, r.y, r.sigma, r.occlusion)
    cut = FEATURES.index("y_cut")
    assert X.shape == (int(np.isfinite(d).sum()), len(FEATURES))
    # where the left image edge cut the band (x < y) y lies outside it; elsewhere y is rarely
    # outside (only the guide's outliers beyond the range searched): measured 0.3% of pixels
    cols = np.nonzero(keep)[1]
    edge = r.y[keep] > cols + 0.5
    assert edge.sum() > 100 and X[edge, cut].all()
    assert np.mean(X[~edge, cut]) < 0.01
    ev["lo"] = np.ceil(np.nan_to_num(r.y)).astype(np.int32) + 2  # every band above y
    X2, _ = features(scene.left, d, ev, r.y, r.sigma, r.occlusion)
    assert X2[:, cut].all()


def test_threshold_in_every_output_file(tmp_path, scene):
    y, sigma = simulated_guide(scene.disparity_visible, seed=3)
    p = Pipeline(guide=FixedGuide(y, sigma), num_disparities=64, min_confidence=0.7)
    calib = Calibration(f=300.0, cx0=160.0, cy=120.0, cx1=160.0, baseline=0.3)
    r = p.process(scene.left, scene.right, calib)
    side = write_outputs(tmp_path, r, scene.left, params=p.describe(), ply=True)
    keep = np.isfinite(r.disparity)
    dropped = np.isfinite(r.disparity_dense) & ~keep
    assert dropped.sum() > 100
    assert np.isinf(read_pfm(tmp_path / "disparity.pfm")[dropped]).all()
    assert not np.isfinite(read_pfm(tmp_path / "depth.pfm")[dropped]).any()
    assert np.isnan(read_depth_png(tmp_path / "depth.png")[dropped]).all()  # stored as 0
    pts, _ = read_ply(tmp_path / "cloud.ply")
    assert len(pts) == np.isfinite(r.depth).sum() <= keep.sum()
    conf = read_pfm(tmp_path / "confidence.pfm")
    matched = np.isfinite(r.disparity_dense)
    np.testing.assert_array_equal(np.isfinite(conf), matched)  # every matched pixel
    np.testing.assert_array_equal(conf[matched], r.confidence[matched])
    dense = read_pfm(tmp_path / "disparity_dense.pfm")
    np.testing.assert_array_equal(dense[matched], r.disparity_dense[matched])
    assert (tmp_path / "confidence.png").is_file()
    on_disk = json.loads((tmp_path / "result.json").read_text())
    assert on_disk == side
    assert on_disk["confidence"]["min_confidence"] == 0.7
    assert on_disk["confidence"]["kept_pct"] == pytest.approx(
        100 * keep.sum() / matched.sum(), abs=1e-3)
    assert on_disk["params"]["confidence"] == {"min_confidence": 0.7}
    assert {"confidence", "confidence_preview", "dense"} <= set(on_disk["files"])


def test_no_dense_copy_without_a_threshold(tmp_path, scene, guided):
    _, r = guided
    write_outputs(tmp_path, r, scene.left)
    assert (tmp_path / "confidence.pfm").is_file()
    assert not (tmp_path / "disparity_dense.pfm").exists()


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "high", True])
def test_bad_min_confidence_is_one_clear_error(bad):
    with pytest.raises(ConfigError, match="min_confidence"):
        Pipeline(guide="coarse", min_confidence=bad)
    with pytest.raises(ConfigError, match="min_confidence"):
        ConfidenceParams(min_confidence=bad)


def test_confidence_rejects_mismatched_maps(scene, guided):
    _, r = guided
    with pytest.raises(ValueError, match="must be"):
        confidence(scene.left, r.disparity_dense, r.evidence, r.y[:-1], r.sigma, r.occlusion)


def test_apply_threshold():
    d = np.array([[1.0, 2.0, 3.0, np.nan]], np.float32)
    c = np.array([[0.2, 0.8, 0.5, np.nan]], np.float32)
    assert apply_threshold(d, c, 0) is d
    out = apply_threshold(d, c, 0.5)
    np.testing.assert_array_equal(out, [[np.nan, 2.0, 3.0, np.nan]])  # 0.5 itself is kept
    assert np.isfinite(d[0, 0])  # the input is not changed


def test_sixteen_bit_input_gets_the_same_confidence(scene):
    # a 12-bit camera stored as uint16: SGBMP scales the pair by its common maximum, and the
    # confidence's texture must come from that same 8-bit view (not from value / 65535)
    from hrstereo.sgbmp import as_8bit
    y, sigma = simulated_guide(scene.disparity_visible, seed=3)
    p = Pipeline(guide=FixedGuide(y, sigma), num_disparities=64, min_confidence=0)
    l16, r16 = (v.astype(np.uint16) * 16 for v in (scene.left, scene.right))
    a = p.process(*as_8bit(l16, r16))  # what SGBMP matches
    b = p.process(l16, r16)
    assert np.isfinite(b.disparity_dense).mean() > 0.8
    np.testing.assert_array_equal(b.disparity_dense, a.disparity_dense)
    np.testing.assert_array_equal(b.confidence, a.confidence)


def test_inf_is_no_disparity(scene, guided):
    # PFM files store invalid pixels as inf: they get no row of features and no confidence
    _, r = guided
    d = r.disparity_dense.copy()
    d[-1, np.isfinite(d[-1])] = np.inf
    X, keep = features(scene.left, d, r.evidence, r.y, r.sigma, r.occlusion)
    assert X.shape[0] == np.isfinite(d).sum() == keep.sum()
    c = confidence(scene.left, d, r.evidence, r.y, r.sigma, r.occlusion)
    assert np.isnan(c[-1]).all() and np.isfinite(c[keep]).all()


def test_occlusion_of_any_dtype_is_read_as_a_mask(scene, guided):
    _, r = guided
    args = (scene.left, r.disparity_dense, r.evidence, r.y, r.sigma)
    np.testing.assert_array_equal(confidence(*args, r.occlusion.astype(np.int64) * 7),
                                  confidence(*args, r.occlusion))


def test_evidence_of_another_shape_is_refused(scene, guided):
    _, r = guided
    ev = dict(r.evidence, best_cost=r.evidence["best_cost"][: r.y.shape[0] // 2])
    with pytest.raises(ValueError, match="evidence best_cost must be"):
        confidence(scene.left, r.disparity_dense, ev, r.y, r.sigma, r.occlusion)
    with pytest.raises(TypeError, match="8-bit"):
        confidence(scene.left.astype(np.uint16), r.disparity_dense, r.evidence, r.y, r.sigma,
                   r.occlusion)


def test_kernel_features_match_the_numpy_reference(scene, guided):
    from confidence_reference import reference_features
    _, r = guided
    d = r.disparity_dense
    X, keep = features(scene.left, d, r.evidence, r.y, r.sigma, r.occlusion)
    ref = reference_features(scene.left, d, r.evidence, r.y, r.sigma, r.occlusion)
    assert X.shape == ref.shape == (keep.sum(), len(FEATURES))
    for i, name in enumerate(FEATURES):
        np.testing.assert_allclose(X[:, i], ref[:, i], rtol=2e-5, atol=2e-5, err_msg=name)


def test_kernel_model_is_logistic_of_the_features(scene, guided):
    _, r = guided
    X, keep = features(scene.left, r.disparity_dense, r.evidence, r.y, r.sigma, r.occlusion)
    # the model, except where a rule overrides it with 0: the guide's y was never searched (the
    # features' y_cut), or the match lies below the disparity floor
    floor = r.meta["disparity_floor"] if r.meta["disparity_floor"] is not None else -np.inf
    ruled = (X[:, FEATURES.index("y_cut")] > 0) | (r.disparity_dense[keep] < floor)
    assert 0 < ruled.sum() < 0.5 * ruled.size
    assert (r.confidence[keep][ruled] == 0).all()
    np.testing.assert_allclose(r.confidence[keep][~ruled], logistic(X)[~ruled], rtol=1e-5,
                               atol=1e-6)
    w = np.random.default_rng(0).normal(0, 0.3, len(FEATURES) + 1).astype(np.float32)
    mine = confidence(scene.left, r.disparity_dense, r.evidence, r.y, r.sigma, r.occlusion, w)
    cut = X[:, FEATURES.index("y_cut")] > 0
    np.testing.assert_allclose(mine[keep][~cut], logistic(X, w)[~cut], rtol=1e-5, atol=1e-6)


def test_a_left_strip_without_match_gives_no_confident_far_points():
    # the scene's farthest surface is at 60 px, so the leftmost 60 columns have their match
    # off the right image. Measured with the default guide: 3124 pixels matched below
    # 40 px (impossible), 0 of them kept at the default threshold; the depth limit derived from
    # the rig keeps the cloud within the scene's depths
    s = make_scene(376, 514, seed=2, min_disparity=60, max_disparity=120)
    calib = Calibration(f=500.0, cx0=256.5, cy=187.5, cx1=256.5, baseline=0.2)
    r = Pipeline(num_disparities=128).process(s.left, s.right, calib)
    impossible = lambda d: np.isfinite(d) & (d < 40)  # noqa: E731
    assert impossible(r.disparity_dense).sum() > 1000
    assert impossible(r.disparity).sum() <= 5
    assert np.isfinite(r.disparity[:, :60]).mean() < 0.005
    floor = r.meta["disparity_floor"]
    assert 18 < floor < 30  # half the guide's lower bound on this scene's range: 21.8 measured
    # no point beyond the scene's farthest surface (60 px: 1.67 m) survives, where every match
    # gives points up to f B / 1 px = 100 m
    assert np.nanmax(r.depth) < 500 * 0.2 / 55
    dense_z = calib.depth(r.disparity_dense)
    assert np.nanmax(dense_z) > 500 * 0.2 / 10


def test_a_match_whose_guide_was_never_searched_has_zero_confidence(scene, guided):
    # every band moved above y (as when the left edge cuts it): the model may say anything, the
    # rule says 0; with the bands as searched, the same pixels keep the model's values
    _, r = guided
    ev = dict(r.evidence)
    ev["lo"] = np.ceil(np.nan_to_num(r.y)).astype(np.int32) + 2
    ev["hi"] = np.maximum(ev["hi"], ev["lo"] + 1)
    c = confidence(scene.left, r.disparity_dense, ev, r.y, r.sigma, r.occlusion)
    matched = np.isfinite(r.disparity_dense) & np.isfinite(r.y)
    assert matched.sum() > 1000 and (c[matched] == 0).all()
    assert (r.confidence[matched] > 0.5).mean() > 0.5


def _numpy_floor(y, sigma, lambda_b, occlusion):
    # the floor as numpy states it, the reference for the kernel's counting
    low = y - np.float32(lambda_b) * sigma
    ok = np.isfinite(low) & ~occlusion
    if not ok.any():
        return -np.inf
    p = float(np.percentile(low[ok], 1.0))
    return 0.5 * p if p > 0 else -np.inf


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_lower_percentile_is_numpys(threads):
    # ties (a coarse guide), negatives, -0.0, NaN, inf and a mask; sizes down to one value.
    # Seven percentiles, not the floor's 1st alone, so that a rank one off shows. Equal as
    # floats of one dtype: a zero's sign may differ (numpy's sort does not order -0.0 first)
    rng = np.random.default_rng(threads)
    old = get_num_threads()
    try:
        set_num_threads(threads)
        for h, w in [(1, 1), (1, 2), (3, 7), (41, 53), (120, 333)]:
            y = rng.uniform(-50, 400, (h, w)).astype(np.float32)
            y[rng.random((h, w)) < 0.3] = 17.0  # ties
            y.flat[::11] = -0.0
            sigma = rng.uniform(0, 9, (h, w)).astype(np.float32)
            sigma.flat[::5] = 1 / 3
            if h * w > 2:
                y.flat[1] = np.nan
                sigma.flat[2] = np.inf
            occ = rng.random((h, w)) < 0.2
            if h * w > 2:
                occ.flat[0] = False
            low = y - np.float32(3.0) * sigma
            ok = np.isfinite(low) & ~occ
            for q in [0.0, 1.0, 2.5, 33.3, 50.0, 99.0, 100.0]:
                n, a, b = _confidence.lower_order_statistics(y, sigma, 3.0, occ.view(np.uint8),
                                                             q, threads)
                assert n == ok.sum()
                if n:
                    want = np.percentile(low[ok], q)
                    got = percentile_between(n, q, a, b)
                    assert got.dtype == want.dtype and got == want, (h, w, q)
            assert disparity_floor(y, sigma, 3, occ) == _numpy_floor(y, sigma, 3, occ)
            assert disparity_floor(y + 500, sigma, 3, occ) == _numpy_floor(y + 500, sigma, 3, occ)
            assert disparity_floor(y + 500, sigma, 3, None) == _numpy_floor(y + 500, sigma, 3,
                                                                         np.zeros_like(occ))
    finally:
        set_num_threads(old)


def test_lower_percentile_of_nothing_and_bad_arguments():
    y = np.full((4, 5), np.nan, np.float32)
    sigma = np.ones((4, 5), np.float32)
    assert _confidence.lower_order_statistics(y, sigma, 3.0, np.zeros((0, 0), np.uint8), 1.0,
                                              2)[0] == 0
    assert disparity_floor(y, sigma, 3) == -np.inf
    assert disparity_floor(y * 0 + 9, sigma, 3, np.ones((4, 5), bool)) == -np.inf
    with pytest.raises(ValueError, match="sigma must be 4x5"):
        _confidence.lower_order_statistics(y, sigma[:3].copy(), 3.0, np.zeros((0, 0), np.uint8),
                                           1.0, 1)
    with pytest.raises(ValueError, match="skip must be 4x5"):
        _confidence.lower_order_statistics(y, sigma, 3.0, np.zeros((4, 4), np.uint8), 1.0, 1)
    with pytest.raises(ValueError, match="q must be"):
        _confidence.lower_order_statistics(y, sigma, 3.0, np.zeros((0, 0), np.uint8), 101.0, 1)


def test_the_pipeline_hands_back_only_the_evidence_it_does_not_return(scene):
    import hrstereo.sgbmp as hs
    y, sigma = simulated_guide(scene.disparity_visible, seed=3)
    p = Pipeline(guide=FixedGuide(y, sigma), num_disparities=64)
    other = Pipeline(guide=FixedGuide(y + 3, sigma * 2), num_disparities=64)
    hs.release_buffers()
    r = p.process(scene.left, scene.right, keep_evidence=True)
    kept = {k: v.copy() for k, v in r.evidence.items()}
    assert hs._spare_images.keys() == set()  # returned, so not handed back
    other.process(scene.left, scene.right)
    shape = scene.left.shape[:2]
    assert set(hs._spare_images) == {(k, shape) for k in kept}  # used and handed back
    pool = dict(hs._spare_images)
    again = p.process(scene.left, scene.right, keep_evidence=True)
    assert all(again.evidence[k] is pool[(k, shape)] for k in kept)  # written anew, returned
    other.process(scene.left, scene.right)
    for k, v in kept.items():  # no later pair wrote into the evidence it returned
        np.testing.assert_array_equal(r.evidence[k], v, err_msg=k)
        np.testing.assert_array_equal(again.evidence[k], v, err_msg=k)


def test_the_coarse_guides_smaller_pair_leaves_the_full_size_images_kept(scene):
    # the coarse guide matches a down-sampled pair before each full-size one; were the images
    # kept by name alone, it would take the full-size ones and they would be made anew each pair
    import hrstereo.sgbmp as hs
    from hrstereo.guidance.coarse import CoarseGuide
    p = Pipeline(guide=CoarseGuide(64, factor=2), num_disparities=64)  # as at 4K (1/8 there)
    hs.release_buffers()
    p.process(scene.left, scene.right)
    shape = scene.left.shape[:2]
    first = {k: a for (k, s), a in hs._spare_images.items() if s == shape}
    assert set(first) == {"best", "best_cost", "second_cost", "curvature", "lr_diff", "lo", "hi"}
    p.process(scene.left, scene.right)
    assert all(hs._spare_images[(k, shape)] is a for k, a in first.items())
