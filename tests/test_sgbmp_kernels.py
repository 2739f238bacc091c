"""The Cython kernels against the plain numpy reference in sgm_reference.py.

Bands are random and ragged, with empty ones, so the path recursion is checked
exactly where neighbouring pixels search different ranges (issue point 2).
"""
import os

import cv2
import numpy as np
import pytest

from hrstereo import _sgbmp
from hrstereo import sgbmp as S

import sgm_reference as ref


def _ragged(rng, h, w, dmin, dmax, empty=0.05):
    lo = rng.integers(dmin, dmax - 1, (h, w))
    width = rng.integers(1, 9, (h, w))
    hi = np.minimum(lo + width, dmax)
    gone = rng.random((h, w)) < empty
    hi[gone] = lo[gone]
    return lo.astype(np.int32), hi.astype(np.int32)


def _offsets(lo, hi):
    width = (hi - lo).astype(np.int64).ravel()
    off = np.zeros(width.size + 1, np.int64)
    np.cumsum(width, out=off[1:])
    return off


def _row_max(lo, hi):
    return int(np.maximum(hi - lo, 0).sum(axis=1).max())


@pytest.mark.parametrize("cn", [1, 3])
@pytest.mark.parametrize("block", [1, 3, 5])
def test_block_cost_matches_reference(cn, block):
    rng = np.random.default_rng(block * 10 + cn)
    h, w, dmin, dmax = 9, 23, -3, 14
    shape = (h, w) if cn == 1 else (h, w, 3)
    left = rng.integers(0, 256, shape, dtype=np.uint8)
    right = rng.integers(0, 256, shape, dtype=np.uint8)
    lo, hi = _ragged(rng, h, w, dmin, dmax)
    lo[2, 5] = hi[2, 5] = 7  # an empty band
    r = block // 2
    fL, fR = S._features(left, 31), S._features(right, 31)
    off = _offsets(lo, hi)
    C = np.zeros(off[-1] + _sgbmp.CHUNK, np.uint16)
    biggest = _sgbmp.block_cost(fL, fR, cn, lo, hi, off, C, r, 0.5, dmin, dmax,
                                _row_max(lo, hi))
    assert biggest == C.max()  # what tells the aggregation whether 16 bits suffice
    dense = ref.block_costs(fL, fR, cn, dmin, dmax, r, 0.5)
    for y in range(h):
        for x in range(w):
            i = y * w + x
            want = dense[y, x, lo[y, x] - dmin:hi[y, x] - dmin]
            np.testing.assert_array_equal(C[off[i]:off[i + 1]], want, err_msg=f"pixel {(y, x)}")


@pytest.mark.parametrize("ry, rx, w", [(3, 0, 23), (0, 3, 23), (1, 1, 23), (2, 5, 23), (0, 8, 40),
                                      (1, 4, 6)])
def test_dilate_ranges_is_the_hull_of_the_non_empty_ranges_in_the_window(ry, rx, w):
    # the last case is narrower than the window, so no column has all of its window
    rng = np.random.default_rng(ry * 10 + rx)
    h = 9
    lo, hi = _ragged(rng, h, w, -4, 30, empty=0.3)
    lo_d, hi_d, row_max = S._dilate_range(lo, hi, ry, rx)
    for y in range(h):
        for x in range(w):
            win = (slice(max(0, y - ry), y + ry + 1), slice(max(0, x - rx), x + rx + 1))
            ok = hi[win] > lo[win]
            want = (lo[win][ok].min(), hi[win][ok].max()) if ok.any() else (0, 0)
            assert (lo_d[y, x], hi_d[y, x]) == want, (y, x)
    assert row_max == _row_max(lo_d, hi_d)


def test_band_offsets_are_the_running_sum_of_the_widths():
    rng = np.random.default_rng(3)
    lo, hi = _ragged(rng, 13, 17, -5, 40, empty=0.2)
    hi[4, :] = lo[4, :]  # a row with no band at all
    off = np.full(lo.size + 1, -7, np.int64)
    row_max, max_w = _sgbmp.band_offsets(lo, hi, off)
    np.testing.assert_array_equal(off, _offsets(lo, hi))
    assert (row_max, max_w) == (_row_max(lo, hi), int(np.maximum(hi - lo, 0).max()))
    with pytest.raises(ValueError, match="entries"):
        _sgbmp.band_offsets(lo, hi, np.empty(lo.size, np.int64))


def test_to_float_divides_by_16_and_marks_invalid_nan():
    fixed = np.array([[-16, 0, 1, 17], [8000, -16, -15, 3]], np.int16)
    out = np.empty(fixed.shape, np.float32)
    _sgbmp.to_float(fixed, -16, out)
    want = fixed.astype(np.float32) / 16
    want[fixed == -16] = np.nan
    np.testing.assert_array_equal(out, want)


def test_cost_evidence_matches_a_plain_reading_of_each_band():
    rng = np.random.default_rng(5)
    h, w = 6, 40
    lo, hi = _ragged(rng, h, w, 0, 12, empty=0.1)
    off = _offsets(lo, hi)
    S = rng.integers(0, 40, off[-1]).astype(np.uint16)  # few values: ties are common
    out = {k: np.empty((h, w), np.float32) for k in ("cost", "second", "curv", "lr")}
    best = np.empty((h, w), np.int32)
    _sgbmp.cost_evidence(S, lo, hi, off, best, out["cost"], out["second"], out["curv"], out["lr"])
    for y in range(h):
        right = {}  # the right view's winner at xr: the cheapest left pixel landing there,
        for x in range(w - 1, -1, -1):  # the first seen (right to left) on a tie
            band = S[off[y * w + x]:off[y * w + x + 1]].astype(np.int64)
            if band.size == 0:
                assert best[y, x] == np.iinfo(np.int32).min and np.isnan(out["cost"][y, x])
                continue
            b = int(np.argmin(band))  # the first of equal minima
            apart = [v for i, v in enumerate(band) if abs(i - b) > 1]
            curv = band[b - 1] + band[b + 1] - 2 * band[b] if 0 < b < band.size - 1 else 0
            assert (best[y, x], out["cost"][y, x]) == (lo[y, x] + b, band[b]), (y, x)
            assert out["second"][y, x] == (min(apart) if apart else band[b]), (y, x)
            assert out["curv"][y, x] == curv, (y, x)
            xr = x - best[y, x]
            if 0 <= xr < w and (xr not in right or right[xr][0] > band[b]):
                right[xr] = (band[b], best[y, x])
        for x in range(w):
            if hi[y, x] > lo[y, x]:
                xr = x - best[y, x]
                want = abs(best[y, x] - right[xr][1]) if xr in right else -1
                assert out["lr"][y, x] == want, (y, x)


def _block_cost(left, right, cn, lo, hi, r, dmin, dmax, **kw):
    fL, fR = S._features(left, 31), S._features(right, 31)
    off = _offsets(lo, hi)
    C = np.zeros(off[-1] + _sgbmp.CHUNK, np.uint16)
    biggest = _sgbmp.block_cost(fL, fR, cn, lo, hi, off, C, r, 0.5, dmin, dmax,
                                _row_max(lo, hi), **kw)
    assert biggest == C.max()  # each thread's largest, joined
    return C, off, ref.block_costs(fL, fR, cn, dmin, dmax, r, 0.5)


@pytest.mark.parametrize("cn", [1, 3])
@pytest.mark.parametrize("block", [3, 7])
def test_block_cost_matches_reference_across_strips_on_smooth_bands(cn, block):
    # Smooth bands, as a guide gives, so that the window sums mostly slide from their
    # neighbours'; strips of 5 rows, so that the ring of row sums wraps and strips start
    # mid-image and at the clamped bottom rows.
    rng = np.random.default_rng(block + cn)
    h, w, dmin, dmax = 37, 31, 0, 48
    shape = (h, w) if cn == 1 else (h, w, 3)
    left = rng.integers(0, 256, shape, dtype=np.uint8)
    right = rng.integers(0, 256, shape, dtype=np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    lo = (8 + 10 * np.sin(xx / 6.0) + 6 * np.cos(yy / 5.0)).astype(np.int32)
    lo = np.maximum(lo + rng.integers(-1, 2, (h, w)), 0).astype(np.int32)
    hi = np.minimum(lo + rng.integers(4, 14, (h, w)), dmax).astype(np.int32)
    gone = rng.random((h, w)) < 0.03
    hi[gone] = lo[gone]
    C, off, dense = _block_cost(left, right, cn, lo, hi, block // 2, dmin, dmax, strip=5)
    for y in range(h):
        for x in range(w):
            i = y * w + x
            want = dense[y, x, lo[y, x] - dmin:hi[y, x] - dmin]
            np.testing.assert_array_equal(C[off[i]:off[i + 1]], want, err_msg=f"pixel {(y, x)}")


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_block_cost_matches_reference_where_bands_widen_down_the_image(threads):
    # The block cost dilates the bands a row at a time, into buffers that grow with the
    # widest row they have held: here every row is wider than those above it, by rows of
    # one, two and more disparities, so that each ring slot and each thread's pixel costs
    # outgrow their buffers again and again (and a stale size would read or write past them).
    S.set_num_threads(threads)
    rng = np.random.default_rng(40 + threads)
    h, w, dmin, dmax = 30, 19, 0, 70
    left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    right = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    lo = rng.integers(0, 8, (h, w)).astype(np.int32)
    hi = np.minimum(lo + 1 + 2 * np.arange(h)[:, None], dmax).astype(np.int32)
    C, off, dense = _block_cost(left, right, 3, lo, hi, 2, dmin, dmax, strip=4)
    for y in range(h):
        for x in range(w):
            i = y * w + x
            want = dense[y, x, lo[y, x] - dmin:hi[y, x] - dmin]
            np.testing.assert_array_equal(C[off[i]:off[i + 1]], want, err_msg=f"pixel {(y, x)}")


def _check_aggregate(rng, lo, hi, paths, bits=16, costs=(0, 3000), P1=90, P2=700):
    """aggregate on random costs in [costs[0], costs[1]] over the bands [lo, hi), entry by
    entry against the reference, where it must take path costs of ``bits``: given the
    costs' true largest, or, for 32, a bound too loose for 16 bits."""
    h, w = lo.shape
    off = _offsets(lo, hi)
    C = rng.integers(costs[0], costs[1] + 1, off[-1] + _sgbmp.CHUNK).astype(np.uint16)
    C[rng.integers(0, off[-1], 3)] = costs[1]  # the bound is met
    C[off[-1]:] = 0
    # S overwritten, not added to (it starts as noise), and never stored past: the horizontal
    # pass's chunked stores stop at their row's end, so the entries after S keep their 7777
    total = int(off[-1])
    buf = np.full(total + _sgbmp.CHUNK, 7777, np.uint16)
    buf[:total] = rng.integers(0, 65536, total)
    out = buf[:total]
    width = int((hi - lo).max())
    max_cost = 65535 if bits == 32 else costs[1]
    assert _sgbmp.aggregate(C, out, lo, hi, off, P1, P2, paths, _row_max(lo, hi), width,
                            max_cost, np.zeros(3)) == bits
    assert (buf[total:] == 7777).all()
    bands = {(y, x): C[off[y * w + x]:off[y * w + x + 1]]
             for y in range(h) for x in range(w) if hi[y, x] > lo[y, x]}
    want = ref.aggregate(bands, lo, hi, P1, P2, paths)
    for (y, x), v in want.items():
        i = y * w + x
        np.testing.assert_array_equal(out[off[i]:off[i + 1]], v, err_msg=f"pixel {(y, x)}")


# 1 and 2 threads give each vertical sweep its own task; 3 and 5 cut the sweeps' rows into
# column blocks (of 4 and 2 or 3 columns here), so pixels at a block's edge are on every row.
THREADS = [1, 2, 3, 5]


@pytest.mark.parametrize("bits", [16, 32])
@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("paths", [4, 8])
def test_aggregate_matches_reference_where_neighbouring_bands_are_far_apart(paths, threads, bits):
    # Bands that jump by more than the padding a neighbour's band is read within, beside
    # a smooth patch: both ways of reading the neighbour (in place and by a copy).
    S.set_num_threads(threads)
    rng = np.random.default_rng(10 + paths)
    h, w = 9, 12
    lo = rng.integers(0, 200, (h, w)).astype(np.int32)
    lo[:4, :5] = 60 + np.arange(5, dtype=np.int32)
    hi = np.minimum(lo + rng.integers(1, 40, (h, w)), 240).astype(np.int32)
    hi[5, 6] = lo[5, 6]
    _check_aggregate(rng, lo, hi, paths, bits)


@pytest.mark.parametrize("bits", [16, 32])
@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("paths", [4, 8])
def test_aggregate_matches_reference_on_ragged_bands(paths, threads, bits):
    S.set_num_threads(threads)
    rng = np.random.default_rng(paths)
    h, w = 8, 11
    lo, hi = _ragged(rng, h, w, 0, 20)
    lo[3, 4] = hi[3, 4] = 5  # a pixel with no candidates breaks the paths through it
    _check_aggregate(rng, lo, hi, paths, bits)


@pytest.mark.parametrize("bits", [16, 32])
@pytest.mark.parametrize("threads", [1, 3])
def test_aggregate_matches_reference_on_wide_bands_that_shift_a_little(threads, bits):
    # Bands of 30-70 entries whose starts and widths move by a few entries from pixel to
    # pixel and row to row: most of their 16-entry chunks lie inside the neighbour's band,
    # where the path step runs without lane masks, and the chunks at the bands' ends, one
    # entry either side of that, must not (their neighbour entries lie outside q's band).
    S.set_num_threads(threads)
    rng = np.random.default_rng(40 + bits)
    h, w = 9, 13
    lo = (100 + np.cumsum(rng.integers(-2, 3, (h, w)), axis=1)
          + np.cumsum(rng.integers(-2, 3, (h, 1)), axis=0)).astype(np.int32)
    hi = (lo + rng.integers(30, 71, (h, w))).astype(np.int32)
    _check_aggregate(rng, lo, hi, 8, bits)


@pytest.mark.parametrize("paths", [4, 8])
@pytest.mark.parametrize("P1, P2", [(100, 30000), (10, 20000)])
def test_aggregate_in_16_bits_saturates_the_two_horizontal_directions(P1, P2, paths):
    # A P2 this large lets the two horizontal directions' path costs sum past 65535 while the
    # costs still fit 16 bits: their sum must saturate (as S does), not wrap to a small cost.
    S.set_num_threads(2)
    rng = np.random.default_rng(P2 + paths)
    lo, hi = _ragged(rng, 10, 14, 0, 20)
    _check_aggregate(rng, lo, hi, paths, 16, (0, 65535 - 2 * P2 - P1), P1, P2)


@pytest.mark.parametrize("threads", [1, 3])
@pytest.mark.parametrize("P1, P2", [(90, 700), (1000, 4000)])
def test_aggregate_in_16_bits_is_exact_up_to_its_bound(P1, P2, threads):
    # Costs up to the largest that 16-bit path costs take (65535 - 2 P2 - P1): there the
    # stand-in for "outside the band" plus P1 reaches 65535, and the sums into S saturate.
    # One more, and the aggregation must fall back to 32 bits.
    S.set_num_threads(threads)
    rng = np.random.default_rng(P1 + threads)
    lo, hi = _ragged(rng, 12, 16, 0, 20)
    top = 65535 - 2 * P2 - P1
    _check_aggregate(rng, lo, hi, 8, 16, (top - 3000, top), P1, P2)
    _check_aggregate(rng, lo, hi, 8, 16, (0, top), P1, P2)
    # bands too far apart to read in place, near the bound: the copy's branch
    far_lo = rng.integers(0, 200, (9, 12)).astype(np.int32)
    far_hi = np.minimum(far_lo + rng.integers(1, 40, (9, 12)), 240).astype(np.int32)
    _check_aggregate(rng, far_lo, far_hi, 8, 16, (0, top), P1, P2)
    lo1, hi1 = lo[:1, :2], lo[:1, :2] + 1
    assert _sgbmp.aggregate(np.zeros(2 + _sgbmp.CHUNK, np.uint16), np.zeros(2, np.uint16),
                            lo1, hi1, np.arange(3), P1, P2, 8, 2, 1, top + 1, np.zeros(3)) == 32
    _check_aggregate(rng, lo, hi, 8, 32, (0, 65535), P1, P2)


@pytest.mark.parametrize("threads", [3, 4])
def test_aggregate_in_column_blocks_matches_reference_on_every_row(threads):
    # Blocks run at once, so a block whose last pixel's chunked writes reach into the next
    # block's row of path costs corrupts it only when that block got there first: many rows
    # and blocks make that near certain for such a bug (a mutation that dropped the guard
    # failed one case or both in 10 runs of 10; the small cases above, in about half their runs).
    S.set_num_threads(threads)
    rng = np.random.default_rng(threads)
    lo, hi = _ragged(rng, 40, 64, 0, 30)
    _check_aggregate(rng, lo, hi, 8)
    _check_aggregate(rng, lo, hi, 8, 32)


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_speckle_filter_matches_opencv(threads):
    # cv2.filterSpeckles is the reference: random maps of few levels, so that regions of
    # every size and shape meet, with invalid pixels, on images from one row to 60, so that
    # regions cross the strips' borders (up to 8 strips a thread).
    S.set_num_threads(threads)
    rng = np.random.default_rng(threads)
    for _ in range(150):
        h, w = (int(v) for v in rng.integers(1, 61, 2))
        if rng.random() < 0.5:
            img = rng.integers(0, 8, (h, w)) * int(rng.integers(1, 6))
        else:  # blocks of 3x3, so that most regions are larger than a pixel or two
            img = np.kron(rng.integers(0, 6, (h // 3 + 1, w // 3 + 1)), np.ones((3, 3), int))[:h, :w] * 3
        img = img.astype(np.int16)
        img[rng.random((h, w)) < 0.1] = -16
        max_size, max_diff = int(rng.integers(0, 30)), int(rng.integers(0, 5))
        want = img.copy()
        cv2.filterSpeckles(want, -16, max_size, max_diff)
        got = img.copy()
        _sgbmp.speckle_filter(got, -16, max_size, max_diff, np.empty(img.size, np.int32))
        np.testing.assert_array_equal(got, want, err_msg=f"{w}x{h}, {max_size}, {max_diff}")


@pytest.mark.parametrize("threads", [8, 16])
@pytest.mark.parametrize("shape", [(1, 7), (5, 2), (3, 1), (7, 30)])
def test_aggregate_in_more_blocks_than_columns(shape, threads):
    # one row, images narrower than the blocks (empty blocks), an odd height (the row both
    # sweeps meet on)
    S.set_num_threads(threads)
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    lo, hi = _ragged(rng, *shape, 0, 25)
    _check_aggregate(rng, lo, hi, 8)


def _select(Sband, lo, y, sigma, prior=True, lambda_s=0.1, lambda_d=0.1, uniqueness_ratio=0):
    n = len(Sband)
    lo_a = np.array([[lo]], np.int32)
    hi_a = lo_a + n
    disp = np.zeros((1, 1), np.int16)
    _sgbmp.select(np.asarray(Sband, np.uint16), lo_a, hi_a, np.array([0, n], np.int64),
                  np.full((1, 1), y, np.float32), np.full((1, 1), sigma, np.float32),
                  prior, lambda_s, lambda_d, uniqueness_ratio, 1 << 14, 0, disp, n)
    return disp[0, 0] / 16.0


def test_select_refuses_the_uniqueness_test_with_the_prior():
    # the prior takes its place (the paper's SGBMP has none); weighting one and applying the
    # other would be a third method, which nothing calls and no test pins
    with pytest.raises(ValueError, match="uniqueness_ratio must be 0"):
        _select([1000] * 21, 40, y=50.0, sigma=2.0, uniqueness_ratio=10)
    # without it the test runs: a flat band has no unique winner, a dip has one
    assert _select([1000] * 21, 40, y=50.0, sigma=2.0, prior=False, uniqueness_ratio=10) == -1.0
    band = [1000] * 21
    band[16] = 500
    assert _select(band, 40, y=50.0, sigma=2.0, prior=False, uniqueness_ratio=10) == 56.0


@pytest.mark.parametrize("lambda_d", [0.1, 1.0])
def test_select_with_the_prior_agrees_with_the_reference(lambda_d):
    # Costs close enough that the prior decides about half the winners, guides inside and
    # outside their bands, sigma from sharp to flat, bands of 1 to 48 entries (ties too: at
    # lambda_d = 1 far guides weigh whole bands alike); the left-right check off. The walks'
    # chained weights against numpy's exp, each rounded to float32: measured, no pixel differs.
    rng = np.random.default_rng(int(lambda_d * 10))
    H, W = 6, 400
    lo = rng.integers(0, 300, (H, W)).astype(np.int32)
    hi = (lo + rng.integers(1, 49, (H, W))).astype(np.int32)
    off = _offsets(lo, hi)
    S = rng.integers(900, 1100, off[-1]).astype(np.uint16)
    y = (lo - 6 + rng.random((H, W)) * (hi - lo + 12)).astype(np.float32)
    sigma = np.exp(rng.uniform(np.log(0.2), np.log(30), (H, W))).astype(np.float32)
    disp, plain = (np.empty((H, W), np.int16) for _ in range(2))
    for prior, out in ((True, disp), (False, plain)):
        _sgbmp.select(S, lo, hi, off, y, sigma, prior, 0.1, lambda_d, 0, 1 << 14, 0, out,
                      int((hi - lo).max()))
    bands = {(r, c): S[off[r * W + c]:off[r * W + c + 1]] for r in range(H) for c in range(W)}
    np.testing.assert_array_equal(disp, ref.prior_winners(bands, lo, hi, y, sigma, 0.1, lambda_d))
    assert (disp != plain).mean() > 0.5  # measured 0.547 and 0.55: the prior decides there


def test_prior_starts_are_the_exponentials_to_an_ulp():
    # select's own exp (vectorised, with its range reduction and series) against numpy's,
    # where the walks start: y on both sides of integers, in and outside the bands, sigma
    # from tiny (exponents down to the clamp at -700) to huge (exponents near 0)
    rng = np.random.default_rng(7)
    n = 5000
    y = (rng.random(n) * 300 - 20).astype(np.float32)
    y[:50] = np.round(y[:50])  # on an integer: the upper walk starts at y itself
    sigma = np.exp(rng.uniform(-9, 9, n)).astype(np.float32)
    lo = rng.integers(-30, 300, n).astype(np.int32)
    hi = (lo + rng.integers(1, 60, n)).astype(np.int32)
    up, down, ratio, first, last = _sgbmp.prior_starts(y, sigma, lo, hi, 0.7)
    yd, sd, c = y.astype(np.float64), sigma.astype(np.float64), np.ceil(y.astype(np.float64))
    d, d1 = np.maximum(c, lo), np.minimum(c - 1, hi - 1)
    for got, t in ((up, -0.7 * (d - yd) / sd), (down, -0.7 * (yd - d1) / sd), (ratio, -0.7 / sd)):
        want = np.exp(np.maximum(t, -700))
        np.testing.assert_allclose(got, want, rtol=2.3e-16, atol=0)
    assert up.min() > 0  # the clamp at -700: never 0
    # the walks' first indices, and an empty walk (y outside the band) as n or -1
    n_ = hi - lo
    np.testing.assert_array_equal(first, np.minimum(d - lo, n_))
    np.testing.assert_array_equal(last, np.maximum(d1 - lo, -1))
    assert (first == n_).any() and (last == -1).any() and ((first < n_) & (last >= 0)).any()


def test_prior_start_indices_stay_in_range_for_guides_without_a_prior():
    # NaN and far guides (their exponentials are never read) still give indices in [-1, n]:
    # the cast of an unclamped ceil(y) would be undefined, and a wild index would walk
    # outside the band
    y = np.array([np.nan, np.inf, -np.inf, 3e9, -3e9, 5.5], np.float32)
    lo = np.full(6, 2, np.int32)
    hi = np.full(6, 10, np.int32)
    *_, first, last = _sgbmp.prior_starts(y, np.ones(6, np.float32), lo, hi, 0.7)
    assert first.tolist() == [0, 8, 0, 8, 0, 4]
    assert last.tolist() == [7, 7, -1, 7, -1, 3]


def test_prior_favours_the_guide():
    # Flat aggregated cost: only the prior decides, and it must pick y, not a band edge.
    assert _select([1000] * 21, 40, y=50.0, sigma=2.0) == pytest.approx(50.0, abs=0.5)
    assert _select([1000] * 21, 40, y=43.0, sigma=2.0) == pytest.approx(43.0, abs=0.5)


def test_ties_go_to_the_lowest_disparity_as_in_opencv():
    # y = 50.5 weights d = 50 and 51 alike, so a flat cost ties them; the lower wins, and
    # the sub-pixel fit from it gives 50.5 exactly (from 51 it would give 50.5625).
    assert _select([1000] * 21, 40, y=50.5, sigma=2.0) == 50.5
    # no prior: the two 5s tie at d = 41 and 42; from 41 the fit gives 41.5 (from 42, 41.5625)
    assert _select([7, 5, 5, 9], 40, y=0.0, sigma=1.0, prior=False) == 41.5
    # lambda_d = 0 weights every disparity alike: a flat cost ties the whole band, on both
    # sides of y (each side's walk keeps its own least) and below or above the band
    for y in (50.0, 30.0, 70.0):
        assert _select([1000] * 21, 40, y=y, sigma=2.0, lambda_d=0.0) == 40.0, y


def test_prior_pull_weakens_as_sigma_grows():
    # A cost dip 6 px from y: a confident guide (small sigma) overrules it, an
    # uncertain one (large sigma) does not.
    band = [1000] * 21
    band[16] = 960  # d = 56
    assert _select(band, 40, y=50.0, sigma=0.5) == pytest.approx(50.0, abs=0.5)
    assert _select(band, 40, y=50.0, sigma=20.0) == pytest.approx(56.0, abs=0.5)


def test_prior_off_keeps_winner_take_all():
    band = [1000] * 21
    band[16] = 990
    assert _select(band, 40, y=50.0, sigma=0.5, prior=False) == pytest.approx(56.0, abs=0.5)


def test_kernels_run_on_all_cores():
    # prange regions must really fork: a serial build would report one thread. The count is
    # the matcher's own, whatever else in the process (torch) did to OpenMP's default.
    want = min(2, len(os.sched_getaffinity(0)))
    if os.environ.get("OMP_NUM_THREADS"):
        want = min(want, int(os.environ["OMP_NUM_THREADS"]))
    assert S.get_num_threads() >= want
    assert _sgbmp.parallel_threads() >= want
    try:
        S.set_num_threads(1)
        assert _sgbmp.parallel_threads() == 1
    finally:
        S.set_num_threads(S._default_threads())


def test_band_ranges_hand_values():
    # y +- 3 sigma, floor and ceil, [lo, hi) with hi one past; a band wider than max_band is
    # max_band wide around round(y); no guide: the full range; then [dmin, dmax] and the
    # right image's columns (x - w + 1 <= d <= x). min_disparity -2, 50 disparities: d < 48.
    h, w = 1, 200
    cases = {  # x: (y, sigma, lo, hi)
        150: (10.0, 1.0, 7, 14),
        151: (10.5, 0.5, 9, 13),
        152: (10.0, 40.0, -2, 22),      # wide: round(10) - 12 .. + 12
        153: (np.nan, 1.0, -2, 48),     # no guide here: the full range
        154: (20.0, np.inf, -2, 48),
        157: (np.inf, 1.0, -2, 48),      # no finite guide: the full range
        158: (-1e30, 1.0, -2, -2),      # far below dmin: clamped before the cast, empty
        159: (1e30, 1.0, 48, 48),       # far above: empty at the top
        160: (12.5, 40.0, 0, 24),       # wide, centred on rint(12.5) = 12 (ties to even)
        161: (10.5, 11 / 3, -1, 23),    # exactly max_band wide (24) is not cut down
        155: (45.0, 2.0, 39, 48),       # ceil(51) + 1 = 52, clipped to the range
        156: (-3.0, 0.1, -2, -1),       # floor(-3.3) = -4, clipped up to dmin; hi = ceil(-2.7) + 1
        5: (10.0, 1.0, 7, 7),           # beyond the column (d <= 5): empty
        6: (4.0, 1.0, 1, 7),            # hi = ceil(7) + 1 = 8, cut to x + 1 = 7
        199: (-1.0, 0.2, 0, 1),         # the last column: d >= 0
    }
    y = np.full((h, w), 20.0, np.float32)
    sigma = np.full((h, w), 1.0, np.float32)
    for x, (yy, ss, _, _) in cases.items():
        y[0, x], sigma[0, x] = yy, ss
    m = S.SGBMP(min_disparity=-2, num_disparities=50, max_band=24)
    lo, hi = m.ranges(h, w, y, sigma)
    got = {x: (int(lo[0, x]), int(hi[0, x])) for x in cases}
    assert got == {x: (c[2], c[3]) for x, c in cases.items()}


def test_band_ranges_properties():
    rng = np.random.default_rng(3)
    h, w = 7, 300
    y = rng.uniform(-5, 70, (h, w)).astype(np.float32)
    sigma = rng.uniform(0, 8, (h, w)).astype(np.float32)
    m = S.SGBMP(min_disparity=-2, num_disparities=50, max_band=24)
    lo, hi = m.ranges(h, w, y, sigma)
    xs = np.arange(w)[None, :].repeat(h, 0)
    nonempty = hi > lo
    assert (hi >= lo).all() and (hi - lo).max() <= 24
    assert (lo[nonempty] >= np.maximum(-2, xs - w + 1)[nonempty]).all()
    assert (hi[nonempty] <= np.minimum(48, xs + 1)[nonempty]).all()
    # the guide's own disparity is searched wherever the image and the range allow it
    d = np.round(y).astype(int)
    reach = (d >= -2) & (d < 48) & (d <= xs) & (d >= xs - w + 1)
    assert ((lo <= d) & (d < hi))[reach].all()
    # a wider sigma never searches less (below the max_band cap)
    lo2, hi2 = m.ranges(h, w, y, sigma * 1.5)
    half = 3 * 1.5 * sigma.astype(np.float64)
    uncapped = np.ceil(y + half) + 1 - np.floor(y - half) <= 24  # before the range clips it
    assert uncapped.mean() > 0.3
    assert ((lo2 <= lo) & (hi2 >= hi))[uncapped & nonempty].all()
    # no guide: the full range, clipped by the columns only
    full_lo, full_hi = m.ranges(h, w)
    np.testing.assert_array_equal(full_lo, np.maximum(-2, xs - w + 1))
    np.testing.assert_array_equal(full_hi, np.maximum(np.minimum(48, xs + 1), full_lo))


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_width_counts_count_the_widths_of_the_ranges(threads):
    # what the pipeline sizes its bands by, without the ranges: the same widths on every
    # thread count, NaN guides, bands cut by the image's columns and the cap included
    rng = np.random.default_rng(5)
    h, w = 37, 120
    y = rng.uniform(-30, 80, (h, w)).astype(np.float32)
    sigma = rng.uniform(0, 12, (h, w)).astype(np.float32)
    y[rng.random((h, w)) < 0.05] = np.nan
    m = S.SGBMP(min_disparity=-2, num_disparities=64, max_band=24)
    try:
        S.set_num_threads(threads)
        counts, total = m.width_counts(h, w, y, sigma)
        full_counts, full_total = m.width_counts(h, w)
    finally:
        S.set_num_threads(S._default_threads())
    lo, hi = m.ranges(h, w, y, sigma)
    widths = hi - lo
    assert widths.max() == 64 and (widths == 24).any()  # NaN: the full range, past the cap
    np.testing.assert_array_equal(counts, np.bincount(np.minimum(widths, 24).ravel(),
                                                      minlength=25))
    assert total == widths.sum()
    full_lo, full_hi = m.ranges(h, w)
    full = full_hi - full_lo
    np.testing.assert_array_equal(full_counts, np.bincount(np.minimum(full, 24).ravel(),
                                                           minlength=25))
    assert full_total == full.sum()
    with pytest.raises(ValueError, match="37x120"):
        m.width_counts(h, w, y[:, 1:].copy(), sigma[:, 1:].copy())


def test_dilate_ranges_is_the_window_hull():
    rng = np.random.default_rng(4)
    lo, hi = _ragged(rng, 9, 13, 0, 30, empty=0.3)
    lo_d, hi_d, _ = S._dilate_range(lo, hi, 2, 1)
    for y in range(9):
        for x in range(13):
            win = (slice(max(0, y - 2), y + 3), slice(max(0, x - 1), x + 2))
            keep = hi[win] > lo[win]
            if keep.any():
                assert (lo_d[y, x], hi_d[y, x]) == (lo[win][keep].min(), hi[win][keep].max())
            else:
                assert (lo_d[y, x], hi_d[y, x]) == (0, 0)


def _opencv_prefilter(img, cap):
    # the pre-filter as OpenCV's own Sobel computes it, channel by channel
    ftzero = max(cap, 15) | 1
    chans = [img] if img.ndim == 2 else [img[..., c] for c in range(img.shape[2])]
    feat = np.empty((img.shape[0], 2 * len(chans), img.shape[1]), np.uint8)
    for c, ch in enumerate(chans):
        d = cv2.Sobel(ch, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
        feat[:, c, :] = np.clip(d, -ftzero, ftzero) + ftzero
        feat[:, len(chans) + c, :] = ch
    feat[:, :, [0, -1]] = ftzero
    return feat


@pytest.mark.parametrize("shape", [(37, 53, 3), (37, 53), (2, 9, 3), (5, 2)])
@pytest.mark.parametrize("cap", [31, 4, 63])
def test_the_prefilter_kernel_is_opencvs_sobel(shape, cap):
    img = np.random.default_rng(sum(shape) + cap).integers(0, 256, shape, dtype=np.uint8)
    img[:, 1 % shape[1]] = 255  # a bright column: derivatives far past the cap beside it
    assert np.array_equal(S._features(img, cap), _opencv_prefilter(img, cap))
