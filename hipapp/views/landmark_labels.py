"""Where the whole-body landmarks' names go on the Contour step's whole-body plot: never on top of each other.

At hip level six landmarks (left and right hip, greater trochanter and skin
at the trochanter) sit on one row a few millimetres apart; their names,
written beside each point, overlapped unreadably (issue 20).  Here each
name goes into a column beside the body -- the points left of the body's
mid-line get theirs on the left, right-aligned, the others on the right --
moved up or down just enough that no two names share a line, with a leader
line from the point to its name.  Pure numbers (no panel, no HoloViews), so
a test measures the boxes without a browser.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

from hipfrac_core.report.wording import landmark_words

__all__ = ["PlacedLabel", "place_labels", "text_width_px", "overlaps"]

#: Width of one character as a share of the font size (a generous estimate for the sans-serif label font).
CHAR_WIDTH = 0.62
#: Height of one label line as a share of the font size.
LINE_HEIGHT = 1.35


@dataclass(frozen=True)
class PlacedLabel:
    """One landmark's name: its point, where the name is written (data units), and its box on screen."""

    name: str
    text: str
    point: tuple[float, float]
    at: tuple[float, float]
    align: str  # "left": the name starts at ``at``; "right": it ends there
    box_px: tuple[float, float, float, float]  # x0, y0, x1, y1 in screen px from the frame's top left


def text_width_px(text: str, font_px: float) -> float:
    """Estimated width (px) of ``text`` in a ``font_px`` font."""
    return len(text) * CHAR_WIDTH * font_px


def overlaps(a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether two (x0, y0, x1, y1) boxes share any area."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _spread(targets: list[float], step: float, lo: float, hi: float) -> list[float]:
    """Positions as near ``targets`` (sorted) as they can be with at least ``step`` between neighbours, in [lo, hi]."""
    out: list[float] = []
    for t in targets:
        out.append(max(t, lo) if not out else max(t, out[-1] + step))
    if out and out[-1] > hi:  # pushed past the end: push back from there
        out[-1] = hi
        for k in range(len(out) - 2, -1, -1):
            out[k] = min(out[k], out[k + 1] - step)
    return out


def place_labels(points: Mapping[str, Sequence[float]], *, xlim: Sequence[float], ylim: Sequence[float],
                 frame_px: Sequence[float], font_px: float = 12.0, gap_px: float = 10.0) -> list[PlacedLabel]:
    """Place each landmark's name (in words) so that no two overlap.

    ``points``: landmark name -> (x, y) in image pixels (y down); ``xlim``,
    ``ylim``: the plot's axis ranges; ``frame_px``: its frame (width,
    height) on screen.  The names left of the mid-line are right-aligned in
    a column ``gap_px`` left of the leftmost point, the others left-aligned
    right of the rightmost point; in each column the names keep their
    points' order from top to bottom, one line apart at least.

    >>> lab = place_labels({"left_hip": (60, 100), "right_hip": (40, 100), "left_greater_trochanter": (62, 101)},
    ...                    xlim=(0, 100), ylim=(0, 200), frame_px=(300, 600))
    >>> [(p.text, p.align) for p in lab]
    [('right hip', 'right'), ('left hip', 'left'), ('left greater trochanter', 'left')]
    >>> any(overlaps(a.box_px, b.box_px) for a in lab for b in lab if a is not b)
    False
    """
    if not points:
        return []
    w_px, h_px = float(frame_px[0]), float(frame_px[1])
    sx = w_px / (float(xlim[1]) - float(xlim[0]))  # px per data unit
    sy = h_px / (float(ylim[1]) - float(ylim[0]))
    pts = {k: (float(v[0]), float(v[1])) for k, v in points.items()}
    xs = sorted(p[0] for p in pts.values())
    mid = 0.5 * (xs[0] + xs[-1])
    left = sorted((k for k, p in pts.items() if p[0] < mid), key=lambda k: pts[k][1])
    right = sorted((k for k, p in pts.items() if p[0] >= mid), key=lambda k: pts[k][1])
    line = 1.05 * LINE_HEIGHT * font_px / sy  # data units between two label lines (a little air between boxes)
    half = 0.5 * line
    lo, hi = float(ylim[0]) + half, float(ylim[1]) - half
    out: list[PlacedLabel] = []
    for names, align, x_at in ((left, "right", xs[0] - gap_px / sx), (right, "left", xs[-1] + gap_px / sx)):
        ys = _spread([pts[k][1] for k in names], line, lo, hi)
        for k, y in zip(names, ys):
            text = landmark_words(k)
            width = text_width_px(text, font_px)
            x_px = (x_at - float(xlim[0])) * sx
            y_px = (y - float(ylim[0])) * sy  # the same up-down order for a y-down axis
            x0, x1 = (x_px - width, x_px) if align == "right" else (x_px, x_px + width)
            box = (x0, y_px - 0.5 * LINE_HEIGHT * font_px, x1, y_px + 0.5 * LINE_HEIGHT * font_px)
            out.append(PlacedLabel(k, text, pts[k], (x_at, y), align, box))
    return out
