"""A slow, plain numpy transcription of SGBM's cost and path recursion.

Written from Hirschmuller (2005) and OpenCV's documented StereoSGBM conventions,
independently of the Cython kernels, so the tests can compare them entry by
entry on small inputs.
"""
import numpy as np

INF = 1 << 28


def bt_bounds(row):
    """Min and max of a 1-D signal over [x - 1/2, x + 1/2] (edges replicate)."""
    row = row.astype(np.int32)
    left = np.concatenate([row[:1], row[:-1]])
    right = np.concatenate([row[1:], row[-1:]])
    vl = (row + left) >> 1
    vr = (row + right) >> 1
    return np.minimum(np.minimum(vl, vr), row), np.maximum(np.maximum(vl, vr), row)


def pixel_costs(featL, featR, cn, dmin, dmax):
    """Dense BT cost (H, W, dmax - dmin) of (H, 2cn, W) feature images.

    The right row is extended by replication beyond its ends before its BT
    bounds are taken, as a matcher that may look outside the image must.
    """
    H, K, W = featL.shape
    D = dmax - dmin
    pad_lo = max(0, dmax) + 2
    pad_hi = max(0, -dmin) + 2
    out = np.zeros((H, W, D), np.int32)
    xs = np.arange(W)[:, None]
    ds = np.arange(dmin, dmax)[None, :]
    j = xs - ds + pad_lo
    for y in range(H):
        for k in range(K):
            sh = 0 if k < cn else 2
            u = featL[y, k].astype(np.int32)
            u0, u1 = bt_bounds(featL[y, k])
            ext = featR[y, k][np.clip(np.arange(-pad_lo, W + pad_hi), 0, W - 1)]
            v0e, v1e = bt_bounds(ext)
            v, v0, v1 = ext.astype(np.int32)[j], v0e[j], v1e[j]
            c0 = np.maximum(np.maximum(0, u[:, None] - v1), v0 - u[:, None])
            c1 = np.maximum(np.maximum(0, v - u1[:, None]), u0[:, None] - v)
            out[y] += np.minimum(c0, c1) >> sh
    return out


def block_costs(featL, featR, cn, dmin, dmax, radius, scale):
    """Window sums of :func:`pixel_costs`, borders replicated, scaled and saturated to uint16."""
    c = pixel_costs(featL, featR, cn, dmin, dmax)
    H, W, _ = c.shape
    pad = np.pad(c, ((radius, radius), (radius, radius), (0, 0)), mode="edge")
    acc = np.zeros_like(c, dtype=np.int64)
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            acc += pad[dy:dy + H, dx:dx + W]
    return np.minimum((acc * np.float32(scale) + 0.5).astype(np.int64), 65535)


def directions(paths):
    """Offsets (dy, dx) of the previous pixel q along each path."""
    if paths == 4:
        return [(0, -1), (0, 1), (-1, 0), (1, 0)]
    return [(0, -1), (0, 1), (-1, -1), (-1, 0), (-1, 1), (1, -1), (1, 0), (1, 1)]


def aggregate(C, lo, hi, P1, P2, paths):
    """Summed path costs; C, the result and the bands are dicts {(y, x): array}."""
    H, W = lo.shape
    S = {k: np.zeros(len(v), np.int64) for k, v in C.items()}
    for dy, dx in directions(paths):
        ys = range(H) if dy <= 0 else range(H - 1, -1, -1)
        xs = list(range(W)) if dx <= 0 else list(range(W - 1, -1, -1))
        L = {}
        for y in ys:
            for x in xs:
                if (y, x) not in C:
                    continue
                c = C[(y, x)].astype(np.int64)
                q = (y + dy, x + dx)
                if q not in L:
                    L[(y, x)] = c
                    continue
                Lq = L[q]
                minq = Lq.min()

                def at(d):
                    i = d - lo[q]
                    return Lq[i] if 0 <= i < len(Lq) else INF

                out = np.empty_like(c)
                for i, d in enumerate(range(lo[y, x], hi[y, x])):
                    m = min(at(d), min(at(d - 1), at(d + 1)) + P1, minq + P2)
                    out[i] = c[i] + m - minq
                L[(y, x)] = out
        for k in S:
            S[k] += L[k]
    return {k: np.minimum(v, 65535) for k, v in S.items()}


def prior_winners(S, lo, hi, y, sigma, lambda_s, lambda_d):
    """Winner-take-all over each band of the cost weighted by the prior,
    S * (1 - lambda_s * exp(-lambda_d * |d - y| / sigma)), rounded to float32 as the matcher
    keeps it, ties to the lowest disparity, with OpenCV's parabolic sub-pixel fit in 1/16 px
    (none at a band's ends). S is a dict {(y, x): array}; returns fixed-point disparities."""
    H, W = lo.shape
    disp = np.zeros((H, W), np.int64)
    for (r, c), s in S.items():
        d = np.arange(lo[r, c], hi[r, c], dtype=np.float64)
        w = 1 - lambda_s * np.exp(-lambda_d * np.abs(d - np.float64(y[r, c])) / np.float64(sigma[r, c]))
        f = (s.astype(np.float64) * w).astype(np.float32).astype(np.float64)
        b = int(np.argmin(f))
        m, cc, p = (f[b - 1], f[b], f[b + 1]) if 0 < b < len(f) - 1 else (0.0, 0.0, 0.0)
        den = max(m + p - 2 * cc, 1.0)
        disp[r, c] = (b + lo[r, c]) * 16 + int(np.trunc(((m - p) * 16 + den) / (den * 2)))
    return disp
