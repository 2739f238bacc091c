"""SGBMP: semi-global block matching over per-pixel search ranges (PPSR).

A thin, validated API over the Cython kernels in ``hrstereo._sgbmp``.

Parameter names follow OpenCV's ``cv2.StereoSGBM`` (snake_case), and with
``cost_scale=1`` and a full range the matcher reproduces MODE_HH's costs, so the
paper's values (block 7, P1 1000, P2 4000, preFilterCap 31, ...) mean the same.

Two departures from OpenCV, both from the paper:
- every column is matched whose search range lies inside the right image
  (OpenCV leaves the leftmost min_disparity + num_disparities columns invalid);
- with a guide (``y``, ``sigma``) each pixel only searches
  ``[y - lambda_b*sigma, y + lambda_b*sigma]``, the uniqueness check is off, and
  the aggregated cost is weighted by a prior that favours ``y``.

The prior. The paper's Eq. 3 prints ``S * lambda_s * exp(-lambda_d * sigma * |d - y|)``.
That weight is largest at d = y, so under winner-take-all it would *penalise*
the guide and favour the band edges, and its pull would grow with sigma. We use
``S * (1 - lambda_s * exp(-lambda_d * |d - y| / sigma))`` instead: smallest at
d = y, a discount of at most lambda_s, and a pull that widens and weakens as the
guide grows less certain. This is the reading that matches the paper's text
("favor y_p ... trusts y_p by a discount according to sigma").
"""
from __future__ import annotations

import collections
import logging
import os
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from . import _filters, _sgbmp
from .checks import check_int

_log = logging.getLogger(__name__)

DISP_SCALE = 16  # fixed-point scale of the kernels' output, as OpenCV's


def _default_threads():
    """OMP_NUM_THREADS if set, else the cores this process may run on."""
    env = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    if env.isdigit() and int(env) > 0:
        return int(env)
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def set_num_threads(n: int) -> None:
    """Set how many threads the kernels use (SGBMP's, the pipeline's filters and the confidence;
    default: OMP_NUM_THREADS or all usable cores), and OpenCV's, which the matcher and the
    pipeline call too: a budget of cores holds for all of them."""
    check_int("n", n, 1, 1024)
    _sgbmp.set_num_threads(int(n))
    _filters.set_num_threads(int(n))
    cv2.setNumThreads(int(n))


def get_num_threads() -> int:
    return _sgbmp.get_num_threads()


# The cost volumes C and S of the last call, kept for the next (as OpenCV's StereoSGBM keeps
# its buffer): a fresh volume has every page faulted in and zeroed by the kernel again, a
# tenth of a 4K call on hardware and far more on this VM (docs/benchmarks.md). The pre-filter's
# features live in S until the aggregation overwrites it: beside two resident volumes they
# raised a 4K call's peak from 1.16 to 1.31 GB (1.16 GB with them in S). Module-wide, because
# the pipeline makes a matcher per pair; one of each, so calls at the same time in other
# threads make their own. A kept buffer more than twice the largest need of the last _RECENT calls goes,
# so a one-off wide pair's does not stay for good, while the pipeline's small coarse-guide
# call between its full-size ones does not drop theirs.
_spare: dict = {}
_needs: dict = {}  # name -> the last _RECENT calls' entries
_spare_lock = threading.Lock()
_RECENT = 8


def _take(name, n):
    """A uint16 buffer of at least n entries: the kept one where it is large enough (its
    contents are stale: every caller writes before it reads)."""
    with _spare_lock:
        buf = _spare.pop(name, None)
        _needs.setdefault(name, collections.deque(maxlen=_RECENT)).append(n)
    if buf is None or buf.size < n:
        buf = None  # freed before the larger one is made
        buf = np.empty(n, np.uint16)
    return buf


def _scratch(room, shape):
    """The selection's disparities, the median's output (int16 each) and the speckle filter's
    labels (int32) for an image of ``shape``, laid side by side in ``room``'s bytes (8 a
    pixel), or new arrays where room is too small."""
    n = int(np.prod(shape))
    if room is None or 8 * n > room.nbytes:
        return np.empty(shape, np.int16), np.empty(shape, np.int16), np.empty(n, np.int32)
    b = room.view(np.uint8)
    return (b[:2 * n].view(np.int16).reshape(shape), b[2 * n:4 * n].view(np.int16).reshape(shape),
            b[4 * n:8 * n].view(np.int32))


def _give(name, buf):
    with _spare_lock:
        if buf.size > 2 * max(_needs.get(name, (buf.size,))):
            return
        if name not in _spare or _spare[name].size < buf.size:
            _spare[name] = buf


# The bands and the evidence are images of the pair's size (7 of 4 bytes a pixel, 0.35 GB at
# 4K), kept the same way: by name and shape, the last _SHAPES_KEPT shapes of each name, so that
# the pipeline's coarse guide, which matches a smaller pair before each full-size one, does not
# take the full-size ones' images. The pipeline hands the evidence back once its confidence
# stage has read it, so that a pair after the first writes into pages it already has.
_spare_images: dict = {}  # (name, shape) -> array, oldest first
_SHAPES_KEPT = 2
_IMAGE_DTYPES = {"best": np.int32, "best_cost": np.float32, "second_cost": np.float32,
                 "curvature": np.float32, "lr_diff": np.float32, "lo": np.int32, "hi": np.int32}


def _take_image(name, shape):
    with _spare_lock:
        a = _spare_images.pop((name, shape), None)
    return np.empty(shape, _IMAGE_DTYPES[name]) if a is None else a


def give_back(evidence) -> None:
    """Hand :meth:`SGBMP.compute_evidence`'s evidence back to the matcher, whose next call
    of that size writes its own into the same arrays: a caller done with them saves the next
    pair their fresh pages. The caller must not read them afterwards. Only arrays that own
    their memory are taken (not views, which may share it with what the caller keeps), each
    once."""
    with _spare_lock:
        for name, a in evidence.items():
            if not (name in _IMAGE_DTYPES and isinstance(a, np.ndarray) and a.ndim == 2
                    and a.dtype == _IMAGE_DTYPES[name] and a.flags.owndata
                    and a.flags.c_contiguous and a.flags.writeable
                    and not any(a is b for b in _spare_images.values())):
                continue
            _spare_images.pop((name, a.shape), None)
            _spare_images[(name, a.shape)] = a  # the newest last
            kept = [k for k in _spare_images if k[0] == name]
            for k in kept[:-_SHAPES_KEPT]:
                del _spare_images[k]


def release_buffers() -> None:
    """Free the cost volumes and images that the matcher keeps between calls (a service about
    to idle, or a caller that needs the memory for something else); the next call makes them
    anew."""
    with _spare_lock:
        _spare.clear()
        _spare_images.clear()


@dataclass(frozen=True)
class SGBMP:
    """Semi-global block matcher with optional per-pixel search ranges.

    Parameters
    ----------
    min_disparity, num_disparities : int
        Search range ``[min_disparity, min_disparity + num_disparities)``.
    block_size : int
        Odd matching window side (OpenCV ``blockSize``).
    P1, P2 : int
        Smoothness penalties for disparity changes of 1 and of more than 1.
    disp12_max_diff : int
        Largest left-right disagreement kept (< 0 disables the check).
    pre_filter_cap : int
        Clip of the x-derivative pre-filter (OpenCV ``preFilterCap``).
    uniqueness_ratio : int
        Margin in percent of the best cost over the others; 0 disables. Only
        used in full-range mode (the paper turns it off with a guide).
    speckle_window_size, speckle_range : int
        Speckle filter as ``cv2.filterSpeckles`` (0 window disables).
    paths : {4, 8}
        Number of aggregation directions.
    lambda_b : float
        Half-width of the per-pixel range in units of sigma.
    lambda_s, lambda_d : float
        Strength and decay of the prior (see module docstring).
    cost_scale : float
        Factor on the block cost before aggregation (the paper uses 1/3 so
        4K costs do not saturate; 1 reproduces OpenCV).
    prior : bool
        Weight the aggregated cost by the prior when a guide is given.
    max_band : int
        Cap on a pixel's range width; wider ranges are centred on y.

    References
    ----------
    Hu et al., "Deep-Learning Assisted High-Resolution Binocular Stereo Depth
    Reconstruction", Sec. "SGBM with per-pixel searching range", Eq. 3.
    Hirschmuller, "Accurate and efficient stereo processing by semi-global
    matching and mutual information", CVPR 2005.

    Examples
    --------
    >>> m = SGBMP(num_disparities=256)
    >>> d = m.compute(left, right)                    # doctest: +SKIP
    >>> d = m.compute(left, right, y=y, sigma=sigma)  # doctest: +SKIP
    """

    min_disparity: int = 0
    num_disparities: int = 1024
    block_size: int = 7
    P1: int = 1000
    P2: int = 4000
    disp12_max_diff: int = 2
    pre_filter_cap: int = 31
    uniqueness_ratio: int = 10
    speckle_window_size: int = 39
    speckle_range: int = 4
    paths: int = 8
    lambda_b: float = 3.0
    lambda_s: float = 0.1
    lambda_d: float = 0.1
    cost_scale: float = 1 / 3
    prior: bool = True
    max_band: int = 128

    def __post_init__(self):
        check_int("num_disparities", self.num_disparities, 1, 4096)
        check_int("min_disparity", self.min_disparity, -4096, 4096)
        check_int("block_size", self.block_size, 1, 31)
        if self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd, got {self.block_size}")
        check_int("P1", self.P1, 0, 1 << 20)
        check_int("P2", self.P2, 0, 1 << 20)
        if self.P2 < self.P1:
            raise ValueError(f"P2 must be >= P1, got P1={self.P1}, P2={self.P2}")
        check_int("pre_filter_cap", self.pre_filter_cap, 1, 63)
        check_int("uniqueness_ratio", self.uniqueness_ratio, 0, 99)
        check_int("disp12_max_diff", self.disp12_max_diff, -1, 1 << 14)
        check_int("speckle_window_size", self.speckle_window_size, 0, 1 << 24)
        check_int("speckle_range", self.speckle_range, 0, 1 << 10)
        if self.paths not in (4, 8):
            raise ValueError(f"paths must be 4 or 8, got {self.paths!r}")
        check_int("max_band", self.max_band, 3, 4096)
        for name in ("lambda_b", "lambda_s", "lambda_d", "cost_scale"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.lambda_s >= 1:
            raise ValueError(f"lambda_s must be < 1 so the weight stays positive, got {self.lambda_s}")
        if self.cost_scale == 0:
            raise ValueError("cost_scale must be > 0")

    @property
    def max_disparity(self) -> int:
        """One past the largest searchable disparity."""
        return self.min_disparity + self.num_disparities

    def compute(self, left, right, y=None, sigma=None) -> np.ndarray:
        """Disparity of the left view.

        Parameters
        ----------
        left, right : (H, W) or (H, W, 3) uint8 or uint16 ndarray
            Rectified views (16-bit pairs are scaled to 8 bits by their common maximum).
        y, sigma : (H, W) float32 ndarray, optional
            Guide disparity and its standard deviation at full resolution. NaN in
            either gives that pixel the full range.

        Returns
        -------
        disparity : (H, W) float32 ndarray
            Sub-pixel disparity (1/16 px), NaN where invalid.

        Raises
        ------
        TypeError
            Unsupported dtypes or non-array input.
        ValueError
            Mismatched shapes, negative sigma or an image too small for the block.
        """
        return self._run(left, right, y, sigma, evidence=False)[0]

    def compute_evidence(self, left, right, y=None, sigma=None):
        """:meth:`compute`, plus the aggregated cost's evidence about each pixel's winner.

        Returns
        -------
        disparity : (H, W) float32 ndarray
            As :meth:`compute`.
        evidence : dict of str to (H, W) ndarray
            From the aggregated cost S of each band, without the prior: ``best`` (int32 winning
            disparity), ``best_cost``, ``second_cost`` (lowest S more than one disparity from the
            winner), ``curvature`` (``S[d-1] + S[d+1] - 2 S[d]``, 0 at a band edge) and
            ``lr_diff`` (whole-disparity left-right disagreement, -1 where the right view has no
            winner); float32, NaN where a pixel has no band. Costs are in S's units (they grow
            with ``paths``, ``P1``/``P2`` and ``cost_scale``). ``lo``, ``hi``: the bands searched
            (int32, as :meth:`ranges`).
        """
        return self._run(left, right, y, sigma, evidence=True)

    def _run(self, left, right, y, sigma, evidence, timings=None):
        lap = _Laps(timings)
        left8, right8 = as_8bit(left, right)
        h, w = left8.shape[:2]
        if min(h, w) < self.block_size:
            raise ValueError(f"images of {w}x{h} are smaller than block_size={self.block_size}")
        guided = y is not None or sigma is not None
        if guided:
            y, sigma = _check_guide(y, sigma, (h, w))
        lap("checks")
        lo, hi = self.ranges(h, w, y, sigma, out=(_take_image("lo", (h, w)),
                                                  _take_image("hi", (h, w))))
        lap("band ranges")
        fixed, ev, Cbuf = self._match(left8, right8, lo, hi, y, sigma, guided, evidence, lap)
        if ev is not None:
            ev.update(lo=lo, hi=hi)
        else:
            give_back({"lo": lo, "hi": hi})
        disp = self._postfilter(fixed, lap, Cbuf)
        del fixed
        _give("C", Cbuf)
        return disp, ev

    def profile(self, left, right, y=None, sigma=None):
        """:meth:`compute`, and the seconds of each of its phases in order (a dict; the
        aggregation's ``horizontal``, ``from_above`` and ``from_below`` are its parts, the
        last two overlapping; on more than 2 threads, where the two sweeps share out their
        rows' column blocks, each is the two sweeps' time), for ``bench/sgbmp.py --profile``.
        ``aggregation: path cost bits`` is not a time: the width of the path costs, 16 or 32."""
        timings = {}
        return self._run(left, right, y, sigma, False, timings)[0], timings

    def ranges(self, h, w, y=None, sigma=None, out=None):
        """Per-pixel search ranges ``[lo, hi)`` as (H, W) int32 arrays (into ``out``, a pair
        of them, where given).

        A pixel's range is clipped so that its match stays inside the right
        image; pixels with no possible match get an empty range (lo == hi).
        """
        if out is None:
            lo, hi = np.empty((h, w), np.int32), np.empty((h, w), np.int32)
        else:
            lo, hi = out
            if any(a.shape != (h, w) or a.dtype != np.int32 for a in out):
                raise ValueError(f"out must be two {h}x{w} int32 arrays")
        guided = y is not None
        if not guided:
            y = sigma = np.zeros((1, 1), np.float32)
        elif np.shape(y) != (h, w) or np.shape(sigma) != (h, w):  # the kernel reads (h, w)
            raise ValueError(f"y and sigma must be {h}x{w}, got {np.shape(y)}, {np.shape(sigma)}")
        _sgbmp.band_ranges(y, sigma, guided, float(self.lambda_b), int(self.max_band),
                           int(self.min_disparity), int(self.max_disparity), lo, hi)
        return lo, hi

    def width_counts(self, h, w, y=None, sigma=None):
        """How many pixels have each band width that :meth:`ranges` would give, without making
        the ranges: ``(counts, total)``, ``counts[n]`` for widths ``n`` from 0 to
        ``max_band`` (wider ones, the full range of pixels without a finite guide, counted at
        ``max_band``) and ``total`` the widths' sum, the band entries a call holds."""
        guided = y is not None
        if not guided:
            y = sigma = np.zeros((1, 1), np.float32)
        counts = np.empty(int(self.max_band) + 1, np.int64)
        total = _sgbmp.band_width_counts(y, sigma, guided, float(self.lambda_b),
                                         int(self.max_band), int(self.min_disparity),
                                         int(self.max_disparity), int(h), int(w), counts)
        return counts, int(total)

    def _match(self, left8, right8, lo, hi, y, sigma, guided, evidence=False, lap=None):
        lap = lap or (lambda name: None)
        h, w = lo.shape
        cn = 1 if left8.ndim == 2 else 3
        r = self.block_size // 2
        off = np.empty(h * w + 1, np.int64)
        row_max, max_w = _sgbmp.band_offsets(lo, hi, off)
        total = int(off[-1])
        _log.debug("SGBMP: %d band entries (%.1f per pixel)", total, total / (h * w))
        # block_cost writes every band entry, and aggregate every entry of S; only the slack
        # the chunked loops read needs zeros
        Cbuf, Sbuf = _take("C", total + _sgbmp.CHUNK), _take("S", total)
        C, S = Cbuf[:total + _sgbmp.CHUNK], Sbuf[:total]
        C[total:] = 0
        lap("offsets and buffers")
        # the features in S's memory, which the aggregation overwrites after the block cost
        # (unless the bands hold under 2 cn entries a pixel on average)
        nf = h * 2 * cn * w
        room = Sbuf.view(np.uint8)
        into = [room[k * nf:(k + 1) * nf].reshape(h, 2 * cn, w) if room.size >= 2 * nf else None
                for k in (0, 1)]
        featL = _features(left8, self.pre_filter_cap, into[0])
        featR = _features(right8, self.pre_filter_cap, into[1])
        del into, room
        lap("prefilter")
        max_cost = _sgbmp.block_cost(featL, featR, cn, lo, hi, off, C, r, float(self.cost_scale),
                                     int(lo.min()), int(hi.max()), row_max)
        lap("block cost")
        del featL, featR
        phase = np.zeros(3)
        bits = _sgbmp.aggregate(C, S, lo, hi, off, int(self.P1), int(self.P2), int(self.paths),
                                row_max, max_w, max_cost, phase)
        _log.debug("SGBMP: %d-bit path costs (largest block cost %d)", bits, max_cost)
        lap("aggregation", horizontal=phase[0], from_above=phase[1], from_below=phase[2],
            **{"path cost bits": bits})
        del C
        if not guided:  # select reads a guide per pixel; an unused one is zeros
            y = sigma = np.zeros((h, w), np.float32)
        ratio = 0 if guided else int(self.uniqueness_ratio)
        disp = _scratch(Cbuf, (h, w))[0]
        _sgbmp.select(S, lo, hi, off, y, sigma, bool(guided and self.prior),
                      float(self.lambda_s), float(self.lambda_d), ratio,
                      int(self.disp12_max_diff) if self.disp12_max_diff >= 0 else 1 << 14,
                      int(self.min_disparity), disp, max_w)
        lap("selection")
        ev = None
        if evidence:
            ev = {k: _take_image(k, (h, w))
                  for k in ("best", "best_cost", "second_cost", "curvature", "lr_diff")}
            _sgbmp.cost_evidence(S, lo, hi, off, ev["best"], ev["best_cost"], ev["second_cost"],
                                 ev["curvature"], ev["lr_diff"])
            lap("evidence")
        del S
        _give("S", Sbuf)
        return disp, ev, Cbuf

    def _postfilter(self, fixed, lap=None, room=None):
        """The median and the speckle filter, then float disparities. Their scratch lies in
        ``room`` (the block cost's buffer, done with by then) where it is large enough."""
        lap = lap or (lambda name: None)
        invalid = (self.min_disparity - 1) * DISP_SCALE
        _, median, labels = _scratch(room, fixed.shape)
        fixed = cv2.medianBlur(fixed, 3, dst=median)
        lap("median")
        if self.speckle_window_size > 0:  # cv2.filterSpeckles' result, on all threads
            _sgbmp.speckle_filter(fixed, invalid, self.speckle_window_size,
                                  DISP_SCALE * self.speckle_range, labels)
        lap("speckle")
        out = np.empty(fixed.shape, np.float32)
        _sgbmp.to_float(fixed, invalid, out)
        lap("to float")
        return out


class _Laps:
    """Records the seconds since the previous call under each name (into ``timings``; a
    no-op without one), with sub-phases given as keywords."""

    def __init__(self, timings):
        self.timings = timings
        self.t = time.perf_counter()

    def __call__(self, name, **parts):
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + now - self.t
        for k, v in parts.items():
            self.timings[f"{name}: {k}"] = float(v)
        self.t = now


def check_pair(left, right, names=("left", "right")):
    """Raise TypeError or ValueError unless ``left`` and ``right`` are images SGBMP can match:
    (H, W), (H, W, 1) or (H, W, 3) numpy arrays of one shape and one dtype, uint8 or uint16.
    ``names`` (file names, say) go into the messages."""
    for name, a in zip(names, (left, right)):
        if not isinstance(a, np.ndarray):
            raise TypeError(f"{name} must be a numpy array, got {type(a).__name__}")
        if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3)):
            raise ValueError(f"{name} must be (H, W) or (H, W, 3), got shape {a.shape}")
        if a.dtype not in (np.uint8, np.uint16):
            raise TypeError(f"{name} has dtype {a.dtype}; convert the image to uint8 or uint16")
    if left.shape != right.shape:
        size = lambda a: f"{a.shape[1]}x{a.shape[0]}" + (f"x{a.shape[2]}" if a.ndim == 3 else "")  # noqa: E731
        raise ValueError(f"left and right differ in shape: {names[0]} is {size(left)} but "
                         f"{names[1]} is {size(right)}")
    if left.dtype != right.dtype:
        raise TypeError(f"left and right differ in dtype: {names[0]} is {left.dtype} but "
                        f"{names[1]} is {right.dtype}")


def as_8bit(left, right):
    """The pair as SGBMP matches it: validated (:func:`check_pair`), single-channel squeezed,
    16-bit scaled to 8 bits by the pair's common maximum; uint8 input is returned as it is
    (contiguous)."""
    check_pair(left, right)
    if left.ndim == 3 and left.shape[2] == 1:
        left, right = left[..., 0], right[..., 0]
    if left.dtype == np.uint16:
        # One common scale keeps the photometric relation between the views.
        top = max(int(left.max()), int(right.max()))
        left, right = scale_to_8bit(left, top), scale_to_8bit(right, top)
    return np.ascontiguousarray(left), np.ascontiguousarray(right)


def multiple_of_16(n):
    """``n`` rounded up to a multiple of 16, as OpenCV's SGBM needs ``numDisparities``."""
    return -(-int(np.ceil(n)) // 16) * 16


def scale_to_8bit(image, top):
    """A 16-bit ``image`` as uint8, ``top`` (its maximum, or a pair's) mapped to 255, rounded."""
    return (image.astype(np.float32) * (255.0 / max(int(top), 1)) + 0.5).astype(np.uint8)


def _check_guide(y, sigma, shape):
    if y is None or sigma is None:
        raise ValueError("y and sigma must be given together")
    out = []
    for name, a in (("y", y), ("sigma", sigma)):
        if not isinstance(a, np.ndarray):
            raise TypeError(f"{name} must be a numpy array, got {type(a).__name__}")
        if a.dtype.kind != "f":
            raise TypeError(f"{name} has dtype {a.dtype}; convert it to float32")
        if a.shape != shape:
            raise ValueError(f"{name} has shape {a.shape}, expected {shape} (the image's)")
        out.append(np.ascontiguousarray(a, np.float32))
    if np.any(out[1] < 0):
        raise ValueError("sigma must be >= 0 (NaN marks pixels with no guide)")
    return out


def _features(img, cap, out=None):
    """OpenCV's SGBM pre-filter: clipped x-derivative then raw intensity, per channel.

    Returns (H, 2*cn, W) uint8: channels [0, cn) hold the 3x3 Sobel x-derivative
    (rows replicated at the borders) clipped and mapped to [0, 2*ftzero],
    channels [cn, 2cn) the intensity. The first and last columns hold ftzero in
    every channel, as OpenCV's pre-filter leaves them. (A kernel, rows in parallel;
    tests check it against cv2.Sobel.)
    """
    ftzero = max(cap, 15) | 1
    h, w = img.shape[:2]
    cn = 1 if img.ndim == 2 else img.shape[2]
    feat = np.empty((h, 2 * cn, w), np.uint8) if out is None else out
    _sgbmp.prefilter(np.ascontiguousarray(img).reshape(h, w * cn), cn, ftzero, feat)
    return feat


def _dilate_range(lo, hi, ry, rx):
    """Widen each range to the hull of the ranges in a (2ry+1, 2rx+1) window.

    Returns the widened (lo, hi) and the largest row total of their widths.
    """
    lo_d = np.empty_like(lo)
    hi_d = np.empty_like(hi)
    row_max = _sgbmp.dilate_ranges(lo, hi, ry, rx, lo_d, hi_d)
    return lo_d, hi_d, row_max


set_num_threads(_default_threads())
