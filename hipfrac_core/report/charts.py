"""Two small charts of the report drawn directly (OpenCV lines, Pillow text): the force history and the FRI bars.

The report's matplotlib figures cost more than everything else of a report
together -- importing matplotlib's figure and Agg canvas, then laying out
and drawing each figure -- for a line chart and a bar chart.  These are
drawn here at the size they are printed (``width_mm`` at
:data:`~hipfrac_core.report.stress_map.DPI`), with round ticks
(:func:`nice_ticks`), a light grid, a legend in the upper right corner and
the axis labels, so a chart costs a few milliseconds.  The same data give
the same PNG bytes.  The ensemble and trend figures (only in reports that
have them) stay matplotlib's.
"""
from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np

__all__ = ["line_chart_png", "bar_chart_png", "nice_ticks", "TAB_COLOURS"]

#: matplotlib's "tab" colours (RGB), the colours of the report's series.
TAB_COLOURS = {"tab:blue": (31, 119, 180), "tab:orange": (255, 127, 14), "tab:green": (44, 160, 44),
               "tab:red": (214, 39, 40), "tab:purple": (148, 103, 189), "tab:gray": (127, 127, 127)}
_CYCLE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values covering ``lo .. hi`` (steps 1, 2, 2.5 or 5 x 10^k).

    >>> nice_ticks(0, 3.4)
    [0.0, 1.0, 2.0, 3.0]
    >>> nice_ticks(0, 1.1)
    [0.0, 0.25, 0.5, 0.75, 1.0]
    """
    span = float(hi - lo)
    if not span > 0:
        return [float(lo)]
    raw = span / n
    mag = 10 ** np.floor(np.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw * 0.999)
    first = np.ceil(lo / step - 1e-9) * step
    return [round(float(v), 10) + 0.0 for v in np.arange(first, hi + step * 1e-6, step)]  # + 0.0: no -0.0


def _fmt(v: float) -> str:
    return f"{v + 0.0:g}"  # + 0.0: no "-0"


class _Canvas:
    """An RGB canvas with a plotting box, data-to-pixel maps and text drawn last (over the lines)."""

    def __init__(self, width_mm: float, height_mm: float, *, font_pt: float = 6.5):
        from hipfrac_core.report.stress_map import DPI, _font

        self.k = DPI / 72.0
        self.W, self.H = int(round(width_mm / 25.4 * DPI)), int(round(height_mm / 25.4 * DPI))
        self.img = np.full((self.H, self.W, 3), 255, np.uint8)
        self.font = _font(font_pt)
        self.line_h = self.font.getbbox("Hg")[3] + 2
        self.texts: list[tuple] = []

    def frame(self, xlo, xhi, ylo, yhi, *, left_px: float, bottom_px: float):
        self.x0, self.x1 = float(left_px), float(self.W - 0.02 * self.W)
        self.y0, self.y1 = 0.03 * self.H, float(self.H - bottom_px)
        self.xlo, self.xhi, self.ylo, self.yhi = float(xlo), float(xhi), float(ylo), float(yhi)

    def legend_height(self, n: int, font=None) -> float:
        """Pixels the legend of ``n`` entries takes from the top of the plotting box (with its margins)."""
        font = font or self.font
        return (font.getbbox("Hg")[3] + 3) * n + 4 + 8 * self.k

    def headroom(self, top: float, px: float) -> None:
        """Raise the y range so that data up to ``top`` stay ``px`` pixels below the box's top (the legend's room)."""
        ph = self.y1 - self.y0
        self.yhi = self.ylo + (top - self.ylo) * ph / max(ph - px, 1.0)

    def px(self, x, y) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        u = self.x0 + (x - self.xlo) / (self.xhi - self.xlo) * (self.x1 - self.x0)
        v = self.y1 - (y - self.ylo) / (self.yhi - self.ylo) * (self.y1 - self.y0)
        return np.stack([u, v], axis=-1)

    def line(self, pts, colour, width_pt: float = 1.2, dash: tuple[float, float] | None = None) -> None:
        import cv2

        from hipfrac_core.report.stress_map import _dashed

        pts = np.asarray(pts, float)
        w = max(1, int(round(width_pt * self.k)))
        if dash:
            _dashed(self.img, pts, colour, w, dash[0] * self.k, dash[1] * self.k)
        else:
            cv2.polylines(self.img, [np.round(pts * 16).astype(np.int32)], False, colour, w, cv2.LINE_AA, shift=4)

    def rect(self, x0, y0, x1, y1, colour, fill: bool = True) -> None:
        import cv2

        p0, p1 = (int(round(x0)), int(round(y0))), (int(round(x1)), int(round(y1)))
        cv2.rectangle(self.img, p0, p1, colour, -1 if fill else 1)

    def text(self, at, s: str, anchor: str = "mm", rotate: bool = False) -> None:
        self.texts.append((tuple(float(v) for v in at), s, anchor, rotate))

    def axes(self, xticks, yticks, xlabels=None, *, xlabel: str = "", ylabel: str = "", grid_x: bool = True) -> None:
        grey = (235, 235, 235)
        for t in yticks:
            y = float(self.px(self.xlo, t)[1])
            self.line([[self.x0, y], [self.x1, y]], grey, 0.6)
            self.line([[self.x0 - 3 * self.k, y], [self.x0, y]], (0, 0, 0), 0.6)
            self.text((self.x0 - 4 * self.k, y), _fmt(t), "rm")
        for i, t in enumerate(xticks):
            x = float(self.px(t, self.ylo)[0])
            if grid_x:
                self.line([[x, self.y0], [x, self.y1]], grey, 0.6)
            self.line([[x, self.y1], [x, self.y1 + 3 * self.k]], (0, 0, 0), 0.6)
            self.text((x, self.y1 + 4 * self.k), xlabels[i] if xlabels else _fmt(t), "ma")

    def decorate(self, *, xlabel: str, ylabel: str) -> None:
        self.rect(self.x0, self.y0, self.x1, self.y1, (0, 0, 0), fill=False)
        if xlabel:
            self.text(((self.x0 + self.x1) / 2, self.H - 2), xlabel, "md")
        if ylabel:
            self.text((2, (self.y0 + self.y1) / 2), ylabel, "lm", rotate=True)

    def legend(self, entries: Sequence[tuple[str, tuple, str]], font=None) -> None:
        """Entries (label, colour, kind "line" | "dash" | "box") in a framed box at the upper right."""
        font = font or self.font
        lh = font.getbbox("Hg")[3] + 3
        sw = 14 * self.k
        w = max(font.getlength(t) for t, _, _ in entries) + sw + 10 * self.k
        bx1, by0 = self.x1 - 4 * self.k, self.y0 + 4 * self.k
        bx0, by1 = bx1 - w, by0 + lh * len(entries) + 4
        self.rect(bx0, by0, bx1, by1, (255, 255, 255))
        self.rect(bx0, by0, bx1, by1, (204, 204, 204), fill=False)
        for i, (label, colour, kind) in enumerate(entries):
            y = by0 + 2 + lh * (i + 0.5)
            if kind == "box":
                self.rect(bx0 + 4, y - lh * 0.3, bx0 + 4 + sw, y + lh * 0.3, colour)
            else:
                self.line([[bx0 + 4, y], [bx0 + 4 + sw, y]], colour, 0.9, (3.0, 1.5) if kind == "dash" else None)
            self.texts.append(((bx0 + 8 + sw, y), label, "lm", False, font))

    def png(self) -> bytes:
        from PIL import Image, ImageDraw

        im = Image.fromarray(self.img)
        d = ImageDraw.Draw(im)
        for at, s, anchor, rotate, *font in self.texts:
            f = font[0] if font else self.font
            if rotate:  # a y-axis label: drawn on a tile, turned 90 degrees
                tile = Image.new("RGB", (int(np.ceil(f.getlength(s))) + 2, self.line_h), (255, 255, 255))
                ImageDraw.Draw(tile).text((1, 0), s, font=f, fill=(0, 0, 0))
                tile = tile.rotate(90, expand=True)
                im.paste(tile, (int(at[0]), int(at[1] - tile.size[1] / 2)))
            else:
                d.text(at, s, font=f, fill=(0, 0, 0), anchor=anchor)
        from hipfrac_core.report.raster import PNG_COMPRESS_LEVEL

        buf = io.BytesIO()
        im.save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
        return buf.getvalue()


def line_chart_png(x, series: Sequence[dict], *, xlabel: str, ylabel: str, width_mm: float,
                   height_mm: float, markers: Sequence[tuple[float, float, str]] = ()) -> bytes:
    """Lines ``series`` ([{"y", "label", "colour", "dashed"}]) over ``x``, round ticks, legend upper right.

    ``markers``: points (x, y, colour name of :data:`TAB_COLOURS`) drawn as dots (e.g. the peak).
    """
    x = np.asarray(x, float)
    ys = [np.asarray(s["y"], float) for s in series]
    ymin = min(0.0, *(float(np.nanmin(y)) for y in ys))
    ymax = max(float(np.nanmax(y)) for y in ys)
    pad = 0.05 * (ymax - ymin or 1.0)
    xt, yt = nice_ticks(x.min(), x.max()), nice_ticks(ymin, ymax + pad)
    c = _Canvas(width_mm, height_mm)
    left = max(c.font.getlength(_fmt(t)) for t in yt) + c.line_h + 8 * c.k
    c.frame(x.min() - 0.04 * np.ptp(x), x.max() + 0.04 * np.ptp(x), ymin - pad, ymax + pad,
            left_px=left, bottom_px=2 * c.line_h + 6 * c.k)
    c.headroom(ymax + pad, c.legend_height(len(series)))  # the legend above the curves, hiding none
    c.axes(xt, [t for t in yt if ymin - pad <= t <= ymax + pad], xlabel=xlabel, ylabel=ylabel)
    for s, y in zip(series, ys):
        col = TAB_COLOURS.get(s["colour"], s["colour"])
        c.line(c.px(x, y), col, 0.9, (4.0, 2.0) if s.get("dashed") else None)
    import cv2

    for mx, my, colour in markers:
        p = c.px(mx, my)
        cv2.circle(c.img, (int(round(p[0] * 16)), int(round(p[1] * 16))), int(round(2.0 * c.k * 16)),
                   TAB_COLOURS[colour], -1, cv2.LINE_AA, shift=4)
    c.decorate(xlabel=xlabel, ylabel=ylabel)
    c.legend([(s["label"], TAB_COLOURS.get(s["colour"], s["colour"]), "dash" if s.get("dashed") else "line")
              for s in series])
    return c.png()


def bar_chart_png(groups: Sequence[str], series: Sequence[tuple[str, Sequence[float]]], *, ylabel: str,
                  width_mm: float, height_mm: float, hline: float | None = None) -> bytes:
    """Grouped bars: one group per ``groups`` label, one bar per series (label, values) in the tab colours.

    ``hline``: a dotted reference line across (e.g. FRI = 1); non-finite values draw no bar.
    """
    vals = np.array([np.asarray(v, float) for _, v in series])  # (series, groups)
    finite = vals[np.isfinite(vals)]
    ymax = max(float(finite.max()) if finite.size else 1.0, hline or 0.0) * 1.05
    yt = nice_ticks(0.0, ymax)
    c = _Canvas(width_mm, height_mm)
    from hipfrac_core.report.stress_map import _font

    left = max(c.font.getlength(_fmt(t)) for t in yt) + c.line_h + 8 * c.k
    n = len(groups)
    c.frame(-0.5, n - 0.5, 0.0, ymax, left_px=left, bottom_px=c.line_h + 6 * c.k)
    c.headroom(ymax, c.legend_height(len(series), _font(5.5)))  # the legend above the bars and the line
    c.axes(list(range(n)), [t for t in yt if t <= ymax], list(groups), ylabel=ylabel, grid_x=False)
    w = 0.8 / max(len(series), 1)
    for i, (_, v) in enumerate(series):
        col = TAB_COLOURS[_CYCLE[i % len(_CYCLE)]]
        for j, y in enumerate(np.asarray(v, float)):
            if np.isfinite(y):
                xc = j + (i - (len(series) - 1) / 2) * w
                (ax, ay), (bx, by) = c.px(xc - w / 2, y), c.px(xc + w / 2, 0.0)
                c.rect(ax, ay, bx - 1, by, col)
    if hline is not None:
        y = float(c.px(0, hline)[1])
        c.line([[c.x0, y], [c.x1, y]], (0, 0, 0), 0.6, (1.0, 1.5))
    c.decorate(xlabel="", ylabel=ylabel)
    c.legend([(label, TAB_COLOURS[_CYCLE[i % len(_CYCLE)]], "box") for i, (label, _) in enumerate(series)],
             font=_font(5.5))
    return c.png()
