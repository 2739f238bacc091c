"""Point-to-plane error of a point cloud against a reference scan (the paper's Fig. 7 check).

For every predicted point: the reference points within ``radius`` (a
:class:`scipy.spatial.cKDTree`), a plane fitted to them by PCA, and the absolute distance of the
point to that plane. A point with fewer than :data:`MIN_NEIGHBOURS` reference points within the
radius is unmatched (NaN), never a zero error.

A survey scanner puts thousands of points in a 0.05 m ball; gathering all of them for a million
predicted points would take minutes and gigabytes. The reference is therefore shuffled once, so
that each prefix of it is a uniform random sample. A ball holding more than :data:`FIT_POINTS`
points is fitted from the longest of the prefixes of 1/8, 1/16, 1/32, ... of the scan that leaves
fewer than ``FIT_POINTS`` of them (17 to 63): the same ball, a uniform sample of its points, so
the same plane up to the scan noise over 4 (1 mm noise: 0.25 mm, in quadrature with the errors
measured). Where even the 1/8 prefix leaves 16 or fewer of a ball holding more than
``FIT_POINTS``, its ``FIT_POINTS`` nearest points are fitted instead. Balls with at most ``FIT_POINTS`` points use
every one of them, exactly as the paper does. (No 1/2 and 1/4 prefixes: their KD-trees would cost
as much to build as the full one, for the few balls that need them.)
"""
from __future__ import annotations

import logging
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

_log = logging.getLogger(__name__)

#: Fewer reference points than this within the radius: no plane, the point is unmatched.
MIN_NEIGHBOURS = 3
#: Most reference points one plane is fitted to (see the module docstring).
FIT_POINTS = 64
#: Predicted points per batch: bounds the (batch, FIT_POINTS, 3) float64 gather at 25 MiB.
BATCH = 16384
#: A plane needs two directions of spread: the second PCA eigenvalue must exceed this share of
#: the largest, otherwise the neighbours lie on a line (a scan line) and the point is unmatched.
_COLLINEAR = 1e-10


def check_cloud(points, name):
    """An (N, 3) float64 copy of ``points``; ``name`` (for example ``"predicted cloud"`` or a
    file name) starts the error messages.

    Raises
    ------
    ValueError
        If ``points`` is not (N, 3) numeric.
    ConfigError
        If it is empty or holds a non-finite coordinate.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got shape {p.shape}")
    if p.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be numeric, got {p.dtype}; convert it to float64")
    if len(p) == 0:
        raise ConfigError(f"{name}: empty cloud (no points)")
    bad = ~np.isfinite(p).all(1)
    if bad.any():
        raise ConfigError(f"{name}: {int(bad.sum())} of {len(p)} points are not finite (NaN or "
                          f"inf), the first at row {int(np.argmax(bad))}; remove them first")
    return np.ascontiguousarray(p, np.float64)


def check_radius(radius):
    """``radius`` as a float; ValueError unless it is a finite distance > 0 (m)."""
    if isinstance(radius, bool) or not isinstance(radius, (int, float, np.floating)) \
            or not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"radius must be a finite distance > 0 (m), got {radius!r}")
    return float(radius)


@dataclass(frozen=True)
class Planes:
    """Local planes fitted for a batch of query points (all arrays have the batch's length).

    Attributes
    ----------
    centroid, normal : (B, 3) float64 ndarray
        A point of the plane and its unit normal (sign arbitrary); NaN where not ``ok``.
    fitted : (B,) int64 ndarray
        Reference points the plane was fitted to.
    neighbours : (B,) int64 ndarray
        Reference points within the radius: exact where ``fitted`` used them all, otherwise
        estimated from the sample (``fitted`` times the sampling factor).
    ok : (B,) bool ndarray
        A plane was found (at least :data:`MIN_NEIGHBOURS` points, not all on a line).
    variation : (B,) float64 ndarray
        Surface variation, the smallest PCA eigenvalue over their sum: 0 on a plane, about
        0.1 on a right-angled edge, 1/3 at most (Pauly et al. 2002); NaN where not ``ok``.
    """

    centroid: np.ndarray
    normal: np.ndarray
    fitted: np.ndarray
    neighbours: np.ndarray
    ok: np.ndarray
    variation: np.ndarray


class ReferenceIndex:
    """A reference cloud indexed for plane fits within a radius.

    Parameters
    ----------
    points : (M, 3) float ndarray
        The reference scan, finite, in metres.
    seed : int
        Seed of the shuffle that makes every prefix a uniform sample (results are reproducible).
    workers : int
        Threads for the queries and plane fits; -1 uses every core.
    name : str
        What error messages call the cloud.

    Raises
    ------
    ValueError, ConfigError
        As :func:`check_cloud`.
    """

    def __init__(self, points, seed=0, workers=-1, name="reference cloud"):
        pts = check_cloud(points, name)
        self.points = pts[np.random.default_rng(seed).permutation(len(pts))]
        self.workers = workers
        n = len(pts)
        # level 0 holds all n points, level l > 0 the first ceil(n / 2**(l + 2)); the top one
        # holds fewer than FIT_POINTS, so a query there can never fill all its slots
        self.sizes = [n]
        while self.sizes[-1] >= FIT_POINTS:
            self.sizes.append(-(-n // 2 ** (len(self.sizes) + 2)))
        self._neg_sizes = -np.asarray(self.sizes, np.float64)
        self._trees = {}
        self._lock = threading.Lock()  # batches run in threads; each tree is built once
        self._origin = self.points.min(0)
        self._grids = {}

    def __len__(self):
        return len(self.points)

    def _level_at_most(self, size):
        """The finest level holding at most ``size`` points (the top where none does)."""
        j = np.searchsorted(self._neg_sizes, -np.asarray(size, np.float64), side="left")
        return np.minimum(j, len(self.sizes) - 1)

    def _tree(self, level):
        with self._lock:
            if level not in self._trees:
                from scipy.spatial import cKDTree
                self._trees[level] = cKDTree(self.points[:self.sizes[level]])
            return self._trees[level]

    def _density(self, radius):
        """Occupied cubes of side 2 * radius: sorted keys, and the most points any cube of each
        one's 3x3x3 block holds (a query near a face of its cube sees its neighbour's points)."""
        with self._lock:
            return self._density_locked(radius)

    def _density_locked(self, radius):
        if radius not in self._grids:
            cell = 2 * radius
            ijk = np.floor((self.points - self._origin) / cell).astype(np.int64) + 1
            dims = ijk.max(0) + 2  # one empty layer each side: neighbours' keys never wrap
            keys, counts = np.unique((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2],
                                     return_counts=True)
            o = np.arange(-1, 2)
            offsets = ((o[:, None, None] * dims[1] + o[None, :, None]) * dims[2]
                       + o[None, None, :]).ravel()
            near = (keys[:, None] + offsets).ravel()
            order = np.argsort(near, kind="stable")
            near = near[order]
            first = np.flatnonzero(np.r_[True, near[1:] != near[:-1]])
            most = np.maximum.reduceat(np.repeat(counts, len(offsets))[order], first)
            self._grids = {radius: (cell, dims, near[first], most)}  # one radius at a time
        return self._grids[radius]

    def _start_level(self, q, radius):
        """Level expected to leave about FIT_POINTS / 2 of a query's ball, from the cube counts,
        and whether its 3x3x3 block of cubes is empty (then no point lies within the radius).

        A deterministic function of the point, so its result never depends on the batch it is in;
        on a surface a ball holds about pi / 4 of a cube's points.
        """
        cell, dims, keys, most = self._density(radius)
        ijk = np.floor((q - self._origin) / cell).astype(np.int64) + 1
        inside = ((ijk >= 0) & (ijk < dims)).all(1)
        key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        pos = np.minimum(np.searchsorted(keys, key), len(keys) - 1)
        est = np.where(inside & (keys[pos] == key), most[pos], 0) * (np.pi / 4)
        level = self._level_at_most(len(self.points) * (FIT_POINTS / 2) / np.maximum(est, 1))
        return level.astype(int), est == 0

    def _neighbours(self, q, radius, workers):
        """Per query: the indices (-1 pads) of the sample its plane is fitted to, and the
        number of reference points within the radius (exact at level 0, else estimated).

        Starting from :meth:`_start_level`, a full ball (FIT_POINTS found, there may be more)
        moves one level coarser; a complete ball with few points (at most FIT_POINTS / 4) moves
        finer, to the level expected to give about FIT_POINTS / 2, but never to a level known
        full. Each prefix holds the next, so counts only shrink with the level.
        """
        b, k, top = len(q), FIT_POINTS, len(self.sizes) - 1
        level, empty = self._start_level(q, radius)
        best = np.full((b, k), -1, np.int64)
        best_level = np.where(empty, 0, top + 1)  # top + 1: no complete query yet
        nearest = np.full((b, k), -1, np.int64)   # the k nearest, from the last full query
        full_at = np.full(b, -1)  # coarsest level found full (-1: none); all finer ones are too
        bound = np.nextafter(radius, np.inf)  # a closed ball, as query_ball_point's
        todo = np.flatnonzero(~empty)
        while todo.size:
            lv_todo = level[todo]
            done = np.zeros(len(todo), bool)
            for lv in np.unique(lv_todo):
                at = np.flatnonzero(lv_todo == lv)
                sel = todo[at]
                d, i = self._tree(lv).query(q[sel], k=k, distance_upper_bound=bound,
                                            workers=workers)
                hit = np.isfinite(d)
                found = hit.sum(1)
                full = found == k
                s = sel[full]
                full_at[s] = lv
                nearest[s] = i[full]
                back = best_level[s] == lv + 1  # the coarser level is already done: keep it
                done[at[full]] = back
                level[s[~back]] = lv + 1
                c = ~full
                s = sel[c]
                best[s] = np.where(hit[c], i[c], -1)
                best_level[s] = lv
                enough = (found[c] > k // 4) | (lv == 0) | (full_at[s] == lv - 1)
                done[at[c]] = enough
                # expected to give about k / 2 points, and at least one level finer
                aim = self._level_at_most(self.sizes[lv] * (k / 2) / (found[c] + 1.0))
                few = s[~enough]
                level[few] = np.maximum(np.minimum(aim[~enough], lv - 1), full_at[few] + 1)
            todo = todo[~done]
        n, sizes = len(self.points), np.asarray(self.sizes, np.float64)
        found = (best >= 0).sum(1)
        neighbours = np.where(best_level == 0, found, np.rint(found * n / sizes[best_level]))
        # a ball of more than k points whose 1/8 sample leaves few: its k nearest fit better
        swap = (best_level > 0) & (full_at == best_level - 1) & (found <= k // 4)
        best[swap] = nearest[swap]
        neighbours[swap] = np.maximum(neighbours[swap], np.rint(k * n / sizes[full_at[swap]]))
        return best, neighbours.astype(np.int64)

    def planes(self, queries, radius, workers=None):
        """Fit the local plane of the reference around each query point.

        Parameters
        ----------
        queries : (B, 3) float64 ndarray
            Query points (already in the reference frame).
        radius : float
            Neighbourhood radius in metres.
        workers : int, optional
            Threads for the KD-tree queries (default: the index's).

        Returns
        -------
        Planes
        """
        q = np.ascontiguousarray(queries, np.float64)
        idx, neighbours = self._neighbours(q, check_radius(radius),
                                      self.workers if workers is None else workers)
        w = idx >= 0
        fitted = w.sum(1)
        # local coordinates around each query keep survey-sized (UTM) coordinates exact, and
        # bounded by the radius, so the one-pass covariance below loses nothing to cancellation
        p = np.take(self.points, np.where(w, idx, 0), axis=0)  # 3x faster than p[idx] here
        p -= q[:, None, :]
        pw = p * w[..., None]
        n = np.maximum(fitted, 1)[:, None]
        mean = pw.sum(1) / n
        cov = (np.matmul(pw.transpose(0, 2, 1), p) / n[..., None]
               - mean[:, :, None] * mean[:, None, :])
        vals, vecs = np.linalg.eigh(cov)
        ok = (fitted >= MIN_NEIGHBOURS) & (vals[:, 1] > _COLLINEAR * vals[:, 2])
        centroid = np.where(ok[:, None], q + mean, np.nan)
        normal = np.where(ok[:, None], vecs[:, :, 0], np.nan)
        variation = np.where(ok, vals[:, 0] / np.where(ok, vals.sum(1), 1), np.nan)
        return Planes(centroid, normal, fitted, neighbours, ok, variation)


@dataclass(frozen=True)
class CloudErrors:
    """Per predicted point: ``error`` (m, NaN = unmatched), ``neighbours`` and ``fitted``."""

    error: np.ndarray
    neighbours: np.ndarray
    fitted: np.ndarray

    @property
    def matched(self):
        """(N,) bool: the points that have an error."""
        return np.isfinite(self.error)


def point_to_plane(points, reference, radius=0.05, *, progress=None, name="predicted cloud"):
    """Absolute point-to-plane distance of each point to the reference's local plane.

    Parameters
    ----------
    points : (N, 3) float ndarray
        Predicted cloud, in the reference frame (see :func:`hrstereo.eval.cloud_icp.apply`).
    reference : (M, 3) float ndarray or ReferenceIndex
        The reference scan; pass a :class:`ReferenceIndex` to reuse its KD-trees.
    radius : float
        Neighbourhood radius in metres (the paper: 0.05 m).
    progress : callable, optional
        Wraps the iterable of batches (for example ``tqdm``).
    name : str
        What error messages call the predicted cloud.

    Returns
    -------
    CloudErrors
        ``error`` is NaN for unmatched points (fewer than :data:`MIN_NEIGHBOURS` reference
        points within ``radius``, or all of them on a line).

    Raises
    ------
    ValueError
        If a cloud is not (N, 3) or ``radius`` is not > 0.
    ConfigError
        If a cloud is empty or has a non-finite point.

    References
    ----------
    The paper's Section 5 (field test) and Fig. 7: plane fit to the scanner points within
    0.05 m of each reconstructed point.

    Examples
    --------
    >>> ref = np.random.default_rng(0).random((1000, 3)) * [1, 1, 0]
    >>> point_to_plane(ref[:5] + [0, 0, 0.01], ref, 0.2).error.round(6)
    array([0.01, 0.01, 0.01, 0.01, 0.01])
    """
    p = check_cloud(points, name)
    radius = check_radius(radius)
    index = reference if isinstance(reference, ReferenceIndex) else ReferenceIndex(reference)
    error = np.full(len(p), np.nan)
    neighbours = np.zeros(len(p), np.int64)
    fitted = np.zeros(len(p), np.int64)
    index._density(radius)  # once, before the threads
    threads = (os.cpu_count() or 1) if index.workers == -1 else index.workers
    starts = range(0, len(p), BATCH)

    def one(a):  # a batch's queries and numpy work both release the GIL: one thread each
        q = p[a:a + BATCH]
        pl = index.planes(q, radius, workers=1)
        error[a:a + BATCH] = np.abs(np.einsum("ij,ij->i", q - pl.centroid, pl.normal))
        neighbours[a:a + BATCH] = pl.neighbours
        fitted[a:a + BATCH] = pl.fitted

    with ThreadPoolExecutor(max(threads, 1)) as pool:
        jobs = [pool.submit(one, a) for a in starts]
        for job in (progress(jobs) if progress else jobs):
            job.result()
    return CloudErrors(error, neighbours, fitted)
