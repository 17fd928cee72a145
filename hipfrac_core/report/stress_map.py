"""The report's von Mises heat map, drawn directly at the size it is shown (numpy, OpenCV, Pillow).

Same picture and rules as :func:`hipfrac_core.femur.heatmap.heatmap_figure`
(the matplotlib figure of ``hipfrac fe`` and the notebooks): elements in the
stress maps' colour rule (:mod:`hipfrac_core.report.raster`, scale 0 to
the 99th percentile of element stress, :func:`~hipfrac_core.femur.heatmap.color_limits`),
the ROI outlines (Fig. 5.7) with their names, the loads as arrows with
their magnitudes in N and the supports (:func:`~hipfrac_core.femur.heatmap.load_symbols`,
Fig. 5.6), the maximum marked, a colour bar in MPa, the title, a legend
below the plot with each ROI's FRI, and a 10 mm scale bar in place of axes.

Why not matplotlib: laying out and drawing that figure twice (``bbox_inches
="tight"``) took 1.2 s of a 2.5 s report; this takes a few tens of ms.
Every label's box is measured before it is drawn and kept in
:attr:`StressMap.boxes`, so that the labels are placed clear of each other
(the maximum's label tries the same offsets as the figure's) and a test can
check it.  The output is a pure function of the FE result: the same PNG
bytes every run.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np

from hipfrac_core.report.raster import PNG_COMPRESS_LEVEL, colour_rule_rgb, field_image

__all__ = ["StressMap", "render_stress_map", "DPI"]

#: Print resolution of the report's raster figures (px per inch at the size shown).
DPI = 150
_PT = DPI / 72.0  # px per point
_ROI_WORDS = {"neck": "neck", "intertrochanter": "intertrochanteric", "subtrochanter": "subtrochanteric"}
_ROI_RGB = {"neck": (31, 119, 180), "intertrochanter": (44, 160, 44), "subtrochanter": (148, 103, 189)}
_MAGENTA = (255, 0, 255)


def _font(size_pt: float):
    from PIL import ImageFont

    return ImageFont.load_default(size=max(1.0, size_pt * _PT))  # Pillow's own FreeType font: no file lookup


@dataclass(frozen=True)
class StressMap:
    """A rendered heat map: RGB pixels and where everything was put (pixels, (x0, y0, x1, y1), y down).

    ``boxes`` lists every text label (name, box); ``plot`` the plotting area,
    ``legend``, ``colour_bar`` and ``title`` their boxes; ``scale_px_per_mm``
    and ``origin_mm`` map mm to pixels (:meth:`to_px`); ``field`` is the
    plotting area's pixels before anything was drawn over the elements.
    """

    rgb: np.ndarray
    field: np.ndarray
    boxes: tuple[tuple[str, tuple[float, float, float, float]], ...]
    plot: tuple[float, float, float, float]
    legend: tuple[float, float, float, float]
    colour_bar: tuple[float, float, float, float]
    title: tuple[float, float, float, float]
    scale_px_per_mm: float
    origin_mm: tuple[float, float]
    vmax: float = 1.0

    def to_px(self, xy_mm) -> np.ndarray:
        """Pixel (column, row) coordinates of points in mm (the mesh's frame)."""
        return (np.asarray(xy_mm, float) - np.asarray(self.origin_mm)) * self.scale_px_per_mm \
            + np.asarray(self.plot[:2])

    def png(self) -> bytes:
        """The picture as PNG bytes (no metadata: the same bytes for the same picture)."""
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.rgb).save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
        return buf.getvalue()


def _wrap(text: str, font, width: float) -> list[str]:
    lines: list[str] = []
    for para in text.split("\n"):
        cur = ""
        for word in para.split(" "):
            trial = f"{cur} {word}".strip()
            if cur and font.getlength(trial) > width:
                lines.append(cur)
                cur = word
            else:
                cur = trial
        lines.append(cur)
    return lines


def _overlap(a, b, pad: float = 1.0) -> bool:
    return min(a[2], b[2]) - max(a[0], b[0]) > pad and min(a[3], b[3]) - max(a[1], b[1]) > pad


def _nice_ticks(vmax: float) -> list[float]:
    """About five round tick values from 0 to ``vmax`` (steps 1, 2, 2.5 or 5 x 10^n)."""
    if not vmax > 0:
        return [0.0]
    raw = vmax / 5
    mag = 10 ** np.floor(np.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    return [float(v) for v in np.arange(0, vmax * (1 + 1e-9), step)]


def _dashed(img, pts, colour, thickness: int, dash: float, gap: float) -> None:
    import cv2

    pos, on = 0.0, True
    for a, b in zip(pts[:-1], pts[1:]):
        seg = float(np.hypot(*(b - a)))
        t = 0.0
        while t < seg:
            left = (dash if on else gap) - pos
            step = min(left, seg - t)
            if on:
                p0, p1 = a + (b - a) * (t / seg), a + (b - a) * ((t + step) / seg)
                cv2.line(img, tuple(np.round(p0 * 16).astype(int)), tuple(np.round(p1 * 16).astype(int)), colour,
                         thickness, cv2.LINE_AA, shift=4)
            t += step
            pos += step
            if pos >= (dash if on else gap) - 1e-9:
                pos, on = 0.0, not on


def _poly(img, pts, colour, thickness: int, closed: bool = False) -> None:
    import cv2

    cv2.polylines(img, [np.round(np.asarray(pts) * 16).astype(np.int32)], closed, colour, thickness, cv2.LINE_AA,
                  shift=4)


def render_stress_map(fe_result, *, width_mm: float = 87.0, case_words: str | None = None,
                      vmax_mpa: float | None = None) -> StressMap:
    """The heat map of ``fe_result`` ``width_mm`` wide at :data:`DPI` (von Mises stress, MPa)."""
    import cv2
    from PIL import Image, ImageDraw

    from hipfrac_core.femur.heatmap import COLOUR_RULE, ELEMENT_WORDS, color_limits, load_symbols

    mesh = fe_result.mesh
    xy = np.asarray(mesh.nodes_m, float) * 1e3  # mm
    c = np.asarray(fe_result.von_mises_pa, float) * 1e-6  # MPa per element
    _, p99, cmax = color_limits(c)
    vmax = max(p99 if vmax_mpa is None else float(vmax_mpa), 1e-12)
    W = int(round(width_mm / 25.4 * DPI))
    m = int(round(4 * _PT))
    f7, f8 = _font(6.5), _font(7)  # print sizes: the PDF's small print is 7.5 pt
    line7 = f7.getbbox("Hg")[3] + 2

    # title (wrapped to the width), as the figure's
    case = case_words or str(fe_result.case).replace("_", "-")
    element = ELEMENT_WORDS.get(str(fe_result.element).lower(), str(fe_result.element))
    rule = f"\n{COLOUR_RULE}" if vmax_mpa is None else ""
    title = (f"{case} ({element}): max {fe_result.max_von_mises_mpa:.1f} MPa, "
             f"whole-femur FRI {fe_result.fri['whole']:.3g}{rule}")
    title_lines = _wrap(title, f8, W - 2 * m)
    line8 = f8.getbbox("Hg")[3] + 3
    title_h = len(title_lines) * line8

    # data extent: the femur, the arrow tails and half a load label either side; 4 mm round, 12 mm on top
    symbols = load_symbols(fe_result)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    half = np.array([0.09 * float(np.ptp(xy, axis=0).max()), 0.0])
    for kind, _, tail, _, _ in symbols:
        if kind == "force":
            lo, hi = np.minimum(lo, tail - half), np.maximum(hi, tail + half)
    pad = 4.0
    lo, hi = lo - [pad, 3 * pad], hi + [pad, pad]
    # colour bar: gap, bar, ticks, tick labels, rotated label
    ticks = [t for t in _nice_ticks(vmax) if t <= vmax * (1 + 1e-9)]
    tick_w = max(f7.getlength(f"{t:g}") for t in ticks)
    bar_w = int(round(2.3 / 25.4 * DPI))  # 2.3 mm
    cbar_w = int(8 + bar_w + 4 + tick_w + 6 + line7)
    legend_rows = int(np.ceil(sum(1 for n in mesh.roi_polygons_m if n != "whole") / 2))
    legend_h = legend_rows * (line7 + 2)
    scalebar_h = line7 + 8
    max_plot_h = int(0.95 * W) - (m + title_h + m + scalebar_h + m + legend_h + m)
    s = min((W - 2 * m - cbar_w) / float(hi[0] - lo[0]), max_plot_h / float(hi[1] - lo[1]))
    pw, ph = int(np.ceil((hi[0] - lo[0]) * s)), int(np.ceil((hi[1] - lo[1]) * s))
    x0 = int((W - pw - cbar_w) // 2)
    y0 = m + title_h + m
    H = y0 + ph + m + scalebar_h + legend_h + m

    img = np.full((H, W, 3), 255, np.uint8)

    def px(p):
        return (np.asarray(p, float) - lo) * s + [x0, y0]

    rgb, _ = field_image((xy - lo) * s, mesh.triangles, c, (ph, pw), vmax)
    img[y0:y0 + ph, x0:x0 + pw] = rgb
    # ROI outlines (whole femur solid black, the three ROIs dashed in their colours)
    polys = {n: np.vstack([p, p[:1]]) * 1e3 for n, p in mesh.roi_polygons_m.items()}
    if "whole" in polys:
        _poly(img, px(polys["whole"]), (0, 0, 0), max(1, int(round(0.8 * _PT))))
    for n, p in polys.items():
        if n != "whole":
            _dashed(img, px(p), _ROI_RGB.get(n, (255, 255, 255)), max(1, int(round(1.2 * _PT))), 4 * _PT, 2.5 * _PT)
    boxes: list[tuple[str, tuple[float, float, float, float]]] = []
    texts: list[tuple[tuple[float, float], str, Any, tuple, str]] = []  # (xy, text, font, fill, anchor)

    def place(name, at, text, font, fill=(0, 0, 0), anchor="mm"):
        box = ImageDraw.Draw(Image.new("RGB", (1, 1))).multiline_textbbox(tuple(at), text, font=font, anchor=anchor,
                                                                             spacing=1, align="center")
        x0_, y0_, x1_, y1_ = (float(v) for v in box)
        boxes.append((name, (x0_, y0_, x1_, y1_)))
        texts.append((tuple(at), text, font, fill, anchor))
        return box

    label_boxes = []  # ROI names: white on a translucent dark box
    for n, p in polys.items():
        if n != "whole":
            at = px(p[:-1].mean(axis=0))
            b = place(f"roi:{n}", at, _ROI_WORDS.get(n, n), f7, (255, 255, 255))
            label_boxes.append(b)
    arrow_w = max(1, int(round(1.2 * _PT)))
    for kind, words, tail, head, pts in symbols:
        if kind == "force":
            t, h = px(tail), px(head)
            cv2.arrowedLine(img, tuple(np.round(t * 16).astype(int)), tuple(np.round(h * 16).astype(int)), (0, 0, 0),
                            arrow_w, cv2.LINE_AA, shift=4, tipLength=min(0.3, 14 * _PT / max(np.hypot(*(h - t)), 1)))
            name, _, value = words.rpartition(" ")
            name, _, newton = name.rpartition(" ")
            place(f"load:{name}", px(tail - [0, 2.0]), f"{name}\n{newton} {value}", f7, anchor="md")
        else:
            order = np.argsort(pts[:, 0] + pts[:, 1] * 1e-3)
            _dashed(img, px(pts[order]), (89, 89, 89), max(1, int(round(2.0 * _PT))), 1.0 * _PT, 2.0 * _PT)
            distal = "distal" in words
            at = pts.mean(axis=0) + ([0.0, 2.0] if distal else [0.0, -2.0])
            place(f"support:{words}", px(at), words, f7, (51, 51, 51), anchor="ma" if distal else "md")
    # the maximum: its label at the first of the figure's offsets (mm) where it hides no other label
    loc = getattr(fe_result, "max_von_mises_location_px", None)
    if loc is not None:
        mm = np.asarray(loc, float) * float(mesh.spacing_mm)
        text = f"max {cmax:.1f} MPa"
        others = [b for _, b in boxes]
        choice = None
        for dx, dy in ((12, -12), (12, 12), (-12, -12), (-12, 12), (20, 0), (-20, 0), (0, 20), (0, -20)):
            at = px(mm + [dx, dy])
            anchor = "ls" if dx >= 0 else "rs"
            box = ImageDraw.Draw(Image.new("RGB", (1, 1))).textbbox(tuple(at), text, font=f7, anchor=anchor)
            inside = box[0] >= 0 and box[2] <= W and box[1] >= y0 and box[3] <= y0 + ph
            if inside and not any(_overlap(box, o) for o in others):
                choice = (at, anchor)
                break
        at, anchor = choice or (px(mm + [12, -12]), "ls")
        place("max", at, text, f7, _MAGENTA, anchor=anchor)
        cv2.arrowedLine(img, tuple(np.round(np.asarray(at) * 16).astype(int)), tuple(np.round(px(mm) * 16).astype(int)),
                        _MAGENTA, max(1, int(round(1.0 * _PT))), cv2.LINE_AA, shift=4, tipLength=0.2)
    # colour bar (0 .. vmax, a triangle on top when the maximum is above the scale)
    bx0, by0 = x0 + pw + 8, y0 + int(0.12 * ph)
    bh = int(0.76 * ph)
    levels = np.linspace(vmax, 0, bh, endpoint=False) - vmax / bh / 2
    img[by0:by0 + bh, bx0:bx0 + bar_w] = colour_rule_rgb(levels, vmax)[:, None, :]
    if cmax > vmax:
        tri = np.array([[bx0, by0 - 1], [bx0 + bar_w, by0 - 1], [bx0 + bar_w / 2, by0 - 1 - bar_w]], float)
        cv2.fillConvexPoly(img, np.round(tri * 16).astype(np.int32), tuple(int(v) for v in colour_rule_rgb(2 * vmax, vmax)),
                           cv2.LINE_AA, shift=4)
    cv2.rectangle(img, (bx0, by0), (bx0 + bar_w, by0 + bh), (0, 0, 0), 1)
    for t in ticks:
        ty = by0 + bh - t / vmax * bh
        cv2.line(img, (bx0 + bar_w, int(round(ty))), (bx0 + bar_w + 4, int(round(ty))), (0, 0, 0), 1)
        place(f"tick:{t:g}", (bx0 + bar_w + 6, ty), f"{t:g}", f7, anchor="lm")
    colour_bar = (float(bx0), float(by0 - (bar_w if cmax > vmax else 0)), float(bx0 + cbar_w - 8), float(by0 + bh))
    # scale bar (10 mm) and legend below the plot
    sy = y0 + ph + m + line7 // 2
    cv2.line(img, (x0, sy), (x0 + int(round(10 * s)), sy), (0, 0, 0), max(1, int(round(1.2 * _PT))))
    place("scale", (x0 + 10 * s + 6, sy), "10 mm", f7, anchor="lm")
    ly = y0 + ph + m + scalebar_h
    roi_names = [n for n in polys if n != "whole"]
    col_w = (W - 2 * m) / 2
    for i, n in enumerate(roi_names):
        lx, yy = m + (i % 2) * col_w, ly + (i // 2) * (line7 + 2) + line7 / 2
        _dashed(img, np.array([[lx, yy], [lx + 8 * _PT, yy]]), _ROI_RGB.get(n, (0, 0, 0)),
                max(1, int(round(1.2 * _PT))), 3 * _PT, 1.5 * _PT)
        place(f"legend:{n}", (lx + 10 * _PT, yy), f"{_ROI_WORDS.get(n, n)}: FRI {fe_result.fri[n]:.3g}", f7,
              anchor="lm")
    legend = (float(m), float(ly), float(W - m), float(ly + legend_h))

    # text last, over everything (the ROI names on a translucent dark box, as the figure's)
    im = Image.fromarray(img)
    shade = Image.new("RGBA", im.size, (0, 0, 0, 0))
    sd = ImageDraw.Draw(shade)
    for b in label_boxes:
        sd.rounded_rectangle((b[0] - 3, b[1] - 2, b[2] + 3, b[3] + 2), radius=4, fill=(0, 0, 0, 115))
    im = Image.alpha_composite(im.convert("RGBA"), shade).convert("RGB")
    d = ImageDraw.Draw(im)
    for i, line in enumerate(title_lines):
        d.text((W / 2, m + i * line8), line, font=f8, fill=(0, 0, 0), anchor="ma")
    title_box = (float(m), float(m), float(W - m), float(m + title_h))
    for at, text, font, fill, anchor in texts:
        d.multiline_text(at, text, font=font, fill=fill, anchor=anchor, spacing=1, align="center")
    # the colour bar's label, turned 90 degrees
    lab = "von Mises stress (MPa)"
    lw = int(np.ceil(f7.getlength(lab)))
    tile = Image.new("RGB", (lw, line7), (255, 255, 255))
    ImageDraw.Draw(tile).text((0, 0), lab, font=f7, fill=(0, 0, 0))
    tile = tile.rotate(90, expand=True)
    lx = int(bx0 + bar_w + 6 + tick_w + 6)
    ly0 = int(by0 + bh / 2 - tile.size[1] / 2)
    im.paste(tile, (lx, max(ly0, 0)))
    boxes.append(("colour bar label", (float(lx), float(ly0), float(lx + tile.size[0]), float(ly0 + tile.size[1]))))
    return StressMap(rgb=np.asarray(im), field=rgb, boxes=tuple(boxes), plot=(float(x0), float(y0), float(x0 + pw), float(y0 + ph)),
                     legend=legend, colour_bar=colour_bar, title=title_box, scale_px_per_mm=float(s),
                     origin_mm=(float(lo[0]), float(lo[1])), vmax=float(vmax))
