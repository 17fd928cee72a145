"""Von Mises stress heat map of an FE result (PNG, matplotlib Agg).

Elements are coloured by their von Mises stress in MPa, the ROI outlines
of Fig. 5.7 are drawn on top with their names, the loads (arrows with their
magnitudes in N) and the supports are marked, and the colour bar is in MPa.
Point constraints and the ends of load surfaces give local stress peaks, so
the colour scale follows one rule, :func:`color_limits` -- 0 to the 99th
percentile of element stress, the maximum stated and marked -- the same rule
the GUI's stress map uses; pass ``vmax_mpa`` to fix it.
"""
from __future__ import annotations

import io

import numpy as np

from hipfrac_core.errors import InputError
from hipfrac_core.io_utils import atomic_write_bytes

__all__ = ["render_heatmap_png", "heatmap_figure", "write_heatmap", "color_limits", "load_symbols", "COLOUR_RULE",
           "ELEMENT_WORDS"]

#: The colour-scale rule in words (captions of the GUI map and the report figure).
COLOUR_RULE = "colour scale 0 to the 99th percentile of element stress; the maximum is marked"
#: Region names as a reader says them.
ROI_WORDS = {"neck": "neck", "intertrochanter": "intertrochanteric", "subtrochanter": "subtrochanteric"}

#: The finite-element types as a reader says them (the report never shows "P1").
ELEMENT_WORDS = {"p1": "linear triangles", "p2": "quadratic triangles"}

_ROI_COLOURS = {"neck": "#1f77b4", "intertrochanter": "#2ca02c", "subtrochanter": "#9467bd"}


def color_limits(values) -> tuple[float, float, float]:
    """The one colour-scale rule of the stress maps: (0, 99th percentile, maximum) of the values.

    >>> color_limits([0.0, 1.0, 2.0, 100.0])[0], round(color_limits(range(101))[1], 6), color_limits([1, 5])[2]
    (0.0, 99.0, 5.0)
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0, 1.0
    p99, vmax = float(np.percentile(v, 99)), float(v.max())
    return 0.0, (p99 if p99 > 0 else max(vmax, 1e-12)), vmax


def _surface_mm(fe, name):
    """(k, 2) mm coordinates of the nodes of a loaded or supported boundary of the mesh, or None."""
    edges = (getattr(fe.mesh, "boundary", None) or {}).get(name)
    if edges is None or len(edges) == 0:
        return None
    nodes = np.unique(np.asarray(edges, int).ravel())
    return np.asarray(fe.mesh.nodes_m, float)[nodes] * 1e3


def load_symbols(fe) -> list[tuple]:
    """Arrows and support marks of an FE result: ``[(kind, words, tail_mm, head_mm, surface_mm)]``.

    ``kind`` "force" (an arrow pointing at the surface it loads, labelled with
    its resultant in N; Fig. 5.6) or "support" (a fixed surface: the head in
    the fixed-head case, the distal cut of the shaft).
    """
    out = []
    setup = getattr(fe, "loads", None)
    forces = dict(getattr(setup, "forces_n", {}) or {})
    size = float(np.ptp(np.asarray(fe.mesh.nodes_m, float) * 1e3, axis=0).max())
    for surf, words in (("trochanter", "impact force"), ("head", "joint force")):
        pts = _surface_mm(fe, surf)
        f = forces.get(surf)
        if pts is None:
            continue
        if f is None or not np.linalg.norm(f) > 0:
            if surf == "head":
                out.append(("support", "femoral head fixed", None, None, pts))
            continue
        f = np.asarray(f, float)
        c = pts.mean(axis=0)
        d = f / np.linalg.norm(f)
        out.append(("force", f"{words} {np.linalg.norm(f):.0f} N", c - d * 0.28 * size, c, pts))
    pts = _surface_mm(fe, "distal")
    if pts is not None:
        out.append(("support", "shaft fixed (distal cut)", None, None, pts))
    return out


def _overlaps(a, b, pad: float = 1.0) -> bool:
    """Whether two display-space boxes (matplotlib Bbox, px) overlap by more than ``pad`` px."""
    return min(a.x1, b.x1) - max(a.x0, b.x0) > pad and min(a.y1, b.y1) - max(a.y0, b.y0) > pad


def _place_clear(ax, label, others: list) -> None:
    """Move the annotation ``label``'s text to the first of a few offsets where it hides no other text.

    The maximum's label used to sit 12 mm right of and above the maximum
    whatever was there (on the demo patient: on "intertrochanteric").
    """
    renderer = ax.figure.canvas.get_renderer()
    ax.apply_aspect()  # measure in the equal-aspect box the figure is drawn in
    x, y = label.xy
    for dx, dy in ((12, -12), (12, 12), (-12, -12), (-12, 12), (20, 0), (-20, 0), (0, 20), (0, -20)):
        label.set_position((x + dx, y + dy))
        label.set_horizontalalignment("left" if dx >= 0 else "right")
        box = label.get_window_extent(renderer)
        if not any(_overlaps(box, o.get_window_extent(renderer)) for o in others):
            return


def render_heatmap_png(fe_result, *, quantity: str = "von_mises", vmax_mpa: float | None = None,
                       dpi: int = 120, case_words: str | None = None) -> bytes:
    """PNG bytes of the heat map (:func:`heatmap_figure`)."""
    fig = heatmap_figure(fe_result, quantity=quantity, vmax_mpa=vmax_mpa, dpi=dpi, case_words=case_words)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return buf.getvalue()


def heatmap_figure(fe_result, *, quantity: str = "von_mises", vmax_mpa: float | None = None,
                   dpi: int = 120, case_words: str | None = None):
    """The heat map as a matplotlib Figure (Agg canvas), axes in mm.

    ``quantity`` is "von_mises" (MPa) or "risk" (sigma_VM / sigma_y, the
    integrand of Eq. 5.10, dimensionless).  ``case_words`` names the load
    case in the title (default: the result's own case name).  The legend
    sits below the axes, where it hides no bone, arrow or label, on a left
    or a right hip alike.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.tri import Triangulation

    mesh = fe_result.mesh
    xy = mesh.nodes_m * 1e3  # mm
    tri = Triangulation(xy[:, 0], xy[:, 1], mesh.triangles)
    if quantity == "von_mises":
        c = np.asarray(fe_result.von_mises_pa) * 1e-6
        label = "von Mises stress (MPa)"
    elif quantity == "risk":
        c = np.asarray(fe_result.von_mises_pa) / np.asarray(fe_result.yield_stress_pa)
        label = "von Mises / yield stress (-)"
    else:
        raise InputError(f"quantity must be 'von_mises' or 'risk', got {quantity!r}")
    _, p99, cmax = color_limits(c)
    vmax = p99 if vmax_mpa is None else float(vmax_mpa)
    fig = Figure(figsize=(5.0, 6.0), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    texts = []
    pc = ax.tripcolor(tri, facecolors=c, cmap="turbo", vmin=0.0, vmax=max(vmax, 1e-12), edgecolors="none")
    for name, poly in mesh.roi_polygons_m.items():
        if name == "whole":
            p = np.vstack([poly, poly[:1]]) * 1e3
            ax.plot(p[:, 0], p[:, 1], color="k", lw=0.8)
            continue
        p = np.vstack([poly, poly[:1]]) * 1e3
        ax.plot(p[:, 0], p[:, 1], color=_ROI_COLOURS.get(name, "w"), lw=1.4, ls="--",
                label=f"{ROI_WORDS.get(name, name)}: FRI {fe_result.fri[name]:.3g}")
        cx, cy = p[:-1].mean(axis=0)
        texts.append(ax.text(cx, cy, ROI_WORDS.get(name, name), fontsize=7, ha="center", va="center",
                             color="white", bbox=dict(boxstyle="round,pad=0.15", fc="black", alpha=0.45, lw=0)))
    extent = [xy.min(axis=0), xy.max(axis=0)]
    for kind, words, tail, head, pts in load_symbols(fe_result):
        if kind == "force":
            extent = [np.minimum(extent[0], tail), np.maximum(extent[1], tail)]
            ax.annotate("", xy=head, xytext=tail, arrowprops=dict(arrowstyle="-|>", lw=2.0, color="black"))
            # the label stands in two short lines centred over the arrow's tail, off the bone (the tail
            # is 0.28 femur sizes away) and inside the axes (widened by half a label)
            half = np.array([0.09 * float(np.ptp(xy, axis=0).max()), 0.0])
            extent = [np.minimum(extent[0], tail - half), np.maximum(extent[1], tail + half)]
            name, _, value = words.rpartition(" ")
            name, _, newton = name.rpartition(" ")
            texts.append(ax.text(float(tail[0]), float(tail[1]) - 2.0, f"{name}\n{newton} {value}", fontsize=7,
                                 va="bottom", ha="center", linespacing=1.0))
        else:
            order = np.argsort(pts[:, 0] + pts[:, 1] * 1e-3)
            ax.plot(pts[order, 0], pts[order, 1], ls=":", lw=2.5, color="0.35")
            at = pts.mean(axis=0) + (np.array([0.0, 2.0]) if "distal" in words else np.array([0.0, -2.0]))
            texts.append(ax.text(float(at[0]), float(at[1]), words, fontsize=7, ha="center",
                                 va="top" if "distal" in words else "bottom", color="0.2"))
    loc = getattr(fe_result, "max_von_mises_location_px", None)
    peak = None
    if loc is not None and quantity == "von_mises":
        m = np.asarray(loc, float) * float(mesh.spacing_mm)
        peak = ax.annotate(f"max {cmax:.1f} MPa", xy=m, xytext=(m[0] + 12.0, m[1] - 12.0), fontsize=7,
                           arrowprops=dict(arrowstyle="->", color="magenta", lw=1.2), color="magenta")
    pad = 4.0  # mm around the femur and the arrow tails, so every label stays inside the axes
    ax.set_xlim(extent[0][0] - pad, extent[1][0] + pad)
    ax.set_ylim(extent[0][1] - pad, extent[1][1] + 3 * pad)
    ax.set_aspect("equal")
    ax.invert_yaxis()  # image orientation (y downward)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    rule = f"\n{COLOUR_RULE}" if vmax_mpa is None else ""
    case = case_words or str(fe_result.case).replace("_", "-")
    element = ELEMENT_WORDS.get(str(fe_result.element).lower(), str(fe_result.element))
    ax.set_title(f"{case} ({element}): max {fe_result.max_von_mises_mpa:.1f} MPa,"
                 f" whole-femur FRI {fe_result.fri['whole']:.3g}{rule}", fontsize=8)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=7, frameon=False)
    # the colour bar lives in the axes' own frame, so it follows the equal-aspect box and stays clear of the title
    cb = fig.colorbar(pc, cax=ax.inset_axes((1.04, 0.12, 0.045, 0.76)), extend="max" if cmax > vmax else "neither")
    cb.set_label(label, fontsize=8)
    if peak is not None:
        _place_clear(ax, peak, texts)
    return fig


def write_heatmap(fe_result, path, **kw):
    """Write the heat map PNG to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, render_heatmap_png(fe_result, **kw))
