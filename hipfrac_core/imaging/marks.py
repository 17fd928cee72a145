"""Burned-in annotation marks of any colour: white, black or grey lines, boxes, text, blocks and legends.

A grey export (or a colour one whose coloured overlay was already filled,
:mod:`hipfrac_core.imaging.overlay`) can carry annotations drawn in white,
black or grey -- region boxes, a line across the image, a name in a corner,
a legend -- which no colour test can see (Ammar et al. 2024, Computer
Methods in Biomechanics and Biomedical Engineering: Imaging &
Visualization 11:7, Fig. 1a, shows such exports).  :func:`find_marks`
finds them by intensity *and* shape: a burned-in mark is drawn with one
value at the image's extreme (flat, stepping off its surroundings within a
pixel), whereas the scan's brightest structure, a cortex, is a blurred
noisy ridge; its shape then says what it is (a straight line or a box
outline, text, a solid block, a legend at the border).  The segmentation
inpaints the marks (:func:`hipfrac_core.imaging.overlay.fill_overlay`),
refuses a scan whose marks cover too much of the head disc or neck band,
and never takes a legend or a block at the border for bone.

Limits: lossless exports (PNG, DICOM).  JPEG rings round a mark and breaks
its flatness, so white or black marks of a JPEG export may be missed
(colour overlay is still found by colour); a mark drawn in mid-grey inside
the image is not found (it is neither extreme nor noise-free).

>>> import numpy as np
>>> a = np.full((60, 60), 50.0) + np.random.default_rng(0).normal(0, 2, (60, 60))
>>> a[30:32, :] = 255.0                                   # a white line across the image
>>> [(m.kind, m.colour) for m in find_marks(a, 0.5).items]
[('line', 'white')]
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: A mark's pixels lie within this fraction of the image's intensity range of its extreme value
#: (the brightest or the darkest pixel of the image): burned-in white and black are saturated
#: (anti-aliased text keeps its strokes' cores within 5 % of full white).
EXTREME_TOLERANCE = 0.10
#: A thin mark stands out of its surroundings by at least this fraction of the range (white top-hat
#: for white marks, black top-hat for black ones, with a disc of :data:`STROKE_MM` radius).
MARK_CONTRAST = 0.12
#: Strokes (lines, box outlines, letters) up to twice this width (mm) are found by the top-hats.
STROKE_MM = 2.0
#: At least this share of a mark's pixels lies within :data:`FLAT_TOLERANCE` of the range of the mark's
#: median: burned-in pixels are drawn with one value (lossless exports); a cortex's brightest pixels carry
#: the scan's noise and blur (at most 35 % of them that flat on the phantoms and CT femurs).
MIN_FLAT_SHARE = 0.5
FLAT_TOLERANCE = 0.004
#: Components of fewer pixels are noise, not marks.
MIN_MARK_PIXELS = 6
#: Straight runs: a component whose pixels lie within a stroke of at most :data:`MAX_MARK_SEGMENTS`
#: straight lines, each at least :data:`MIN_LINE_MM` long, is a line or a box outline.
MIN_LINE_MM = 4.0
MAX_MARK_SEGMENTS = 6
#: A component no larger than this (mm, both sides) is a character of text.
TEXT_MM = 6.0
#: A glyph of anti-aliased text stands out of its surroundings by at least this fraction of the range
#: (the top-hat of :data:`STROKE_MM`); a cortex's ridge by about half of it.
TEXT_CONTRAST = 0.25
#: Width of a glyph of burned-in text (mm): an anti-aliased glyph's grey parts lie within half of it
#: of its crisp stems (8-10 px glyphs at 0.5 mm pixels).
GLYPH_MM = 3.0
#: A solid block or a legend covers at most this fraction of the image (more is the background).
MAX_BLOCK_FRACTION = 0.05
#: Noise-free: the Laplacian stays within this fraction of the range over 3 x 3 pixels (a legend's
#: ramp, a label's box; a scan's noise gives a Laplacian of several per cent).
NOISE_FREE = 0.006
#: A burned-in mark steps to its value within a pixel: its median stands at least this fraction of the
#: range above (white) or below (black) the median of the pixels just outside it.  A cortex is a blurred
#: ridge (the scanner's resolution, about 1 mm): one pixel off it the intensity has dropped only a little.
EDGE_STEP = 0.1
#: A mark within this distance (mm) of the image border is a legend or a corner label: never bone.
BORDER_MM = 3.0

__all__ = ["Mark", "Marks", "find_marks", "marks_warning", "EXTREME_TOLERANCE", "MARK_CONTRAST", "STROKE_MM",
           "BORDER_MM", "EDGE_STEP", "FLAT_TOLERANCE", "TEXT_CONTRAST"]


@dataclass(frozen=True)
class Mark:
    """One burned-in annotation: ``kind`` ("line", "box", "text", "block", "legend", "colour overlay"),
    ``colour`` ("white", "black", "colour"), bounding box ``(x0, y0, x1, y1)`` in pixels (inclusive),
    ``pixels`` (count) and ``at_border`` (within :data:`BORDER_MM` of the image border)."""

    kind: str
    colour: str
    bbox_px: tuple[int, int, int, int]
    pixels: int
    at_border: bool = False

    def describe(self, shape) -> str:
        """Plain words: ``"a white line across the image at rows 270-271"``, ``"white text at the top-left"``."""
        rows, cols = shape
        x0, y0, x1, y1 = self.bbox_px
        what = {"text": f"{self.colour} text", "colour overlay": "a colour overlay"}.get(
            self.kind, f"a {self.colour} {self.kind}")
        if self.kind == "line" and x1 - x0 >= 0.8 * cols and y1 - y0 <= 0.1 * rows:
            return f"{what} across the image at rows {y0}-{y1}"
        if self.kind == "line" and y1 - y0 >= 0.8 * rows and x1 - x0 <= 0.1 * cols:
            return f"{what} down the image at columns {x0}-{x1}"
        vert = "top" if y1 < rows / 3 else "bottom" if y0 > 2 * rows / 3 else ""
        hor = "left" if x1 < cols / 3 else "right" if x0 > 2 * cols / 3 else ""
        where = f" in the {vert}{'-' if vert and hor else ''}{hor} corner" if vert and hor else ""
        return f"{what} at x {x0}-{x1}, y {y0}-{y1} px{where}"


@dataclass(frozen=True)
class Marks:
    """Burned-in marks of one image: ``mask`` and ``labels`` (rows, cols; label k+1 is ``items[k]``),
    ``never_bone`` (bool, rows x cols: legends, and blocks, text and legend-like overlay at the border) and ``items``."""

    mask: np.ndarray
    labels: np.ndarray
    never_bone: np.ndarray
    items: tuple[Mark, ...] = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return bool(self.items)

    def in_region(self, region: np.ndarray, shape=None, limit: int = 3) -> str:
        """The marks that cover most of ``region`` (bool, rows x cols), in plain words (largest first)."""
        lab = self.labels[region & self.mask]
        if lab.size == 0:
            return "no mark"
        counts = np.bincount(lab, minlength=len(self.items) + 1)[1:]
        order = [k for k in np.argsort(-counts) if counts[k] > 0][:limit]
        shape = shape or self.mask.shape
        return "; ".join(self.items[k].describe(shape) for k in order)


def _edge_step(a, ys, xs, med, sign):
    """How far (intensity) a component at ``(ys, xs)`` with median ``med`` stands above (``sign`` +1) or
    below (-1) the median of the pixels just outside it (its 8-neighbour ring)."""
    from scipy import ndimage

    y0, x0 = max(ys.min() - 1, 0), max(xs.min() - 1, 0)
    y1, x1 = min(ys.max() + 2, a.shape[0]), min(xs.max() + 2, a.shape[1])
    comp = np.zeros((y1 - y0, x1 - x0), bool)
    comp[ys - y0, xs - x0] = True
    ring = ndimage.binary_dilation(comp, structure=np.ones((3, 3), bool)) & ~comp
    if not ring.any():
        return 0.0
    return float(sign * (med - np.median(a[y0:y1, x0:x1][ring])))


def _chain_text(labels, items, strong, h) -> None:
    """Grow each line of text along itself: glyphs next to found text join it (``labels`` in place).

    Anti-aliased glyphs (round digits, diagonals) have no flat full-value
    core and are not found as marks on their own; a component of ``strong``
    pixels (standing out of the surroundings by :data:`TEXT_CONTRAST` of the
    range) no taller or wider than :data:`TEXT_MM` (a glyph; a word whose
    anti-aliased glyphs touch: up to 8 times as long) whose pixels come within one
    :data:`GLYPH_MM` along the row (2 px across it) of text already found
    is a glyph of the same line, taken with that text's label; repeated
    while the line grows.
    """
    from scipy import ndimage

    ids = [k + 1 for k, m in enumerate(items) if m.kind == "text"]
    if not ids:
        return
    text = np.isin(labels, ids)
    lab, n = ndimage.label(strong & (labels == 0), structure=np.ones((3, 3)))
    if n == 0:
        return
    small = np.zeros(n + 1, bool)
    for i, sl in enumerate(ndimage.find_objects(lab), start=1):
        hw = sorted((sl[0].stop - sl[0].start, sl[1].stop - sl[1].start))
        small[i] = hw[0] * h <= TEXT_MM and hw[1] * h <= 8 * TEXT_MM  # a glyph, or glyphs run together
    reach = np.ones((5, 2 * max(int(round(GLYPH_MM / h)), 1) + 1), bool)
    for _ in range(200):  # a line of at most a few dozen glyphs
        near = ndimage.binary_dilation(text, structure=reach)
        hit = np.unique(lab[near & (lab > 0)])
        hit = hit[small[hit]]
        if len(hit) == 0:
            return
        take = np.isin(lab, hit)
        grown = ndimage.grey_dilation(np.where(text, labels, 0), footprint=reach)
        labels[take] = np.where(grown[take] > 0, grown[take], ids[0])
        lab[take] = 0
        text |= take


def _segments_cover(ys, xs, stroke, min_len_px):
    """Number of straight lines (<= MAX_MARK_SEGMENTS, each >= min_len_px long) covering >= 90 % of the
    pixels (ys, xs) to within a stroke, or 0 when they do not."""
    from skimage.transform import hough_line, hough_line_peaks

    y0, x0 = ys.min(), xs.min()
    img = np.zeros((ys.max() - y0 + 1, xs.max() - x0 + 1), bool)
    img[ys - y0, xs - x0] = True
    left = img.copy()
    tol = 0.5 * stroke + 1.0
    yy, xx = np.nonzero(img)
    n_lines = 0
    theta = np.linspace(-np.pi / 2, np.pi / 2, 360, endpoint=False)
    for _ in range(MAX_MARK_SEGMENTS):
        if left.sum() <= 0.1 * len(ys):
            return n_lines
        hspace, angles, dists = hough_line(left, theta=theta)
        _, a, d = hough_line_peaks(hspace, angles, dists, num_peaks=1)
        if len(a) == 0:
            return 0
        dist = np.abs(xx * np.cos(a[0]) + yy * np.sin(a[0]) - d[0])
        on = dist <= tol
        # the longest run along the line
        t = (-xx * np.sin(a[0]) + yy * np.cos(a[0]))[on & left[yy, xx]]
        if len(t) == 0 or np.ptp(t) < min_len_px:
            return 0
        left[yy[on], xx[on]] = False
        n_lines += 1
    return n_lines if left.sum() <= 0.1 * len(ys) else 0


def find_marks(pixels: np.ndarray, spacing_mm: float, *, overlay: np.ndarray | None = None) -> Marks:
    """Burned-in annotation marks of a grey image, found by intensity *and* shape.

    A mark is a connected set of pixels at the image's extreme intensity
    (within :data:`EXTREME_TOLERANCE` of the range of its brightest value
    for white marks, of its darkest for black ones) and flat there (at least
    :data:`MIN_FLAT_SHARE` of its pixels within :data:`FLAT_TOLERANCE` of the range of its
    median), that is

    * a thin **line** or **box** outline: it stands out of its surroundings
      by :data:`MARK_CONTRAST` of the range (white or black top-hat with a
      disc of :data:`STROKE_MM`) and is covered by a few straight runs of at
      least :data:`MIN_LINE_MM` (a curved thin gap -- the hip joint space --
      is not);
    * **text**: thin components no larger than :data:`TEXT_MM`;
    * a solid **block** (white or black, wider than a stroke): filling at
      least 80 % of its bounding box;
    * a **legend**: a box outline within :data:`BORDER_MM` of the border
      together with what it encloses (a colour or grey ramp).

    The components of a colour export's inpainted ``overlay`` are marks too
    ("colour overlay").  Legends, and blocks, text and legend-like colour
    overlay within :data:`BORDER_MM` of the border are ``never_bone``: a
    legend in a corner is not the femur reaching the border (a block inside
    the image is inpainted like any mark, and refused over the head).

    Parameters
    ----------
    pixels : ndarray, shape (rows, cols)
        Grey image (any scale; larger = denser).
    spacing_mm : float
        Pixel spacing (mm).
    overlay : ndarray of bool, shape (rows, cols), optional
        A colour export's overlay mask (``DXAImage.overlay_mask``).

    Returns
    -------
    Marks
        Its mask is dilated by one pixel (anti-aliased or JPEG-rung edges).
    """
    from scipy import ndimage
    from skimage.morphology import disk

    a = np.asarray(pixels, dtype=np.float64)
    rows, cols = a.shape
    h = float(spacing_mm)
    empty = np.zeros(a.shape, bool)
    labels = np.zeros(a.shape, np.int32)
    items: list[Mark] = []
    never = empty.copy()
    vmin, vmax = float(a.min()), float(a.max())
    R = vmax - vmin
    border_px = max(int(round(BORDER_MM / h)), 1)

    def at_border(ys, xs):
        return bool(ys.min() < border_px or xs.min() < border_px or ys.max() >= rows - border_px
                    or xs.max() >= cols - border_px)

    def add(sel, kind, colour, border=None):
        ys, xs = np.nonzero(sel)
        b = at_border(ys, xs) if border is None else border
        items.append(Mark(kind, colour, (int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())),
                          int(len(ys)), b))
        labels[sel & (labels == 0)] = len(items)
        hgt, wid = int(ys.max() - ys.min() + 1), int(xs.max() - xs.min() + 1)
        # a colour overlay at the border is a legend (solid) or a label's letters (small); a line or a box
        # crossing the image to the border still crosses the bone
        legend_like = kind == "colour overlay" and (len(ys) >= 0.5 * hgt * wid or max(hgt, wid) * h <= TEXT_MM)
        if kind == "legend" or (b and (kind in ("text", "block") or legend_like)):
            never[sel] = True

    if R > 0 and np.isfinite(R):
        k = max(int(round(STROKE_MM / h)), 2)
        fp = disk(k)
        tol = EXTREME_TOLERANCE * R
        flat_tol = FLAT_TOLERANCE * R
        lap = np.abs(ndimage.laplace(a))
        calm_all = ndimage.maximum_filter(lap, size=3) <= NOISE_FREE * R
        # black marks are darker than the soft-tissue background (the 10th percentile) by 4 % of the range;
        # on a black background they cannot be told from it (and do not matter off the bone)
        dark_bg = float(np.percentile(a, 10.0))
        morph: dict[str, np.ndarray] = {}

        def grey(name: str) -> np.ndarray:
            """The grey opening ("open") or closing ("close") of ``a`` by the stroke disc, computed once:
            the top-hats of each colour and ``th_any`` below use the same two (about a third of the time here)."""
            if name not in morph:
                op = ndimage.grey_opening if name == "open" else ndimage.grey_closing
                morph[name] = op(a, footprint=fp)
            return morph[name]

        for colour, level, sign in (("white", vmax, 1.0), ("black", vmin, -1.0)):
            extreme = sign * (a - level) >= -tol
            if not extreme.any():
                continue
            if sign > 0:
                th = a - grey("open")
            else:
                th = grey("close") - a
            lab, n = ndimage.label(extreme, structure=np.ones((3, 3)))
            if n == 0:
                continue
            objs = ndimage.find_objects(lab)
            for i, sl in enumerate(objs, start=1):
                comp = lab[sl] == i
                npx = int(comp.sum())
                if npx < MIN_MARK_PIXELS:
                    continue
                vals = a[sl][comp]
                med = float(np.median(vals))
                if np.mean(np.abs(vals - med) <= flat_tol) < MIN_FLAT_SHARE:
                    continue
                if sign < 0 and med > dark_bg - 0.04 * R:
                    continue
                ys, xs = np.nonzero(comp)
                ys, xs = ys + sl[0].start, xs + sl[1].start
                step = _edge_step(a, ys, xs, med, sign)
                if step < EDGE_STEP * R:
                    continue  # a blurred ridge (a cortex): a burned-in mark steps to its value within a pixel
                hgt, wid = ys.max() - ys.min() + 1, xs.max() - xs.min() + 1
                stroke = 2.0 * float(ndimage.distance_transform_edt(np.pad(comp, 1)).max())
                sel = np.zeros(a.shape, bool)
                sel[ys, xs] = True
                if stroke > 2 * k + 1:  # wider than a stroke: a solid block (not the background)
                    solid = npx <= MAX_BLOCK_FRACTION * rows * cols and calm_all[sl][comp].mean() >= 0.5
                    if solid and (npx >= 0.8 * hgt * wid or at_border(ys, xs)):
                        add(sel, "block", colour)
                    continue
                thin = th[ys, xs] >= MARK_CONTRAST * R
                if thin.mean() < 0.5:
                    continue
                if max(hgt, wid) * h <= TEXT_MM:
                    add(sel, "text", colour)
                    continue
                n_lines = _segments_cover(ys, xs, stroke, MIN_LINE_MM / h)
                if n_lines == 0:
                    if min(hgt, wid) * h <= TEXT_MM:
                        add(sel, "text", colour)  # a word: letters touching in one row
                    continue  # otherwise a curved thin structure (the joint space, a cortex): not a mark
                boxy = n_lines >= 2 and min(hgt, wid) * h >= 3.0 and npx < 0.35 * hgt * wid
                kind = "box" if boxy else "line"
                if boxy and at_border(ys, xs) and hgt * wid < 0.1 * rows * cols:
                    # a legend's frame at the border: the frame and what it encloses
                    inside = np.zeros(a.shape, bool)
                    inside[ys.min():ys.max() + 1, xs.min():xs.max() + 1] = True
                    add(inside, "legend", colour, border=True)
                else:
                    add(sel, kind, colour)
        # a legend's ramp or a label's box at the border: noise-free (no scan noise) and small
        # (not saturated pixels -- clipped bone or background of a windowed export is flat too, and white
        # or black marks were judged above -- nor pixels next to a colour overlay, smooth from its inpainting)
        calm = calm_all & (labels == 0) & (a > vmin + tol) & (a < vmax - tol)
        if overlay is not None and np.any(overlay):
            calm &= ~ndimage.binary_dilation(overlay, structure=np.ones((3, 3), bool), iterations=3)
        lab, n = ndimage.label(calm)
        for i, sl in enumerate(ndimage.find_objects(lab), start=1):
            comp = lab[sl] == i
            npx = int(comp.sum())
            if npx * h * h < 9.0 or npx > MAX_BLOCK_FRACTION * rows * cols:
                continue
            ys, xs = np.nonzero(comp)
            ys, xs = ys + sl[0].start, xs + sl[1].start
            if at_border(ys, xs):
                sel = np.zeros(a.shape, bool)
                sel[ys, xs] = True
                add(sel, "legend", "grey", border=True)
        th_any = np.maximum(a - grey("open"), grey("close") - a)
        _chain_text(labels, items, th_any >= TEXT_CONTRAST * R, h)
        # anti-aliased or JPEG-rung edges of the strokes: one pixel more, and one more where still bright/dark
        if items:
            # anti-aliased text: only a glyph's crisp stems are at full value; the rest of the glyph (its
            # bars and curves, grey) lies within half a glyph width of them and stands out of the background
            text_ids = np.array([0] + [k + 1 for k, m in enumerate(items) if m.kind == "text"])
            if len(text_ids) > 1:
                seeds = np.where(np.isin(labels, text_ids[1:]), labels, 0)
                half = max(int(round(0.5 * GLYPH_MM / h)), 1)
                grown = ndimage.grey_dilation(seeds, footprint=np.ones((3, 2 * half + 1), bool))
                take = (labels == 0) & (grown > 0) & (th_any >= 0.25 * MARK_CONTRAST * R)
                labels[take] = grown[take]
            for cond in (None, th_any >= 0.5 * MARK_CONTRAST * R):
                grown = ndimage.grey_dilation(labels, footprint=np.ones((3, 3), bool))
                take = (labels == 0) & (grown > 0) & (True if cond is None else cond)
                labels[take] = grown[take]
    if overlay is not None and np.any(overlay):
        lab, n = ndimage.label(overlay, structure=np.ones((3, 3)))
        for i, sl in enumerate(ndimage.find_objects(lab), start=1):
            sel = np.zeros(a.shape, bool)
            sel[sl] = lab[sl] == i
            add(sel, "colour overlay", "colour")
    mask = labels > 0
    if mask.any():
        never = ndimage.binary_dilation(never, structure=np.ones((3, 3), bool)) if never.any() else never
    for arr in (mask, labels, never):
        arr.flags.writeable = False
    return Marks(mask=mask, labels=labels, never_bone=never, items=tuple(items))


def marks_warning(marks: Marks, shape) -> str:
    """The QA warning of an image whose burned-in marks were inpainted (one line)."""
    kinds: dict[str, int] = {}
    for m in marks.items:
        key = m.kind if m.kind in ("text", "colour overlay") else f"{m.colour} {m.kind}"
        kinds[key] = kinds.get(key, 0) + 1
    listed = ", ".join(f"{n} {k}{'s' if n > 1 and k != 'text' else ''}" for k, n in sorted(kinds.items()))
    return (f"burned-in marks ({listed}) on {100.0 * float(marks.mask.mean()):.1f} % of the pixels were filled "
            "by inpainting")
