/* The SGM path loops for one type of path cost, included by _sgbmp_loops.h once for each:
   HS_T is the type (uint16_t or uint32_t) and HS_FN(name) names the functions. The
   aggregation runs in 16 bits where every cost it can meet fits (aggregate in _sgbmp.pyx
   decides), which halves its memory traffic and doubles the lanes a vector holds; 32 bits
   is the fallback. Path costs are never negative, so both are unsigned: a lane outside a
   band is masked by OR-ing all ones into it, a form gcc vectorises in 16-bit lanes. */

/* One lane of the recursion below, from q's entries at d - 1, d and d + 1 (inf outside its
   band): C(p, d) + min(L(q, d), L(q, d +- 1) + P1, delta) - min L(q), delta = min L(q) + P2. */
static inline HS_T HS_FN(hs_lane)(HS_T am, HS_T a0, HS_T ap, uint16_t c, HS_T p1, HS_T delta,
                                  HS_T mq) {
    HS_T m = (HS_T)((am < ap ? am : ap) + p1);
    m = a0 < m ? a0 : m;
    m = m < delta ? m : delta;
    return (HS_T)(c + (HS_T)(m - mq));
}

/* L, or all ones for a lane past the band (index >= n), for the band's running minimum: an OR,
   which gcc reduces in 16-bit lanes where it cannot reduce the conditional form. */
static inline HS_T HS_FN(hs_in_band)(HS_T L, HS_T lane, HS_T n) {
    return (HS_T)(L | (HS_T) - (HS_T)(lane >= n));
}

/* One step of the SGM recursion from neighbour q to pixel p:
     L(p,d) = C(p,d) + min(L(q,d), L(q,d+-1) + P1, min L(q) + P2) - min L(q)
   where L(q, .) outside q's band counts as `inf` and the P2 jump from q's minimum always
   applies. With no neighbour (n_q <= 0) the path starts: L = C. Writes Lp (chunked) and
   returns min_d L(p, d) over the band. `inf` must be at least min L(q) + P2 and at most the
   type's maximum less P1; then no sum below wraps. tmp needs HS_ROUND(n_p + 2) + HS_CHUNK
   entries; Lq must have HS_PAD readable entries before and after its band, and bands must
   be narrower than the type's range less 2 HS_PAD (the lane indices are HS_T too). */
static inline int HS_FN(hs_path_step)(const uint16_t *restrict Cp, int lo_p, int n_p,
                                      const HS_T *restrict Lq, int lo_q, int n_q, int minq,
                                      int P1, int P2, HS_T inf, HS_T *restrict tmp,
                                      HS_T *restrict Lp) {
    const HS_T np = (HS_T)n_p, p1 = (HS_T)P1, mq = (HS_T)minq;
    HS_T best = (HS_T)~(HS_T)0;
    if (n_q <= 0) {
        HS_CHUNKS(c, n_p) {
            const uint16_t *restrict cc = Cp + c;
            HS_T *restrict lc = Lp + c;
            const HS_T c0 = (HS_T)c;
            HS_LANES(j) {
                lc[j] = cc[j];
                const HS_T v = HS_FN(hs_in_band)(cc[j], (HS_T)(c0 + j), np);
                best = best < v ? best : v;
            }
        }
        return (int)best;
    }
    const HS_T delta = (HS_T)(minq + P2);
    const int shift = lo_p - lo_q;  /* L(p's d) sits at Lq[shift + (d - lo_p)] */
    if (shift - 1 >= -HS_PAD && shift + HS_ROUND(n_p) + 1 <= n_q + HS_PAD) {
        /* Read q's band in place, the entries outside it masked to inf: every read stays
           within the padding, and no freshly stored copy is read back (a load across
           recent stores stalls the pipeline). */
        const HS_T last = (HS_T)(n_q - 1);
        HS_CHUNKS(c, n_p) {
            const HS_T *restrict qc = Lq + shift + c;
            const uint16_t *restrict cc = Cp + c;
            HS_T *restrict lc = Lp + c;
            if (shift + c >= 1 && shift + c + HS_CHUNK + 1 <= n_q && c + HS_CHUNK <= n_p) {
                /* A chunk inside p's band whose reads, and the entries beside them, lie inside
                   q's: no masks (most of a wide band's chunks; the same values). Not
                   unrolled first: gcc then vectorises the lanes as a loop, where unrolled
                   it finds their shared loads unprofitable. */
#pragma GCC unroll 1
                HS_LANES(j) {
                    const HS_T L = HS_FN(hs_lane)(qc[j - 1], qc[j], qc[j + 1], cc[j], p1, delta,
                                                  mq);
                    lc[j] = L;
                    best = best < L ? best : L;
                }
                continue;
            }
            const HS_T i0 = (HS_T)(shift + c), c0 = (HS_T)c;
            HS_LANES(j) {
                /* 0 <= i < n_q as one unsigned comparison */
                const HS_T i = (HS_T)(i0 + j);
                /* loaded unconditionally (the padding is readable): a conditional load
                   would need the masked loads that NEON lacks */
                const HS_T vm = qc[j - 1], v0 = qc[j], vp = qc[j + 1];
                const HS_T am = (HS_T)(i - 1) <= last ? vm : inf;
                const HS_T a0 = i <= last ? v0 : inf;
                const HS_T ap = (HS_T)(i + 1) <= last ? vp : inf;
                const HS_T L = HS_FN(hs_lane)(am, a0, ap, cc[j], p1, delta, mq);
                lc[j] = L;
                const HS_T v = HS_FN(hs_in_band)(L, (HS_T)(c0 + j), np);
                best = best < v ? best : v;
            }
        }
        return (int)best;
    }
    /* Bands far apart: tmp[i + 1] holds L(q, lo_p + i) for i in [-1, n_p]; the rest is inf */
    int lo_i = hs_max(lo_q, lo_p - 1);
    int hi_i = hs_min(lo_q + n_q, lo_p + n_p + 1);
    if (hi_i < lo_i) { lo_i = lo_p + n_p + 1; hi_i = lo_i; }  /* no overlap */
    /* The copy is chunked: it may read past q's band (its padding) and write past the
       overlap, which the inf tail then covers up to n_p + 2; lanes past that only feed
       lanes past n_p. */
    for (int i = 0; i < lo_i - lo_p + 1; i++) tmp[i] = inf;
    {
        HS_T *restrict t = tmp + (lo_i - lo_p + 1);
        const HS_T *restrict q = Lq + (lo_i - lo_q);
        HS_CHUNKS(c, hi_i - lo_i) {
            HS_T *restrict tc = t + c;
            const HS_T *restrict qc = q + c;
            HS_LANES(j) tc[j] = qc[j];
        }
    }
    for (int i = hi_i - lo_p + 1; i < n_p + 2; i++) tmp[i] = inf;
    HS_CHUNKS(c, n_p) {
        const HS_T *restrict tc = tmp + c;
        const uint16_t *restrict cc = Cp + c;
        HS_T *restrict lc = Lp + c;
        const HS_T c0 = (HS_T)c;
        HS_LANES(j) {
            const HS_T L = HS_FN(hs_lane)(tc[j], tc[j + 1], tc[j + 2], cc[j], p1, delta, mq);
            lc[j] = L;
            const HS_T v = HS_FN(hs_in_band)(L, (HS_T)(c0 + j), np);
            best = best < v ? best : v;
        }
    }
    return (int)best;
}

/* a + b saturated at the type's maximum, then at 65535: exact sums for S, whose entries are
   16-bit, since for costs that are never negative saturating each addition in turn gives
   the saturated total. */
static inline uint16_t HS_FN(hs_sat16)(uint16_t a, HS_T b) {
    HS_T v = (HS_T)(a + b);
    v = v < b ? (HS_T)~(HS_T)0 : v;
    return (uint16_t)(v < 65535 ? v : 65535);
}

/* S = saturate_u16(a + b) over one band: the horizontal pass's two directions, stored (the
   pass is S's first writer). Chunked where `room` (the row's entries from this band on)
   allows, so that a band pays no scalar tail: the stores past n land on the row's next
   bands, which are stored after it. Never past the row, which another thread may store. */
static inline void HS_FN(hs_store_sum2)(uint16_t *restrict S, const HS_T *restrict a,
                                        const HS_T *restrict b, int n, int room) {
    if (HS_ROUND(n) <= room) {
        HS_CHUNKS(c, n) {
            uint16_t *restrict sc = S + c;
            const HS_T *restrict ac = a + c, *restrict bc = b + c;
            HS_LANES(j) {
                HS_T v = (HS_T)(ac[j] + bc[j]);
                v = v < bc[j] ? (HS_T)~(HS_T)0 : v;
                sc[j] = (uint16_t)(v < 65535 ? v : 65535);
            }
        }
    } else {
        for (int i = 0; i < n; i++) {
            HS_T v = (HS_T)(a[i] + b[i]);
            v = v < b[i] ? (HS_T)~(HS_T)0 : v;
            S[i] = (uint16_t)(v < 65535 ? v : 65535);
        }
    }
}

/* S = saturate_u16(S + a [+ b + c]); b and c are both NULL or both set. */
static inline void HS_FN(hs_add_sat3)(uint16_t *restrict S, const HS_T *restrict a,
                                      const HS_T *restrict b, const HS_T *restrict c, int n) {
    if (b == NULL) {
        for (int i = 0; i < n; i++) S[i] = HS_FN(hs_sat16)(S[i], a[i]);
    } else {
        for (int i = 0; i < n; i++)
            S[i] = HS_FN(hs_sat16)(HS_FN(hs_sat16)(HS_FN(hs_sat16)(S[i], a[i]), b[i]), c[i]);
    }
}
