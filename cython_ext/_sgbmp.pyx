# cython: boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Kernels of SGBMP: semi-global block matching over per-pixel search bands.

Every pixel p owns a band of candidate disparities [lo[p], hi[p]) (hi exclusive).
Costs are stored ragged: the band of pixel p (row-major index i) starts at
off[i] in the flat arrays C and S, so time and memory follow the band widths,
not num_disparities. The public, validated API is ``hrstereo.sgbmp``; nothing
here checks its arguments.

Conventions follow OpenCV's StereoSGBM (stereosgbm.cpp) so that P1, P2,
preFilterCap, block size and disp12MaxDiff mean the same thing:
- pixel cost: Birchfield-Tomasi on the clipped x-derivative (shift 0) plus on
  the intensity (shift 2), summed over channels;
- block cost: sum over a (2r+1)^2 window, borders replicated;
- path cost: L(p,d) = C(p,d) + min(L(q,d), L(q,d+-1)+P1, min_k L(q,k)+P2) - min_k L(q,k).
"""
import numpy as np
from cython.parallel cimport prange, parallel, threadid
from libc.stdlib cimport malloc, calloc, free
from libc.string cimport memcpy
from libc.math cimport exp, floor, ceil, rint
from libc.stdint cimport uint8_t, uint16_t, uint32_t, int16_t, int32_t, int64_t
from libc.stddef cimport ptrdiff_t
from posix.time cimport clock_gettime, timespec, CLOCK_MONOTONIC

ctypedef uint16_t cost_t

# The innermost loops are plain C (_sgbmp_loops.h): there the compiler can see
# that buffers never alias, which Cython's indexing hides, so gcc and clang
# auto-vectorise them on x86-64 and aarch64 alike.
cdef extern from "_sgbmp_loops.h" nogil:
    int HS_CHUNK
    int HS_BT_CHUNK
    int HS_PAD
    int HS_ROUND(int n)
    void hs_lock(char* l)
    void hs_unlock(char* l)
    void hs_bt_cost(uint16_t* o, const uint8_t* v, const uint8_t* v0, const uint8_t* v1,
                    ptrdiff_t vs, const uint8_t* u, const uint8_t* u0, const uint8_t* u1,
                    ptrdiff_t us, int K, int cn, int n)
    void hs_slide_u16(uint16_t* o, const uint16_t* prev, const uint16_t* inc,
                      const uint16_t* out, int n)
    void hs_slide_i32(int32_t* o, const int32_t* prev, const uint16_t* inc,
                      const uint16_t* out, int n)
    void hs_bt_bounds(const uint8_t* row, int n, uint8_t* lo, uint8_t* hi)
    void hs_reverse_padded(const uint8_t* row, int W, int P, int n, uint8_t* out)
    int hs_store_scaled(uint16_t* o, const int32_t* a, float scale, int n)
    int hs_path_step_u16(const uint16_t* Cp, int lo_p, int n_p, const uint16_t* Lq, int lo_q,
                         int n_q, int minq, int P1, int P2, uint16_t inf, uint16_t* tmp,
                         uint16_t* Lp)
    int hs_path_step_u32(const uint16_t* Cp, int lo_p, int n_p, const uint32_t* Lq, int lo_q,
                         int n_q, int minq, int P1, int P2, uint32_t inf, uint32_t* tmp,
                         uint32_t* Lp)
    void hs_store_sum2_u16(uint16_t* S, const uint16_t* a, const uint16_t* b, int n, int room)
    void hs_store_sum2_u32(uint16_t* S, const uint32_t* a, const uint32_t* b, int n, int room)
    void hs_add_sat3_u16(uint16_t* S, const uint16_t* a, const uint16_t* b, const uint16_t* c,
                         int n)
    void hs_add_sat3_u32(uint16_t* S, const uint32_t* a, const uint32_t* b, const uint32_t* c,
                         int n)
    int32_t hs_bits(float f)
    void hs_channel(const uint8_t* row, int cn, int c, int W, uint8_t* o)
    void hs_sobel_x(const uint8_t* a, const uint8_t* b, const uint8_t* c, int W, int ftzero,
                    uint8_t* o)
    void hs_band_row(const float* y, const float* sigma, int guided, double lambda_b, int max_band,
                     int dmin, int dmax, double big, int W, int32_t* lo, int32_t* hi)
    void hs_prior_starts(const float* y, const float* sigma, const int32_t* lo, const int32_t* hi,
                         double lambda_d, int W, double* up, double* down, double* ratio,
                         int32_t* first, int32_t* last)
    int hs_prior_walk(const uint16_t* Sp, int n, int i, int x1, double e, double e2,
                      double ratio, double lambda_s, float* Sw)
    void hs_subpixel_row(const int32_t* won, const float* sm, const float* sc, const float* sp,
                         int32_t none, int invalid, int W, int16_t* disp)
    int hs_argmin_u16(const uint16_t* a, int n)
    int hs_min_apart_u16(const uint16_t* a, int n, int best)
    void hs_hull_row(const int32_t* lo, const int32_t* hi, int32_t* a, int32_t* b, int n)
    void hs_window_hull(int32_t* colA, int32_t* colB, int32_t* a, int32_t* b,
                        int n, int r)
    void hs_rate_i32(int32_t* o, const int32_t* a, const int32_t* b, int c, int n)
    void hs_rate_i16(int16_t* o, const int16_t* a, const int16_t* b, int c, int n)


# Every parallel region names its thread count: OpenMP's process-wide default
# can be lowered behind our back (torch.set_num_threads does so, on the same
# libgomp), and the matcher should keep using the cores it was given.
cdef int _num_threads = 1


def set_num_threads(int n):
    """Threads of every parallel region in these kernels (at least 1)."""
    global _num_threads
    _num_threads = n if n > 0 else 1


def get_num_threads():
    return _num_threads


#: Entries of slack the caller must leave past the end of C.
CHUNK = HS_CHUNK


cdef enum:
    # Stands for "outside the range" in the 32-bit path costs and the range dilation: far
    # above any real cost, yet INF + P1 cannot overflow.
    INF = 1 << 28
    # Disparities are fixed point with 4 fractional bits, as OpenCV's.
    DISP_SHIFT = 4
    DISP_SCALE = 16


cdef inline double _now() noexcept nogil:
    cdef timespec t
    clock_gettime(CLOCK_MONOTONIC, &t)
    return t.tv_sec + 1e-9 * t.tv_nsec


cdef inline int _imin(int a, int b) noexcept nogil:
    return a if a < b else b


cdef inline int _imax(int a, int b) noexcept nogil:
    return a if a > b else b


cdef inline double _fclamp(double v, double a, double b) noexcept nogil:
    return a if v < a else (b if v > b else v)


cdef inline int _clamp(int v, int a, int b) noexcept nogil:
    return a if v < a else (b if v > b else v)


cdef inline void _right_winner(float* d2cost, int32_t* d2, int W, int x, int d,
                               float cost) noexcept nogil:
    # the right view's winner at x - d, taken along the left pixels' diagonals (OpenCV's
    # disp2 from the left costs): the cheapest left pixel that lands on it
    cdef int xr = x - d
    if 0 <= xr < W and d2cost[xr] > cost:
        d2cost[xr] = cost
        d2[xr] = d


cdef void _pixel_cost_row(const uint8_t* fl, const uint8_t* fr, int K, int cn, int W,
                          const int32_t* lo, const int32_t* hi, const int32_t* roff,
                          int P, int Wp, uint8_t* rv, uint8_t* rv0, uint8_t* rv1,
                          uint8_t* u0b, uint8_t* u1b, cost_t* out) noexcept nogil:
    """BT pixel costs of one row for every x over its band [lo[x], hi[x])."""
    cdef int k, x, n, base
    # The right row is stored reversed and padded by replication, so that for a
    # fixed left x the candidates d -> x - d are contiguous and never out of bounds.
    for k in range(K):
        hs_reverse_padded(fr + k * W, W, P, Wp, rv + k * Wp)
        hs_bt_bounds(rv + k * Wp, Wp, rv0 + k * Wp, rv1 + k * Wp)
        hs_bt_bounds(fl + k * W, W, u0b + k * W, u1b + k * W)
    for x in range(W):
        n = hi[x] - lo[x]
        if n <= 0:
            continue
        base = P + W - 1 - x + lo[x]
        # constant channel counts let the compiler unroll the channel loop
        if K == 2 and cn == 1:
            hs_bt_cost(out + roff[x], rv + base, rv0 + base, rv1 + base, Wp,
                       fl + x, u0b + x, u1b + x, W, 2, 1, n)
        elif K == 6 and cn == 3:
            hs_bt_cost(out + roff[x], rv + base, rv0 + base, rv1 + base, Wp,
                       fl + x, u0b + x, u1b + x, W, 6, 3, n)
        else:
            hs_bt_cost(out + roff[x], rv + base, rv0 + base, rv1 + base, Wp,
                       fl + x, u0b + x, u1b + x, W, K, cn, n)


cdef inline void _row_offsets(const int32_t* lo, const int32_t* hi, int W, int32_t* roff) noexcept nogil:
    cdef int x, n
    roff[0] = 0
    for x in range(W):
        n = hi[x] - lo[x]
        roff[x + 1] = roff[x] + (n if n > 0 else 0)


cdef inline int _overlap(int lo_p, int hi_p, int lo_q, int hi_q, int* a) noexcept nogil:
    """The overlap [a, returned) of band [lo_p, hi_p) with a neighbour's [lo_q, hi_q)
    (empty: a = returned = hi_p). A window's sums slide over it: the neighbour's sum
    plus the entry that enters the window minus the one that leaves."""
    a[0] = _imax(lo_p, lo_q)
    cdef int b = _imin(hi_p, hi_q)
    if b <= a[0]:
        a[0] = hi_p
        return hi_p
    return b


cdef inline void _full_sums(cost_t** src, const int32_t* src_lo, int nsrc, int lo_p, int hi_p,
                            int a, int b, uint16_t* out16, int32_t* out32) noexcept nogil:
    """Window sums in full, out of the ``nsrc`` bands ``src[k]`` (from disparity
    ``src_lo[k]``), for the disparities of [lo_p, hi_p) outside the slid [a, b), into
    out16 or out32 (indexed from lo_p). Few entries a pixel: the band's edges."""
    cdef int d = lo_p, k
    cdef int32_t acc
    while d < hi_p:
        if d == a:
            d = b
            if d >= hi_p:
                break
        acc = 0
        for k in range(nsrc):
            acc = acc + src[k][d - src_lo[k]]
        if out16 != NULL:
            out16[d - lo_p] = <uint16_t>acc
        else:
            out32[d - lo_p] = acc
        d = d + 1


cdef inline cost_t* _room(cost_t* buf, int64_t* cap, int64_t need) noexcept nogil:
    """``buf`` with room for ``need`` entries (its contents dropped where it grows)."""
    if need > cap[0]:
        free(buf)
        cap[0] = need + need // 4
        buf = <cost_t*>malloc(cap[0] * sizeof(cost_t))
    return buf


def block_cost(const uint8_t[:, :, ::1] featL, const uint8_t[:, :, ::1] featR, int cn,
               const int32_t[:, ::1] lo, const int32_t[:, ::1] hi,
               const int64_t[::1] off, cost_t[::1] C,
               int radius, double cost_scale, int dmin_all, int dmax_all, int max_row,
               int strip=64):
    """Windowed matching cost C over each pixel's band.

    The window sum is separable: pixel costs over the band dilated by the window
    in both directions (E), horizontal sums over the band dilated vertically (V),
    then vertical sums over the pixel's own band. Dilation guarantees every
    neighbour has the disparities the centre pixel needs. Both sums slide: a
    window's sum is its neighbour's plus the entering entry minus the leaving one,
    where the two bands overlap. Strips of rows run in parallel; each keeps the
    horizontal sums of the 2 radius + 2 rows its vertical sums need in a ring, with their
    V bands. The dilated bands are made a row at a time as the ring takes the row (as
    dilate_ranges would make them), so that they never fill whole images: at 4K that is
    four 50 MB arrays of fresh memory fewer. ``max_row``: the largest row total of the
    bands' widths (band_offsets).

    Returns the largest entry written, which tells ``aggregate`` whether its path costs fit
    in 16 bits.
    """
    cdef int H = featL.shape[0], K = featL.shape[1], W = featL.shape[2]
    cdef int P = _imax(0, -dmin_all) + 2
    cdef int Wp = P + W + _imax(dmax_all, 0) + 2
    cdef int nstrips = (H + strip - 1) // strip
    cdef int nring = 2 * radius + 2
    cdef int win = 2 * radius + 1
    cdef int64_t astride = max_row + HS_CHUNK
    cdef int s, y0, y1, y, x, dx, dy, xs, n, slot, nxt, cur, xa, xl, k, ka, kl, a, b, j
    cdef uint16_t *o16
    cdef int32_t *o32
    cdef uint8_t *rv
    cdef uint8_t *rv0
    cdef uint8_t *rv1
    cdef uint8_t *u0b
    cdef uint8_t *u1b
    cdef cost_t *cE
    cdef cost_t **hx
    cdef cost_t *hrow
    cdef int64_t *caps
    cdef int32_t *offE
    cdef int32_t *offV
    cdef int32_t *offVr
    cdef int32_t *loV
    cdef int32_t *loVr
    cdef int32_t *hiVr
    cdef int32_t *hiV
    cdef int32_t *loE
    cdef int32_t *hiE
    cdef int32_t *colA
    cdef int32_t *colB
    cdef int32_t *acc
    cdef int32_t *srclo
    cdef int32_t *ring
    cdef cost_t **srcp
    cdef int64_t rb, rbp
    cdef float scale = <float>cost_scale
    cdef int tid, smax, cmax = 0
    # read once: the region's threads, their slots and the join below must agree, even if
    # another thread calls set_num_threads meanwhile
    cdef int nt = _imax(_num_threads, 1)
    # each thread's largest entry, a cache line apart
    cdef int* tmax = <int*>calloc(16 * nt, sizeof(int))
    if tmax == NULL:
        raise MemoryError("SGBMP: out of memory in block_cost")

    with nogil, parallel(num_threads=nt):
        # every scratch buffer gets HS_CHUNK entries of slack for chunked loops
        rv = <uint8_t*>malloc(3 * K * Wp + HS_BT_CHUNK)
        rv0 = rv + K * Wp
        rv1 = rv0 + K * Wp
        u0b = <uint8_t*>malloc(2 * K * W)
        u1b = u0b + K * W
        # the ring's rows: horizontal sums (each slot's buffer grows with its rows), their
        # V bands and offsets; this row's E band, offsets and pixel costs (which grow too)
        hx = <cost_t**>calloc(nring + 1, sizeof(cost_t*))  # and the pixel costs, at nring
        caps = <int64_t*>calloc(nring + 1, sizeof(int64_t))
        loV = <int32_t*>malloc(2 * nring * W * sizeof(int32_t))
        hiV = loV + nring * W
        offV = <int32_t*>malloc(nring * (W + 1) * sizeof(int32_t))
        loE = <int32_t*>malloc(4 * W * sizeof(int32_t))
        hiE = loE + W
        colA = hiE + W
        colB = colA + W
        offE = <int32_t*>malloc((W + 1) * sizeof(int32_t))
        acc = <int32_t*>malloc(2 * astride * sizeof(int32_t))  # this row's and the last
        srclo = <int32_t*>malloc(win * sizeof(int32_t))
        ring = <int32_t*>malloc(2 * win * sizeof(int32_t))  # a row's window: rows, ring slots
        srcp = <cost_t**>malloc(win * sizeof(cost_t*))
        tid = threadid()
        for s in prange(nstrips, schedule='dynamic'):
            y0 = s * strip
            y1 = _imin(H, y0 + strip)
            smax = 0  # the strip's largest entry, in a register
            nxt = _imax(0, y0 - radius)  # the next row whose horizontal sums are due
            cur = 0
            for y in range(y0, y1):
                while nxt <= _imin(H - 1, y + radius):
                    slot = nxt % nring
                    loVr = loV + slot * W
                    hiVr = hiV + slot * W
                    offVr = offV + slot * (W + 1)
                    _hull_row(&lo[0, 0], &hi[0, 0], H, W, nxt, radius, 0, colA, colB, loVr, hiVr)
                    _hull_row(loVr, hiVr, 1, W, 0, 0, radius, colA, colB, loE, hiE)
                    _row_offsets(loE, hiE, W, offE)
                    hx[nring] = _room(hx[nring], &caps[nring], offE[W] + HS_BT_CHUNK)
                    cE = hx[nring]
                    _pixel_cost_row(&featL[nxt, 0, 0], &featR[nxt, 0, 0], K, cn, W,
                                    loE, hiE, offE, P, Wp, rv, rv0, rv1, u0b, u1b, cE)
                    _row_offsets(loVr, hiVr, W, offVr)
                    hx[slot] = _room(hx[slot], &caps[slot], offVr[W] + HS_CHUNK)
                    hrow = hx[slot]
                    for x in range(W):
                        n = hiVr[x] - loVr[x]
                        if n <= 0:
                            continue
                        o16 = hrow + offVr[x]
                        a = hiVr[x]
                        b = a
                        if x > 0:
                            b = _overlap(loVr[x], hiVr[x], loVr[x - 1], hiVr[x - 1], &a)
                        if b > a:  # chunked: may write past b, which _full_sums then mends
                            xa = _clamp(x + radius, 0, W - 1)
                            xl = _clamp(x - 1 - radius, 0, W - 1)
                            hs_slide_u16(o16 + (a - loVr[x]),
                                         hrow + offVr[x - 1] + (a - loVr[x - 1]),
                                         cE + offE[xa] + (a - loE[xa]),
                                         cE + offE[xl] + (a - loE[xl]), b - a)
                        if a > loVr[x] or b < hiVr[x]:
                            for dx in range(-radius, radius + 1):
                                xs = _clamp(x + dx, 0, W - 1)
                                srcp[dx + radius] = cE + offE[xs]
                                srclo[dx + radius] = loE[xs]
                            _full_sums(srcp, srclo, win, loVr[x], hiVr[x], a, b, o16, NULL)
                    nxt = nxt + 1
                rb = off[y * W]
                rbp = off[(y - 1) * W] if y > y0 else 0
                for dy in range(win):  # the window's ring slots, once a row
                    ring[dy] = _clamp(y + dy - radius, 0, H - 1) % nring
                ka = _imin(H - 1, y + radius) % nring  # the row that enters the window
                kl = _imax(0, y - 1 - radius) % nring  # and the one that leaves it
                for x in range(W):
                    n = hi[y, x] - lo[y, x]
                    if n <= 0:
                        continue
                    o32 = acc + cur * astride + (off[y * W + x] - rb)
                    a = hi[y, x]
                    b = a
                    if y > y0:
                        b = _overlap(lo[y, x], hi[y, x], lo[y - 1, x], hi[y - 1, x], &a)
                    if b > a:  # chunked: may write past b, which _full_sums then mends
                        hs_slide_i32(o32 + (a - lo[y, x]),
                                     acc + (1 - cur) * astride + (off[(y - 1) * W + x] - rbp)
                                     + (a - lo[y - 1, x]),
                                     hx[ka] + offV[ka * (W + 1) + x] + (a - loV[ka * W + x]),
                                     hx[kl] + offV[kl * (W + 1) + x] + (a - loV[kl * W + x]),
                                     b - a)
                    if a > lo[y, x] or b < hi[y, x]:
                        for dy in range(win):
                            k = ring[dy]
                            srcp[dy] = hx[k] + offV[k * (W + 1) + x]
                            srclo[dy] = loV[k * W + x]
                        _full_sums(srcp, srclo, win, lo[y, x], hi[y, x], a, b, NULL, o32)
                # the row's sums lie as its bands do in C, so one loop stores them all: one a
                # pixel ran a band's few entries with a vector loop's set-up and tail each time
                smax = _imax(smax, hs_store_scaled(&C[rb], acc + cur * astride, scale,
                                                   <int>(off[(y + 1) * W] - rb)))
                cur = 1 - cur
            tmax[16 * tid] = _imax(tmax[16 * tid], smax)
        free(rv)
        free(u0b)
        for j in range(nring + 1):
            free(hx[j])
        free(hx)
        free(caps)
        free(loV)
        free(offV)
        free(loE)
        free(offE)
        free(acc)
        free(srclo)
        free(ring)
        free(srcp)
    for tid in range(nt):
        cmax = _imax(cmax, tmax[16 * tid])
    free(tmax)
    return cmax


def aggregate(const cost_t[::1] C, cost_t[::1] S,
              const int32_t[:, ::1] lo, const int32_t[:, ::1] hi, const int64_t[::1] off,
              int P1, int P2, int paths, int max_row, int max_w, int max_cost,
              double[::1] phase_s):
    """The sum of the SGM path costs over 4 (horizontal, vertical) or 8 directions, into S
    (overwritten: the horizontal pass stores, the sweeps add).

    ``phase_s`` (3 entries) receives the seconds of the horizontal pass and of the
    sweeps from above and from below (on up to 2 threads each its own thread's time, and
    they overlap; beyond, where the sweeps share their rows, both are the two sweeps' time).

    C must have HS_CHUNK entries of slack past its end (the chunked loops read
    past a band). The horizontal paths run in parallel over rows. The other
    directions form two sweeps, from above and from below, each over the rows in turn,
    reading C once for all its directions. On up to 2 threads each sweep is one task,
    and the two share only S, whose rows are guarded by spin locks, so no thread waits
    at a per-row barrier for a core that another process has taken. With more threads
    the rows of both sweeps are cut into column blocks that the threads share, row by
    row (the sums into S are saturating, so their order does not change S).

    The path costs are 16-bit where they provably fit: ``max_cost`` (at least the largest
    entry of C, as block_cost returns) + 2 P2 + P1 at most 65535. A path cost is at most
    C + P2, and the stand-in for "outside the band" must be at least that + P2 and leave
    room for + P1. Otherwise they are 32-bit. S is the same either way. Returns the bits
    used.
    """
    if phase_s.shape[0] < 3:
        raise ValueError(f"phase_s needs 3 entries, got {phase_s.shape[0]}")
    if max_cost + 2 * P2 + P1 <= 65535 and max_w + 2 * HS_PAD + HS_CHUNK < 65535:
        _aggregate(<uint16_t>(65535 - P1), C, S, lo, hi, off, P1, P2, paths, max_row, max_w,
                   phase_s)
        return 16
    _aggregate(<uint32_t>INF, C, S, lo, hi, off, P1, P2, paths, max_row, max_w, phase_s)
    return 32


ctypedef fused path_t:
    uint16_t
    uint32_t


cdef inline int _path_step(const cost_t* Cp, int lo_p, int n_p, const path_t* Lq, int lo_q,
                           int n_q, int minq, int P1, int P2, path_t inf, path_t* tmp,
                           path_t* Lp) noexcept nogil:
    if path_t is uint16_t:
        return hs_path_step_u16(Cp, lo_p, n_p, Lq, lo_q, n_q, minq, P1, P2, inf, tmp, Lp)
    else:
        return hs_path_step_u32(Cp, lo_p, n_p, Lq, lo_q, n_q, minq, P1, P2, inf, tmp, Lp)


cdef inline void _store_sum2(cost_t* S, const path_t* a, const path_t* b, int n,
                             int room) noexcept nogil:
    if path_t is uint16_t:
        hs_store_sum2_u16(S, a, b, n, room)
    else:
        hs_store_sum2_u32(S, a, b, n, room)


cdef inline void _add_sat3(cost_t* S, const path_t* a, const path_t* b, const path_t* c,
                           int n) noexcept nogil:
    if path_t is uint16_t:
        hs_add_sat3_u16(S, a, b, c, n)
    else:
        hs_add_sat3_u32(S, a, b, c, n)


cdef int _aggregate(path_t inf, const cost_t[::1] C, cost_t[::1] S,
                    const int32_t[:, ::1] lo, const int32_t[:, ::1] hi, const int64_t[::1] off,
                    int P1, int P2, int paths, int max_row, int max_w,
                    double[::1] phase_s) except -1:
    """aggregate, its path costs of type path_t; ``inf`` stands for "outside the band"."""
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int ndir = 3 if paths == 8 else 1
    cdef int y, x, t, n, nq, task, mq, loq, nblocks
    cdef int64_t rb
    cdef double t_task
    cdef path_t *tmp
    cdef path_t *edge
    cdef path_t *Lrow
    cdef path_t *Lrow0
    cdef path_t *Lrev
    cdef int64_t o, pq, rowlen
    cdef path_t *Lbuf
    cdef path_t *Lbuf0
    cdef int64_t rowstride = max_row + HS_CHUNK + HS_PAD
    cdef int32_t *mbuf
    cdef char *locks
    cdef double t0 = _now()

    # --- horizontal: left->right into a row buffer, right->left into another, then their sums
    # stored into S. The right->left buffer holds the row's bands in reverse pixel order (d
    # still ascending in each): a step's chunked writes past its band then land on the pixel
    # done next, as they do left to right, so no step needs a buffer of its own and a copy.
    with nogil, parallel(num_threads=_num_threads):
        tmp = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))
        # neighbour bands need HS_PAD readable entries around them (hs_path_step)
        Lrow0 = <path_t*>calloc(2 * (max_row + HS_CHUNK + 2 * HS_PAD), sizeof(path_t))
        Lrow = Lrow0 + HS_PAD
        Lrev = Lrow + max_row + HS_CHUNK + 2 * HS_PAD
        for y in prange(H, schedule='dynamic'):
            rb = off[y * W]
            rowlen = off[(y + 1) * W] - rb
            nq = 0
            mq = 0
            loq = 0
            for x in range(W):
                n = hi[y, x] - lo[y, x]
                if n <= 0:
                    nq = 0
                    continue
                # chunked writes past this band land on the next pixels, not yet done
                mq = _path_step(&C[off[y * W + x]], lo[y, x], n,
                                Lrow + (off[y * W + x - 1] - rb) if nq > 0 else Lrow,
                                loq, nq, mq, P1, P2, inf, tmp, Lrow + (off[y * W + x] - rb))
                nq = n
                loq = lo[y, x]
            nq = 0
            pq = 0
            for t in range(W):
                x = W - 1 - t
                n = hi[y, x] - lo[y, x]
                if n <= 0:
                    nq = 0
                    continue
                o = rowlen - (off[y * W + x + 1] - rb)  # where x's band starts in Lrev
                mq = _path_step(&C[off[y * W + x]], lo[y, x], n, Lrev + pq if nq > 0 else Lrev,
                                loq, nq, mq, P1, P2, inf, tmp, Lrev + o)
                nq = n
                loq = lo[y, x]
                pq = o
            for x in range(W):  # left to right, so each band's chunked stores are mended
                n = hi[y, x] - lo[y, x]
                if n <= 0:
                    continue
                o = off[y * W + x] - rb
                _store_sum2(&S[off[y * W + x]], Lrow + o, Lrev + (rowlen - o - n), n,
                            <int>(rowlen - o))
        free(tmp)
        free(Lrow0)
    phase_s[0] = _now() - t0

    # --- vertical and diagonal: one sweep down, one up, each over every row in turn
    locks = <char*>calloc(H, 1)
    # each sweep's path costs of a row, for its three directions, and of the row before
    Lbuf0 = <path_t*>calloc(2 * 6 * rowstride + 2 * HS_PAD, sizeof(path_t))
    # and their minima per column
    mbuf = <int32_t*>malloc(2 * 6 * W * sizeof(int32_t))
    if locks == NULL or Lbuf0 == NULL or mbuf == NULL:
        free(locks)
        free(Lbuf0)
        free(mbuf)
        raise MemoryError("SGBMP: cannot allocate the vertical sweeps' buffers")
    Lbuf = Lbuf0 + HS_PAD
    nblocks = _num_threads
    if _num_threads <= 2:
        # Each sweep is one task on one thread, the two sharing only S, whose rows are
        # guarded by spin locks: no thread waits at a per-row barrier for a core that
        # another process has taken.
        with nogil, parallel(num_threads=_num_threads):
            tmp = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))
            for task in prange(2, schedule='dynamic', chunksize=1):
                t_task = _now()
                for t in range(H):
                    _sweep_row(&C[0], &S[0], &lo[0, 0], &hi[0, 0], &off[0], H, W,
                               t if task == 0 else H - 1 - t, task, 0, W, ndir, t & 1,
                               Lbuf + task * 6 * rowstride, rowstride, mbuf + task * 6 * W,
                               P1, P2, inf, tmp, <path_t*>NULL, locks, True)
                phase_s[1 + task] = _now() - t_task
            free(tmp)
    else:
        # More threads than sweeps: each row of both sweeps is cut into column blocks that
        # the threads share, and all wait for the row to be done before the next. Blocks of
        # one row add to disjoint parts of S; the two sweeps meet on one row only, the middle
        # one of an odd H, which alone needs the lock.
        t_task = _now()
        with nogil, parallel(num_threads=_num_threads):
            tmp = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))
            edge = <path_t*>malloc((max_w + 2 * HS_CHUNK) * sizeof(path_t))
            for t in range(H):
                for task in prange(2 * nblocks, schedule='dynamic', chunksize=1):
                    _sweep_row(&C[0], &S[0], &lo[0, 0], &hi[0, 0], &off[0], H, W,
                               t if task % 2 == 0 else H - 1 - t, task % 2,
                               (task // 2) * W // nblocks, (task // 2 + 1) * W // nblocks,
                               ndir, t & 1, Lbuf + (task % 2) * 6 * rowstride, rowstride,
                               mbuf + (task % 2) * 6 * W, P1, P2, inf, tmp, edge, locks,
                               2 * t + 1 == H)
            free(tmp)
            free(edge)
        phase_s[1] = phase_s[2] = _now() - t_task
    free(locks)
    free(Lbuf0)
    free(mbuf)
    return 0


cdef inline int _step(const cost_t* Cp, int lo_p, int n, int xq, bint has_q, int W,
                      const int32_t* loq_r, const int32_t* hiq_r, const int64_t* offq, int64_t rbq,
                      const path_t* Lq, const int32_t* mq, int P1, int P2, path_t inf,
                      path_t* tmp, path_t* out, path_t* row, bint cut) noexcept nogil:
    """One direction's path step at a pixel from xq in the row before (whose path costs are in
    ``Lq`` and minima in ``mq``; none where xq is off the row or there is no row before), into
    ``out``, whose band is copied into ``row`` where ``cut``. Returns the step's minimum."""
    cdef int nq = hiq_r[xq] - loq_r[xq] if has_q and 0 <= xq < W else 0
    # one call, its arguments chosen: the step is inlined, and twice would bloat the loop
    cdef int m = _path_step(Cp, lo_p, n, Lq + (offq[xq] - rbq) if nq > 0 else NULL,
                            loq_r[xq] if nq > 0 else 0, nq if nq > 0 else 0,
                            mq[xq] if nq > 0 else 0, P1, P2, inf, tmp, out)
    if cut:
        memcpy(row, out, n * sizeof(path_t))
    return m


cdef void _sweep_row(const cost_t* C, cost_t* S, const int32_t* lo, const int32_t* hi,
                     const int64_t* off, int H, int W, int y, int up, int x0, int x1, int ndir,
                     int parity, path_t* Lbuf, int64_t rowstride, int32_t* mbuf, int P1, int P2,
                     path_t inf, path_t* tmp, path_t* edge, char* locks,
                     bint lock) noexcept nogil:
    """Row y, columns [x0, x1), of the sweep down (``up`` 0) or up (1) from the row before
    it: each direction's path costs into its row of ``Lbuf`` (rows 3 * parity + k; the row
    before is in the others), their minima into ``mbuf``, and their sum into S, under the
    row's lock where ``lock``. Where the row is cut into blocks, a pixel whose chunked
    writes would reach into the next block's part of the row writes into ``edge`` instead,
    and only its band is copied into the row."""
    cdef int x, n, yq = y + 1 if up else y - 1
    cdef int sgn = -1 if up else 1  # the neighbour of x along direction k is x + sgn * (k - 1)
    cdef bint has_q = 0 <= yq < H
    cdef int64_t rb = off[y * W], rbq = off[yq * W] if has_q else 0, rowlen
    cdef const int32_t *lop = lo + y * W
    cdef const int32_t *hip = hi + y * W
    cdef const int64_t *offp = off + y * W
    cdef const int32_t *loq_r = lo + yq * W if has_q else lo
    cdef const int32_t *hiq_r = hi + yq * W if has_q else hi
    cdef const int64_t *offq = off + yq * W if has_q else off
    cdef const cost_t *Cp
    # Each direction's row as a plain pointer and the three directions written out, so that
    # no step indexes an array of pointers by a loop variable. Minima: mc[k * W + x].
    cdef path_t *Lc = Lbuf + 3 * parity * rowstride  # this row's, then the row before's
    cdef path_t *Lp = Lbuf + 3 * (1 - parity) * rowstride
    cdef int32_t *mc = mbuf + 3 * parity * W
    cdef int32_t *mp = mbuf + 3 * (1 - parity) * W
    cdef path_t *Lc1 = Lc + rowstride
    cdef path_t *Lc2 = Lc + 2 * rowstride
    cdef path_t *Lp1 = Lp + rowstride
    cdef path_t *Lp2 = Lp + 2 * rowstride
    cdef int64_t o
    cdef bint cut
    for x in range(x0, x1):
        n = hip[x] - lop[x]
        if n <= 0:
            continue
        Cp = C + offp[x]
        cut = x1 < W and offp[x] + HS_ROUND(n) > offp[x1]
        o = offp[x] - rb
        if ndir == 1:  # straight up or down only
            mc[W + x] = _step(Cp, lop[x], n, x, has_q, W, loq_r, hiq_r, offq, rbq, Lp1, mp + W,
                              P1, P2, inf, tmp, edge if cut else Lc1 + o, Lc1 + o, cut)
            continue
        mc[x] = _step(Cp, lop[x], n, x - sgn, has_q, W, loq_r, hiq_r, offq, rbq, Lp, mp,
                      P1, P2, inf, tmp, edge if cut else Lc + o, Lc + o, cut)
        mc[W + x] = _step(Cp, lop[x], n, x, has_q, W, loq_r, hiq_r, offq, rbq, Lp1, mp + W,
                          P1, P2, inf, tmp, edge if cut else Lc1 + o, Lc1 + o, cut)
        mc[2 * W + x] = _step(Cp, lop[x], n, x + sgn, has_q, W, loq_r, hiq_r, offq, rbq, Lp2,
                              mp + 2 * W, P1, P2, inf, tmp, edge if cut else Lc2 + o, Lc2 + o,
                              cut)
    rowlen = offp[x1] - offp[x0]
    if lock:
        hs_lock(&locks[y])
    if ndir == 3:
        _add_sat3(S + offp[x0], Lc + (offp[x0] - rb), Lc1 + (offp[x0] - rb),
                  Lc2 + (offp[x0] - rb), <int>rowlen)
    else:
        _add_sat3(S + offp[x0], Lc1 + (offp[x0] - rb), <path_t*>NULL, <path_t*>NULL,
                  <int>rowlen)
    if lock:
        hs_unlock(&locks[y])


def select(const cost_t[::1] S, const int32_t[:, ::1] lo, const int32_t[:, ::1] hi,
           const int64_t[::1] off, const float[:, ::1] prior_y, const float[:, ::1] prior_sigma,
           bint use_prior, double lambda_s, double lambda_d, int uniqueness_ratio,
           int disp12_max_diff, int min_disparity, int16_t[:, ::1] disp, int max_w):
    """Winner-take-all over each band, with OpenCV's uniqueness test (without the prior),
    parabolic sub-pixel refinement (1/16 px) and left-right check from the winners.

    With ``use_prior`` the aggregated cost is weighted by
    w(d) = 1 - lambda_s * exp(-lambda_d * |d - y| / sigma), which is smallest at
    d = y (see hrstereo.sgbmp for why this departs from the paper's printed Eq.).
    Needs 0 <= lambda_s < 1 (hrstereo.sgbmp.SGBMP checks it): the weighted costs are then
    non-negative, and their least is found by comparing their bit patterns. The prior takes
    the uniqueness test's place (the paper's SGBMP has none), so ``uniqueness_ratio`` must
    be 0 with it.
    """
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int y, x, n, i, best, lo_p, d, d0, d1, x0, x1, invalid
    cdef int DISP_SHIFT_ = DISP_SHIFT
    cdef double yp, sp, minS
    cdef double *up
    cdef double *down
    cdef double *ratio
    cdef float minF
    cdef float *Sw
    cdef float *d2cost
    cdef float *sub
    cdef int32_t *d2
    cdef int32_t *won
    cdef int32_t *first
    cdef int32_t NONE = -(1 << 30)
    cdef const cost_t *Sp
    if use_prior and uniqueness_ratio > 0:
        raise ValueError("select: the prior replaces the uniqueness test; "
                         "uniqueness_ratio must be 0 with use_prior")
    invalid = (min_disparity - 1) * DISP_SCALE
    with nogil, parallel(num_threads=_num_threads):
        Sw = <float*>malloc((max_w + 1) * sizeof(float))
        d2cost = <float*>malloc(W * sizeof(float))
        d2 = <int32_t*>malloc(W * sizeof(int32_t))
        won = <int32_t*>malloc(W * sizeof(int32_t))  # each pixel's winner, for the sub-pixel
        sub = <float*>malloc(3 * W * sizeof(float))  # its neighbours' costs: below, at, above
        up = <double*>malloc(3 * W * sizeof(double))  # where the prior's walks start
        down = up + W
        ratio = down + W
        first = <int32_t*>malloc(2 * W * sizeof(int32_t))  # and their first indices
        for y in prange(H, schedule='dynamic'):
            for x in range(W):
                won[x] = NONE
                sub[x] = 0
                sub[W + x] = 0
                sub[2 * W + x] = 0
                d2[x] = min_disparity - 1
                d2cost[x] = 3.0e38
            if use_prior:
                hs_prior_starts(&prior_y[y, 0], &prior_sigma[y, 0], &lo[y, 0], &hi[y, 0],
                                lambda_d, W, up, down, ratio, first, first + W)
            for x in range(W - 1, -1, -1):
                n = hi[y, x] - lo[y, x]
                if n <= 0:
                    continue
                lo_p = lo[y, x]
                Sp = &S[off[y * W + x]]
                yp = prior_y[y, x]
                sp = prior_sigma[y, x]
                if use_prior and yp == yp and sp == sp and sp > 0:
                    # exp(-lambda_d |d - y| / sigma) is geometric in d on each side of y
                    best = hs_prior_walk(Sp, n, first[x], first[W + x], up[x], down[x], ratio[x],
                                         lambda_s, Sw)
                else:
                    best = hs_argmin_u16(Sp, n)
                    for i in range(_imax(best - 1, 0), _imin(best + 2, n)):
                        Sw[i] = Sp[i]  # the costs read below: S's own
                minF = Sw[best]
                minS = minF
                if uniqueness_ratio > 0:  # no prior: the costs are S's own
                    # some cost more than a disparity from the winner is within the ratio
                    # exactly when the least of them is: that least, vectorised, not a
                    # search that runs the whole band for the unique (most) pixels
                    i = hs_min_apart_u16(Sp, n, best)
                    if i < 65536 and i * (100 - uniqueness_ratio) < minS * 100:
                        continue
                _right_winner(d2cost, d2, W, x, best + lo_p, minF)
                won[x] = best + lo_p
                if 0 < best < n - 1:
                    sub[x] = Sw[best - 1]
                    sub[W + x] = Sw[best]
                    sub[2 * W + x] = Sw[best + 1]
            hs_subpixel_row(won, sub, sub + W, sub + 2 * W, NONE, invalid, W, &disp[y, 0])
            for x in range(W):
                d = disp[y, x]
                if d == invalid:
                    continue
                d0 = d >> DISP_SHIFT_
                d1 = (d + DISP_SCALE - 1) >> DISP_SHIFT_
                x0 = x - d0
                x1 = x - d1
                if (0 <= x0 < W and d2[x0] >= min_disparity and (d2[x0] - d0 > disp12_max_diff or d0 - d2[x0] > disp12_max_diff)
                        and 0 <= x1 < W and d2[x1] >= min_disparity and (d2[x1] - d1 > disp12_max_diff or d1 - d2[x1] > disp12_max_diff)):
                    disp[y, x] = <int16_t>invalid
        free(Sw)
        free(d2cost)
        free(d2)
        free(won)
        free(sub)
        free(up)
        free(first)


def parallel_threads():
    """How many threads a parallel region of these kernels runs on (1 if built without OpenMP)."""
    cdef int i, n = 0
    cdef int *seen = <int*>calloc(256, sizeof(int))
    with nogil, parallel(num_threads=_num_threads):
        seen[threadid() % 256] = 1
    for i in range(256):
        n += seen[i]
    free(seen)
    return n


cdef inline double _band_clamp(int dmin, int dmax, int max_band) noexcept nogil:
    """How far hs_band_row clamps y and sigma before its casts: past every band it can give.
    One value for band_ranges and band_width_counts, whose widths must be the same."""
    return <double>(abs(dmin) + abs(dmax) + max_band + 2)


def band_ranges(const float[:, ::1] y, const float[:, ::1] sigma, bint guided, double lambda_b,
                int max_band, int dmin, int dmax, int32_t[:, ::1] lo, int32_t[:, ::1] hi):
    """Per-pixel search ranges [lo, hi): y +- lambda_b*sigma rounded outward,
    capped at max_band (then centred on y), clipped to [dmin, dmax) and to the
    disparities whose match lies inside the right image (x - W + 1 <= d <= x).
    Pixels with NaN y or sigma, or all pixels when not guided, get [dmin, dmax).
    """
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int r
    cdef double big = _band_clamp(dmin, dmax, max_band)
    with nogil:
        for r in prange(H, schedule='static', num_threads=_num_threads):
            hs_band_row(&y[r if guided else 0, 0], &sigma[r if guided else 0, 0], guided,
                        lambda_b, max_band, dmin, dmax, big, W, &lo[r, 0], &hi[r, 0])


def band_width_counts(const float[:, ::1] y, const float[:, ::1] sigma, bint guided,
                      double lambda_b, int max_band, int dmin, int dmax, int H, int W,
                      int64_t[::1] counts):
    """How many of the H x W pixels have each band width: counts[n] of the widths hi - lo
    that band_ranges gives (the wider ones counted in the last entry); returns the widths'
    total. A row of bands at a time, rows in parallel, so that a caller can size the bands
    (the pipeline's budget) without making the two images of them."""
    cdef int nc = counts.shape[0]
    cdef int stride = nc + 16  # a thread's counts, its total and its failure, lines apart
    cdef int r, x, n, t
    cdef int64_t total = 0
    cdef double big = _band_clamp(dmin, dmax, max_band)
    cdef int nt = _imax(_num_threads, 1)
    cdef int32_t *lo
    cdef int32_t *hi
    cdef int64_t *part
    if nc < 1:
        raise ValueError("counts needs at least one entry")
    if guided and (y.shape[0] != H or y.shape[1] != W or sigma.shape[0] != H
                   or sigma.shape[1] != W):
        raise ValueError(f"y and sigma must be {H}x{W}")
    cdef int64_t *acc = <int64_t*>calloc(<size_t>nt * stride, sizeof(int64_t))
    if acc == NULL:
        raise MemoryError("SGBMP: out of memory in band_width_counts")
    with nogil, parallel(num_threads=nt):
        lo = <int32_t*>malloc(2 * <size_t>W * sizeof(int32_t))
        hi = lo + W
        part = acc + threadid() * stride
        for r in prange(H, schedule='static'):
            if lo == NULL:
                part[nc + 1] = 1
                continue
            hs_band_row(&y[r if guided else 0, 0], &sigma[r if guided else 0, 0], guided,
                        lambda_b, max_band, dmin, dmax, big, W, lo, hi)
            for x in range(W):
                n = hi[x] - lo[x]
                part[nc] += n
                part[n if n < nc else nc - 1] += 1
        free(lo)
    for t in range(nt):
        if acc[t * stride + nc + 1]:
            free(acc)
            raise MemoryError("SGBMP: out of memory in band_width_counts")
    for n in range(nc):
        counts[n] = 0
    for t in range(nt):
        total += acc[t * stride + nc]
        for n in range(nc):
            counts[n] += acc[t * stride + n]
    free(acc)
    return total


def band_offsets(const int32_t[:, ::1] lo, const int32_t[:, ::1] hi, int64_t[::1] off):
    """Where each pixel's band starts in the flat cost arrays: off[i] for row-major pixel i,
    off[H * W] the total (empty bands take no room). Rows in parallel: each row's total
    first, then each row's running sum from its start. Returns (the largest row total, the
    widest band)."""
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int y, x, n, m, best_row = 0, best_w = 0
    cdef int64_t acc, start = 0
    cdef int64_t *rowsum = <int64_t*>calloc(H + 1, sizeof(int64_t))
    cdef int32_t *roww = <int32_t*>calloc(H + 1, sizeof(int32_t))
    if rowsum == NULL or roww == NULL:
        free(rowsum)
        free(roww)
        raise MemoryError("SGBMP: cannot allocate row totals")
    if off.shape[0] != <Py_ssize_t>H * W + 1:
        free(rowsum)
        free(roww)
        raise ValueError(f"off needs {H * W + 1} entries, got {off.shape[0]}")
    with nogil:
        for y in prange(H, schedule='static', num_threads=_num_threads):
            acc = 0
            m = 0
            for x in range(W):
                n = hi[y, x] - lo[y, x]
                n = n if n > 0 else 0
                acc = acc + n
                m = m if m > n else n
            rowsum[y] = acc
            roww[y] = m
        for y in range(H):
            acc = rowsum[y]
            rowsum[y] = start
            start = start + acc
            best_row = _imax(best_row, <int>acc)
            best_w = _imax(best_w, roww[y])
        off[<Py_ssize_t>H * W] = start
        for y in prange(H, schedule='static', num_threads=_num_threads):
            acc = rowsum[y]
            for x in range(W):
                off[<Py_ssize_t>y * W + x] = acc
                n = hi[y, x] - lo[y, x]
                acc = acc + (n if n > 0 else 0)
    free(rowsum)
    free(roww)
    return best_row, best_w


def to_float(const int16_t[:, ::1] fixed, int invalid, float[:, ::1] out):
    """Fixed-point disparities (1/16 px) as float32, NaN where ``invalid``; rows in parallel,
    one pass (numpy's three passes and two temporaries took as long as SGBMP's median)."""
    cdef int H = fixed.shape[0], W = fixed.shape[1], y, x
    cdef float nan = float("nan")
    with nogil:
        for y in prange(H, schedule='static', num_threads=_num_threads):
            for x in range(W):
                out[y, x] = nan if fixed[y, x] == invalid else <float>fixed[y, x] / DISP_SCALE


# speckle_filter's labels: a region's root holds minus its size, any other pixel of it the
# index of a pixel nearer the root, and a pixel outside every region _NO_REGION.
DEF _NO_REGION = -2147483648


cdef inline int _iabs(int v) noexcept nogil:
    return -v if v < 0 else v


cdef inline int32_t _root(int32_t* lab, int32_t p) noexcept nogil:
    """p's root, halving the path as it goes (only where one thread owns the pixels)."""
    while lab[p] >= 0:
        if lab[lab[p]] >= 0:
            lab[p] = lab[lab[p]]
        p = lab[p]
    return p


cdef inline int32_t _root_ro(const int32_t* lab, int32_t p) noexcept nogil:
    while lab[p] >= 0:
        p = lab[p]
    return p


cdef inline int32_t _join(int32_t* lab, int32_t a, int32_t b) noexcept nogil:
    """Merge the regions with roots a and b under the lower of the two; returns it."""
    if a == b:
        return a
    if b < a:
        a, b = b, a
    lab[a] += lab[b]
    lab[b] = a
    return a


def speckle_filter(int16_t[:, ::1] disp, int new_val, int max_size, int max_diff,
                   int32_t[::1] labels):
    """``cv2.filterSpeckles`` in place, on all threads: every 4-connected region of pixels
    other than ``new_val``, neighbours joined where they differ by at most ``max_diff``, of
    at most ``max_size`` pixels becomes ``new_val``.

    The regions are those of the joining relation alone, so any labelling finds OpenCV's
    (its flood fill paints as it goes, but only pixels it has labelled already). Strips of
    rows are labelled in parallel with union-find, the strips' regions are joined across
    their borders in one short serial pass, and the pixels of small regions are then set
    in parallel. ``labels`` is scratch of H * W entries.
    """
    cdef int H = disp.shape[0], W = disp.shape[1]
    cdef int nstrips = _imin(H, 8 * _num_threads), s, y, x, y0, y1, v
    cdef int32_t p, r, ru
    cdef bint left, up
    cdef int16_t *row
    cdef const int16_t *above
    cdef int32_t *lab
    if <int64_t>H * W >= 1 << 31:
        raise ValueError(f"speckle_filter: {W}x{H} has too many pixels")
    if H == 0 or W == 0:
        return
    if labels.shape[0] < <int64_t>H * W:
        raise ValueError(f"labels needs {H * W} entries, got {labels.shape[0]}")
    lab = &labels[0]
    with nogil:
        for s in prange(nstrips, schedule='dynamic', chunksize=1, num_threads=_num_threads):
            y0 = s * H // nstrips
            y1 = (s + 1) * H // nstrips
            for y in range(y0, y1):
                row = &disp[y, 0]
                above = &disp[y - 1, 0] if y > y0 else row
                for x in range(W):
                    p = y * W + x
                    v = row[x]
                    if v == new_val:
                        lab[p] = _NO_REGION
                        continue
                    left = x > 0 and lab[p - 1] != _NO_REGION and _iabs(v - row[x - 1]) <= max_diff
                    up = y > y0 and lab[p - W] != _NO_REGION and _iabs(v - above[x]) <= max_diff
                    # every pixel links straight to a root when it is labelled, which keeps the
                    # walks short
                    if left:
                        r = _root(lab, p - 1)
                        if up:
                            r = _join(lab, r, _root(lab, p - W))
                    elif up:
                        r = _root(lab, p - W)
                    else:
                        lab[p] = -1
                        continue
                    lab[p] = r
                    lab[r] -= 1
        for s in range(1, nstrips):
            y = s * H // nstrips
            row = &disp[y, 0]
            above = &disp[y - 1, 0]
            for x in range(W):
                p = y * W + x
                if (lab[p] != _NO_REGION and lab[p - W] != _NO_REGION
                        and _iabs(row[x] - above[x]) <= max_diff):
                    _join(lab, _root(lab, p), _root(lab, p - W))
        for y in prange(H, schedule='static', num_threads=_num_threads):
            for x in range(W):
                p = y * W + x
                if lab[p] != _NO_REGION and -lab[_root_ro(lab, p)] <= max_size:
                    disp[y, x] = <int16_t>new_val


cdef int64_t _hull_row(const int32_t* lo, const int32_t* hi, int H, int W, int r, int ry, int rx,
                       int32_t* colA, int32_t* colB, int32_t* lo_out,
                       int32_t* hi_out) noexcept nogil:
    """Row r of dilate_ranges, out of the (H, W) ranges lo, hi into lo_out, hi_out, with
    scratch colA and colB (W each); returns the row's total width."""
    cdef int x, k
    cdef int64_t tot = 0
    for x in range(W):
        colA[x] = INF
        colB[x] = -INF
    # vertical pass into a row, then horizontal pass out of it
    for k in range(_imax(0, r - ry), _imin(H, r + ry + 1)):
        hs_hull_row(lo + <int64_t>k * W, hi + <int64_t>k * W, colA, colB, W)
    hs_window_hull(colA, colB, lo_out, hi_out, W, rx)
    for x in range(W):
        if hi_out[x] <= lo_out[x]:
            lo_out[x] = 0
            hi_out[x] = 0
        tot = tot + (hi_out[x] - lo_out[x])
    return tot


def dilate_ranges(const int32_t[:, ::1] lo, const int32_t[:, ::1] hi, int ry, int rx,
                  int32_t[:, ::1] lo_out, int32_t[:, ::1] hi_out):
    """Widen each range to the union (hull) of the non-empty ranges in a
    (2ry+1, 2rx+1) window; windows with none give the empty range [0, 0).
    Returns the largest row total of the widened widths.
    """
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int r, best = 0
    cdef int32_t *colA
    cdef int32_t *colB
    cdef int32_t *rowmax = <int32_t*>calloc(H, sizeof(int32_t))
    if rowmax == NULL:
        raise MemoryError("SGBMP: cannot allocate row totals")
    with nogil, parallel(num_threads=_num_threads):
        colA = <int32_t*>malloc(2 * W * sizeof(int32_t))
        colB = colA + W
        for r in prange(H, schedule='static'):
            rowmax[r] = <int32_t>_hull_row(&lo[0, 0], &hi[0, 0], H, W, r, ry, rx, colA, colB,
                                           &lo_out[r, 0], &hi_out[r, 0])
        free(colA)
    for r in range(H):
        best = _imax(best, rowmax[r])
    free(rowmax)
    return best


def cost_evidence(const cost_t[::1] S, const int32_t[:, ::1] lo, const int32_t[:, ::1] hi,
                  const int64_t[::1] off, int32_t[:, ::1] best_d, float[:, ::1] best_cost,
                  float[:, ::1] second_cost, float[:, ::1] curvature, float[:, ::1] lr_diff):
    """Per-pixel evidence of the aggregated cost S, for confidence measures.

    For each pixel's band (no prior): the winning disparity ``best_d`` and its cost, the lowest
    cost more than one disparity away from the winner (``second_cost``; the winner's own when
    the band has no such entry), the curvature ``S[d-1] + S[d+1] - 2 S[d]`` at the winner (0 at
    a band edge), and the left-right disagreement ``|d - d_right(x - d)|`` in whole disparities,
    with the right view's winners taken along the same diagonals as :func:`select` does (-1
    where the right pixel has no winner). Pixels with an empty band get best_d = INT32_MIN and
    NaN everywhere else. Separate from :func:`select`, so the matcher's default path pays nothing.
    """
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int y, x, n, i, best, lo_p, xr, dr
    cdef float minS, v
    cdef float *d2cost
    cdef int32_t *d2
    cdef const cost_t *Sp
    cdef float nan = float("nan")
    with nogil, parallel(num_threads=_num_threads):
        d2cost = <float*>malloc(W * sizeof(float))
        d2 = <int32_t*>malloc(W * sizeof(int32_t))
        for y in prange(H, schedule='dynamic'):
            for x in range(W):
                d2[x] = -2147483647 - 1
                d2cost[x] = 3.0e38
            for x in range(W - 1, -1, -1):
                n = hi[y, x] - lo[y, x]
                if n <= 0:
                    best_d[y, x] = -2147483647 - 1
                    best_cost[y, x] = nan
                    second_cost[y, x] = nan
                    curvature[y, x] = nan
                    continue
                lo_p = lo[y, x]
                Sp = &S[off[y * W + x]]
                best = hs_argmin_u16(Sp, n)
                minS = Sp[best]
                i = hs_min_apart_u16(Sp, n, best)
                best_d[y, x] = best + lo_p
                best_cost[y, x] = minS
                second_cost[y, x] = <float>i if i < 65536 else minS
                if 0 < best < n - 1:
                    v = <float>Sp[best - 1] + <float>Sp[best + 1] - 2 * minS
                    curvature[y, x] = v
                else:
                    curvature[y, x] = 0
                _right_winner(d2cost, d2, W, x, best + lo_p, minS)
            for x in range(W):
                lr_diff[y, x] = nan
                if hi[y, x] <= lo[y, x]:
                    continue
                xr = x - best_d[y, x]
                if 0 <= xr < W and d2[xr] != -2147483647 - 1:
                    dr = best_d[y, x] - d2[xr]
                    lr_diff[y, x] = <float>(dr if dr >= 0 else -dr)
                else:
                    lr_diff[y, x] = -1
        free(d2cost)
        free(d2)


def path_step_rate(int band=26, int width=1024, int reps=200, int bits=16):
    """Path steps per second of one thread on data that stays in cache: the compute roof of
    the aggregation (a row of ``width`` pixels with bands of ``band`` disparities, swept
    ``reps`` times), with ``bits``-bit path costs, for bench/sgbmp.py --profile."""
    if bits == 16:
        return _step_rate(<uint16_t>(65535 - 90), band, width, reps)
    return _step_rate(<uint32_t>INF, band, width, reps)


cdef double _step_rate(path_t inf, int band, int width, int reps) except -1:
    cdef int64_t n = <int64_t>band * width
    cdef uint16_t *C = <uint16_t*>calloc(n + HS_CHUNK, sizeof(uint16_t))
    cdef path_t *La0 = <path_t*>calloc(n + 2 * HS_CHUNK + 2 * HS_PAD, sizeof(path_t))
    cdef path_t *Lb0 = <path_t*>calloc(n + 2 * HS_CHUNK + 2 * HS_PAD, sizeof(path_t))
    cdef path_t *tmp = <path_t*>calloc(band + 4 * HS_CHUNK, sizeof(path_t))
    cdef int *mins = <int*>calloc(width, sizeof(int))  # each band's minimum, as a sweep keeps
    cdef path_t *La
    cdef path_t *Lb
    cdef path_t *swp
    cdef int r, x
    cdef int64_t i
    cdef double t0, t
    if C == NULL or La0 == NULL or Lb0 == NULL or tmp == NULL or mins == NULL:
        free(C); free(La0); free(Lb0); free(tmp); free(mins)
        raise MemoryError("path_step_rate: out of memory")
    La = La0 + HS_PAD
    Lb = Lb0 + HS_PAD
    for i in range(n):
        C[i] = <uint16_t>((i * 2654435761) >> 20 & 1023)
    with nogil:
        t0 = _now()
        for r in range(reps):
            for x in range(width):
                # each pixel's band one disparity above its neighbour's, as on a slanted plane
                mins[x] = _path_step(C + x * band, x + 1, band, La + x * band, x, band, mins[x],
                                     90, 700, inf, tmp, Lb + x * band)
            swp = La
            La = Lb
            Lb = swp
        t = _now() - t0
    free(C); free(La0); free(Lb0); free(tmp); free(mins)
    return n * reps / t


def prior_starts(const float[::1] y, const float[::1] sigma, const int32_t[::1] lo,
                 const int32_t[::1] hi, double lambda_d):
    """What ``select`` computes first for a row with the prior (hs_prior_starts): the weights
    where the two walks start and their factor a step, as three float64 arrays, then the
    walks' first indices into the band, as two int32 arrays; for tests."""
    cdef int W = y.shape[0]
    up = np.empty(3 * W, np.float64)
    idx = np.empty(2 * W, np.int32)
    cdef double[::1] u = up
    cdef int32_t[::1] k = idx
    if W:
        hs_prior_starts(&y[0], &sigma[0], &lo[0], &hi[0], lambda_d, W, &u[0], &u[W], &u[2 * W],
                        &k[0], &k[W])
    return up[:W], up[W:2 * W], up[2 * W:], idx[:W], idx[W:]


def integer_rate(int bits=32, int n=4096, int reps=20000):
    """Integer operations per second of one thread in a vectorised loop on data in cache
    (``o = min(o + a, b) + c``: 3 per element), 32- or 16-bit lanes."""
    cdef void *buf = calloc(3 * (n + 16), 4)
    cdef int r
    cdef double t0, t
    if buf == NULL:
        raise MemoryError("integer_rate: out of memory")
    with nogil:
        t0 = _now()
        for r in range(reps):
            if bits == 16:
                hs_rate_i16(<int16_t*>buf, <int16_t*>buf + n + 16, <int16_t*>buf + 2 * (n + 16),
                            r & 1, n)
            else:
                hs_rate_i32(<int32_t*>buf, <int32_t*>buf + n + 16, <int32_t*>buf + 2 * (n + 16),
                            r & 1, n)
        t = _now() - t0
    free(buf)
    return 3.0 * n * reps / t


def prefilter(const uint8_t[:, ::1] img, int cn, int ftzero, uint8_t[:, :, ::1] feat):
    """OpenCV SGBM's pre-filter into ``feat`` (H, 2 cn, W): channels [0, cn) the 3x3 Sobel
    x-derivative (rows replicated at the borders) clipped to [-ftzero, ftzero] and shifted by
    ftzero, channels [cn, 2 cn) the intensity; the first and last columns hold ftzero in
    every channel. ``img`` is (H, W * cn), channels interleaved. Rows run in parallel."""
    cdef int H = feat.shape[0], W = feat.shape[2]
    cdef int y, c, k
    with nogil:
        # the intensities first, one plane a channel, so that the derivative reads
        # contiguous rows and vectorises
        for y in prange(H, schedule='static', num_threads=_num_threads):
            for c in range(cn):
                hs_channel(&img[y, 0], cn, c, W, &feat[y, cn + c, 0])
        for y in prange(H, schedule='static', num_threads=_num_threads):
            for c in range(cn):
                hs_sobel_x(&feat[_imax(y - 1, 0), cn + c, 0], &feat[y, cn + c, 0],
                           &feat[_imin(y + 1, H - 1), cn + c, 0], W, ftzero, &feat[y, c, 0])
        # only now, as the derivative read the intensities there
        for y in range(H):
            for k in range(cn, 2 * cn):
                feat[y, k, 0] = <uint8_t>ftzero
                feat[y, k, W - 1] = <uint8_t>ftzero
