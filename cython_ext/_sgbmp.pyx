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
from cython.parallel cimport prange, parallel
from libc.stdlib cimport malloc, free
from libc.string cimport memset
from libc.math cimport exp, floor, ceil
from libc.stdint cimport uint8_t, uint16_t, int16_t, int32_t, int64_t

ctypedef uint16_t cost_t

cdef enum:
    # Stands for "outside the neighbour's band": far above any real path cost,
    # yet INF + P2 cannot overflow int32.
    INF = 1 << 28
    # Disparities are fixed point with 4 fractional bits, as OpenCV's.
    DISP_SHIFT = 4
    DISP_SCALE = 16


cdef inline int _imin(int a, int b) noexcept nogil:
    return a if a < b else b


cdef inline int _imax(int a, int b) noexcept nogil:
    return a if a > b else b


cdef inline int _clamp(int v, int a, int b) noexcept nogil:
    return a if v < a else (b if v > b else v)


cdef inline void _bt_bounds(const uint8_t* row, int n, uint8_t* lo_out, uint8_t* hi_out) noexcept nogil:
    # Min and max of the signal over [x-1/2, x+1/2] (Birchfield-Tomasi).
    cdef int x, v, vl, vr
    for x in range(n):
        v = row[x]
        vl = (v + row[x - 1]) >> 1 if x > 0 else v
        vr = (v + row[x + 1]) >> 1 if x < n - 1 else v
        lo_out[x] = <uint8_t>_imin(_imin(vl, vr), v)
        hi_out[x] = <uint8_t>_imax(_imax(vl, vr), v)


cdef void _pixel_cost_row(const uint8_t* fl, const uint8_t* fr, int K, int cn, int W,
                          const int32_t* lo, const int32_t* hi, const int32_t* roff,
                          int P, int Wp, uint8_t* rv, uint8_t* rv0, uint8_t* rv1,
                          uint8_t* u0b, uint8_t* u1b, cost_t* out) noexcept nogil:
    """BT pixel costs of one row for every x over its band [lo[x], hi[x])."""
    cdef int k, x, i, d, n, sh, u, u0, u1, v, v0, v1, c0, c1, xr, base
    cdef const uint8_t* frk
    cdef uint8_t* rvk
    cdef cost_t* o
    # The right row is stored reversed and padded by replication, so that for a
    # fixed left x the candidates d -> x - d are contiguous and never out of bounds.
    for k in range(K):
        frk = fr + k * W
        rvk = rv + k * Wp
        for i in range(Wp):
            xr = _clamp(P + W - 1 - i, 0, W - 1)
            rvk[i] = frk[xr]
        _bt_bounds(rvk, Wp, rv0 + k * Wp, rv1 + k * Wp)
        _bt_bounds(fl + k * W, W, u0b + k * W, u1b + k * W)
    for x in range(W):
        n = hi[x] - lo[x]
        if n <= 0:
            continue
        o = out + roff[x]
        memset(o, 0, n * sizeof(cost_t))
        base = P + W - 1 - x + lo[x]
        for k in range(K):
            sh = 0 if k < cn else 2
            u = fl[k * W + x]
            u0 = u0b[k * W + x]
            u1 = u1b[k * W + x]
            rvk = rv + k * Wp + base
            for i in range(n):
                v = rvk[i]
                v0 = rv0[k * Wp + base + i]
                v1 = rv1[k * Wp + base + i]
                c0 = _imax(_imax(0, u - v1), v0 - u)
                c1 = _imax(_imax(0, v - u1), u0 - v)
                o[i] = <cost_t>(o[i] + (_imin(c0, c1) >> sh))


cdef inline void _row_offsets(const int32_t* lo, const int32_t* hi, int W, int32_t* roff) noexcept nogil:
    cdef int x, n
    roff[0] = 0
    for x in range(W):
        n = hi[x] - lo[x]
        roff[x + 1] = roff[x] + (n if n > 0 else 0)


def block_cost(const uint8_t[:, :, ::1] featL, const uint8_t[:, :, ::1] featR, int cn,
               const int32_t[:, ::1] lo, const int32_t[:, ::1] hi,
               const int32_t[:, ::1] loV, const int32_t[:, ::1] hiV,
               const int32_t[:, ::1] loE, const int32_t[:, ::1] hiE,
               const int64_t[::1] off, cost_t[::1] C,
               int radius, double cost_scale, int dmin_all, int dmax_all,
               int max_row_E, int max_row_V, int strip=16):
    """Windowed matching cost C over each pixel's band.

    The window sum is separable: pixel costs over the band dilated by the window
    in both directions (E), horizontal sums over the band dilated vertically (V),
    then vertical sums over the pixel's own band. Dilation guarantees every
    neighbour has the disparities the centre pixel needs.
    """
    cdef int H = featL.shape[0], K = featL.shape[1], W = featL.shape[2]
    cdef int P = _imax(0, -dmin_all) + 2
    cdef int Wp = P + W + _imax(dmax_all, 0) + 2
    cdef int nstrips = (H + strip - 1) // strip
    cdef int nslots_max = strip + 2 * radius
    cdef int s, y0, y1, ys, ye, yy, y, x, dx, dy, xs, i, n, d, slot, ny
    cdef int32_t acc
    cdef uint8_t *rv
    cdef uint8_t *rv0
    cdef uint8_t *rv1
    cdef uint8_t *u0b
    cdef uint8_t *u1b
    cdef cost_t *cE
    cdef cost_t *hx
    cdef cost_t *hrow
    cdef cost_t *src
    cdef cost_t *o
    cdef int32_t *offE
    cdef int32_t *offV
    cdef int32_t *accb
    cdef float scale = <float>cost_scale

    with nogil, parallel():
        rv = <uint8_t*>malloc(3 * K * Wp)
        rv0 = rv + K * Wp
        rv1 = rv0 + K * Wp
        u0b = <uint8_t*>malloc(2 * K * W)
        u1b = u0b + K * W
        cE = <cost_t*>malloc((max_row_E + 1) * sizeof(cost_t))
        hx = <cost_t*>malloc(nslots_max * (max_row_V + 1) * sizeof(cost_t))
        offE = <int32_t*>malloc((W + 1) * sizeof(int32_t))
        offV = <int32_t*>malloc(nslots_max * (W + 1) * sizeof(int32_t))
        accb = <int32_t*>malloc((dmax_all - dmin_all + 2) * sizeof(int32_t))
        for s in prange(nstrips, schedule='dynamic'):
            y0 = s * strip
            y1 = _imin(H, y0 + strip)
            ys = _imax(0, y0 - radius)
            ye = _imin(H - 1, y1 - 1 + radius)
            for yy in range(ys, ye + 1):
                slot = yy - ys
                _row_offsets(&loE[yy, 0], &hiE[yy, 0], W, offE)
                _pixel_cost_row(&featL[yy, 0, 0], &featR[yy, 0, 0], K, cn, W,
                                &loE[yy, 0], &hiE[yy, 0], offE, P, Wp, rv, rv0, rv1, u0b, u1b, cE)
                _row_offsets(&loV[yy, 0], &hiV[yy, 0], W, offV + slot * (W + 1))
                hrow = hx + slot * (max_row_V + 1)
                for x in range(W):
                    n = hiV[yy, x] - loV[yy, x]
                    if n <= 0:
                        continue
                    o = hrow + offV[slot * (W + 1) + x]
                    memset(o, 0, n * sizeof(cost_t))
                    for dx in range(-radius, radius + 1):
                        xs = _clamp(x + dx, 0, W - 1)
                        src = cE + offE[xs] + (loV[yy, x] - loE[yy, xs])
                        for i in range(n):
                            o[i] = <cost_t>(o[i] + src[i])
            for y in range(y0, y1):
                for x in range(W):
                    n = hi[y, x] - lo[y, x]
                    if n <= 0:
                        continue
                    for i in range(n):
                        accb[i] = 0
                    for dy in range(-radius, radius + 1):
                        yy = _clamp(y + dy, 0, H - 1)
                        slot = yy - ys
                        src = (hx + slot * (max_row_V + 1) + offV[slot * (W + 1) + x]
                               + (lo[y, x] - loV[yy, x]))
                        for i in range(n):
                            accb[i] = accb[i] + src[i]
                    o = &C[off[y * W + x]]
                    for i in range(n):
                        acc = <int32_t>(accb[i] * scale + 0.5)
                        o[i] = <cost_t>(acc if acc < 65535 else 65535)
        free(rv)
        free(u0b)
        free(cE)
        free(hx)
        free(offE)
        free(offV)
        free(accb)


cdef inline int _path_step(const cost_t* Cp, int lo_p, int n_p,
                           const int32_t* Lq, int lo_q, int n_q, int minq,
                           int P1, int P2, int32_t* tmp, int32_t* Lp) noexcept nogil:
    """One step of the SGM recursion from neighbour q to pixel p.

    Entries outside q's band count as infinite; the P2 jump from q's minimum
    always applies. With no neighbour (n_q <= 0) the path starts: L = C.
    Returns min_d L(p, d).
    """
    cdef int i, j, a, b, c, m, delta, lo_i, hi_i, L
    cdef int best = INF
    if n_q <= 0:
        for i in range(n_p):
            Lp[i] = Cp[i]
            if Cp[i] < best:
                best = Cp[i]
        return best
    # tmp[i + 1] holds L(q, lo_p + i) for i in [-1, n_p]
    for i in range(n_p + 2):
        tmp[i] = INF
    lo_i = _imax(lo_q, lo_p - 1)
    hi_i = _imin(lo_q + n_q, lo_p + n_p + 1)
    for j in range(lo_i, hi_i):
        tmp[j - lo_p + 1] = Lq[j - lo_q]
    delta = minq + P2
    for i in range(n_p):
        a = tmp[i + 1]
        b = _imin(tmp[i], tmp[i + 2]) + P1
        m = _imin(_imin(a, b), delta)
        L = Cp[i] + m - minq
        Lp[i] = L
        if L < best:
            best = L
    return best


cdef inline void _add_sat(cost_t* S, const int32_t* acc, int n) noexcept nogil:
    cdef int i, v
    for i in range(n):
        v = S[i] + acc[i]
        S[i] = <cost_t>(v if v < 65535 else 65535)


def aggregate(const cost_t[::1] C, cost_t[::1] S,
              const int32_t[:, ::1] lo, const int32_t[:, ::1] hi, const int64_t[::1] off,
              int P1, int P2, int paths, int max_row, int max_w):
    """Sum the SGM path costs over 4 (horizontal, vertical) or 8 directions into S.

    Horizontal paths run in parallel over rows; vertical and diagonal paths
    sweep the rows in order and run in parallel over the columns of a row.
    """
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int y, x, xq, t, k, n, nq, yq, sweep, ndir, lo_p
    cdef int64_t rb, rbq
    cdef int32_t *tmp
    cdef int32_t *Lpx
    cdef int32_t *Lprevx
    cdef int32_t *acc
    cdef int32_t *Lbuf
    cdef int32_t *mbuf
    cdef int32_t *swp
    cdef int32_t *Lprev[3]
    cdef int32_t *Lcur[3]
    cdef int32_t *mprev[3]
    cdef int32_t *mcur[3]
    cdef int dxs[3]
    cdef int m, mq, loq, cur, xs

    # --- horizontal: left->right and right->left along each row
    with nogil, parallel():
        tmp = <int32_t*>malloc((max_w + 2) * sizeof(int32_t))
        Lbuf = <int32_t*>malloc(2 * (max_w + 1) * sizeof(int32_t))
        for y in prange(H, schedule='dynamic'):
            for t in range(2):
                nq = 0
                mq = 0
                loq = 0
                cur = 0
                for k in range(W):
                    x = k if t == 0 else W - 1 - k
                    n = hi[y, x] - lo[y, x]
                    if n <= 0:
                        nq = 0
                        continue
                    Lprevx = Lbuf + cur * (max_w + 1)
                    Lpx = Lbuf + (1 - cur) * (max_w + 1)
                    m = _path_step(&C[off[y * W + x]], lo[y, x], n, Lprevx, loq, nq, mq,
                                   P1, P2, tmp, Lpx)
                    _add_sat(&S[off[y * W + x]], Lpx, n)
                    cur = 1 - cur
                    nq = n
                    mq = m
                    loq = lo[y, x]
        free(tmp)
        free(Lbuf)

    # --- vertical and diagonal: rows swept top-down, then bottom-up
    if paths == 8:
        ndir = 3
        dxs[0] = -1
        dxs[1] = 0
        dxs[2] = 1
    else:
        ndir = 1
        dxs[0] = 0
    Lbuf = <int32_t*>malloc(2 * 3 * (max_row + 1) * sizeof(int32_t))
    mbuf = <int32_t*>malloc(2 * 3 * W * sizeof(int32_t))
    if Lbuf == NULL or mbuf == NULL:
        free(Lbuf)
        free(mbuf)
        raise MemoryError("SGBMP: cannot allocate path buffers")
    for k in range(3):
        Lprev[k] = Lbuf + k * (max_row + 1)
        Lcur[k] = Lbuf + (3 + k) * (max_row + 1)
        mprev[k] = mbuf + k * W
        mcur[k] = mbuf + (3 + k) * W
    with nogil:
        for sweep in range(2):
            for t in range(H):
                y = t if sweep == 0 else H - 1 - t
                yq = y - 1 if sweep == 0 else y + 1
                rb = off[y * W]
                rbq = off[yq * W] if 0 <= yq < H else 0
                with parallel():
                    tmp = <int32_t*>malloc((max_w + 2) * sizeof(int32_t))
                    acc = <int32_t*>malloc((max_w + 1) * sizeof(int32_t))
                    for x in prange(W, schedule='static'):
                        n = hi[y, x] - lo[y, x]
                        if n <= 0:
                            continue
                        lo_p = lo[y, x]
                        for k in range(n):
                            acc[k] = 0
                        for k in range(ndir):
                            xq = x + dxs[k] if sweep == 0 else x - dxs[k]
                            if 0 <= yq < H and 0 <= xq < W:
                                nq = hi[yq, xq] - lo[yq, xq]
                            else:
                                nq = 0
                            m = _path_step(&C[off[y * W + x]], lo_p, n,
                                           Lprev[k] + (off[yq * W + xq] - rbq) if nq > 0 else Lprev[k],
                                           lo[yq, xq] if nq > 0 else 0, nq,
                                           mprev[k][xq] if nq > 0 else 0,
                                           P1, P2, tmp, Lcur[k] + (off[y * W + x] - rb))
                            mcur[k][x] = m
                            for xs in range(n):
                                acc[xs] = acc[xs] + Lcur[k][off[y * W + x] - rb + xs]
                        _add_sat(&S[off[y * W + x]], acc, n)
                    free(tmp)
                    free(acc)
                for k in range(ndir):
                    swp = Lprev[k]
                    Lprev[k] = Lcur[k]
                    Lcur[k] = swp
                    swp = mprev[k]
                    mprev[k] = mcur[k]
                    mcur[k] = swp
    free(Lbuf)
    free(mbuf)


def select(const cost_t[::1] S, const int32_t[:, ::1] lo, const int32_t[:, ::1] hi,
           const int64_t[::1] off, const float[:, ::1] prior_y, const float[:, ::1] prior_sigma,
           bint use_prior, double lambda_s, double lambda_d, int uniqueness_ratio,
           int disp12_max_diff, int min_disparity, int16_t[:, ::1] disp, int max_w):
    """Winner-take-all over each band, with OpenCV's uniqueness test, parabolic
    sub-pixel refinement (1/16 px) and left-right check from the winners.

    With ``use_prior`` the aggregated cost is weighted by
    w(d) = 1 - lambda_s * exp(-lambda_d * |d - y| / sigma), which is smallest at
    d = y (see hrstereo.sgbmp for why this departs from the paper's printed Eq.).
    """
    cdef int H = lo.shape[0], W = lo.shape[1]
    cdef int y, x, n, i, best, lo_p, d, xr, d0, d1, x0, x1, invalid
    cdef int DISP_SHIFT_ = DISP_SHIFT
    cdef double yp, sp, ratio, e, minS, sm, sc, spv, denom
    cdef float *Sw
    cdef float *d2cost
    cdef int32_t *d2
    cdef const cost_t *Sp
    invalid = (min_disparity - 1) * DISP_SCALE
    with nogil, parallel():
        Sw = <float*>malloc((max_w + 1) * sizeof(float))
        d2cost = <float*>malloc(W * sizeof(float))
        d2 = <int32_t*>malloc(W * sizeof(int32_t))
        for y in prange(H, schedule='dynamic'):
            for x in range(W):
                disp[y, x] = <int16_t>invalid
                d2[x] = min_disparity - 1
                d2cost[x] = 3.0e38
            for x in range(W - 1, -1, -1):
                n = hi[y, x] - lo[y, x]
                if n <= 0:
                    continue
                lo_p = lo[y, x]
                Sp = &S[off[y * W + x]]
                yp = prior_y[y, x]
                sp = prior_sigma[y, x]
                if use_prior and yp == yp and sp == sp and sp > 0:
                    # exp(-lambda_d |d - y| / sigma) is geometric in d on each side of y.
                    ratio = exp(-lambda_d / sp)
                    d = <int>ceil(yp)
                    if d < lo_p:
                        d = lo_p
                    e = exp(-lambda_d * (d - yp) / sp)
                    for i in range(d - lo_p, n):
                        Sw[i] = <float>(Sp[i] * (1.0 - lambda_s * e))
                        e = e * ratio
                    d = <int>ceil(yp) - 1
                    if d > lo_p + n - 1:
                        d = lo_p + n - 1
                    e = exp(-lambda_d * (yp - d) / sp)
                    for i in range(d - lo_p, -1, -1):
                        Sw[i] = <float>(Sp[i] * (1.0 - lambda_s * e))
                        e = e * ratio
                else:
                    for i in range(n):
                        Sw[i] = Sp[i]
                best = 0
                minS = Sw[0]
                for i in range(1, n):
                    if Sw[i] < minS:
                        minS = Sw[i]
                        best = i
                if uniqueness_ratio > 0:
                    d = 0
                    for i in range(n):
                        if Sw[i] * (100 - uniqueness_ratio) < minS * 100 and (i - best > 1 or best - i > 1):
                            d = 1
                            break
                    if d:
                        continue
                xr = x - (best + lo_p)
                if 0 <= xr < W and d2cost[xr] > minS:
                    d2cost[xr] = <float>minS
                    d2[xr] = best + lo_p
                if 0 < best < n - 1:
                    sm = Sw[best - 1]
                    sc = Sw[best]
                    spv = Sw[best + 1]
                    denom = sm + spv - 2 * sc
                    if denom < 1:
                        denom = 1
                    d = (best + lo_p) * DISP_SCALE + <int>(((sm - spv) * DISP_SCALE + denom) / (denom * 2))
                else:
                    d = (best + lo_p) * DISP_SCALE
                disp[y, x] = <int16_t>d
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
