"""Step 5, Stress: von Mises heatmap on the FE mesh, ROI outlines, FRI table; below, the fall ensemble
(:mod:`hipapp.views.ensemble`)."""

from __future__ import annotations

import html

import holoviews as hv
import numpy as np
import panel as pn
import param

from hipfrac_core.femur.heatmap import color_limits, load_symbols  # one rule for the GUI map and the PDF
from hipfrac_core.report.fall_conditions import FALL_CONDITIONS_TITLE, fall_heading

from ..state import AppState, HipfracError, plain_words, refusal_text
from ._common import drawn_lines, fmt, later, message_pane, table_html
from .ensemble import EnsembleView

__all__ = [
    "StressView",
    "heatmap_overlay",
    "heatmap_element",
    "field_grid",
    "frame_ranges",
    "color_limits",
    "load_symbols",
    "mesh_edges_element",
    "element_von_mises_pa",
]

HEATMAP_NAME = "stress-heatmap"
#: Frame height / width of the stress maps (a proximal femur with its load arrows is about this shape).
FRAME_ASPECT = 1.1
_CASE_WORDS = {
    "subject-specific": "the fall model's impact and joint forces (Fig. 5.6a)",
    "fixed-head": "the fall model's impact force, femoral head fixed (Fig. 5.6b)",
}
CASE_SHORT = {"subject-specific": "fall model loads", "fixed-head": "head fixed"}
_ELEMENT_WORDS = {"p1": "3-node triangles", "p2": "6-node triangles"}
VM = "von_Mises_MPa"
#: The caption of the colour rule (:func:`hipfrac_core.femur.heatmap.color_limits`, the PDF's rule too).
COLOR_RULE = (
    "colour scale: 0 to the 99th percentile of the element von Mises stress ({p99:.1f} MPa); "
    "higher values show in the top colour. The maximum, {vmax:.1f} MPa, is marked ▲ max."
)


def element_von_mises_pa(fe):
    """Per-element von Mises stress (Pa) of an FEResult (its element mean, also for P2), shape (n_elements,)."""
    return np.asarray(fe.von_mises_pa, float)


def field_grid(fe, *, step_mm=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-element von Mises stress (MPa) sampled on a grid over the mesh: ``(xs, ys, field)`` (mm, y down).

    Grid point ``(ys[i], xs[j])`` takes the value of the triangle containing it (NaN outside the mesh),
    found by the report's direct rasteriser (:func:`hipfrac_core.report.raster.element_index_image`,
    grid points at pixel centres), so the picture is the FE field itself, in a few ms (a matplotlib
    trifinder took about 0.1 s).  ``step_mm`` defaults to the mesh's pixel spacing, kept within
    0.2-0.5 mm.  ``field`` is float32 (rows = ``ys``), what the browser colour-maps.
    """
    from hipfrac_core.report.raster import element_index_image

    mesh = fe.mesh
    nodes_mm = np.asarray(mesh.nodes_m, float) * 1e3
    tris = np.asarray(mesh.triangles, int)[:, :3]  # corner nodes (P2: the element's value is its mean)
    vm_mpa = (element_von_mises_pa(fe) * 1e-6).astype(np.float32)
    step = float(step_mm or max(0.2, min(0.5, float(mesh.spacing_mm))))
    (x0, y0), (x1, y1) = nodes_mm.min(axis=0), nodes_mm.max(axis=0)
    xs = x0 + step * np.arange(int(np.floor((x1 - x0) / step)) + 2)
    ys = y0 + step * np.arange(int(np.floor((y1 - y0) / step)) + 2)
    # pixel (r, c) has its centre (c + 0.5, r + 0.5) at the grid point (xs[c], ys[r])
    idx = element_index_image((nodes_mm - (x0, y0)) / step + 0.5, tris, (len(ys), len(xs)))
    field = np.where(idx >= 0, vm_mpa[np.clip(idx, 0, None)], np.float32(np.nan))
    return xs, ys, field


def heatmap_element(fe, *, step_mm=None):
    """hv.Image of per-element von Mises stress (MPa) sampled on a grid over the mesh (mm, y down).

    The grid of :func:`field_grid`: each grid point takes the value of the
    triangle containing it (NaN outside the mesh), so the picture is the FE
    field itself; sampling is much faster to draw than thousands of Bokeh patches.
    """
    xs, ys, field = field_grid(fe, step_mm=step_mm)
    return hv.Image((xs, ys, field), kdims=["x", "y"], vdims=[hv.Dimension(VM, label="von Mises", unit="MPa")])


def frame_ranges(
    xs: tuple[float, float], ys: tuple[float, float], *, pad: float = 0.0
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axis ranges (mm) of a stress map showing ``xs`` x ``ys`` padded by ``pad`` in a frame of :data:`FRAME_ASPECT`.

    The padding gives the load arrows room (a quarter of it above, half below, where the shaft's support
    label sits; y points down); the ranges then grow about their centre so that a millimetre is square
    in the fixed frame (Bokeh keeps the first figure's size, so the frame never changes).
    """
    if not all(np.isfinite(v) for v in (*xs, *ys)) or xs[1] <= xs[0] or ys[1] <= ys[0]:
        xs, ys = (0.0, 1.0), (0.0, 1.0)
    xs, ys = (xs[0] - pad, xs[1] + pad), (ys[0] - pad / 4, ys[1] + pad / 2)
    w, h = xs[1] - xs[0], ys[1] - ys[0]
    if h / w < FRAME_ASPECT:
        c, h = 0.5 * (ys[0] + ys[1]), w * FRAME_ASPECT
        ys = (c - h / 2, c + h / 2)
    else:
        c, w = 0.5 * (xs[0] + xs[1]), h / FRAME_ASPECT
        xs = (c - w / 2, c + w / 2)
    return (float(xs[0]), float(xs[1])), (float(ys[0]), float(ys[1]))


def mesh_edges_element(fe):
    """All mesh edges as one NaN-separated hv.Path (mm)."""
    nodes_mm = np.asarray(fe.mesh.nodes_m, float) * 1e3
    e = np.asarray(fe.mesh.triangles, int)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    e = np.unique(np.sort(e, axis=1), axis=0)
    seg = np.full((len(e) * 3, 2), np.nan)
    seg[0::3], seg[1::3] = nodes_mm[e[:, 0]], nodes_mm[e[:, 1]]
    return hv.Path([seg], kdims=["x", "y"])


ROI_WORDS = {
    "neck": "neck",
    "intertrochanter": "intertrochanteric",
    "subtrochanter": "subtrochanteric",
    "whole": "whole",
}


def heatmap_overlay(fe, *, frame_width=460, name=HEATMAP_NAME, edges=True, annotate=True):
    """Heatmap + mesh edges (optional) + ROI outlines, region names, load arrows and supports of an FEResult.

    The colour scale follows :func:`color_limits`; the maximum is marked.
    An empty frame for None.
    """
    show_edges = edges
    title = (
        "von Mises stress"
        if fe is None
        else (f"von Mises stress, {CASE_SHORT.get(fe.case, fe.case)}, {_ELEMENT_WORDS.get(fe.element, fe.element)}")
    )
    empty_path = hv.Path([], kdims=["x", "y"])  # no line rather than an empty one (see drawn_lines)
    labels = {"x": [], "y": [], "text": []}
    load_labels = {"x": [], "y": [], "text": []}
    arrows, supports, max_pt = [], [], {"x": [], "y": []}
    clim = (0.0, 1.0)
    if fe is None:  # nothing to show yet: an empty frame
        img = hv.Image(
            np.full((2, 2), np.nan), kdims=["x", "y"], vdims=[hv.Dimension(VM, label="von Mises", unit="MPa")]
        )
        edges = outlines = empty_path
    else:
        img = heatmap_element(fe)
        lo, p99, vmax = color_limits(element_von_mises_pa(fe) * 1e-6)
        clim = (lo, p99)
        edges = mesh_edges_element(fe) if show_edges else empty_path
        polys = []
        rois = {k: np.asarray(v, float) * 1e3 for k, v in (fe.mesh.roi_polygons_m or {}).items()}
        # the impact arrow comes in laterally: the intertrochanteric name moves a little medially (towards
        # the neck), clear of the arrow's head
        medial = (
            np.sign(rois["neck"].mean(axis=0)[0] - rois["whole"].mean(axis=0)[0])
            if "neck" in rois and "whole" in rois
            else 0.0
        )
        for roi, p in rois.items():
            polys += [p, p[:1], [[np.nan, np.nan]]]
            if annotate and roi in ROI_WORDS and roi != "whole":
                c = p.mean(axis=0) + (np.array([8.0 * medial, 0.0]) if roi == "intertrochanter" else 0.0)
                labels["x"].append(float(c[0]))
                labels["y"].append(float(c[1]))
                labels["text"].append(ROI_WORDS[roi])
        outlines = hv.Path(drawn_lines([np.vstack(polys)] if polys else []), kdims=["x", "y"])
        if annotate:
            for kind, words, tail, head, pts in load_symbols(fe):
                if kind == "force":
                    arrows.append(np.vstack([tail, head]))
                    at = (tail + head) / 2 + np.array([0.0, -5.0])  # above the arrow's middle (y down)
                else:
                    supports.append(pts[np.argsort(pts[:, 0] + pts[:, 1] * 1e-3)])
                    at = pts.mean(axis=0)
                load_labels["x"].append(float(at[0]))
                load_labels["y"].append(float(at[1]))
                load_labels["text"].append(words)
            loc = getattr(fe, "max_von_mises_location_px", None)
            if loc is not None:
                mm = np.asarray(loc, float) * float(fe.mesh.spacing_mm)
                max_pt = {"x": [float(mm[0])], "y": [float(mm[1])]}
    # Explicit limits and frame size (data_aspect + framewise mis-sets image ranges on update).
    xs, ys = img.range("x"), img.range("y")
    ok = all(np.isfinite(v) for v in (*xs, *ys)) and xs[1] > xs[0] and ys[1] > ys[0]
    pad = 0.3 * max(xs[1] - xs[0], ys[1] - ys[0]) if annotate and fe is not None and ok else 0.0  # the arrows
    xs, ys = frame_ranges(xs, ys, pad=pad)
    frame_height = int(round(frame_width * FRAME_ASPECT))
    layers = [
        img.opts(
            cmap="turbo",
            colorbar=True,
            invert_yaxis=True,
            frame_width=frame_width,
            frame_height=frame_height,
            xlim=xs,
            ylim=ys,
            clim=clim,
            tools=["hover"],
            xlabel="x (mm)",
            ylabel="y (mm)",
            clabel="von Mises (MPa)",
            clipping_colors={"NaN": (0, 0, 0, 0)},
            framewise=True,
            hooks=[_name_hook(name)],
        ),
        edges.opts(color="white", line_width=0.3, alpha=0.35),
        outlines.opts(color="black", line_width=1.5),
    ]
    max_label = {"x": [], "y": [], "text": []}
    leader: list = []
    if annotate and fe is not None and max_pt["x"]:
        mm_per_px = (xs[1] - xs[0]) / frame_width
        spot = max_label_spot(
            fe,
            (max_pt["x"][0], max_pt["y"][0]),
            xlim=xs,
            ylim=ys,
            mm_per_px=mm_per_px,
            avoid=_label_boxes(labels, 10, mm_per_px) + _label_boxes(load_labels, 9, mm_per_px),
            segments=arrows,
        )
        max_label = {"x": [spot[0]], "y": [spot[1]], "text": ["max"]}
        if np.hypot(spot[0] - max_pt["x"][0], spot[1] - max_pt["y"][0]) > 1e-9:
            leader = [np.array([[max_pt["x"][0], max_pt["y"][0]], spot], float)]
    if annotate:
        layers += [
            # dark words on a light box: a region's name may reach past the bone onto the white background
            hv.Labels(labels, kdims=["x", "y"], vdims=["text"]).opts(
                text_color="black",
                text_font_size="10pt",
                text_font_style="bold",
                background_fill_color="white",
                background_fill_alpha=0.75,
                border_radius=3,
            ),
            hv.Path(drawn_lines(arrows), kdims=["x", "y"]).opts(color="black", line_width=3),
            hv.Points(
                {
                    "x": [a[1][0] for a in arrows],
                    "y": [a[1][1] for a in arrows],
                    "angle": [_arrow_angle(a) for a in arrows],
                },
                kdims=["x", "y"],
                vdims=["angle"],
            ).opts(marker="triangle", angle="angle", size=16, color="black"),
            hv.Path(drawn_lines(supports), kdims=["x", "y"]).opts(color="#444", line_width=6, line_dash="dotted"),
            hv.Labels(load_labels, kdims=["x", "y"], vdims=["text"]).opts(
                text_color="black", text_font_size="9pt", text_align="center", yoffset=-4
            ),
            hv.Points(max_pt, kdims=["x", "y"]).opts(
                marker="inverted_triangle", size=14, color="white", line_color="black"
            ),
            # the maximum's word off the bone (where it hides no stress), with a line to its marker
            hv.Path(drawn_lines(leader), kdims=["x", "y"]).opts(color="black", line_width=1),
            hv.Labels(max_label, kdims=["x", "y"], vdims=["text"]).opts(
                text_color="black",
                text_font_size="9pt",
                text_align="center",
                text_baseline="middle",
                background_fill_color="white",
                background_fill_alpha=0.85,
                border_radius=3,
            ),
        ]
    return hv.Overlay(layers).opts(title=title, show_legend=False)


#: Size (px) of the "max" label's box at 9 pt, with its padding: what must stay off the bone.
MAX_LABEL_PX = (30.0, 16.0)


def _label_boxes(labels: dict, font_pt: float, mm_per_px: float) -> list[tuple[float, float, float, float]]:
    """Centre-anchored boxes ``(x, y, w, h)`` (mm) of centred labels, their size estimated from the font."""
    out = []
    for x, y, text in zip(labels["x"], labels["y"], labels["text"]):
        w = (0.62 * font_pt * 4 / 3 * len(str(text)) + 8) * mm_per_px  # an average glyph is ~0.62 em wide
        out.append((float(x), float(y), w, (font_pt * 4 / 3 + 6) * mm_per_px))
    return out


def max_label_spot(fe, point, *, xlim, ylim, mm_per_px, avoid=(), segments=()) -> tuple[float, float]:
    """Where the stress maximum's "max" label goes (mm): the nearest spot whose whole box is off the bone.

    Candidates ring the maximum at growing distances (8 to 40 px on screen) in twelve directions; the
    first whose box (:data:`MAX_LABEL_PX`) covers no mesh triangle, lies inside the plot's ranges, overlaps
    no box of ``avoid`` (centre-anchored ``(x, y, w, h)``, mm) and crosses no segment of ``segments``
    (the load arrows) is taken.  The PDF's heat map places its label clear of the other labels the same
    way (:func:`hipfrac_core.femur.heatmap.heatmap_figure`).  Where nothing fits, the label goes just
    above the maximum.
    """
    from matplotlib.tri import Triangulation

    xy = np.asarray(fe.mesh.nodes_m, float) * 1e3
    finder = Triangulation(xy[:, 0], xy[:, 1], fe.mesh.triangles).get_trifinder()
    w, h = MAX_LABEL_PX[0] * mm_per_px, MAX_LABEL_PX[1] * mm_per_px
    gx, gy = np.meshgrid(np.linspace(-w / 2, w / 2, 7), np.linspace(-h / 2, h / 2, 4))
    seg_pts = [
        np.asarray(s[0], float) + np.linspace(0, 1, 25)[:, None] * (np.asarray(s[1], float) - s[0]) for s in segments
    ]
    px, py = float(point[0]), float(point[1])
    for r_px in (12, 18, 26, 34, 44, 56):
        r = r_px * mm_per_px
        for k in range(12):
            a = np.pi / 2 + k * np.pi / 6  # straight above the point on screen first (y points down), then round
            cx, cy = px + r * np.cos(a), py - r * np.sin(a)
            if not (xlim[0] + w / 2 <= cx <= xlim[1] - w / 2 and ylim[0] + h / 2 <= cy <= ylim[1] - h / 2):
                continue
            if (np.asarray(finder(cx + gx.ravel(), cy + gy.ravel())) >= 0).any():
                continue
            if any(abs(cx - bx) < (w + bw) / 2 and abs(cy - by) < (h + bh) / 2 for bx, by, bw, bh in avoid):
                continue
            if any(((abs(s[:, 0] - cx) < w / 2) & (abs(s[:, 1] - cy) < h / 2)).any() for s in seg_pts):
                continue
            return float(cx), float(cy)
    return px, py - 6 * mm_per_px


def _arrow_angle(seg):
    """Bokeh marker angle (deg) turning an up-pointing triangle along tail -> head, in a y-down plot."""
    d = np.asarray(seg[1], float) - np.asarray(seg[0], float)
    # screen direction with y down: (dx, -dy) in math axes; the triangle points up (90 deg)
    return float(np.degrees(np.arctan2(-d[1], d[0])) - 90.0)


class StressView(pn.viewable.Viewer):
    """Heatmap + ROI outlines + FRI table; load case and element order switches."""

    state = param.ClassSelector(class_=AppState)
    active = param.Boolean(
        default=True, doc="True while the step is shown (the App sets it): the map is drawn only then."
    )

    def __init__(self, **params):
        super().__init__(**params)
        s = self.state
        self.param.watch(lambda e: self._refresh() if e.new else None, ["active"])
        self.case = pn.widgets.RadioButtonGroup.from_param(
            s.param.fe_case,
            name="Load case",
            css_classes=["hipapp-case"],
            options={"Fall model (Fig. 5.6a)": "subject-specific", "Head fixed (Fig. 5.6b)": "fixed-head"},
        )
        self.element = pn.widgets.RadioButtonGroup.from_param(
            s.param.element,
            name="Element order",
            css_classes=["hipapp-element"],
            options={"3-node triangles (thesis)": "p1", "6-node triangles": "p2"},
        )
        self.status = message_pane(None)
        # A DynamicMap updates the Bokeh plot in place (re-creating it costs ~1 s).
        # Pipe: re-drawn only when the FE result changed.
        self._pipe = hv.streams.Pipe(data=None)
        self._shown = None
        self.dmap = hv.DynamicMap(self._heatmap, streams=[self._pipe])
        # no min_height: the figure's fixed frame sizes it (a min_height was given to the figure, which
        # stretched its frame past the pane and cut the axis off)
        self.plot = pn.pane.HoloViews(self.dmap, css_classes=["hipapp-heatmap"], linked_axes=False)
        self.table = pn.pane.HTML(css_classes=["hipapp-fri-table"], sizing_mode="stretch_width")
        self.caption = pn.pane.HTML(
            "", css_classes=["hipapp-heatmap-caption"], width=560, styles={"font-size": "0.85em"}
        )
        self.conditions = pn.pane.HTML("", css_classes=["hipapp-fall-conditions"], sizing_mode="stretch_width")
        self.ensemble = EnsembleView(state=s)
        # no FRI yet: the map and its caption are hidden (never rebuilt), a sentence says what is needed
        self.needs = pn.pane.HTML(
            "",
            visible=False,
            css_classes=["hipapp-stress-needs"],
            sizing_mode="stretch_width",
            styles={"font-size": "1.1em"},
        )
        s.param.watch(lambda *e: self._refresh(), ["revision"])
        self._refresh()

    def _refresh(self):
        s = self.state
        new = message_pane(s.message("stress"))
        self.status.object, self.status.alert_type, self.status.visible = new.object, new.alert_type, new.visible
        fe = s.fe_result
        later(self, "_map_scheduled", self._update_map)  # the map after the numbers (next tick when served)
        self.plot.visible = self.caption.visible = fe is not None
        self.needs.visible = fe is None
        if s.hip_image is None:
            self.needs.object = "Load a hip scan (step 1, Patient) to see the stress map and the Fracture Risk Index."
            self.status.visible = False  # the sentence says it
        else:
            self.needs.object = "The stress map appears here once the Fracture Risk Index is computed."
        if fe is None:
            self.table.object = self.caption.object = self.conditions.object = ""
            return
        self.conditions.object = conditions_html(s)
        _, p99, vmax = color_limits(element_von_mises_pa(fe) * 1e-6)
        self.caption.object = html.escape(
            "Black arrows: the loads (magnitudes in N) on the surfaces they act on; dotted grey: fixed surfaces. "
            + COLOR_RULE.format(p99=p99, vmax=vmax)[0].upper()
            + COLOR_RULE.format(p99=p99, vmax=vmax)[1:]
        )
        rows = [[html.escape(k), f'<span class="fri-{k}">{float(v):.4f}</span>'] for k, v in fe.fri.items()]
        facts = [
            ["Load case", html.escape(_CASE_WORDS.get(fe.case, fe.case))],
            ["Impact force", fmt(fe.impact_force_n, 5, "N")],
            [
                "Joint force",
                "none: the femoral head is fixed" if fe.joint_force_n is None else fmt(fe.joint_force_n, 5, "N"),
            ],
            ["Max von Mises", fmt(fe.max_von_mises_pa * 1e-6, 4, "MPa")],
            ["Mesh", f"{fe.n_nodes} nodes, {fe.n_elements} triangles"],
            ["Thickness", fmt(fe.thickness_m * 1e3, 3, "mm")],
            ["Bone density", html.escape(plain_words(str(fe.calibration.description)))],
        ]
        if int(fe.clipped_elements):
            facts.append(
                [
                    "Low-density elements",
                    f"{int(fe.clipped_elements)} elements below the lowest bone "
                    "density the material law takes were raised to it",
                ]
            )
        self.table.object = (
            "<b>Fracture Risk Index per ROI (Eq. 5.10)</b>"
            + table_html(rows, header=["ROI", "FRI"])
            + "<p>FRI above 1 means the stress exceeds the yield stress on average over the region.</p>"
            + table_html(facts)
        )

    def _update_map(self):
        # drawn only while the step is shown (a drag on the Contour step must not wait for this map): shown
        # again, _refresh draws the current result
        fe = self.state.fe_result
        if fe is not self._shown and self.active:
            self._shown = fe
            self._pipe.send(fe)

    def _heatmap(self, data=None):
        return heatmap_overlay(data)

    def __panel__(self):
        controls = pn.Row(pn.Column("Load case", self.case), pn.Column("Element order", self.element))
        return pn.Column(
            controls,
            self.status,
            self.needs,
            pn.Row(pn.Column(self.plot, self.caption), pn.Column(self.table, self.conditions)),
            self.ensemble,
            sizing_mode="stretch_width",
        )


def conditions_html(state) -> str:
    """The fall conditions the results were computed with, and whether they are the thesis's standard fall."""
    try:
        standard, rows = state.fall_conditions()
    except HipfracError as exc:  # options the core refuses: the Fall step says which
        return f"<p>{html.escape(refusal_text(exc))}</p>"
    return (
        f"<b>{html.escape(FALL_CONDITIONS_TITLE)}</b>"
        f'<p class="hipapp-fall-standard">{html.escape(fall_heading(standard))}.</p>'
        + table_html([[html.escape(k), html.escape(v)] for k, v in rows])
    )


def _name_hook(name):
    def hook(plot, element):
        plot.state.name = name

    return hook
