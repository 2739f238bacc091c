# cython: boundscheck=False, wraparound=False, cdivision=True
"""Kernel of the confidence stage: per-pixel features and their logistic model in one pass.

Validation, the feature names and the weights live in :mod:`hrstereo.pipeline.confidence`; this
loop trusts its arguments. One row per iteration: the 7x7 window sums (valid disparities, their
sum and sum of squares, the left view's |x-gradient|) come from the window's column sums, then a
running sum along the row; then every feature of the row is computed in one branch-free loop
that the compiler vectorises (the logs are a polynomial, not libm calls), and the model is a
weighted sum of the feature rows.
"""
from cython.parallel cimport parallel, prange, threadid
from libc.math cimport INFINITY, NAN, expf, fabs, fabsf, floor, isnan, sqrt
from libc.stdint cimport int16_t, int32_t, int64_t, uint8_t, uint32_t
from libc.stdlib cimport free, malloc
from libc.string cimport memset

cimport numpy as cnp

cnp.import_array()

#: Features per pixel (hrstereo.pipeline.confidence.FEATURES has the names, in this order).
NUM_FEATURES = 26
#: Base features that also enter squared, in order (checked against FEATURES at import).
SQUARED_INDEX = (0, 1, 2, 8, 9, 13, 14, 15, 16)
DEF NF = 26
DEF NBASE = 17
DEF R = 3  # window radius: 7x7
DEF STRIP = 32  # rows a thread takes at a time, its window sums sliding down them
cdef int[9] SQUARED  # SQUARED_INDEX, for the nogil loops
for _i, _k in enumerate(SQUARED_INDEX):
    SQUARED[_i] = _k


cdef union _bits:
    float f
    int32_t i


cdef inline float _log(float x) noexcept nogil:
    """Natural log of x > 0 to ~1e-7 relative (Cephes' logf polynomial on the mantissa, the
    exponent from the bits), branch-free so that a loop of it vectorises; NaN for x <= 0."""
    cdef _bits u
    cdef int32_t e
    cdef float m, z, p
    cdef bint small
    u.f = x
    e = ((u.i >> 23) & 0xff) - 126
    u.i = (u.i & 0x007fffff) | 0x3f000000  # mantissa in [0.5, 1)
    m = u.f
    small = m < 0.70710678118654752
    e = e - small
    m = (m + m - 1.0) if small else (m - 1.0)
    z = m * m
    p = (((((((( 7.0376836292E-2 * m - 1.1514610310E-1) * m + 1.1676998740E-1) * m
               - 1.2420140846E-1) * m + 1.4249322787E-1) * m - 1.6668057665E-1) * m
             + 2.0000714765E-1) * m - 2.4999993993E-1) * m + 3.3333331174E-1) * m * z
    p = p - 2.12194440E-4 * e - 0.5 * z
    return (m + p + 0.693359375 * e) if x > 0 else NAN


cdef inline float _clean(float v) noexcept nogil:
    return v if v == v else 0.0


cdef inline float _minf(float a, float b) noexcept nogil:
    return a if a < b else b


cdef inline void _add_row(const float *d, const int16_t *gx, double *cv, double *cs, double *cq,
                          double *ct, int W, double sign) noexcept nogil:
    """Add (sign 1) or remove (sign -1) one row of the window's column sums: valid count, sum
    and sum of squares of the disparities, and the gradient. Branch-free, so it vectorises."""
    cdef int x
    cdef float dv
    cdef double dd
    cdef bint ok
    for x in range(W):
        dv = d[x]
        ok = dv - dv == 0  # finite: NaN and inf are no disparity
        ct[x] += sign * gx[x]
        cv[x] += sign * ok
        dd = dv if ok else 0.0
        cs[x] += sign * dd
        cq[x] += sign * dd * dd


cdef void _row_features(const float *d, const int32_t *best, const float *best_cost,
                        const float *second_cost, const float *curvature, const float *lr_diff,
                        const int32_t *lo, const int32_t *hi, const float *y, const float *sigma,
                        const float *tex_b, const float *std_b, const float *va_b,
                        const float *slope_b, float *F, int W) noexcept nogil:
    """The base features of one row into F[i * W + x], but the occlusion (11), which the caller
    copies. Short loops over a few arrays each: one loop over every input did not vectorise (and
    inside prange the loop variables would be shared)."""
    cdef int x
    cdef float cost, rel, s, z, sv, yv
    cdef float *f0 = F
    cdef float *f1 = F + W
    cdef float *f2 = F + 2 * W
    for x in range(W):
        cost = best_cost[x]
        rel = 1.0 / (cost + 1.0)
        f0[x] = _clean(_log(curvature[x] * rel + <float>1e-3))
        f1[x] = _clean(_log((second_cost[x] - cost) * rel + <float>1e-3))
        f2[x] = _clean(_log(cost + <float>1.0))
    f0 = F + 3 * W
    f1 = F + 4 * W
    f2 = F + 5 * W
    for x in range(W):
        f0[x] = 1.0 if lr_diff[x] == 0 else 0.0
        f1[x] = 1.0 if lr_diff[x] == 1 else 0.0
        f2[x] = 1.0 if lr_diff[x] < 0 else 0.0
    f0 = F + 6 * W
    for x in range(W):
        f0[x] = 1.0 if (best[x] == lo[x]) | (best[x] == hi[x] - 1) else 0.0
    f0 = F + 7 * W
    for x in range(W):
        yv = y[x]
        f0[x] = 1.0 if (not (yv == yv)) | (yv < lo[x] - <float>0.5) | (yv > hi[x] - <float>0.5) \
            else 0.0
    f0 = F + 8 * W
    f1 = F + 9 * W
    f2 = F + 10 * W
    for x in range(W):
        sv = sigma[x]
        s = sv if sv > <float>0.05 else <float>0.05
        f0[x] = _clean(_log(s)) if sv == sv else 0.0
        z = fabsf(d[x] - y[x]) / s
        z = z if (z == z) & (sv == sv) & (z <= <float>10.0) else <float>10.0
        f1[x] = z
        f2[x] = z - <float>2.0 if z > <float>2.0 else <float>0.0
    f0 = F + 12 * W
    for x in range(W):
        f0[x] = _minf(fabsf(d[x] - <float>best[x]), 4.0)
    f0 = F + 13 * W
    f1 = F + 14 * W
    for x in range(W):
        f0[x] = _clean(_log(tex_b[x] + <float>1.0))
        f1[x] = _clean(_log(std_b[x] + <float>0.1))
    f0 = F + 15 * W
    f1 = F + 16 * W
    for x in range(W):
        f0[x] = _clean(va_b[x])
        f1[x] = _clean(_log(_minf(slope_b[x], 4.0) + <float>0.01))


def confidence(const float[:, ::1] d, const int32_t[:, ::1] best,
               const float[:, ::1] best_cost, const float[:, ::1] second_cost,
               const float[:, ::1] curvature, const float[:, ::1] lr_diff,
               const int32_t[:, ::1] lo, const int32_t[:, ::1] hi,
               const float[:, ::1] y, const float[:, ::1] sigma, const uint8_t[:, ::1] occ,
               const int16_t[:, ::1] gx, const float[::1] weights, float[:, ::1] out,
               float[:, ::1] X, const int64_t[::1] row_start, int num_threads,
               float floor=-INFINITY):
    """For every pixel with a finite ``d``: its features into ``X`` (rows from ``row_start[r]``
    on, in column order) when ``X`` has rows, else ``P = 1 / (1 + exp(-(f . w[:-1] + w[-1])))``
    into ``out`` (NaN elsewhere), and 0 where the guide's y (finite) lay outside the band
    searched (the ``y_cut`` feature) or ``d < floor``. ``gx``: |x-gradient| of the grey left
    view."""
    # allocation failures are not checked: W floats a thread (26 W for the features) are far
    # below what the pipeline has already allocated for SGBMP
    cdef int H = d.shape[0], W = d.shape[1]
    cdef bint want_x = X.shape[0] > 0
    cdef int r, x, k, k0, k1, a, b, i, xm, xp, rm, rp, st
    cdef int64_t n
    cdef double cnt, s1, s2, tex, npix, m, var
    cdef double *cv
    cdef double *cs
    cdef double *cq
    cdef double *ct
    cdef float *F
    cdef float *tex_b
    cdef float *std_b
    cdef float *va_b
    cdef float *slope_b
    cdef float *acc
    cdef float t, q, g0, g1
    with nogil, parallel(num_threads=num_threads):
        cv = <double*>malloc(W * sizeof(double))
        cs = <double*>malloc(W * sizeof(double))
        cq = <double*>malloc(W * sizeof(double))
        ct = <double*>malloc(W * sizeof(double))
        F = <float*>malloc(NF * W * sizeof(float))
        tex_b = <float*>malloc(W * sizeof(float))
        std_b = <float*>malloc(W * sizeof(float))
        va_b = <float*>malloc(W * sizeof(float))
        slope_b = <float*>malloc(W * sizeof(float))
        acc = <float*>malloc(W * sizeof(float))
        for st in prange((H + STRIP - 1) // STRIP, schedule="static"):
          for r in range(st * STRIP, st * STRIP + STRIP if st * STRIP + STRIP < H else H):
            k0 = r - R if r >= R else 0
            k1 = r + R + 1 if r + R + 1 <= H else H
            if r == st * STRIP:  # a strip's first row sums its window's rows
                for x in range(W):
                    cv[x] = 0
                    cs[x] = 0
                    cq[x] = 0
                    ct[x] = 0
                for k in range(k0, k1):
                    _add_row(&d[k, 0], &gx[k, 0], cv, cs, cq, ct, W, 1.0)
            else:
                # the window slides down a row; the sums stay exact, since disparities are
                # multiples of 1/16 and these sums are far within a double's mantissa
                if k1 - 1 == r + R:
                    _add_row(&d[k1 - 1, 0], &gx[k1 - 1, 0], cv, cs, cq, ct, W, 1.0)
                if k0 == r - R and k0 > 0:
                    _add_row(&d[k0 - 1, 0], &gx[k0 - 1, 0], cv, cs, cq, ct, W, -1.0)
            cnt = 0
            s1 = 0
            s2 = 0
            tex = 0
            for x in range(R if R < W else W):  # the window of x = 0 lacks its right edge
                cnt = cnt + cv[x]
                s1 = s1 + cs[x]
                s2 = s2 + cq[x]
                tex = tex + ct[x]
            for x in range(W):
                b = x + R
                if b < W:
                    cnt = cnt + cv[b]
                    s1 = s1 + cs[b]
                    s2 = s2 + cq[b]
                    tex = tex + ct[b]
                a = x - R - 1
                if a >= 0:
                    cnt = cnt - cv[a]
                    s1 = s1 - cs[a]
                    s2 = s2 - cq[a]
                    tex = tex - ct[a]
                npix = (k1 - k0) * ((x + R + 1 if x + R + 1 <= W else W) - (x - R if x >= R else 0))
                m = s1 / cnt if cnt > 0 else 0
                var = s2 / cnt - m * m if cnt > 0 else 0
                tex_b[x] = <float>(tex / npix)
                std_b[x] = <float>sqrt(var) if var > 0 else 0.0
                va_b[x] = <float>(cnt / npix)
            # the guide's slope, (|Sobel_x| + |Sobel_y|) / 8, borders replicated, NaN read as 0
            rm = r - 1 if r > 0 else 0
            rp = r + 1 if r < H - 1 else H - 1
            for x in range(W):
                xm = x - 1 if x > 0 else 0
                xp = x + 1 if x < W - 1 else W - 1
                g0 = ((_clean(y[rm, xp]) - _clean(y[rm, xm]))
                      + 2 * (_clean(y[r, xp]) - _clean(y[r, xm]))
                      + (_clean(y[rp, xp]) - _clean(y[rp, xm])))
                g1 = ((_clean(y[rp, xm]) - _clean(y[rm, xm]))
                      + 2 * (_clean(y[rp, x]) - _clean(y[rm, x]))
                      + (_clean(y[rp, xp]) - _clean(y[rm, xp])))
                slope_b[x] = (fabsf(g0) + fabsf(g1)) * 0.125
            # every feature of the row (names: hrstereo.pipeline.confidence.FEATURES)
            _row_features(&d[r, 0], &best[r, 0], &best_cost[r, 0], &second_cost[r, 0],
                          &curvature[r, 0], &lr_diff[r, 0], &lo[r, 0], &hi[r, 0], &y[r, 0],
                          &sigma[r, 0], tex_b, std_b, va_b, slope_b, F, W)
            for x in range(W):
                F[11 * W + x] = occ[r, x]
            for i in range(9):
                k = SQUARED[i]
                for x in range(W):
                    q = F[k * W + x]
                    F[(NBASE + i) * W + x] = q * q
            if want_x:
                n = row_start[r]
                for x in range(W):
                    if d[r, x] - d[r, x] == 0:
                        for i in range(NF):
                            X[n, i] = F[i * W + x]
                        n = n + 1
            else:
                for x in range(W):
                    acc[x] = weights[NF]
                for i in range(NF):
                    q = weights[i]
                    for x in range(W):
                        acc[x] = acc[x] + q * F[i * W + x]
                for x in range(W):
                    t = acc[x]
                    t = t if t < 30 else 30
                    t = t if t > -30 else -30
                    out[r, x] = 1.0 / (1.0 + expf(-t)) if d[r, x] - d[r, x] == 0 else NAN
                    # the rules over the model: y never searched (the image edge or the range
                    # cut the band), or a match below anything the guide believes
                    if (d[r, x] - d[r, x] == 0) & (((F[7 * W + x] > 0) & (y[r, x] == y[r, x]))
                                                   | (d[r, x] < floor)):
                        out[r, x] = 0.0
        free(cv)
        free(cs)
        free(cq)
        free(ct)
        free(F)
        free(tex_b)
        free(std_b)
        free(va_b)
        free(slope_b)
        free(acc)


cdef inline uint32_t _key(float v) noexcept nogil:
    """An unsigned key that orders as the float does (negative floats have their bits
    reversed, positive ones their sign bit set)."""
    cdef _bits u
    u.f = v
    return <uint32_t>u.i ^ (<uint32_t>0xffffffff if u.i < 0 else <uint32_t>0x80000000)


cdef inline float _unkey(uint32_t k) noexcept nogil:
    cdef _bits u
    u.i = <int32_t>(k ^ (<uint32_t>0x80000000 if k >> 31 else <uint32_t>0xffffffff))
    return u.f


cdef void _lower_keys(const float *y, const float *sigma, const uint8_t *skip, float lb, int W,
                      float *prod, uint32_t *keys) noexcept nogil:
    """The keys of a row's y - lb sigma, 0 (a NaN's key, which no finite value has) where it
    is not finite or skipped. The products go through memory first, rounded to float as
    numpy's float32 arrays round them: in one expression the compiler may fuse the product
    and the difference into one multiply-add, which rounds once."""
    cdef int x
    cdef float v
    for x in range(W):
        prod[x] = lb * sigma[x]
    for x in range(W):
        v = y[x] - prod[x]
        keys[x] = _key(v) if v - v == 0 else 0
    if skip != NULL:
        for x in range(W):
            keys[x] = 0 if skip[x] else keys[x]


cdef void _histogram(const float[:, ::1] y, const float[:, ::1] sigma, const uint8_t *skip,
                     float lb, int level, uint32_t prefix, int64_t *hist, float *rows,
                     int nt) noexcept nogil:
    """Counts of the finite y - lb sigma outside skip by their key's high 16 bits (level 0),
    or by its low 16 bits among those whose high bits are ``prefix`` (level 1). Each of the
    nt threads counts into its own 65536 entries of hist, summed into the first, and works
    in its own 2 W floats of ``rows``."""
    cdef int H = y.shape[0], W = y.shape[1]
    cdef int r, x, t, j
    cdef uint32_t k
    cdef int64_t *h
    cdef float *prod
    cdef uint32_t *keys
    memset(hist, 0, <size_t>nt * 65536 * sizeof(int64_t))
    with parallel(num_threads=nt):
        h = hist + <int64_t>threadid() * 65536
        prod = rows + <int64_t>threadid() * 2 * W
        keys = <uint32_t*>(prod + W)
        for r in prange(H, schedule='static'):
            _lower_keys(&y[r, 0], &sigma[r, 0], skip + <int64_t>r * W if skip != NULL else NULL,
                        lb, W, prod, keys)
            for x in range(W):
                k = keys[x]
                if k == 0:
                    continue
                if level == 0:
                    h[k >> 16] += 1
                elif k >> 16 == prefix:
                    h[k & 0xffff] += 1
    for t in range(1, nt):
        for j in range(65536):
            hist[j] += hist[<int64_t>t * 65536 + j]


cdef int _bucket(const int64_t *hist, int64_t *rank) noexcept nogil:
    """The bucket that holds the entry of this rank (0-based), and the rank within it."""
    cdef int j
    for j in range(65535):
        if rank[0] < hist[j]:
            return j
        rank[0] -= hist[j]
    return 65535


def lower_order_statistics(const float[:, ::1] y, const float[:, ::1] sigma, float lambda_b,
                           const uint8_t[:, ::1] skip, double q, int threads):
    """The finite values v = y - lambda_b * sigma (float32, as numpy computes them) outside
    ``skip`` (an empty array: none skipped): their number n and the two of them around the
    q-th percentile, at ranks floor((n - 1) q / 100) and the next (the last at most), as
    numpy's percentile picks them. Without sorting or copying: the ranks' values come from
    their keys, the high 16 bits by one pass of counting, the low 16 by one more, or two
    where the two ranks' high bits differ."""
    cdef int H = y.shape[0], W = y.shape[1], m, bucket0, bucket1
    cdef int nt = max(1, min(threads, H))  # a thread without rows would only clear counts
    cdef int64_t n = 0, first
    cdef uint32_t keys[2]
    cdef int64_t ranks[2]
    cdef double virtual
    cdef const uint8_t *sk = NULL
    if sigma.shape[0] != H or sigma.shape[1] != W:
        raise ValueError(f"sigma must be {H}x{W} as y, got {sigma.shape[0]}x{sigma.shape[1]}")
    if skip.shape[0] * skip.shape[1] != 0:
        if skip.shape[0] != H or skip.shape[1] != W:
            raise ValueError(f"skip must be {H}x{W} as y, got {skip.shape[0]}x{skip.shape[1]}")
        sk = &skip[0, 0]
    if not 0 <= q <= 100:
        raise ValueError(f"q must be in [0, 100], got {q}")
    if H == 0 or W == 0:
        return 0, float("nan"), float("nan")
    cdef int64_t *hist = <int64_t*>malloc(<size_t>nt * 65536 * sizeof(int64_t))
    cdef float *rows = <float*>malloc(<size_t>nt * 2 * W * sizeof(float))
    if hist == NULL or rows == NULL:
        free(hist)
        free(rows)
        raise MemoryError("confidence: out of memory for the percentile's counts")
    with nogil:
        _histogram(y, sigma, sk, lambda_b, 0, 0, hist, rows, nt)
        for m in range(65536):
            n += hist[m]
        if n > 0:
            virtual = <double>(n - 1) * (q / 100.0)
            first = <int64_t>floor(virtual)
            ranks[0] = first if first < n - 1 else n - 1
            ranks[1] = first + 1 if first + 1 < n - 1 else n - 1
            bucket0 = _bucket(hist, &ranks[0])  # ranks[] now within their buckets
            bucket1 = _bucket(hist, &ranks[1])
            _histogram(y, sigma, sk, lambda_b, 1, bucket0, hist, rows, nt)
            keys[0] = (<uint32_t>bucket0 << 16) | <uint32_t>_bucket(hist, &ranks[0])
            if bucket1 != bucket0:
                _histogram(y, sigma, sk, lambda_b, 1, bucket1, hist, rows, nt)
            keys[1] = (<uint32_t>bucket1 << 16) | <uint32_t>_bucket(hist, &ranks[1])
    free(hist)
    free(rows)
    if n == 0:
        return 0, float("nan"), float("nan")
    return n, _unkey(keys[0]), _unkey(keys[1])
