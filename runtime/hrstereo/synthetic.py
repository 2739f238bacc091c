"""Generated rectified stereo scenes with exact ground-truth disparity.

A scene is a stack of textured surfaces, each lying on its own plane in disparity space,
``d(x, y) = a * x + b * y + c`` in left-image pixel coordinates. Every surface carries a mask and a
texture defined on its own left-image coordinates, so the texture sticks to the surface in both
views. The left view shows, at each pixel, the surface with the largest disparity (the nearest);
the right view at ``(xr, y)`` shows the nearest surface point whose left position solves
``x - d(x, y) = xr``, which for a plane is ``x = (xr + b * y + c) / (1 - a)``, sampled bilinearly
with :func:`cv2.remap`.

Ground truth follows the same point-sampling model as the renderer: a left pixel is occluded when
some surface covers its right position ``x - d`` with a larger disparity, and out of view when
``x - d < 0``. Both cases are NaN in :attr:`Scene.disparity`.

Used by the tests, the benchmarks, the demo and (with ``style="flying"``) training.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from .checks import check_int

_log = logging.getLogger(__name__)

#: Default disparity span as a fraction of the image width: 100..1000 px at 4112 px wide.
_DEFAULT_MIN_FRACTION = 100.0 / 4112.0
_DEFAULT_MAX_FRACTION = 1000.0 / 4112.0
#: Largest plane slope along x; keeps ``1 - a`` well away from 0 so the right view is one-to-one.
_MAX_SLOPE = 0.25
#: Disparity margin (px) a surface must exceed to count as an occluder; guards float round-off.
_OCCLUSION_EPS = 1e-3
_MIN_SIZE = 32
_MAX_SIZE = 16384  # cv2.remap maps are limited to SHRT_MAX coordinates
_STYLES = ("inspection", "flying")


@dataclass(frozen=True)
class Scene:
    """A rectified stereo pair with exact left ground truth.

    Attributes
    ----------
    left, right : (H, W, 3) uint8 ndarray
        Rectified views.
    disparity : (H, W) float32 ndarray
        True left disparity; NaN where the left pixel is occluded in the right view or its match
        falls outside the right image.
    disparity_visible : (H, W) float32 ndarray
        Disparity of the surface visible in the left image at every pixel (no NaN).
    occlusion : (H, W) bool ndarray
        True exactly where ``disparity`` is NaN.
    seed : int
        Seed the scene was generated from.
    params : dict
        Provenance: sizes, disparity range, style and every surface's plane and bounding box.
    """

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    disparity_visible: np.ndarray
    occlusion: np.ndarray
    seed: int
    params: dict = field(repr=False)


@dataclass
class _Surface:
    kind: str
    plane: tuple  # (a, b, c) of d = a*x + b*y + c, left-image pixels
    x0: int
    y0: int
    mask: np.ndarray  # (h, w) uint8, 1 inside, left coords offset by (x0, y0)
    texture: np.ndarray = None  # (h, w, 3) uint8, same grid as mask




def _check_textures(textures):
    if textures is None:
        return None
    if isinstance(textures, np.ndarray) or len(textures) == 0:
        raise ValueError("textures must be a non-empty list of (h, w[, 3]) uint8 images")
    out = []
    for i, t in enumerate(textures):
        t = np.asarray(t)
        if t.dtype != np.uint8:
            raise ValueError(f"textures[{i}] has dtype {t.dtype}; convert the image to uint8")
        if t.ndim == 2:
            t = np.repeat(t[:, :, None], 3, axis=2)
        if t.ndim != 3 or t.shape[2] != 3 or min(t.shape[:2]) < 8:
            raise ValueError(f"textures[{i}] must be (h, w) or (h, w, 3) with h, w >= 8, "
                             f"got shape {t.shape}")
        out.append(np.ascontiguousarray(t))
    return out


# --------------------------------------------------------------------------- textures
def _smooth_noise(rng, h, w, cell):
    """Gaussian noise on a grid of ``cell`` px, cubic-upsampled to (h, w); unit-ish variance."""
    gh, gw = max(2, int(np.ceil(h / cell)) + 1), max(2, int(np.ceil(w / cell)) + 1)
    g = rng.standard_normal((gh, gw), dtype=np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)


def _procedural_texture(rng, h, w, scale, style):
    """Concrete-like grey texture with grain, pores, stains and a few low-texture patches.

    Fine octaves are fixed in pixels (block matching needs texture at sensor resolution), coarse
    ones scale with the image (``scale`` = image diagonal / 1000).
    """
    grey = _smooth_noise(rng, h, w, 300 * scale)
    grey += 0.5 * _smooth_noise(rng, h, w, 90 * scale)
    grey *= 14
    grain = cv2.GaussianBlur(rng.standard_normal((h, w), dtype=np.float32), (0, 0), 0.8)
    grain *= 22
    grain += 10 * _smooth_noise(rng, h, w, 24)
    grain += 6 * _smooth_noise(rng, h, w, 8)
    # Low-texture patches: fine detail fades where a slow field is low (wet/smooth concrete).
    detail = _smooth_noise(rng, h, w, 200 * scale)
    detail *= 0.5
    detail += 0.6
    np.clip(detail, 0.12, 1.0, out=detail)
    grain *= detail
    grey += grain
    stains = _smooth_noise(rng, h, w, 120 * scale)
    stains -= 0.8
    np.maximum(stains, 0, out=stains)
    grey -= 40 * stains
    # Pores: sparse dark dots, placed by index rather than thresholding a full random field.
    pores = np.zeros((h, w), np.float32)
    n = int(0.003 * h * w)
    pores[rng.integers(0, h, n), rng.integers(0, w, n)] = 360.0
    grey -= cv2.GaussianBlur(pores, (0, 0), 1.0)
    grey += 128
    base = rng.uniform(0.55, 1.35)
    if style == "flying":
        tint = rng.uniform(0.3, 1.4, size=3)
    else:
        tint = np.array([1.0, 0.97, 0.92]) * rng.uniform(0.92, 1.08, size=3)
    tint = (tint * base).astype(np.float32)
    img = cv2.merge([grey * t for t in tint])
    np.clip(img, 0, 255, out=img)
    return img.astype(np.uint8)


def _user_texture(rng, textures, h, w):
    """Random scale and crop of one of the given images covering (h, w)."""
    t = textures[int(rng.integers(len(textures)))]
    s = max(h / t.shape[0], w / t.shape[1]) * rng.uniform(1.0, 1.6)
    th, tw = max(h, int(np.ceil(t.shape[0] * s))), max(w, int(np.ceil(t.shape[1] * s)))
    big = cv2.resize(t, (tw, th), interpolation=cv2.INTER_LINEAR)
    oy, ox = int(rng.integers(th - h + 1)), int(rng.integers(tw - w + 1))
    return np.ascontiguousarray(big[oy:oy + h, ox:ox + w])


# --------------------------------------------------------------------------- geometry
def _plane_in_range(rng, x0, y0, w, h, lo, hi, touch=None):
    """Random plane whose values over the box [x0, x0+w) x [y0, y0+h) stay within [lo, hi].

    ``touch="min"``/``"max"`` pins the box's minimum/maximum to ``lo``/``hi``.
    """
    span = (hi - lo) * rng.uniform(0.2, 0.9)
    a = rng.uniform(-1, 1) * min(_MAX_SLOPE, span / max(w, 1))
    b = rng.uniform(-1, 1) * max(0.0, span - abs(a) * w) / max(h, 1)
    corners = np.array([a * x + b * y for x in (x0, x0 + w - 1) for y in (y0, y0 + h - 1)])
    vmin, vmax = corners.min(), corners.max()
    if touch == "min":
        c = lo - vmin
    elif touch == "max":
        c = hi - vmax
    else:
        c = lo - vmin + rng.uniform(0, max(0.0, (hi - lo) - (vmax - vmin)))
    return float(a), float(b), float(c)


def _extent_right(plane, width, height):
    """Left-x extent needed so the surface fills the right view up to its last column."""
    a, b, c = plane
    xs = [((width - 1) + b * y + c) / (1 - a) for y in (0, height - 1)]
    return int(np.ceil(max(xs))) + 2


def _shape_mask(rng, kind, w, h):
    m = np.zeros((h, w), np.uint8)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    if kind == "disc":
        cv2.ellipse(m, (int(cx), int(cy)), (max(1, w // 2 - 1), max(1, h // 2 - 1)),
                    float(rng.uniform(0, 180)), 0, 360, 1, -1)
    elif kind == "polygon":
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(0.45, 1.0, n)
        pts = np.stack([cx + rad * cx * np.cos(ang), cy + rad * cy * np.sin(ang)], 1)
        cv2.fillPoly(m, [np.round(pts).astype(np.int32)], 1)
    else:  # rotated rectangle inscribed in the box
        t = rng.uniform(-0.4, 0.4)
        rw, rh = w / (abs(np.cos(t)) + abs(np.sin(t)) * h / w + 1e-9), h * 0.9
        box = cv2.boxPoints(((cx, cy), (rw, rh * 0.9), np.degrees(t)))
        cv2.fillPoly(m, [np.round(box).astype(np.int32)], 1)
    return m


def _band_mask(width, height, p0, p1, half):
    """Thick line through p0, p1 extended far past the image: a beam or pillar."""
    m = np.zeros((height, width), np.uint8)
    d = np.subtract(p1, p0, dtype=np.float64)
    d /= np.hypot(*d)
    n = np.array([-d[1], d[0]])
    far = 4 * (width + height)
    q = [p0 - far * d + half * n, p0 + far * d + half * n,
         p0 + far * d - half * n, p0 - far * d - half * n]
    cv2.fillPoly(m, [np.round(np.array(q)).astype(np.int32)], 1, lineType=cv2.LINE_8)
    return m


def _build_surfaces(rng, width, height, dmin, dmax, n_objects, style):
    """Background plane, optional beam/pillar and ``n_objects`` shapes, each with a plane."""
    rng_r = dmax - dmin
    bg = _plane_in_range(rng, 0, 0, width, height, dmin, dmin + 0.4 * rng_r, touch="min")
    ext = _extent_right(bg, width, height)
    surfaces = [_Surface("background", bg, 0, 0, np.ones((height, max(width, ext)), np.uint8))]
    if style == "inspection":
        for kind, lo, hi in (("beam", 0.3, 0.55), ("pillar", 0.35, 0.6)):
            plane = _plane_in_range(rng, 0, 0, width, height, dmin + lo * rng_r, dmin + hi * rng_r)
            ext = max(width, _extent_right(plane, width, height))
            half = rng.uniform(0.06, 0.14) * height
            if kind == "beam":  # crosses the image left to right, slightly tilted
                p0 = (0.0, rng.uniform(0.25, 0.75) * height)
                p1 = (float(width), p0[1] + rng.uniform(-0.2, 0.2) * height)
            else:
                p0 = (rng.uniform(0.15, 0.85) * width, 0.0)
                p1 = (p0[0] + rng.uniform(-0.15, 0.15) * width, float(height))
            m = _band_mask(ext, height, p0, p1, half)
            bx, by, bw, bh = cv2.boundingRect(m)  # keep textures to the band's own box
            surfaces.append(_Surface(kind, plane, bx, by, m[by:by + bh, bx:bx + bw].copy()))
        lo_obj, sizes = 0.55, (0.06, 0.25)
        count = n_objects
    else:
        lo_obj, sizes = 0.1, (0.05, 0.4)
        count = 2 * n_objects
    kinds = ("rect", "disc", "polygon")
    for i in range(count):
        w = max(4, int(rng.uniform(*sizes) * width))
        h = max(4, int(rng.uniform(*sizes) * height))
        w, h = min(w, width), min(h, height)
        x0, y0 = int(rng.integers(0, width - w + 1)), int(rng.integers(0, height - h + 1))
        touch = "max" if i == count - 1 else None  # the nearest one pins the top of the range
        plane = _plane_in_range(rng, x0, y0, w, h, dmin + lo_obj * rng_r, dmax, touch=touch)
        kind = kinds[int(rng.integers(len(kinds)))]
        surfaces.append(_Surface(kind, plane, x0, y0, _shape_mask(rng, kind, w, h)))
    return surfaces


# --------------------------------------------------------------------------- rendering
def _plane_eval(plane, xs, ys):
    a, b, c = plane
    return a * xs + b * ys + c


def _render_left(surfaces, width, height):
    zbuf = np.full((height, width), -np.inf)
    left = np.zeros((height, width, 3), np.uint8)
    for s in surfaces:
        h, w = s.mask.shape[0], min(s.mask.shape[1], width - s.x0)
        if w <= 0:
            continue
        xs = np.arange(s.x0, s.x0 + w, dtype=np.float64)[None, :]
        ys = np.arange(s.y0, s.y0 + h, dtype=np.float64)[:, None]
        d = _plane_eval(s.plane, xs, ys)
        win = (slice(s.y0, s.y0 + h), slice(s.x0, s.x0 + w))
        cover = s.mask[:, :w].astype(bool)
        cover &= d > zbuf[win]
        np.copyto(zbuf[win], d, where=cover)
        np.copyto(left[win], s.texture[:, :w], where=cover[:, :, None])
    return left, zbuf


def _right_maps(s, xr, ys):
    """Left x (absolute) of surface ``s`` seen at right (xr, y), and remap maps into its grid."""
    a, b, c = s.plane
    x = (xr + b * ys + c) / (1 - a)
    mapx = (x - s.x0).astype(np.float32)
    mapy = np.broadcast_to((ys - s.y0).astype(np.float32), mapx.shape)
    return x, mapx, np.ascontiguousarray(mapy)


def _render_right(surfaces, width, height):
    zbuf = np.full((height, width), -np.inf)
    right = np.zeros((height, width, 3), np.uint8)
    for s in surfaces:
        a, b, c = s.plane
        h, w = s.mask.shape
        # x - d(x, y) is linear, so the corners bound the surface's right-view columns.
        xr = [(1 - a) * x - b * y - c for x in (s.x0, s.x0 + w - 1) for y in (s.y0, s.y0 + h - 1)]
        r0, r1 = max(0, int(np.floor(min(xr))) - 1), min(width, int(np.ceil(max(xr))) + 2)
        if r1 <= r0:
            continue
        xs = np.arange(r0, r1, dtype=np.float64)[None, :]
        ys = np.arange(s.y0, s.y0 + h, dtype=np.float64)[:, None]
        x, mapx, mapy = _right_maps(s, xs, ys)
        m = cv2.remap(s.mask, mapx, mapy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=0).astype(bool)
        d = _plane_eval(s.plane, x, ys)
        win = (slice(s.y0, s.y0 + h), slice(r0, r1))
        m &= d > zbuf[win]
        tex = cv2.remap(s.texture, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        np.copyto(zbuf[win], d, where=m)
        np.copyto(right[win], tex, where=m[:, :, None])
    return right


def _occlusion(surfaces, dvis, width, height):
    """Left pixels whose right position is covered by a nearer surface, or is out of view."""
    xr = np.arange(width, dtype=np.float64)[None, :] - dvis
    occ = xr < -0.5  # the match's pixel centre lies outside the right image
    for s in surfaces:
        h = s.mask.shape[0]
        rows = slice(s.y0, s.y0 + h)
        ys = np.arange(s.y0, s.y0 + h, dtype=np.float64)[:, None]
        x, mapx, mapy = _right_maps(s, xr[rows], ys)
        m = cv2.remap(s.mask, mapx, mapy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=0).astype(bool)
        occ[rows] |= m & (_plane_eval(s.plane, x, ys) > dvis[rows] + _OCCLUSION_EPS)
    return occ


def make_scene(height=752, width=1028, *, seed=0, min_disparity=None, max_disparity=None,
               n_objects=6, textures=None, style="inspection"):
    """Generate a rectified stereo scene of slanted textured planes with exact ground truth.

    Parameters
    ----------
    height, width : int
        Image size in pixels, 32 to 16384 each.
    seed : int
        Seed; the same seed and arguments give bit-identical arrays.
    min_disparity, max_disparity : float, optional
        Disparity range in pixels. Defaults scale with the width: about 100..1000 px at 4112 px
        wide, 25..250 px at 1028 px. The background touches the minimum and the nearest object
        the maximum.
    n_objects : int
        Number of occluding shapes (rectangles, discs, polygons). ``style="flying"`` draws twice
        as many.
    textures : list of (h, w[, 3]) uint8 ndarray, optional
        Images to texture the surfaces with instead of procedural concrete.
    style : {"inspection", "flying"}
        ``"inspection"``: concrete wall plane, a beam and a pillar crossing the image, then the
        objects in front. ``"flying"``: FlyingThings-like random coloured objects at any depth.

    Returns
    -------
    Scene
        Views, ground truth and provenance.

    Raises
    ------
    TypeError
        If a size, the seed or ``n_objects`` is not an integer.
    ValueError
        If a size is out of range, the disparity range is empty, negative or not smaller than the
        width, ``style`` is unknown or ``textures`` are malformed.

    Examples
    --------
    >>> s = make_scene(96, 128, seed=1)
    >>> s.left.shape, s.disparity.dtype
    ((96, 128, 3), dtype('float32'))
    """
    height = check_int("height", height, _MIN_SIZE, _MAX_SIZE)
    width = check_int("width", width, _MIN_SIZE, _MAX_SIZE)
    seed = check_int("seed", seed, 0, 2**63 - 1)
    n_objects = check_int("n_objects", n_objects, 0, 1000)
    if style not in _STYLES:
        raise ValueError(f"style must be one of {_STYLES}, got {style!r}")
    textures = _check_textures(textures)
    dmin = _DEFAULT_MIN_FRACTION * width if min_disparity is None else float(min_disparity)
    dmax = _DEFAULT_MAX_FRACTION * width if max_disparity is None else float(max_disparity)
    if not (np.isfinite(dmin) and np.isfinite(dmax)) or dmin < 0:
        raise ValueError(f"min_disparity must be finite and >= 0, got {dmin} (max {dmax})")
    if dmax <= dmin:
        raise ValueError(f"max_disparity ({dmax}) must be larger than min_disparity ({dmin})")
    if dmax >= width:
        raise ValueError(f"max_disparity ({dmax}) must be smaller than the width ({width})")

    rng = np.random.default_rng(seed)
    surfaces = _build_surfaces(rng, width, height, dmin, dmax, n_objects, style)
    scale = np.hypot(width, height) / 1000.0
    for i, s in enumerate(surfaces):  # own stream per surface: textures never shift geometry
        srng = np.random.default_rng([seed, 1, i])
        h, w = s.mask.shape
        s.texture = (_procedural_texture(srng, h, w, scale, style) if textures is None
                     else _user_texture(srng, textures, h, w))

    left, dvis = _render_left(surfaces, width, height)
    right = _render_right(surfaces, width, height)
    occ = _occlusion(surfaces, dvis, width, height)
    dvis32 = dvis.astype(np.float32)
    disp = np.where(occ, np.float32(np.nan), dvis32)
    params = {
        "height": height, "width": width, "style": style, "n_objects": n_objects,
        "min_disparity": dmin, "max_disparity": dmax,
        "textures": "procedural" if textures is None else f"user ({len(textures)})",
        "surfaces": [{"kind": s.kind, "plane": s.plane, "x0": s.x0, "y0": s.y0,
                      "shape": tuple(s.mask.shape)} for s in surfaces],
    }
    _log.debug("scene seed=%d %dx%d style=%s: %d surfaces, %.1f%% occluded",
               seed, width, height, style, len(surfaces), 100.0 * occ.mean())
    return Scene(left, right, disp, dvis32, occ, seed, params)
