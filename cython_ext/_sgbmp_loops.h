/* Innermost loops of the SGBMP kernels (_sgbmp.pyx), in plain C so that the
   compiler sees restrict pointers and fixed-size chunks and vectorises them
   with whatever the target has (SSE2/AVX2/AVX-512, NEON). No intrinsics. */
#ifndef HRSTEREO_SGBMP_LOOPS_H
#define HRSTEREO_SGBMP_LOOPS_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <sched.h>
#include <math.h>

#define HS_INF (1 << 28)
/* Bands are short (a few dozen disparities), so a loop's scalar remainder
   would cost as much as its vector body. Loops that only write scratch memory
   therefore run in whole chunks of HS_CHUNK and may run past n: every scratch
   buffer has HS_CHUNK entries of slack, and what lands past a band is either
   overwritten by the next pixel or never read as a result. (Where the vertical sweeps cut
   a row into blocks, a block's last pixels write into scratch instead: aggregate.) */
#define HS_CHUNK 16
#define HS_ROUND(n) (((n) + HS_CHUNK - 1) & ~(HS_CHUNK - 1))
/* The pixel costs' chunk: 32 bytes of 8-bit lanes fill an AVX2 register; their buffers have
   HS_BT_CHUNK entries of slack. */
#define HS_BT_CHUNK 32
/* Walk n entries in whole chunks: `c` is the chunk's first index and the body
   runs `j` over a fixed HS_CHUNK, so the compiler emits straight vector code
   and no remainder loop. Bodies index through per-chunk pointers. */
#define HS_CHUNKS(c, n) for (int c = 0, c##_end = HS_ROUND(n); c < c##_end; c += HS_CHUNK)
#define HS_LANES(j) for (int j = 0; j < HS_CHUNK; j++)
/* The same walk as one flat loop; gcc vectorises simple bodies better so. */
#define HS_FOR_CHUNKS(i, n) for (int i = 0, i##_end = HS_ROUND(n); i < i##_end; i++)

/* A row lock, held only while one task (or block) adds its row (or part) into S. */
static inline void hs_lock(char *l) {
    while (__atomic_test_and_set(l, __ATOMIC_ACQUIRE)) sched_yield();
}
static inline void hs_unlock(char *l) { __atomic_clear(l, __ATOMIC_RELEASE); }

static inline int hs_min(int a, int b) { return a < b ? a : b; }
static inline int hs_max(int a, int b) { return a > b ? a : b; }

/* Min and max of a row over [x - 1/2, x + 1/2] (Birchfield-Tomasi), edges
   replicated. */
static inline void hs_bt_bounds(const uint8_t *restrict row, int n,
                                uint8_t *restrict lo, uint8_t *restrict hi) {
    if (n <= 0) return;
    if (n == 1) { lo[0] = hi[0] = row[0]; return; }
    for (int x = 1; x < n - 1; x++) {
        int v = row[x], vl = (v + row[x - 1]) >> 1, vr = (v + row[x + 1]) >> 1;
        lo[x] = (uint8_t)hs_min(hs_min(vl, vr), v);
        hi[x] = (uint8_t)hs_max(hs_max(vl, vr), v);
    }
    int v = row[0], vr = (v + row[1]) >> 1;
    lo[0] = (uint8_t)hs_min(vr, v);
    hi[0] = (uint8_t)hs_max(vr, v);
    v = row[n - 1];
    int vl = (v + row[n - 2]) >> 1;
    lo[n - 1] = (uint8_t)hs_min(vl, v);
    hi[n - 1] = (uint8_t)hs_max(vl, v);
}

/* out[i] = row[clamp(P + W - 1 - i, 0, W - 1)] for i in [0, n): the row reversed,
   with P copies of its last sample before and its first sample repeated after. */
static inline void hs_reverse_padded(const uint8_t *restrict row, int W, int P, int n,
                                     uint8_t *restrict out) {
    int i = 0;
    for (; i < P && i < n; i++) out[i] = row[W - 1];
    for (; i < P + W && i < n; i++) out[i] = row[P + W - 1 - i];
    for (; i < n; i++) out[i] = row[0];
}

static inline uint8_t hs_max_u8(uint8_t a, uint8_t b) { return a > b ? a : b; }
static inline uint8_t hs_min_u8(uint8_t a, uint8_t b) { return a < b ? a : b; }

/* Birchfield-Tomasi: min(max(0, u - v1, v0 - u), max(0, v - u1, u0 - v)), where [v0, v1]
   and [u0, u1] are the samples' half-pixel ranges (v0 <= v1, u0 <= u1). Since the range is
   ordered, the distance of u from it is max(u, v0) - min(u, v1): three operations where
   two saturating subtractions and their maximum take nine (gcc 12 spells each such
   subtraction in four). */
static inline uint8_t hs_bt_u8(uint8_t u, uint8_t u0, uint8_t u1,
                               uint8_t v, uint8_t v0, uint8_t v1) {
    uint8_t c0 = (uint8_t)(hs_max_u8(u, v0) - hs_min_u8(u, v1));
    uint8_t c1 = (uint8_t)(hs_max_u8(v, u0) - hs_min_u8(v, u1));
    return hs_min_u8(c0, c1);
}

/* o[i] = sum over the K channels of BT(u_k; v_k[i]), channels [cn, K) shifted
   right by 2: Birchfield-Tomasi with the right samples' half-pixel bounds v0/v1
   and the left sample's u0/u1. Channel k's right samples start at v + k * vs
   and its left sample is u[k * us]. One pass over the band with the channels
   inside, so a pixel pays one loop, not one per channel; callers pass K and cn
   as constants so that the channel loop unrolls. All in 8 bits, summed in 16. Chunked. */
static inline void hs_bt_cost(uint16_t *restrict o, const uint8_t *restrict v,
                              const uint8_t *restrict v0, const uint8_t *restrict v1,
                              ptrdiff_t vs, const uint8_t *restrict u,
                              const uint8_t *restrict u0, const uint8_t *restrict u1,
                              ptrdiff_t us, int K, int cn, int n) {
    for (int c = 0; c < n; c += HS_BT_CHUNK) {
        uint16_t acc[HS_BT_CHUNK];
        for (int j = 0; j < HS_BT_CHUNK; j++) acc[j] = 0;
        /* unrolled, so that the sums stay in registers across the channels (gcc leaves a
           loop of this size rolled, its sums on the stack) */
#pragma GCC unroll 8
        for (int k = 0; k < K; k++) {
            const uint8_t U = u[k * us], U0 = u0[k * us], U1 = u1[k * us];
            const uint8_t *restrict a = v + k * vs + c, *restrict a0 = v0 + k * vs + c,
                          *restrict a1 = v1 + k * vs + c;
            if (k < cn) {
                for (int j = 0; j < HS_BT_CHUNK; j++)
                    acc[j] = (uint16_t)(acc[j] + hs_bt_u8(U, U0, U1, a[j], a0[j], a1[j]));
            } else {
                for (int j = 0; j < HS_BT_CHUNK; j++)
                    acc[j] = (uint16_t)(acc[j] + (hs_bt_u8(U, U0, U1, a[j], a0[j], a1[j]) >> 2));
            }
        }
        uint16_t *restrict oc = o + c;
        for (int j = 0; j < HS_BT_CHUNK; j++) oc[j] = acc[j];
    }
}

/* Running window sums: a window's sum is its neighbour's plus the entry that
   enters minus the one that leaves. 16-bit sums wrap, which is exact here since
   every true sum fits. Chunked. */
static inline void hs_slide_u16(uint16_t *restrict o, const uint16_t *restrict prev,
                                const uint16_t *restrict in, const uint16_t *restrict out, int n) {
    HS_FOR_CHUNKS(i, n) o[i] = (uint16_t)(prev[i] + in[i] - out[i]);
}

static inline void hs_slide_i32(int32_t *restrict o, const int32_t *restrict prev,
                                const uint16_t *restrict in, const uint16_t *restrict out, int n) {
    HS_FOR_CHUNKS(i, n) o[i] = prev[i] + in[i] - out[i];
}

/* The loop below writes shared output and so runs exactly n. o = saturate_u16(a * scale +
   0.5); returns the largest entry written (0 where n is 0). */
static inline int hs_store_scaled(uint16_t *restrict o, const int32_t *restrict a,
                                  float scale, int n) {
    int m = 0;
    for (int i = 0; i < n; i++) {
        float v = (float)a[i] * scale + 0.5f;
        const int s = v < 65535.0f ? (int32_t)v : 65535;
        o[i] = (uint16_t)s;
        m = s > m ? s : m;
    }
    return m;
}

/* Entries that every neighbour band Lq given to a path step must have readable
   before and after it (its buffer's padding, or the bands beside it). */
#define HS_PAD 48

#define HS_T uint16_t
#define HS_FN(name) name##_u16
#include "_sgbmp_path.h"
#undef HS_T
#undef HS_FN
#define HS_T uint32_t
#define HS_FN(name) name##_u32
#include "_sgbmp_path.h"
#undef HS_T
#undef HS_FN

/* o[x] = row[x * cn + c]: channel c of a row of interleaved pixels, as a plane. */
static inline void hs_channel(const uint8_t *restrict row, int cn, int c, int W,
                              uint8_t *restrict o) {
    if (cn == 1) { memcpy(o, row, (size_t)W); return; }
    if (cn == 3) { for (int x = 0; x < W; x++) o[x] = row[3 * x + c]; return; }
    for (int x = 0; x < W; x++) o[x] = row[x * cn + c];
}

/* The pre-filter's derivative of row b from the rows a above and c below it: the 3x3 Sobel
   x-derivative clipped to [-ftzero, ftzero] and shifted by ftzero; the first and last
   columns hold ftzero, as OpenCV leaves them. */
static inline void hs_sobel_x(const uint8_t *restrict a, const uint8_t *restrict b,
                              const uint8_t *restrict c, int W, int ftzero,
                              uint8_t *restrict o) {
    for (int x = 1; x < W - 1; x++) {
        int d = (a[x + 1] - a[x - 1]) + 2 * (b[x + 1] - b[x - 1]) + (c[x + 1] - c[x - 1]);
        d = d < -ftzero ? -ftzero : (d > ftzero ? ftzero : d);
        o[x] = (uint8_t)(d + ftzero);
    }
    o[0] = (uint8_t)ftzero;
    o[W - 1] = (uint8_t)ftzero;
}

/* One row of band_ranges (see there), branch-free so that it vectorises: y and sigma are
   clamped to +-big before their casts, so that no cast overflows, and a pixel without a
   finite y and sigma (or every pixel, unguided, where y and sigma are not read) gets
   [dmin, dmax). */
static inline void hs_band_row(const float *restrict y, const float *restrict sigma, int guided,
                               double lambda_b, int max_band, int dmin, int dmax, double big,
                               int W, int32_t *restrict lo, int32_t *restrict hi) {
    if (!guided) {  /* apart, so that the loop below loads unconditionally (NEON has no
                       masked loads) */
        for (int x = 0; x < W; x++) {
            lo[x] = hs_max(dmin, x - W + 1);
            hi[x] = hs_max(lo[x], hs_min(dmax, x + 1));
        }
        return;
    }
    /* guided */
    for (int x = 0; x < W; x++) {
        double yv = y[x], sv = sigma[x];
        const int ok = yv - yv == 0 && sv - sv == 0;  /* both finite */
        yv = ok ? yv : 0.0;
        sv = ok ? sv * lambda_b : 0.0;
        yv = yv < -big ? -big : (yv > big ? big : yv);
        sv = sv < 0 ? 0 : (sv > big ? big : sv);
        int a = (int)floor(yv - sv), b = (int)ceil(yv + sv) + 1;
        const int c = (int)rint(yv) - max_band / 2;
        const int wide = b - a > max_band;
        a = wide ? c : a;
        b = wide ? c + max_band : b;
        a = ok ? hs_min(hs_max(a, dmin), dmax) : dmin;
        b = ok ? hs_min(hs_max(b, dmin), dmax) : dmax;
        a = hs_max(a, x - W + 1);
        b = hs_min(b, x + 1);
        lo[x] = a;
        hi[x] = hs_max(a, b);
    }
}

/* A non-negative float's bit pattern: such floats order as their patterns do,
   so comparing patterns is an integer comparison. */
static inline int32_t hs_bits(float f) {
    int32_t v;
    memcpy(&v, &f, sizeof v);
    return v;
}

/* exp(t) for t <= 0, within an ulp of the true value (glibc's exp is within one too), in a
   form that vectorises (no table, no branch): t = k ln 2 + r with |r| <= ln(2) / 2, exp(r)
   by its Taylor series to r^13 (whose remainder is below 1e-17), and 2^k put into the
   exponent bits. k comes from rounding t / ln 2 by the magic number 1.5 * 2^52, whose low
   bits then hold it. Below -700 the value is that of -700, about 1e-304; NaN stays NaN. */
static inline double hs_exp_neg(double t) {
    t = t < -700.0 ? -700.0 : t;
    const double M = 0x1.8p52;
    const double z = t * 0x1.71547652b82fep0 + M;  /* t log2(e) + M */
    const double k = z - M;
    const double r = (t - k * 0x1.62e42fefa3800p-1) - k * 0x1.ef35793c7673p-45;  /* ln 2 */
    double p = 1.0 / 6227020800.0;
    p = p * r + 1.0 / 479001600.0;
    p = p * r + 1.0 / 39916800.0;
    p = p * r + 1.0 / 3628800.0;
    p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0;
    p = p * r + 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    uint64_t u;
    memcpy(&u, &z, sizeof u);
    u = (u + 1023) << 52;  /* the low bits hold k, from -1010 to 0 */
    double s;
    memcpy(&s, &u, sizeof s);
    return p * s;
}

/* The prior's weights where its two walks start, for a row of W pixels with bands [lo, hi)
   and guide y, sigma: the upper walk from d = max(ceil(y), lo) with exp(-lambda_d (d - y) /
   sigma), the lower one from d = min(ceil(y) - 1, hi - 1) with exp(-lambda_d (y - d) /
   sigma), each step's factor exp(-lambda_d / sigma). All the row's exponentials in one
   vectorised loop, not three calls of exp a pixel. The walks' first indices into the band go
   to first (the upper walk; n where it is empty) and last (the lower one; -1 where empty).
   Pixels without a prior (a guide that is not finite, or sigma <= 0) get values that are
   never read. */
static inline void hs_prior_starts(const float *restrict y, const float *restrict sigma,
                                   const int32_t *restrict lo, const int32_t *restrict hi,
                                   double lambda_d, int W, double *restrict up,
                                   double *restrict down, double *restrict ratio,
                                   int32_t *restrict first, int32_t *restrict last) {
    for (int x = 0; x < W; x++) {
        const double yp = y[x], sp = sigma[x], c = ceil(yp);
        const double d = c > lo[x] ? c : lo[x], d1 = c - 1 < hi[x] - 1 ? c - 1 : hi[x] - 1;
        up[x] = hs_exp_neg(-lambda_d * (d - yp) / sp);
        down[x] = hs_exp_neg(-lambda_d * (yp - d1) / sp);
        ratio[x] = hs_exp_neg(-lambda_d / sp);
        /* clamped to the band before the cast, which a far y would overflow (a NaN y has
           already become a band edge above) */
        first[x] = (int32_t)(d < hi[x] ? d : hi[x]) - lo[x];
        last[x] = (int32_t)(d1 > lo[x] - 1 ? d1 : lo[x] - 1) - lo[x];
    }
}

/* The prior's walks over a band of S (n entries): w(d) = 1 - lambda_s * e(d), where e is
   geometric in d on each side of y: up from index i (e, times ratio each step) and down
   from index x1 (e2). Writes the weighted costs Sw and returns the index of their least,
   the lowest of equal ones, as OpenCV's winner-take-all breaks ties. The two chains are
   independent, so walking them side by side hides each one's multiplication latency.
   Each keeps its least as a bit pattern (such positive floats order as their patterns do)
   without a branch: the winner's index is data and would mispredict. The upper walk keeps
   the first of equal values, the lower one (walking down) the last. */
static inline int hs_prior_walk(const uint16_t *restrict Sp, int n, int i, int x1, double e,
                                double e2, double ratio, double lambda_s,
                                float *restrict Sw) {
    int32_t mA = INT32_MAX, mB = INT32_MAX;
    int bA = 0, bB = 0;
#define HS_UP do { \
        const float f = (float)(Sp[i] * (1.0 - lambda_s * e)); \
        const int32_t v = hs_bits(f); \
        Sw[i] = f; \
        bA = v < mA ? i : bA; \
        mA = v < mA ? v : mA; \
        e = e * ratio; \
        i++; \
    } while (0)
#define HS_DOWN do { \
        const float f = (float)(Sp[x1] * (1.0 - lambda_s * e2)); \
        const int32_t v = hs_bits(f); \
        Sw[x1] = f; \
        bB = v <= mB ? x1 : bB; \
        mB = v <= mB ? v : mB; \
        e2 = e2 * ratio; \
        x1--; \
    } while (0)
    while (i < n && x1 >= 0) { HS_UP; HS_DOWN; }
    while (i < n) HS_UP;
    while (x1 >= 0) HS_DOWN;
#undef HS_UP
#undef HS_DOWN
    return mA < mB ? bA : bB;
}

/* A row's disparities in 1/16 px out of its winners: won[x] the winning disparity, or
   `none`, and sm, sc, sp the weighted costs one below, at and one above it (all 0 at a band's
   end, which adds nothing), refined by OpenCV's parabola. Done a row at a time, after the
   winners, because the division then vectorises: one a pixel, behind the walks, left its
   latency in every pixel's path. */
static inline void hs_subpixel_row(const int32_t *restrict won, const float *restrict sm,
                                   const float *restrict sc, const float *restrict sp,
                                   int32_t none, int invalid, int W, int16_t *restrict disp) {
    for (int x = 0; x < W; x++) {
        const double m = sm[x], c = sc[x], p = sp[x];
        double den = m + p - 2 * c;
        den = den < 1 ? 1 : den;
        const int w = won[x] == none ? 0 : won[x];  /* none * 16 could overflow */
        const int d = w * 16 + (int)(((m - p) * 16 + den) / (den * 2));
        disp[x] = (int16_t)(won[x] == none ? invalid : d);
    }
}

/* The first index of the least of a[0..n), n >= 1 (as OpenCV's winner-take-all
   breaks ties): a vectorised minimum, then a search for it, a chunk at a time (each chunk's
   test vectorised) up to the chunk that holds it, then within that chunk. */
static inline int hs_argmin_u16(const uint16_t *restrict a, int n) {
    int m = 65536;
    for (int i = 0; i < n; i++) m = a[i] < m ? a[i] : m;
    int c = 0;
    for (; c + HS_CHUNK <= n; c += HS_CHUNK) {
        /* the chunk's least: a reduction, which gcc vectorises (an "any equal" it does not) */
        int cm = 65536;
#pragma GCC unroll 1
        HS_LANES(j) cm = a[c + j] < cm ? a[c + j] : cm;
        if (cm == m) break;
    }
    for (int i = c; i < n; i++) if (a[i] == m) return i;
    return 0;
}

/* The least of a[i] over the i of [0, n) more than one away from `best`, or
   65536 where there is none: two plain minima, either side of the winner's three entries,
   each of which vectorises (one loop with the test inside ran scalar in the module). */
static inline int hs_min_apart_u16(const uint16_t *restrict a, int n, int best) {
    int m = 65536;
    for (int i = 0; i < best - 1; i++) m = a[i] < m ? a[i] : m;
    for (int i = best + 2; i < n; i++) m = a[i] < m ? a[i] : m;
    return m;
}

/* a = min(a, lo), b = max(b, hi) over the non-empty ranges [lo, hi) of a row: one row of
   the window's hull in dilate_ranges, branch-free so it vectorises. */
static inline void hs_hull_row(const int32_t *restrict lo, const int32_t *restrict hi,
                               int32_t *restrict a, int32_t *restrict b, int n) {
    for (int i = 0; i < n; i++) {
        int ok = hi[i] > lo[i];
        a[i] = hs_min(a[i], ok ? lo[i] : HS_INF);
        b[i] = hs_max(b[i], ok ? hi[i] : -HS_INF);
    }
}

/* a[x] = min over colA[x - r .. x + r] and b[x] = max over colB[x - r .. x + r], the
   window cut at the row's ends: one row of dilate_ranges' horizontal hull. colA and colB
   are scratch and are overwritten. The 2r end columns go first, each over its window.
   Then colA[x] becomes the least of colA[x .. x + p) for doubling p, one vectorised pass
   a doubling, and two such spans cover each interior window. */
static inline void hs_window_hull(int32_t *restrict colA, int32_t *restrict colB,
                                  int32_t *restrict a, int32_t *restrict b, int n, int r) {
    for (int x = 0; x < n; x++) {
        if (x == r && n - r > r) {  /* skip the interior */
            x = n - r - 1;
            continue;
        }
        int lo = HS_INF, hi = -HS_INF;
        for (int k = hs_max(0, x - r); k < hs_min(n, x + r + 1); k++) {
            lo = hs_min(lo, colA[k]);
            hi = hs_max(hi, colB[k]);
        }
        a[x] = lo; b[x] = hi;
    }
    int p = 1;
    for (; 2 * p <= 2 * r + 1; p *= 2)
        for (int x = 0; x + p < n; x++) {  /* spans cut at the row's end stay exact */
            colA[x] = hs_min(colA[x], colA[x + p]);
            colB[x] = hs_max(colB[x], colB[x + p]);
        }
    for (int x = r; x < n - r; x++) {
        a[x] = hs_min(colA[x - r], colA[x + r - p + 1]);
        b[x] = hs_max(colB[x - r], colB[x + r - p + 1]);
    }
}

/* The machine's integer rate, for bench/sgbmp.py --profile: o = min(o + a, b) + c, three
   operations per element, over n elements that stay in cache. */
static inline void hs_rate_i32(int32_t *restrict o, const int32_t *restrict a,
                               const int32_t *restrict b, int c, int n) {
    for (int i = 0; i < n; i++) o[i] = hs_min(o[i] + a[i], b[i]) + c;
}

static inline void hs_rate_i16(int16_t *restrict o, const int16_t *restrict a,
                               const int16_t *restrict b, int c, int n) {
    const int16_t c16 = (int16_t)c;
    for (int i = 0; i < n; i++) {  /* truncated to 16 bits at each step: 16-bit lanes */
        int16_t s = (int16_t)(o[i] + a[i]);
        o[i] = (int16_t)((s < b[i] ? s : b[i]) + c16);
    }
}

#endif
