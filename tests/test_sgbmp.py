"""SGBMP's public API against OpenCV's StereoSGBM and exact synthetic ground truth."""
import threading
import tracemalloc

import cv2
import numpy as np
import pytest

from hrstereo.io import read_image, read_pfm
from hrstereo.sgbmp import SGBMP, _dilate_range, release_buffers
from hrstereo.synthetic import make_scene

PAPER = dict(block_size=7, P1=1000, P2=4000, disp12_max_diff=2, pre_filter_cap=31,
             uniqueness_ratio=10, speckle_window_size=39, speckle_range=4)


def _opencv_hh(left, right, num, min_disparity=0):
    sgbm = cv2.StereoSGBM_create(
        minDisparity=min_disparity, numDisparities=num, blockSize=PAPER["block_size"], P1=PAPER["P1"],
        P2=PAPER["P2"], disp12MaxDiff=PAPER["disp12_max_diff"],
        preFilterCap=PAPER["pre_filter_cap"], uniquenessRatio=PAPER["uniqueness_ratio"],
        speckleWindowSize=PAPER["speckle_window_size"], speckleRange=PAPER["speckle_range"],
        mode=cv2.STEREO_SGBM_MODE_HH)
    d = sgbm.compute(left, right).astype(np.float32) / 16
    d[d < min_disparity] = np.nan
    return d


def _agreement(ours, theirs):
    """Share of the pixels both call valid that agree within 1 px, and the share of OpenCV's
    valid pixels that SGBMP calls valid too."""
    both = np.isfinite(ours) & np.isfinite(theirs)
    return (np.abs(ours[both] - theirs[both]) <= 1).mean(), both.sum() / np.isfinite(theirs).sum()


@pytest.fixture(scope="module")
def scene():
    return make_scene(240, 360, seed=5, min_disparity=8, max_disparity=56)


# Measured (2026-12-17): agreement 0.99978 (generated), 0.99994 (Adirondack), 0.99963
# (Motorcycle); SGBMP keeps 99.87-99.93% of OpenCV's valid pixels. With P1 and P2 swapped at the
# kernel call agreement fell to 0.974, and a left-right check off by one moves both figures.


def test_full_range_agrees_with_opencv_hh_on_generated_scene(scene):
    ours = SGBMP(num_disparities=64, paths=8, cost_scale=1, **PAPER).compute(scene.left, scene.right)
    agree, kept = _agreement(ours, _opencv_hh(scene.left, scene.right, 64))
    assert agree >= 0.999 and kept >= 0.998


def test_full_range_agrees_with_opencv_hh_below_zero(scene):
    # The right view moved 16 px to the right: true disparities -8..40, searched from -16.
    # Measured (2026-12-18): agreement 0.99947, kept 0.99879 overall; on OpenCV's 31.6 k
    # valid pixels below zero, 0.9998 agree and 0.9990 are kept.
    s = 16
    right = np.ascontiguousarray(np.concatenate([np.repeat(scene.right[:, :1], s, axis=1),
                                                 scene.right[:, :-s]], axis=1))
    ours = SGBMP(num_disparities=64, min_disparity=-16, paths=8, cost_scale=1,
                 **PAPER).compute(scene.left, right)
    theirs = _opencv_hh(scene.left, right, 64, min_disparity=-16)
    agree, kept = _agreement(ours, theirs)
    assert agree >= 0.999 and kept >= 0.998
    below = theirs < 0
    assert below.sum() > 20000
    agree, kept = _agreement(np.where(below, ours, np.nan), np.where(below, theirs, np.nan))
    assert agree >= 0.999 and kept >= 0.998


@pytest.mark.parametrize("name", ["Adirondack", "Motorcycle"])
def test_full_range_agrees_with_opencv_hh_on_middlebury(middlebury_q, name):
    folder = middlebury_q / name
    left, right = read_image(folder / "im0.png"), read_image(folder / "im1.png")
    ours = SGBMP(num_disparities=80, paths=8, cost_scale=1, **PAPER).compute(left, right)
    agree, kept = _agreement(ours, _opencv_hh(left, right, 80))
    assert agree >= 0.999 and kept >= 0.998
    gt = read_pfm(folder / "disp0GT.pfm")
    ok = np.isfinite(gt) & np.isfinite(ours)
    assert np.abs(ours[ok] - gt[ok]).mean() < 3.0


def test_middlebury_bad2_is_pinned(middlebury_q):
    # Adirondack full range, Middlebury's bad2 with invalid counted as bad: 17.23% measured;
    # P1/P2 swapped at the kernel call gave 24.5%
    from hrstereo.eval.metrics import disparity_metrics
    folder = middlebury_q / "Adirondack"
    left, right = read_image(folder / "im0.png"), read_image(folder / "im1.png")
    d = SGBMP(num_disparities=80, paths=8, cost_scale=1, **PAPER).compute(left, right)
    gt = read_pfm(folder / "disp0GT.pfm")
    gt[~np.isfinite(gt)] = np.nan
    m = disparity_metrics(d, gt, max_disparity=73)
    assert m["totbad2"] == pytest.approx(17.23, abs=0.5)


def _guide(scene, noise=1.0, seed=0):
    rng = np.random.default_rng(seed)
    gt = scene.disparity_visible
    h, w = gt.shape
    low = rng.normal(0, noise, (h // 8 + 1, w // 8 + 1)).astype(np.float32)
    y = gt + cv2.resize(low, (w, h), interpolation=cv2.INTER_LINEAR)
    return y.astype(np.float32), np.full(gt.shape, 1.5 * noise, np.float32)


def test_guided_output_stays_inside_each_pixel_range(scene):
    m = SGBMP(num_disparities=64, **PAPER)
    y, sigma = _guide(scene)
    y = y + 7.0  # a guide that is wrong everywhere: the matcher must not escape its band
    d = m.compute(scene.left, scene.right, y=y, sigma=sigma)
    lo, hi = m.ranges(*d.shape, y, sigma)
    # the 3x3 median may hand a pixel its neighbours' values: allow their hull
    lo, hi, _ = _dilate_range(lo, hi, 1, 1)
    ok = np.isfinite(d)
    assert ok.mean() > 0.3
    assert np.all(d[ok] >= lo[ok]) and np.all(d[ok] <= hi[ok] - 1)


def test_good_guide_beats_full_range(scene):
    gt = scene.disparity
    m = SGBMP(num_disparities=64, **PAPER)
    full = m.compute(scene.left, scene.right)
    y, sigma = _guide(scene)
    guided = m.compute(scene.left, scene.right, y=y, sigma=sigma)
    vis = np.isfinite(gt)

    def bad2(d):
        return (~(np.abs(d - gt) <= 2))[vis].mean()  # invalid counts as bad

    assert bad2(guided) < bad2(full)


def test_nan_guide_means_full_range_without_uniqueness(scene):
    nan = np.full(scene.disparity.shape, np.nan, np.float32)
    guided = SGBMP(num_disparities=64, **PAPER).compute(scene.left, scene.right, y=nan, sigma=nan)
    plain = SGBMP(num_disparities=64, **{**PAPER, "uniqueness_ratio": 0}).compute(scene.left, scene.right)
    np.testing.assert_array_equal(guided, plain)


def test_memory_follows_the_band_not_num_disparities():
    sc = make_scene(200, 1100, seed=2, min_disparity=300, max_disparity=900)
    y, sigma = _guide(sc)
    m = SGBMP(num_disparities=1024, **PAPER)
    release_buffers()  # a larger kept one would hide how much this call needs
    tracemalloc.start()
    d = m.compute(sc.left, sc.right, y=y, sigma=sigma)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    dense = 200 * 1100 * 1024 * 2 * 2  # C and S as uint16 over the full range
    assert peak < dense / 20
    lo, hi = m.ranges(200, 1100, y, sigma)
    assert (hi - lo).mean() < 16
    ok = np.isfinite(sc.disparity) & np.isfinite(d)
    assert ok.mean() > 0.5
    assert (np.abs(d - sc.disparity)[ok] <= 2).mean() > 0.9


def _traced_peak(call):
    tracemalloc.start()
    try:
        out = call()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_cost_volumes_are_kept_between_calls_and_leave_no_trace(scene):
    m = SGBMP(num_disparities=64, **PAPER)
    y, sigma = _guide(scene)
    lo, hi = m.ranges(*scene.disparity.shape, y, sigma)
    volumes = 2 * 2 * int((hi - lo).sum())  # C and S, uint16
    bands = lo.nbytes + hi.nbytes  # kept too
    offsets = 8 * (lo.size + 1)  # made each call
    release_buffers()
    _, fresh = _traced_peak(lambda: m.compute(scene.left, scene.right, y=y, sigma=sigma))
    _, kept = _traced_peak(lambda: m.compute(scene.left, scene.right, y=y, sigma=sigma))
    # measured: fresh - kept = 4.378 MB, the volumes (3.686 MB), the bands (0.692 MB) and C's
    # slack; what a call with kept buffers still makes at its peak is the band offsets: the
    # selection's disparities and the post-filter's scratch lie in the block cost's buffer
    assert volumes + bands <= fresh - kept < 1.01 * (volumes + bands), (fresh, kept, volumes)
    assert offsets <= kept < 1.01 * offsets, (kept, offsets)
    release_buffers()
    first = m.compute_evidence(scene.left, scene.right, y=y, sigma=sigma)
    again = m.compute_evidence(scene.left, scene.right, y=y, sigma=sigma)
    # a larger pair in between leaves its costs in the kept buffers, which the next call must
    # not read: the same pair gives the same result, bit for bit
    big = make_scene(300, 420, seed=9, min_disparity=10, max_disparity=90)
    SGBMP(num_disparities=96, **PAPER).compute(big.left, big.right)
    after = m.compute_evidence(scene.left, scene.right, y=y, sigma=sigma)
    for d, ev in (again, after):
        np.testing.assert_array_equal(d, first[0])
        for k, v in first[1].items():
            np.testing.assert_array_equal(ev[k], v, err_msg=k)
    release_buffers()
    _, anew = _traced_peak(lambda: m.compute(scene.left, scene.right, y=y, sigma=sigma))
    assert anew - kept >= volumes, (anew, kept, volumes)  # released: made anew


def test_evidence_handed_back_is_written_again_and_evidence_kept_is_not(scene):
    import hrstereo.sgbmp as hs
    m = SGBMP(num_disparities=64, **PAPER)
    y, sigma = _guide(scene)
    release_buffers()
    d1, ev1 = m.compute_evidence(scene.left, scene.right, y=y, sigma=sigma)
    kept = {k: v.copy() for k, v in ev1.items()}
    d2, ev2 = m.compute_evidence(scene.left, scene.right, y=y * 0.9, sigma=sigma)
    # not handed back: the next call made its own, and the first is as it was
    assert not any(np.shares_memory(ev1[k], ev2[k]) for k in ev1)
    for k, v in kept.items():
        np.testing.assert_array_equal(ev1[k], v, err_msg=k)
    hs.give_back(ev2)
    # a smaller pair in between (the pipeline's coarse guide) makes its own images
    small = make_scene(60, 90, seed=4, max_disparity=20)
    hs.give_back(SGBMP(num_disparities=32, **PAPER).compute_evidence(small.left, small.right)[1])
    d3, ev3 = m.compute_evidence(scene.left, scene.right, y=y, sigma=sigma)
    assert all(ev3[k] is ev2[k] for k in ev3)  # the same arrays, written anew
    np.testing.assert_array_equal(d3, d1)
    for k, v in kept.items():
        np.testing.assert_array_equal(ev3[k], v, err_msg=k)
    assert {shape for _, shape in hs._spare_images} == {(60, 90)}  # the small pair's, kept
    hs.give_back({"best": np.zeros((3, 3), np.float32)})  # not an evidence array: ignored
    assert all(a.dtype == np.int32 for (k, _), a in hs._spare_images.items() if k == "best")
    mine = np.zeros((7, 9), np.float32)
    hs.give_back({"best_cost": mine[:, :4].copy()[:, :]})  # a view: the caller may keep its base
    hs.give_back({"best_cost": mine, "second_cost": mine})  # one array under two names: once
    taken = [a for (k, s), a in hs._spare_images.items() if s in ((7, 4), (7, 9))]
    assert len(taken) == 1 and taken[0] is mine
    with pytest.raises(ValueError, match="two 60x90 int32"):
        m.ranges(60, 90, out=(np.empty((60, 90), np.int32), np.empty((60, 91), np.int32)))
    with pytest.raises(ValueError, match="y and sigma must be 60x90"):  # a smaller guide
        m.ranges(60, 90, np.zeros((60, 89), np.float32), np.ones((60, 89), np.float32))
    for shape in [(4, 4), (5, 5), (6, 6)]:  # the last two shapes of a name are kept
        hs.give_back({"lo": np.zeros(shape, np.int32)})
    assert [shape for k, shape in hs._spare_images if k == "lo"] == [(5, 5), (6, 6)]


def test_the_block_costs_buffer_stays_the_calls_while_its_scratch_is_in_use(monkeypatch, scene):
    # the selection's disparities and the post-filter's scratch lie in C's buffer: were it
    # handed back before they are done, a call in another thread could take it meanwhile
    import hrstereo.sgbmp as hs
    seen = []
    for name in ("select", "speckle_filter", "to_float"):
        real = getattr(hs._sgbmp, name)

        def spy(*a, _real=real, _name=name):
            seen.append((_name, "C" in hs._spare))
            return _real(*a)
        monkeypatch.setattr(hs._sgbmp, name, spy)
    y, sigma = _guide(scene)
    release_buffers()
    SGBMP(num_disparities=64, **PAPER).compute(scene.left, scene.right, y=y, sigma=sigma)
    assert seen == [("select", False), ("speckle_filter", False), ("to_float", False)]
    assert "C" in hs._spare  # and handed back at the end


def test_the_features_live_in_the_aggregated_costs_buffer(monkeypatch, scene):
    # so that kept volumes never raise a call's peak: the features would otherwise sit beside
    # two resident volumes (at 4K in RGB the peak over two calls rose from 1.16 to 1.31 GB)
    import hrstereo.sgbmp as hs
    into = []
    real = hs._features
    monkeypatch.setattr(hs, "_features", lambda img, cap, out=None: into.append(out) or real(img, cap, out))
    y, sigma = _guide(scene)
    release_buffers()
    SGBMP(num_disparities=64, **PAPER).compute(scene.left, scene.right, y=y, sigma=sigma)
    S = hs._spare["S"]
    assert len(into) == 2 and all(o is not None and np.shares_memory(o, S) for o in into)
    assert not np.shares_memory(into[0], into[1])


def test_bands_too_narrow_to_hold_the_features_match_alike(scene):
    # a sharp guide (about one entry a pixel, under the 2 x 3 bytes an RGB pixel's features
    # take) has them allocated apart; with a larger kept buffer they go into S: the same result
    m = SGBMP(num_disparities=64, **PAPER)
    y = scene.disparity_visible.astype(np.float32)
    sigma = np.full(y.shape, 0.05, np.float32)
    lo, hi = m.ranges(*y.shape, y, sigma)
    assert (hi - lo).mean() < 6
    release_buffers()
    apart = m.compute(scene.left, scene.right, y=y, sigma=sigma)
    m.compute(scene.left, scene.right)  # full range: leaves a large S
    np.testing.assert_array_equal(m.compute(scene.left, scene.right, y=y, sigma=sigma), apart)
    assert np.isfinite(apart).mean() > 0.5


def test_a_one_off_wide_pairs_volumes_go_after_the_next_calls(scene):
    # a guide unsure once (here: no guide, the full range) leaves large volumes; they serve
    # the next calls while the wide one is among the last 8, then make way for the pairs' own
    import hrstereo.sgbmp as hs
    m = SGBMP(num_disparities=64, **PAPER)
    y, sigma = _guide(scene)
    lo, hi = m.ranges(*scene.disparity.shape, y, sigma)
    need = int((hi - lo).sum())
    release_buffers()
    m.compute(scene.left, scene.right)
    wide = hs._spare["S"].size
    assert wide > 4 * need
    sizes = []
    for _ in range(9):
        m.compute(scene.left, scene.right, y=y, sigma=sigma)
        sizes.append(hs._spare["S"].size if "S" in hs._spare else None)
    # reused while the wide call is among the last 8 (as the pipeline's coarse call is between
    # its full-size ones), let go once it is not, then the pair's own is made and kept
    assert sizes == [wide] * 7 + [None, need], sizes


def test_the_pipelines_small_call_between_full_ones_keeps_their_volumes(scene):
    # each pair: the coarse guide's matcher on a small pair, then the full-size one; the
    # full-size volumes must stay kept throughout, never dropped for the small call's need
    import hrstereo.sgbmp as hs
    m = SGBMP(num_disparities=64, **PAPER)
    y, sigma = _guide(scene)
    small = make_scene(60, 90, seed=3, min_disparity=2, max_disparity=14)
    release_buffers()
    kept = []
    for _ in range(12):
        SGBMP(num_disparities=16, **PAPER).compute(small.left, small.right)
        m.compute(scene.left, scene.right, y=y, sigma=sigma)
        kept.append(id(hs._spare["S"]))
    assert len(set(kept)) == 1  # one buffer, made once


def test_calls_at_the_same_time_get_their_own_cost_volumes():
    # two threads matching different pairs at once (the kernels release the GIL, so they
    # overlap): a buffer shared between them would mix their costs
    pairs = [make_scene(200, 300, seed=s, min_disparity=8, max_disparity=60) for s in (3, 4)]
    m = SGBMP(num_disparities=64, **PAPER)
    alone = [m.compute(p.left, p.right) for p in pairs]
    got = [None, None]

    def run(i):
        for _ in range(3):
            got[i] = m.compute(pairs[i].left, pairs[i].right)
            np.testing.assert_array_equal(got[i], alone[i])

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(2):
        np.testing.assert_array_equal(got[i], alone[i])


def test_prior_changes_the_result_and_prior_false_does_not_use_it(scene):
    y, sigma = _guide(scene, noise=2.0)
    with_prior = SGBMP(num_disparities=64, **PAPER).compute(scene.left, scene.right, y=y, sigma=sigma)
    without = SGBMP(num_disparities=64, prior=False, **PAPER).compute(scene.left, scene.right, y=y, sigma=sigma)
    assert not np.array_equal(with_prior, without, equal_nan=True)
    # With no prior the guide only sets ranges: shifting y by less than its band's slack
    # changes nothing for pixels whose range is unchanged.
    m = SGBMP(num_disparities=64, prior=False, **PAPER)
    a = m.compute(scene.left, scene.right, y=np.round(y) + 0.25, sigma=np.full_like(y, 2.0))
    b = m.compute(scene.left, scene.right, y=np.round(y) + 0.1, sigma=np.full_like(y, 2.0))
    np.testing.assert_array_equal(a, b)


def test_uniqueness_only_in_full_range_mode(scene):
    strict = {**PAPER, "uniqueness_ratio": 40}
    full_strict = SGBMP(num_disparities=64, **strict).compute(scene.left, scene.right)
    full_loose = SGBMP(num_disparities=64, **{**PAPER, "uniqueness_ratio": 0}).compute(scene.left, scene.right)
    assert np.isfinite(full_strict).mean() < np.isfinite(full_loose).mean() - 0.02
    y, sigma = _guide(scene)
    g1 = SGBMP(num_disparities=64, **strict).compute(scene.left, scene.right, y=y, sigma=sigma)
    g2 = SGBMP(num_disparities=64, **PAPER).compute(scene.left, scene.right, y=y, sigma=sigma)
    np.testing.assert_array_equal(g1, g2)


def test_left_right_check_removes_occluded_pixels(scene):
    occ = scene.occlusion
    on = SGBMP(num_disparities=64, **PAPER).compute(scene.left, scene.right)
    off = SGBMP(num_disparities=64, **{**PAPER, "disp12_max_diff": -1}).compute(scene.left, scene.right)
    assert np.isfinite(off).mean() > np.isfinite(on).mean()
    invalid = ~np.isfinite(on)
    assert invalid[occ].mean() > 3 * invalid[~occ].mean()


def test_subpixel_refinement_on_slanted_planes(scene):
    d = SGBMP(num_disparities=64, **PAPER).compute(scene.left, scene.right)
    ok = np.isfinite(d) & np.isfinite(scene.disparity)
    frac = d[ok] - np.floor(d[ok])
    assert (frac > 0).mean() > 0.5
    err = np.abs(d - scene.disparity)[ok]
    assert np.median(err) < 0.35


def test_median_and_speckle_filter_as_opencv():
    m = SGBMP(num_disparities=64, speckle_window_size=20, speckle_range=2)
    fixed = np.full((60, 80), 30 * 16, np.int16)
    fixed[10:14, 10:14] = 50 * 16  # a 16-pixel blob: a speckle
    fixed[30:50, 30:70] = 45 * 16  # a large region: kept
    fixed[5, 60] = 10 * 16  # a lone outlier: the median removes it
    out = m._postfilter(fixed.copy())
    assert np.isnan(out[11:13, 11:13]).all()
    assert (out[32:48, 32:68] == 45).all()
    assert out[5, 60] == 30
    # an independent oracle on a random piecewise-constant map: scipy's median (edges
    # replicated) and its 4-connected labelling, where a region of at most 20 pixels whose
    # neighbours all differ by more than speckle_range is a speckle
    from scipy import ndimage
    rng = np.random.default_rng(5)
    levels = rng.choice(np.arange(0, 60, 4), size=(10, 14))  # regions 4 px apart (> range 2)
    blocks = np.kron(levels, np.ones((6, 6), int))[:60, :80]  # 36 px: kept unless broken up
    blocks[20:23, 30:33] = 100  # a 9-pixel speckle
    noise = rng.random(blocks.shape) < 0.08  # pixels of other levels, also 4 px apart
    fixed = np.where(noise, 4 * rng.integers(0, 15, blocks.shape), blocks).astype(np.int16) * 16
    out = m._postfilter(fixed.copy())
    med = ndimage.median_filter(fixed, size=3, mode="nearest")
    want = med.astype(np.float32) / 16
    for v in np.unique(med):
        labels, n = ndimage.label(med == v)
        counts = np.bincount(labels.ravel())
        small = np.isin(labels, np.nonzero(counts <= 20)[0]) & (labels > 0)
        want[small] = np.nan
    assert 0.05 < np.isnan(want).mean() < 0.6  # the oracle removed some speckles, not all
    np.testing.assert_array_equal(np.isnan(out), np.isnan(want))
    np.testing.assert_array_equal(out[~np.isnan(out)], want[~np.isnan(want)])


def test_every_column_is_matched():
    sc = make_scene(160, 400, seed=9, min_disparity=20, max_disparity=60)
    ours = SGBMP(num_disparities=128, **PAPER).compute(sc.left, sc.right)
    cv = _opencv_hh(sc.left, sc.right, 128)
    left = np.zeros_like(sc.occlusion)
    left[:, 70:128] = True  # matchable (x > true disparity) but inside OpenCV's dead band
    ok = left & np.isfinite(sc.disparity)
    assert np.isfinite(cv[ok]).mean() < 0.01
    assert np.isfinite(ours[ok]).mean() > 0.8
    assert (np.abs(ours - sc.disparity)[ok & np.isfinite(ours)] <= 2).mean() > 0.9


def test_kernels_release_the_gil():
    # while one call runs in a thread, the main thread's Python loop must keep going: a kernel
    # that held the GIL would stall it for the whole kernel (aggregation is half the call).
    # Measured: the longest stall 8 ms in a 0.94 s call. The spin counter this replaces passed
    # for a kernel that never released the GIL.
    import time
    from hrstereo.sgbmp import get_num_threads, set_num_threads
    s = make_scene(480, 640, seed=5, min_disparity=8, max_disparity=100)
    m = SGBMP(num_disparities=128)
    before = get_num_threads()
    set_num_threads(1)
    try:
        t0 = time.perf_counter()
        m.compute(s.left, s.right)
        call = time.perf_counter() - t0
        worker = threading.Thread(target=m.compute, args=(s.left, s.right))
        stamps = []
        worker.start()
        while worker.is_alive():
            stamps.append(time.perf_counter())
        worker.join()
    finally:
        set_num_threads(before)
    assert len(stamps) > 1000 and np.diff(stamps).max() < 0.1 * call


def test_uint16_and_grey_inputs(scene):
    grey_l = cv2.cvtColor(scene.left, cv2.COLOR_BGR2GRAY)
    grey_r = cv2.cvtColor(scene.right, cv2.COLOR_BGR2GRAY)
    m = SGBMP(num_disparities=64, **PAPER)
    d8 = m.compute(grey_l, grey_r)
    d16 = m.compute(grey_l.astype(np.uint16) * 257, grey_r.astype(np.uint16) * 257)
    same = np.isfinite(d8) & np.isfinite(d16)
    assert (np.abs(d8 - d16)[same] <= 1).mean() > 0.99


def test_non_contiguous_and_read_only_inputs(scene):
    m = SGBMP(num_disparities=64, **PAPER)
    want = m.compute(scene.left, scene.right)
    left = np.asfortranarray(scene.left)
    right = scene.right.copy()
    right.flags.writeable = False
    np.testing.assert_array_equal(m.compute(left, right), want)


@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(block_size=6), ValueError, "block_size must be odd"),
    (dict(block_size=33), ValueError, "block_size"),
    (dict(num_disparities=0), ValueError, "num_disparities"),
    (dict(paths=5), ValueError, "paths"),
    (dict(P1=100, P2=10), ValueError, "P2 must be >= P1"),
    (dict(lambda_s=1.5), ValueError, "lambda_s"),
    (dict(cost_scale=0), ValueError, "cost_scale"),
    (dict(num_disparities=64.0), TypeError, "num_disparities must be an integer"),
])
def test_bad_parameters(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        SGBMP(**kwargs)


def test_bad_images_and_guides(scene):
    m = SGBMP(num_disparities=64)
    L, R = scene.left, scene.right
    y, s = _guide(scene)
    cases = [
        ((L, R[:-1]), {}, ValueError, "differ in shape"),
        ((L.astype(np.float32), R.astype(np.float32)), {}, TypeError, "uint8 or uint16"),
        ((L, R.astype(np.uint16)), {}, TypeError, "differ in dtype"),
        ((L[..., :2], R[..., :2]), {}, ValueError, "must be"),
        (([[1, 2]], R), {}, TypeError, "numpy array"),
        ((L, R), dict(y=y), ValueError, "together"),
        ((L, R), dict(y=y[:-1], sigma=s[:-1]), ValueError, "expected"),
        ((L, R), dict(y=y, sigma=-s), ValueError, "sigma must be >= 0"),
        ((L, R), dict(y=y.astype(np.int32), sigma=s), TypeError, "float32"),
        ((L[:5, :5], R[:5, :5]), {}, ValueError, "smaller than block_size"),
    ]
    for args, kw, exc, match in cases:
        with pytest.raises(exc, match=match):
            m.compute(*args, **kw)


def test_uint16_views_with_different_gains_share_one_scale(scene):
    # one common maximum keeps the photometric relation between the views; scaling each view
    # by its own maximum (a bug that passed before) would undo the gain difference
    from hrstereo.sgbmp import as_8bit
    grey_l = cv2.cvtColor(scene.left, cv2.COLOR_BGR2GRAY).astype(np.uint16)
    grey_r = cv2.cvtColor(scene.right, cv2.COLOR_BGR2GRAY).astype(np.uint16)
    l16, r16 = grey_l * 200, grey_r * 120  # the right camera at 60% of the left's gain
    a, b = as_8bit(l16, r16)
    top = int(l16.max())
    np.testing.assert_array_equal(a, (l16 * (255.0 / top) + 0.5).astype(np.uint8))
    np.testing.assert_array_equal(b, (r16 * np.float32(255.0 / top) + 0.5).astype(np.uint8))
    assert b.max() < 0.65 * a.max()
    m = SGBMP(num_disparities=64, **PAPER)
    np.testing.assert_array_equal(m.compute(l16, r16), m.compute(a, b))


def _select_row(winners, costs, disp12, W=8, D=4, extra=None):
    """Run the kernel's select on one row of full-range bands [0, min(D, x + 1)) whose
    aggregated cost has one clear minimum at ``winners[x]`` (cost ``costs[x]``, symmetric
    neighbours so the sub-pixel step is 0); ``extra``: {x: {d: cost}} set afterwards."""
    from hrstereo import _sgbmp
    lo = np.zeros((1, W), np.int32)
    hi = np.minimum(np.arange(W) + 1, D).astype(np.int32)[None]
    width = (hi - lo).ravel()
    off = np.concatenate([[0], np.cumsum(width)]).astype(np.int64)
    S = np.full(off[-1], 5000, np.uint16)
    for x, (w, c) in enumerate(zip(winners, costs)):
        if w is not None:
            S[off[x] + w] = c
    for x, entries in (extra or {}).items():
        for d, c in entries.items():
            S[off[x] + d] = c
    disp = np.empty((1, W), np.int16)
    z = np.zeros((1, W), np.float32)
    _sgbmp.select(S, lo, hi, off, z, z, False, 0.0, 0.0, 0, disp12, 0, disp, int(width.max()))
    out = disp[0].astype(np.float32) / 16
    out[disp[0] < 0] = np.nan
    return out


@pytest.mark.parametrize("prior", [False, True])
def test_select_with_negative_disparities(prior):
    # Bands [-4, 2) (an empty one at x = 4), min_disparity -4: winners below zero keep their
    # sign through the sub-pixel fit, which truncates towards zero as OpenCV's integer
    # division does. With the prior at lambda_s = 0 the walks run and weigh by exactly 1.
    from hrstereo import _sgbmp
    W, dmin = 6, -4
    lo = np.full((1, W), dmin, np.int32)
    hi = np.full((1, W), 2, np.int32)
    lo[0, 4] = hi[0, 4] = 0
    width = (hi - lo).ravel()
    off = np.concatenate([[0], np.cumsum(width)]).astype(np.int64)
    S = np.full(off[-1], 5000, np.uint16)
    # x: (winner, its cost, cost at winner - 1, at winner + 1)
    cases = {0: (-2, 100, 150, 300), 1: (-1, 100, 150, 150), 2: (-4, 100, None, 150),
             3: (1, 100, 150, None), 5: (0, 100, 150, 150)}
    for x, (d, c, cm, cp) in cases.items():
        i = off[x] + d - dmin
        S[i] = c
        if cm is not None:
            S[i - 1] = cm
        if cp is not None:
            S[i + 1] = cp
    y = np.array([[-2, -1, -4, 1, 0, 0]], np.float32)
    sigma = np.ones((1, W), np.float32)
    disp = np.empty((1, W), np.int16)
    _sgbmp.select(S, lo, hi, off, y, sigma, prior, 0.0, 1.0, 0, 1 << 14, dmin, disp,
                  int(width.max()))
    # x = 0: -2 + trunc(((150 - 300) * 16 + 250) / 500) / 16 = -2 - 4 / 16
    assert disp[0].tolist() == [-36, -16, -64, 16, (dmin - 1) * 16, 0]


def test_left_right_check_by_hand():
    # Right pixel xr's winner is the lowest-cost left pixel that lands on it (ties: the
    # rightmost, as the row is scanned right to left). Here right pixel 2 is claimed by x = 5
    # with d = 3; x = 4 (d = 2, costlier) and x = 3 (d = 1) land there too. Right pixel 0 is
    # claimed by x = 1 (d = 1), x = 0 (d = 0) lands there too.
    winners = [0, 1, 1, 1, 2, 3, 3, 3]
    costs = [100, 100, 100, 100, 200, 100, 100, 100]
    nan = np.nan
    strict = _select_row(winners, costs, disp12=0)
    loose = _select_row(winners, costs, disp12=1)
    np.testing.assert_array_equal(strict, [nan, 1, 1, nan, nan, 3, 3, 3])
    # one off is kept at disp12MaxDiff 1 (inclusive); two off never
    np.testing.assert_array_equal(loose, [0, 1, 1, nan, 2, 3, 3, 3])


def test_left_right_check_needs_both_neighbours_to_fail():
    # x = 6 wins d = 3 with a cheaper d = 2 beside it: sub-pixel 2.75 (44 / 16), so the check
    # looks at both right pixels 6 - 2 = 4 (winner 3, from x = 7: within 1 of 2, passes) and
    # 6 - 3 = 3 (winner 1, from the cheaper x = 4: 2 off, fails). One passing keeps the pixel
    # (as OpenCV); an OR of the two failures (a bug that passed before) would drop it.
    winners = [0, 0, 0, 0, 1, 0, None, 3]
    costs = [100, 100, 100, 100, 50, 100, None, 100]
    d = _select_row(winners, costs, disp12=1, D=5, extra={6: {2: 150, 3: 100, 4: 300}})
    assert d[6] == 2.75 and d[7] == 3.0


def test_left_right_check_rounds_negative_disparities_down_and_up():
    # Bands [-4, 2), every pixel winning d = -2 except x = 3 at -1.5 (-24 / 16: w = -2,
    # costs 131, 100, 101 around it give +8 / 16). So each right pixel x + 2 is claimed by x
    # with -2. The check reads the right pixels at floor(-1.5) = -2 and ceil(-1.5) = -1: right
    # pixel 5 says -2, which passes, so x = 3 is kept. Rounded towards zero (-1 and 0: the
    # right pixels 4 and 3, which say -2), both would fail at disp12MaxDiff 0 and drop it.
    from hrstereo import _sgbmp
    W, dmin = 10, -4
    lo = np.full((1, W), dmin, np.int32)
    hi = np.full((1, W), 2, np.int32)
    off = np.arange(W + 1, dtype=np.int64) * 6
    S = np.full(off[-1], 5000, np.uint16)
    S[off[:-1] + 2] = 100  # d = -2
    S[off[3] + 1], S[off[3] + 3] = 131, 101
    disp = np.empty((1, W), np.int16)
    z = np.zeros((1, W), np.float32)
    _sgbmp.select(S, lo, hi, off, z, z, False, 0.0, 0.0, 0, 0, dmin, disp, 6)
    assert disp[0].tolist() == [-32, -32, -32, -24] + [-32] * 6


def test_uniqueness_test_by_hand():
    # OpenCV's test at uniquenessRatio 10: a pixel is dropped where some cost more than one
    # disparity from its winner is below winner * 100 / 90. Winners at d = 5; x = 0: 111 at
    # d = 12 (111 * 90 < 100 * 100, dropped); x = 1: 112 there (kept); x = 2: the winner's
    # neighbours as low as it (they do not count; kept); x = 3: winner 90 and 100 at d = 0,
    # exactly at the ratio (100 * 90 == 90 * 100, kept: the test is strict); x = 4: a band of
    # two, so no cost is far enough to count, at costs where a stand-in of 65536 would.
    from hrstereo import _sgbmp
    W, n = 5, 20
    lo = np.zeros((1, W), np.int32)
    hi = np.array([[n, n, n, n, 2]], np.int32)
    off = np.concatenate([[0], np.cumsum(hi[0])]).astype(np.int64)
    S = np.full(off[-1], 5000, np.uint16)
    S[off[:4] + 5] = 100
    S[off[0] + 12], S[off[1] + 12] = 111, 112
    S[off[2] + 4], S[off[2] + 6] = 101, 100
    S[off[3] + 5], S[off[3] + 0] = 90, 100
    S[off[4]:off[5]] = 65000, 65100
    disp = np.empty((1, W), np.int16)
    z = np.zeros((1, W), np.float32)
    _sgbmp.select(S, lo, hi, off, z, z, False, 0.0, 0.0, 10, 1 << 14, 0, disp, n)
    assert disp[0, 0] == -16 and (disp[0, 1:4] // 16 == 5).all() and disp[0, 4] == 0, disp


def test_one_thread_setting_for_every_kernel():
    # the filters' parallel loops used OpenMP's own default, against the kernels' rule
    from hrstereo import _filters
    from hrstereo.sgbmp import get_num_threads, set_num_threads
    before = get_num_threads()
    try:
        set_num_threads(1)
        assert _filters.get_num_threads() == 1 == get_num_threads()
    finally:
        set_num_threads(before)
    assert _filters.get_num_threads() == before


def test_profile_computes_what_compute_does_and_times_every_phase():
    from hrstereo.synthetic import make_scene
    sc = make_scene(64, 96, seed=5)
    m = SGBMP(num_disparities=48)
    y = np.where(np.isfinite(sc.disparity), sc.disparity, 20).astype(np.float32)
    sigma = np.full_like(y, 2.0)
    d, t = m.profile(sc.left, sc.right, y, sigma)
    assert np.array_equal(d, m.compute(sc.left, sc.right, y, sigma), equal_nan=True)
    top = [k for k in t if ": " not in k]
    assert top == ["checks", "band ranges", "offsets and buffers", "prefilter",
                   "block cost", "aggregation", "selection", "median", "speckle", "to float"]
    assert all(v >= 0 for v in t.values())
    parts = [t[f"aggregation: {k}"] for k in ("horizontal", "from_above", "from_below")]
    assert parts[0] <= t["aggregation"] and max(parts[1:]) <= t["aggregation"]
    # the defaults' costs fit 16-bit path costs (the fast one); a P2 this large does not
    assert t["aggregation: path cost bits"] == 16
    m32 = SGBMP(num_disparities=48, P2=40000)
    assert m32.profile(sc.left, sc.right, y, sigma)[1]["aggregation: path cost bits"] == 32


def test_results_do_not_depend_on_the_thread_count(scene):
    # Rows, strips and, beyond 2 threads, the vertical sweeps' column blocks are shared out
    # differently with each count; the disparity and the cost evidence must not change.
    from hrstereo.sgbmp import set_num_threads
    m = SGBMP(num_disparities=64, **PAPER)
    y, sigma = _guide(scene)
    runs = {}
    for threads in (1, 2, 3, 4):
        set_num_threads(threads)
        for guided in (False, True):
            kw = dict(y=y, sigma=sigma) if guided else {}
            runs[threads, guided] = m.compute_evidence(scene.left, scene.right, **kw)
    for (threads, guided), (disp, ev) in runs.items():
        want_disp, want_ev = runs[1, guided]
        np.testing.assert_array_equal(disp, want_disp, err_msg=f"{threads} threads")
        for k in ("best", "best_cost", "second_cost", "curvature", "lr_diff"):
            np.testing.assert_array_equal(ev[k], want_ev[k], err_msg=f"{k}, {threads} threads")
