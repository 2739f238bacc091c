"""Figure grids with OpenCV and numpy only (no matplotlib on the drone): one row per case.

Columns: the left image, the ground truth, then each method's disparity and its error map.
Disparities of a row share one colour scale, the ground truth's range (the paper's figure
normalises every prediction "with respect to the true disparity"); predictions outside it
saturate. Error maps share one scale everywhere, 0 to :data:`ERROR_TOP` px.
Black: no ground truth (or no prediction, in a disparity tile); white in an error tile:
no prediction where the ground truth is known.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..io.images import write_png as write_bgr_png

__all__ = ["Axes", "COLOURS", "ERROR_TOP", "FONT", "GridFigure", "as_rgb", "colour_bar", "colour_disparity", "colour_error",
           "disparity_key", "fit_width", "label_tile", "legend", "plot_bad_against_threshold",
           "plot_error_histogram", "ERROR_BINS", "write_rgb_png"]

#: Error (px) at the top of the error colour map: the largest ``badT`` threshold.
ERROR_TOP = 4.0
_HEADER_H = 28
_LEGEND_H = 44
#: The key's own width: a narrower grid is padded with white to it
_LEGEND_W = 1100
FONT = cv2.FONT_HERSHEY_SIMPLEX


def colour_bar(colormap, width, height=12):
    """(height, width, 3) uint8 RGB: ``colormap`` from its low end (left) to its high end."""
    ramp = np.linspace(0, 255, width).round().astype(np.uint8)[None].repeat(height, 0)
    return np.ascontiguousarray(cv2.applyColorMap(ramp, colormap)[..., ::-1])


def disparity_key(width, lo, hi, unit="px"):
    """(28, width, 3) uint8 RGB on white: the TURBO bar from ``lo`` (left) to ``hi`` (right),
    in ``unit``, and black = no prediction (a figure without error tiles)."""
    band = np.full((28, width, 3), 255, np.uint8)
    bar_w = min(240, max(32, width - 200))
    band[4:14, 6:6 + bar_w] = colour_bar(cv2.COLORMAP_TURBO, bar_w, 10)
    fmt = ".0f" if unit == "px" else ".3g"  # a 4K pair's 1024 px stays 1024, not 1.02e+03
    for t, x in ((f"{lo:{fmt}} {unit}", 6), (f"{hi:{fmt}} {unit}", 6 + bar_w - 40)):
        cv2.putText(band, t, (x, 25), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(band, (bar_w + 20, 4), (bar_w + 30, 14), (0, 0, 0), -1)
    cv2.putText(band, "no prediction", (bar_w + 36, 14), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return band


def legend(width):
    """The grid's key, (44, width, 3) uint8 RGB on white: the disparity colour bar (each row's
    ground-truth range), the error colour bar (0 to ERROR_TOP px), and boxed swatches for the
    colours that are no value: black (no ground truth; no prediction in a disparity tile) and
    white (no prediction, in an error tile)."""
    band = np.full((_LEGEND_H, width, 3), 255, np.uint8)
    bar_w = 160
    x = 6

    def text(t, at):
        cv2.putText(band, t, at, FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        return cv2.getTextSize(t, FONT, 0.4, 1)[0][0]

    for cmap, lo, hi in ((cv2.COLORMAP_TURBO, "low", "high disparity (row's GT range)"),
                         (cv2.COLORMAP_VIRIDIS, "0", f"{ERROR_TOP:g} px error")):
        band[6:18, x:x + bar_w] = colour_bar(cmap, bar_w)
        text(lo, (x, 34))
        x += max(bar_w, text(hi, (x + bar_w // 2, 34)) + bar_w // 2) + 24
    for value, label in ((0, "no ground truth / no prediction"), (255, "no prediction (error)")):
        cv2.rectangle(band, (x, 6), (x + 12, 18), (value,) * 3, -1)
        cv2.rectangle(band, (x, 6), (x + 12, 18), (128, 128, 128), 1)  # white on white: boxed
        x += 18 + text(label, (x + 18, 17)) + 18
    return band


def colour_disparity(d, lo, hi):
    """(H, W, 3) uint8 RGB: TURBO over ``[lo, hi]``, black where ``d`` is not finite."""
    d = np.asarray(d, np.float32)
    ok = np.isfinite(d)
    t = np.clip((np.where(ok, d, lo) - lo) / max(hi - lo, 1e-6), 0, 1)
    rgb = cv2.applyColorMap((t * 255 + 0.5).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    rgb = np.ascontiguousarray(rgb)
    rgb[~ok] = 0
    return rgb


def colour_error(d, gt, top=ERROR_TOP):
    """(H, W, 3) uint8 RGB of ``|d - gt|``: VIRIDIS over ``[0, top]``; black where the ground
    truth is unknown, white where it is known and nothing was predicted."""
    known = np.isfinite(gt)
    pred = np.isfinite(d)
    err = np.where(known & pred, np.abs(d - gt), 0).astype(np.float32)
    t = np.clip(err / top, 0, 1)
    rgb = np.ascontiguousarray(
        cv2.applyColorMap((t * 255 + 0.5).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1])
    rgb[~known] = 0
    rgb[known & ~pred] = 255
    return rgb


def as_rgb(img):
    """An image as (H, W, 3) uint8 RGB (grey repeated, 16-bit reduced to its top byte)."""
    img = np.asarray(img)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img


def label_tile(tile, text, scale=0.45):
    """Write ``text`` at the top left of ``tile`` on a dark band (in place)."""
    (w, h), base = cv2.getTextSize(text, FONT, scale, 1)
    tile[:h + base + 6, :min(w + 8, tile.shape[1])] //= 3
    cv2.putText(tile, text, (4, h + 3), FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def fit_width(img, width):
    """``img`` resized to ``width`` px wide, aspect kept."""
    h, w = img.shape[:2]
    if w == width:
        return img.copy()
    return cv2.resize(img, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA
                      if width < w else cv2.INTER_NEAREST)


class GridFigure:
    """Rows added one case at a time; :meth:`image` stacks them under a column header.

    Parameters
    ----------
    methods : list of str
        Method names, in column order.
    tile_width : int
        Every tile is resized to this width (nearest-neighbour never invents values when
        up-sizing; area-averaging when down-sizing).
    """

    def __init__(self, methods, tile_width=256):
        if not methods:
            raise ValueError("a grid needs at least one method")
        if not 32 <= tile_width <= 4096:
            raise ValueError(f"tile_width must be in [32, 4096], got {tile_width}")
        self.methods = list(methods)
        self.tile_width = int(tile_width)
        self.columns = ["left", "ground truth"] + [
            f"{m}{s}" for m in self.methods for s in ("", f" error 0..{ERROR_TOP:g} px")]
        self.rows = []

    def row(self, name, left, gt, disparities, notes=None):
        """Draw and keep one case's row; returns it as (h, W, 3) uint8 RGB.

        Parameters
        ----------
        name : str
        left : (H, W[, 3]) ndarray
        gt : (H, W) float ndarray, NaN = unknown
        disparities : dict of method name to (H, W) float ndarray
        notes : dict of method name to str, optional
            A short line for the method's tile (e.g. its bad1 and invalid).
        """
        notes = notes or {}
        lo, hi = (float(np.nanmin(gt)), float(np.nanmax(gt))) if np.isfinite(gt).any() \
            else (0.0, 1.0)
        tiles = [(as_rgb(left), name),
                 (colour_disparity(gt, lo, hi), f"{lo:.0f}..{hi:.0f} px")]
        for m in self.methods:
            d = disparities[m]
            tiles.append((colour_disparity(d, lo, hi), notes.get(m, m)))
            tiles.append((colour_error(d, gt), None))
        out = []
        for img, text in tiles:
            t = fit_width(img, self.tile_width)
            if text:
                label_tile(t, text)
            out.append(t)
        h = max(t.shape[0] for t in out)
        out = [np.pad(t, ((0, h - t.shape[0]), (0, 0), (0, 0))) for t in out]
        row = np.concatenate(out, axis=1)
        self.rows.append(row)
        return row

    def header(self):
        band = np.full((_HEADER_H, self.tile_width * len(self.columns), 3), 255, np.uint8)
        for i, text in enumerate(self.columns):
            scale = 0.5  # shrunk until the name fits its tile, not into the next column
            while scale > 0.25 and cv2.getTextSize(text, FONT, scale, 1)[0][0] > \
                    self.tile_width - 10:
                scale -= 0.05
            cv2.putText(band, text, (i * self.tile_width + 6, _HEADER_H - 9), FONT, scale,
                        (0, 0, 0), 1, cv2.LINE_AA)
        return band

    def image(self):
        """The header, every row so far and the key (:func:`legend`), (H, W, 3) uint8 RGB;
        rows split by a white line."""
        if not self.rows:
            raise ValueError("no rows yet")
        width = max(self.rows[0].shape[1], _LEGEND_W)
        pad = lambda a: np.pad(a, ((0, 0), (0, width - a.shape[1]), (0, 0)),  # noqa: E731
                               constant_values=255)
        sep = np.full((2, width, 3), 255, np.uint8)
        parts = [pad(self.header())]
        for r in self.rows:
            parts += [pad(r), sep]
        return np.concatenate(parts[:-1] + [legend(width)], axis=0)


def write_rgb_png(path, rgb):
    """Write an RGB uint8 image as PNG, atomically."""
    write_bgr_png(path, np.ascontiguousarray(rgb[..., ::-1]))


# -- charts ---------------------------------------------------------------------------------

COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14)]


class Axes:
    """A panel of ``size`` with data ranges mapped onto it, and simple drawing helpers."""

    def __init__(self, img, x0, y0, w, h, xr, yr):
        self.img, self.x0, self.y0, self.w, self.h, self.xr, self.yr = img, x0, y0, w, h, xr, yr
        cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (0, 0, 0), 1)

    def px(self, x, y):
        fx = (x - self.xr[0]) / max(self.xr[1] - self.xr[0], 1e-9)
        fy = (y - self.yr[0]) / max(self.yr[1] - self.yr[0], 1e-9)
        return (int(round(self.x0 + fx * self.w)),
                int(round(self.y0 + self.h - min(max(fy, 0), 1) * self.h)))

    def line(self, xs, ys, colour, dashed=False):
        pts = [self.px(x, y) for x, y in zip(xs, ys) if np.isfinite(y)]
        for i, (a, b) in enumerate(zip(pts, pts[1:])):
            if not dashed or i % 2 == 0:
                cv2.line(self.img, a, b, colour, 2, cv2.LINE_AA)

    def marker(self, x, y, colour, label):
        if not (np.isfinite(x) and np.isfinite(y)):
            return
        p = self.px(x, y)
        cv2.drawMarker(self.img, p, colour, cv2.MARKER_TILTED_CROSS, 12, 2)
        cv2.putText(self.img, label, (p[0] + 6, p[1] - 6), FONT, 0.4, colour, 1, cv2.LINE_AA)

    def text(self, s, x, y, colour=(0, 0, 0), scale=0.45):
        cv2.putText(self.img, s, (x, y), FONT, scale, colour, 1, cv2.LINE_AA)

    def ticks(self, xlabel, ylabel):
        for v in np.linspace(*self.xr, 5):
            p = self.px(v, self.yr[0])
            self.text(f"{v:g}", p[0] - 10, p[1] + 14, scale=0.35)
        for v in np.linspace(*self.yr, 5):
            p = self.px(self.xr[0], v)
            self.text(f"{v:.3g}", p[0] - 34, p[1] + 4, scale=0.35)
        self.text(xlabel, self.x0 + self.w // 2 - 40, self.y0 + self.h + 28, scale=0.4)
        self.text(ylabel, self.x0 + 4, self.y0 + 14, scale=0.4)


def plot_bad_against_threshold(means, thresholds, *, size=(420, 260)):
    """One RGB chart: each method's mean ``badT`` (% of the evaluated pixels, ``all``) against
    the threshold T, so a method that is only close (bad4 low, bad0.5 high) reads apart from one
    that is often far off. ``means``: {method: [bad % at each of ``thresholds``]}."""
    w, h = size
    mx, my = 60, 40
    img = np.full((h + 2 * my, w + mx + 20, 3), 255, np.uint8)
    top = max([v for vs in means.values() for v in vs if np.isfinite(v)] + [1.0]) * 1.1
    ax = Axes(img, mx, my, w, h, (0, max(thresholds)), (0, top))
    ax.ticks("threshold T px", "bad T % (mask all, mean over the cases)")
    x = mx
    for i, (name, values) in enumerate(means.items()):
        colour = COLOURS[i % len(COLOURS)]
        ax.line(thresholds, values, colour)
        for t, v in zip(thresholds, values):
            if np.isfinite(v):
                cv2.circle(img, ax.px(t, v), 3, colour, -1)
        cv2.putText(img, name, (x, 20), FONT, 0.45, colour, 1, cv2.LINE_AA)
        x += cv2.getTextSize(name, FONT, 0.45, 1)[0][0] + 16
    return img


#: |err| bins of the error histogram, px: 0.25 px wide up to 8 px, then one bin for the rest
ERROR_BINS = np.concatenate([np.arange(0, 8.01, 0.25), [np.inf]])


def plot_error_histogram(counts, *, size=(420, 260)):
    """One RGB chart: each method's share of predicted pixels per |err| bin (:data:`ERROR_BINS`;
    the last point holds everything beyond 8 px). ``counts``: {method: counts per bin}."""
    w, h = size
    mx, my = 60, 40
    img = np.full((h + 2 * my, w + mx + 20, 3), 255, np.uint8)
    centres = list((ERROR_BINS[:-2] + ERROR_BINS[1:-1]) / 2) + [8.25]
    shares = {m: 100.0 * np.asarray(c, float) / max(1, int(np.sum(c))) for m, c in counts.items()}
    top = max([float(v.max()) for v in shares.values()] + [1.0]) * 1.1
    ax = Axes(img, mx, my, w, h, (0, 8.5), (0, top))
    ax.ticks("|err| px (last: beyond 8)", "% of predicted pixels, all cases")
    x = mx
    for i, (name, v) in enumerate(shares.items()):
        colour = COLOURS[i % len(COLOURS)]
        ax.line(centres, v, colour)
        cv2.putText(img, name, (x, 20), FONT, 0.45, colour, 1, cv2.LINE_AA)
        x += cv2.getTextSize(name, FONT, 0.45, 1)[0][0] + 16
    return img
