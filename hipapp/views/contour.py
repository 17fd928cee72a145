"""Step 2, Contour: the hip image with the segmentation overlaid, correctable by hand.

The head circle's centre is a HoloViews ``Points`` element with a
``PointDraw`` stream (drag it on the Bokeh canvas); its radius is a number
input.  Each change goes to :meth:`AppState.set_head_circle`, which records
it as a manual correction and re-runs only the femur level.  Whole-body
landmarks are draggable the same way on the whole-body image.
"""
from __future__ import annotations

import html
import os
import sys
import time

import holoviews as hv
import numpy as np
import panel as pn
import param

from hipfrac_core.femur.pipeline import default_neck_region
from hipfrac_core.pipeline import neck_abmd
from hipfrac_core.report.wording import correction_words

from ..state import AppState, HipfracError, internal_error, plain_words, refusal_text
from ._common import drawn_lines, fmt, later, message_pane, table_html
from .handles import DragHandles
from .landmark_labels import PlacedLabel, place_labels
from .stress import CASE_SHORT
from .stress_preview import StressPreview

__all__ = ["ContourView", "image_element", "circle_path"]

HANDLE_COLOURS = {"head centre": "#00e5ff", "neck region 1": "#ff00ff", "neck region 2": "#ff00ff"}
LINE_COLOURS = {
    "ROIs": "#7fdc7f", "contour": "#ffd700", "neck axis": "#ff66ff", "shaft axis": "#ffa040",
    "sections": "#ff3030", "head circle": "#00e5ff",
}
#: The legend beside the plot: what each colour and symbol is.
LEGEND = (
    ("line", LINE_COLOURS["contour"], "solid", "bone contour"),
    ("line", LINE_COLOURS["head circle"], "solid", "femoral head circle"),
    ("dot", HANDLE_COLOURS["head centre"], "", "head centre (drag)"),
    ("line", LINE_COLOURS["neck axis"], "dashed", "neck axis"),
    ("line", LINE_COLOURS["shaft axis"], "dashed", "shaft axis"),
    ("line", LINE_COLOURS["sections"], "solid", "narrowest neck, intertrochanteric and subtrochanteric sections"),
    ("line", LINE_COLOURS["ROIs"], "solid", "region (ROI) boundaries"),
    ("dot", HANDLE_COLOURS["neck region 1"], "", "neck region ends: where the narrowest neck is searched (drag)"),
)
ROI_COLOURS = {"neck": "#e41a1c", "intertrochanter": "#377eb8", "subtrochanter": "#4daf4a", "whole": "#ffff33"}
PLOT_NAME = "hip-contour"
WB_PLOT_NAME = "wb-landmarks"
HEATMAP_PREVIEW = "contour-heatmap"


def image_element(pixels, *, label="hip"):
    """hv.Image whose data coordinates are image pixels, y downward (x = column, y = row)."""
    px = np.asarray(pixels, float)
    rows, cols = px.shape
    # hv.Image puts array row 0 at the top of its bounds; with invert_yaxis the
    # top of the screen is the bounds' bottom, so flip to keep row r at y = r.
    return hv.Image(np.ascontiguousarray(np.flipud(px)), bounds=(-0.5, -0.5, cols - 0.5, rows - 0.5), kdims=["x", "y"], label=label)


def _square_limits(shape, frame_w, frame_h):
    """Axis ranges (px) showing a (rows, cols) image whole, centred, with square pixels in a frame_w x frame_h frame."""
    rows, cols = shape
    x0, x1, y0, y1 = -0.5, cols - 0.5, -0.5, rows - 0.5
    want = frame_h / frame_w
    if rows / cols > want:  # taller than the frame: widen the x range
        extra = (rows / want - cols) / 2
        x0, x1 = x0 - extra, x1 + extra
    else:
        extra = (cols * want - rows) / 2
        y0, y1 = y0 - extra, y1 + extra
    return (x0, x1), (y0, y1)


def circle_path(x, y, r, n=90):
    """(n+1, 2) closed polygon of a circle (px)."""
    t = np.linspace(0, 2 * np.pi, n + 1)
    return np.column_stack([x + r * np.cos(t), y + r * np.sin(t)])


def _chord_paths(chords):
    return [np.asarray(c, float) for c in chords if c is not None]


def _name_hook(name):
    def hook(plot, element):
        plot.state.name = name

    return hook


def _values(v) -> list:
    """A stream column (None, a list or a numpy array) as a plain list."""
    return [] if v is None else list(np.asarray(v).ravel())


class ContourView(pn.viewable.Viewer):
    """Hip image + contour, head circle, axes, sections, ROIs; drag to correct."""

    state = param.ClassSelector(class_=AppState)
    frame_width = param.Integer(default=420)
    debounce_ms = param.Integer(default=25, doc="Pause after the last drag event before re-computing, ms.")
    active = param.Boolean(default=True, doc="True while the step is shown (the App sets it from its tabs).")

    def __init__(self, **params):
        super().__init__(**params)
        s = self.state
        self._syncing = False
        self._pending = None
        self._scheduled = False
        # Pipes, sent to only when their data changed, so each layer re-draws
        # only when it must (and DXAImage objects are never compared by value).
        # The drag handles (head centre and neck region ends; whole-body landmarks): each a
        # DragHandles, the one way new positions reach their plot (see hipapp.views.handles).
        self.centre_handles = DragHandles(self._centre, on_drag=self._on_centre_drag, num_objects=1)
        self.landmark_handles = DragHandles(self._landmarks, on_drag=self._on_landmark_drag)
        self._shown_img = self._shown_wb = self._shown_centre = self._shown_lm = None
        self._img_pipe = hv.streams.Pipe(data=None)
        self._wb_pipe = hv.streams.Pipe(data=None)
        # Pipe: the overlay is re-drawn only when the geometry or circle changed.
        self._pipe = hv.streams.Pipe(data=None)
        self._shown = None
        self.overlay_dmap = hv.DynamicMap(self._overlay, streams=[self._pipe])
        self.x_in = pn.widgets.FloatInput(name="Head centre x (px)", step=0.5, width=118, css_classes=["hipapp-hx"])
        self.y_in = pn.widgets.FloatInput(name="Head centre y (px)", step=0.5, width=118, css_classes=["hipapp-hy"])
        self.r_in = pn.widgets.FloatInput(name="Head radius (px)", step=0.5, width=118, css_classes=["hipapp-radius"])
        self.legend = pn.pane.HTML(_legend_html(), css_classes=["hipapp-contour-legend"], sizing_mode="stretch_width")
        for w in (self.x_in, self.y_in, self.r_in):
            w.param.watch(self._on_numbers, "value")
        self.reset = pn.widgets.Button(name="Reset to automatic", button_type="warning", css_classes=["hipapp-reset"])
        self.reset.on_click(lambda e: self.state.reset_corrections())
        self.error = pn.pane.Alert("", alert_type="danger", visible=False, css_classes=["hipapp-contour-error"])
        self.status = message_pane(None)
        self.summary = pn.pane.HTML(sizing_mode="stretch_width", css_classes=["hipapp-contour-summary"])
        self.corrections = pn.pane.HTML(sizing_mode="stretch_width", css_classes=["hipapp-corrections"])
        self.fri = pn.pane.HTML(sizing_mode="stretch_width", css_classes=["hipapp-contour-fri"])
        # A small stress preview next to the contour: see the field follow the drag.  A Bokeh figure built
        # once whose data a new FE result replaces (see hipapp.views.stress_preview: a HoloViews re-draw
        # cost 0.2-0.5 s per drag).
        self.preview = StressPreview(frame_width=300, name=HEATMAP_PREVIEW)
        self._shown_fe = None
        self.heatmap = pn.pane.Bokeh(self.preview.figure, sizing_mode="fixed", css_classes=["hipapp-contour-heatmap"])
        # whole-body landmarks
        self.landmark_labels = hv.DynamicMap(self._landmark_labels, streams=[self.landmark_handles.pipe])
        self._landmark_names: list[str] = []
        self.reset_landmarks = pn.widgets.Button(name="Reset landmarks")
        self.reset_landmarks.on_click(lambda e: self.state.reset_corrections("landmarks"))
        self.plot = pn.pane.HoloViews(self._compose(), linked_axes=False, css_classes=["hipapp-contour-plot"])
        # The hip plot enters the page only once there is a hip scan and the step is shown: until then its
        # slot is empty (no empty frame).  It is put in, never shown after being hidden: a Bokeh figure
        # built hidden and shown later no longer takes a drag in chromium (its canvas was sized 0 when the
        # PointDraw tool was set up), while one built when it is first drawn does; its drag handles send
        # their stream events only after that first render (DragHandles.rendered).
        self.plot_slot = pn.Column(css_classes=["hipapp-contour-plot-slot"], width=self.frame_width + 110)
        self.wb_plot = pn.pane.HoloViews(self._compose_wb(), linked_axes=False, css_classes=["hipapp-wb-plot"])
        # With no hip scan (or no FRI) there is nothing to draw: the plots are hidden (never rebuilt) and a
        # sentence says what is needed instead.
        self.needs = pn.pane.HTML("", visible=False, css_classes=["hipapp-contour-needs"], sizing_mode="stretch_width",
                                  styles={"font-size": "1.1em"})
        self.instructions = pn.pane.Markdown(
            "Drag the cyan dot to move the head centre (type the radius); drag the magenta dots to move the neck "
            "region searched for the narrowest neck. Every change is recorded as a manual correction.")
        self.numbers = pn.Row(self.x_in, self.y_in, self.r_in)
        self.wb_card = pn.Card(
            pn.pane.Markdown("Drag the orange landmarks (ankle, knee, hip, head top) to correct the body segments."),
            self.wb_plot, self.reset_landmarks, title="Whole-body landmarks", collapsed=True, visible=False)
        s.param.watch(lambda *e: self._refresh(), ["revision"])
        # A new image means a new plot; it is built when the step is shown: a plot
        # replaced inside a hidden tab leaves the browser a reference it does not know.
        self.param.watch(lambda e: self._refresh() if e.new else None, ["active"])
        self._refresh()

    # -- plot callbacks ---------------------------------------------------------
    # The plots are built once; a new image only sends new pixels (a plot replaced
    # in a hidden tab leaves the browser a second, stale figure).  The frames
    # have a fixed size; the axis ranges keep pixels square for any image shape.
    HIP_FRAME_ASPECT = 1.18  # frame height / width (a hip scan's usual shape)
    WB_FRAME = (560, 520)  # whole-body frame width, height (px on screen): room beside the body for the names

    def _image(self, data=None):
        px = data.pixels if data is not None else np.zeros((8, 8))
        w = self.frame_width
        h = int(round(w * self.HIP_FRAME_ASPECT))
        xlim, ylim = _square_limits(px.shape, w, h)
        return image_element(px).opts(
            cmap="gray", invert_yaxis=True, frame_width=w, frame_height=h, xlim=xlim, ylim=ylim, framewise=True,
            xlabel="x (px)", ylabel="y (px)", hooks=[_name_hook(PLOT_NAME)],
            default_tools=["pan", "wheel_zoom", "reset", "save"],
        )

    def _compose(self, img=None):
        """The hip plot, built once (its layers, the image included, update in place)."""
        return hv.DynamicMap(self._image, streams=[self._img_pipe]) * self.overlay_dmap * self.centre_handles.dmap

    def _wb_image(self, data=None):
        px = data.pixels if data is not None else np.zeros((8, 8))
        w, h = self.WB_FRAME
        xlim, ylim = _square_limits(px.shape, w, h)
        return image_element(px, label="whole body").opts(
            cmap="gray", invert_yaxis=True, frame_width=w, frame_height=h, xlim=xlim, ylim=ylim, framewise=True,
            bgcolor="black", hooks=[_name_hook(WB_PLOT_NAME)])  # black beside the scan: the names are light

    def _compose_wb(self, img=None):
        return (hv.DynamicMap(self._wb_image, streams=[self._wb_pipe]) * self.landmark_handles.dmap
                * self.landmark_labels)

    def _overlay(self, data=None):
        # One Path per kind of line with a fixed colour (a colour-mapped Path
        # would be split into thousands of 2-point segments on every update).
        g = self.state.geometry
        groups = {k: [] for k in LINE_COLOURS}

        def add(kind, xy):
            xy = np.asarray(xy, float)
            if len(xy) >= 2:
                groups[kind].append(xy)

        if g is not None:
            for name in ("subtrochanter", "intertrochanter", "neck"):
                poly = (g.roi_polygons_px or {}).get(name)
                if poly is not None and len(poly) >= 3:
                    p = np.asarray(poly, float)
                    add("ROIs", np.vstack([p, p[:1]]))
            if g.contour_px is not None:
                c = np.asarray(g.contour_px, float)
                add("contour", np.vstack([c, c[:1]]))
            if g.neck_axis_px is not None:
                add("neck axis", g.neck_axis_px)
            if g.shaft_axis_px is not None:
                add("shaft axis", g.shaft_axis_px)
            for chord in (g.neck_section_px, g.intertrochanter_section_px, g.subtrochanter_section_px):
                if chord is not None:
                    add("sections", chord)
        hc = self.state.current_head_circle()
        if hc is not None:
            add("head circle", circle_path(*hc))
        layers = []
        for kind, colour in LINE_COLOURS.items():
            paths = drawn_lines(groups[kind])  # no line rather than an empty one (see drawn_lines)
            dash = "dashed" if kind.endswith("axis") else "solid"
            width = 1.2 if kind == "ROIs" else 2
            layers.append(hv.Path(paths, kdims=["x", "y"], label=kind).opts(color=colour, line_width=width, line_dash=dash))
        return hv.Overlay(layers).opts(show_legend=False)

    def _centre(self, data=None):
        """Drag handles: the head centre (cyan circle) and the neck region's two
        ends (magenta squares).  One PointDraw tool serves them all."""
        centre, neck = data if data is not None else ((0.0, 0.0), None)
        xs, ys, roles = [float(centre[0])], [float(centre[1])], ["head centre"]
        for k, p in enumerate(neck or ()):
            xs.append(float(p[0]))
            ys.append(float(p[1]))
            roles.append(f"neck region {k + 1}")
        return hv.Points({"x": xs, "y": ys, "role": roles}, kdims=["x", "y"], vdims=["role"], label="handles").opts(
            size=14, color="role", cmap=HANDLE_COLOURS, line_color="black", marker="circle",
            active_tools=["point_draw"], show_legend=False,
        )

    def _neck_handles(self):
        """Neck region ends in use: the manual one, else the automatic search segment."""
        s = self.state
        if s.neck_region is not None:
            return tuple(tuple(round(float(v), 2) for v in p) for p in s.neck_region)
        g = s.auto_geometry
        hc = s.current_head_circle()
        if g is None or hc is None or g.neck_section_px is None:
            return None
        mid = np.mean(np.asarray(g.neck_section_px, float), axis=0)
        d = mid - np.asarray(hc[:2])
        if not np.linalg.norm(d) > 0:
            return None
        a, b = default_neck_region(hc, d / np.linalg.norm(d))
        return (tuple(round(float(v), 2) for v in a), tuple(round(float(v), 2) for v in b))

    def _current_landmarks(self):
        est = self.state.whole_body_estimate
        lm = {k: tuple(map(float, v)) for k, v in est.landmarks_px.items()} if est is not None else {}
        lm.update({k: tuple(v) for k, v in self.state.landmarks.items()})
        movable = self.state.landmark_names()
        # derived points (e.g. mid-line joint centres) are not draggable
        return {k: v for k, v in lm.items() if not movable or k in movable}

    #: Font of the landmark names on the whole-body plot (px; :func:`place_labels` measures with it).
    WB_LABEL_FONT_PX = 11

    def landmark_label_layout(self, landmarks=None) -> list[PlacedLabel]:
        """Where the landmarks' names go on the whole-body plot (none overlapping another, see :mod:`.landmark_labels`)."""
        lm = self._current_landmarks() if landmarks is None else dict(landmarks)
        img = self.state.whole_body_image
        if not lm or img is None:
            return []
        xlim, ylim = _square_limits(img.shape, *self.WB_FRAME)
        return place_labels(lm, xlim=xlim, ylim=ylim, frame_px=self.WB_FRAME, font_px=self.WB_LABEL_FONT_PX)

    def _landmark_labels(self, data=None):
        """The landmarks' names in two columns beside the body, each with a leader line to its point."""
        placed = self.landmark_label_layout(data or {})
        leaders = drawn_lines([np.array([p.point, p.at], float) for p in placed])
        layers = [hv.Path(leaders, kdims=["x", "y"]).opts(color="#ffb060", line_width=1, alpha=0.8)]
        for align in ("right", "left"):
            side = [p for p in placed if p.align == align]
            layers.append(hv.Labels({"x": [p.at[0] for p in side], "y": [p.at[1] for p in side],
                                     "text": [p.text for p in side]}, kdims=["x", "y"], vdims=["text"]).opts(
                text_color="#ffb060", text_font_size=f"{self.WB_LABEL_FONT_PX}px", text_align=align,
                text_baseline="middle"))
        return hv.Overlay(layers).opts(show_legend=False)

    def _landmarks(self, data=None):
        lm = dict(data or {"-": (0.0, 0.0)})
        self._landmark_names = list(lm)
        xs = [float(v[0]) for v in lm.values()]
        ys = [float(v[1]) for v in lm.values()]
        return hv.Points({"x": xs, "y": ys, "name": self._landmark_names}, kdims=["x", "y"], vdims=["name"]).opts(
            size=10, color="#ff8c00", line_color="black", active_tools=["point_draw"])

    # -- interaction ------------------------------------------------------------
    def _show_error(self, text):
        if text:
            text = f"{text}. Not used: the results still use the previous head circle and neck region."
        self.error.object = html.escape(text)
        self.error.visible = bool(text)

    def _try(self, action, during):
        """Run a correction: a refused value shows its line, a bug says it is one."""
        self._show_error("")
        try:
            action()
        except HipfracError as exc:
            self._show_error(refusal_text(exc))
        except Exception as exc:  # a bug in hipfrac: logged, and said to be one
            self._show_error(internal_error(exc, during=during))

    def _on_centre_drag(self, data=None, **kw):
        """PointDraw event: find the moved handle; apply it debounced.

        A drag sends several events; only the last one (after a pause of
        ``debounce_ms``) re-runs the femur level, so events never queue up
        behind slow recomputations.
        """
        # the stream sends lists or numpy arrays: never test those for truth
        xs, ys = [float(v) for v in _values((data or {}).get("x"))], [float(v) for v in _values((data or {}).get("y"))]
        if not xs:
            return
        roles = [str(r) for r in _values(data.get("role"))] or ["head centre", "neck region 1", "neck region 2"]
        roles = roles[: len(xs)]
        shown = self._shown_centre or ((None, None), None)
        centre, neck = shown
        if os.environ.get("HIPAPP_TIMING"):
            print(f"hipapp timing: drag event ({xs[0]:.2f}, {ys[0]:.2f}) at {time.time():.3f}", file=sys.stderr, flush=True)
        for x, y, role in zip(xs, ys, roles):
            if role == "head centre":
                if centre[0] is None or abs(centre[0] - x) > 1e-6 or abs(centre[1] - y) > 1e-6:
                    self._pending = ("centre", (x, y))
            elif neck is not None:
                k = int(role[-1]) - 1
                old = neck[k]
                if abs(old[0] - x) > 1e-6 or abs(old[1] - y) > 1e-6:
                    ends = [list(neck[0]), list(neck[1])]
                    ends[k] = [x, y]
                    self._pending = ("neck", ends)
        if self._pending is None:
            return
        served = pn.state.curdoc is not None and pn.state.curdoc.session_context is not None
        if not served:
            self._apply_pending()
        elif not self._scheduled:
            self._scheduled = True
            pn.state.add_periodic_callback(self._apply_pending, period=self.debounce_ms, count=1)

    def _apply_pending(self):
        self._scheduled = False
        if self._pending is None:
            return
        kind, value = self._pending
        self._pending = None
        t0 = time.perf_counter()
        def apply():
            if kind == "centre":
                hc = self.state.current_head_circle()
                r = hc[2] if hc is not None else min(self.state.hip_image.shape) / 10
                self.state.set_head_circle(value[0], value[1], r)
            else:
                self.state.set_neck_region(value)

        self._try(apply, "applying a contour drag")
        if os.environ.get("HIPAPP_TIMING"):
            print(f"hipapp timing: drag applied in {time.perf_counter() - t0:.3f} s "
                  f"(steps {({k: round(v, 3) for k, v in self.state.timings.items() if v > 0.01})})",
                  file=sys.stderr, flush=True)

    def _on_numbers(self, event):
        if self._syncing:
            return
        vals = (self.x_in.value, self.y_in.value, self.r_in.value)
        if any(v is None for v in vals):
            return
        hc = self.state.current_head_circle()
        if hc is not None and all(abs(a - b) < 1e-6 for a, b in zip(hc, vals)):
            return
        self._try(lambda: self.state.set_head_circle(*vals), "setting the head circle")

    def _on_landmark_drag(self, data=None, **kw):
        # the stream sends lists or numpy arrays (never test those for truth), and also fires for a
        # hip-only patient, whose empty landmark layer has nothing to move: that is not an error
        if not data or self.state.whole_body_image is None:
            return
        xs, ys = _values(data.get("x")), _values(data.get("y"))
        if not xs:
            return
        current = self._current_landmarks()
        names = [str(n) for n in _values(data.get("name"))] or self._landmark_names
        for name, x, y in zip(names, xs, ys):
            old = current.get(name)
            if old is None or abs(old[0] - x) > 1e-6 or abs(old[1] - y) > 1e-6:
                self._try(lambda: self.state.set_landmark(name, float(x), float(y)), "moving a landmark")
                return

    # -- text panes ---------------------------------------------------------------
    def _refresh(self):
        s = self.state
        self._syncing = True
        try:
            hc = s.current_head_circle()
            self.x_in.value, self.y_in.value, self.r_in.value = (
                tuple(round(v, 2) for v in hc) if hc is not None else (None, None, None))
        finally:
            self._syncing = False
        self._pending = None
        self._scheduled = False
        msg = s.message("contour")
        g = s.geometry
        if msg is None and g is not None and not g:
            step = str(g.failed_step).replace("_", " ")
            msg = f"automatic segmentation failed at the {step} step: {plain_words(g.reason)}. Drag the head circle (or type it) to fix it by hand."
        new = message_pane(msg)
        self.status.object, self.status.alert_type, self.status.visible = new.object, new.alert_type, new.visible
        self._show_panes()
        rows = []
        if g is not None:
            rows = [
                ["Side", html.escape(str(g.side))],
                ["Head centre", "-" if g.head_center_mm is None else f"({g.head_center_mm[0]:.1f}, {g.head_center_mm[1]:.1f}) mm"],
                ["Head radius", fmt(g.head_radius_mm, 3, "mm")],
                ["Neck width", fmt(g.neck_width_mm, 3, "mm")],
                ["Neck-shaft angle", fmt(g.neck_shaft_angle_deg, 3, "°")],
            ]
            # the aBMD the report uses (a typed value first, as the core's neck_abmd rule says), with its source
            abmd, source = neck_abmd(s.neck_abmd_g_cm2, s.hip_image, g) if s.hip_image is not None else (None, "")
            rows.append(["Neck aBMD", fmt(abmd, 3, "g/cm²") + (f" ({html.escape(source)})" if source else "")])
            for w in g.warnings or ():
                if w.startswith("head circle:"):  # the method used, not something to act on
                    rows.append(["Head circle method", html.escape(_method_words(w))])
                else:
                    rows.append(["Check", html.escape(plain_words(w))])
        self.summary.object = table_html(rows) if rows else ""
        recs = s.correction_records()
        if recs:
            items = [f"<li>{html.escape(correction_line(r))}</li>" for r in recs]
            self.corrections.object = "<b>Manual corrections</b><ul>" + "".join(items) + "</ul>"
        else:
            self.corrections.object = "<b>Manual corrections</b>: none (automatic result)"
        fe = s.fe_result
        if fe is not None:
            cells = [[html.escape(k), f'<span class="fri-{k}">{float(v):.4f}</span>'] for k, v in fe.fri.items()]
            self.fri.object = (f"<b>FRI ({html.escape(CASE_SHORT.get(fe.case, fe.case))})</b>"
                               + table_html(cells, header=["ROI", "FRI"]))
        else:
            self.fri.object = "<b>FRI</b>: " + html.escape(s.message("stress") or "-")
        # the plots after the text: served, they follow in the next tick, so the
        # numbers reach the page first (a session writes its changes per callback); the stress preview
        # first of them (a few ms), so that it follows the FRIs at once, before the contour's layers
        later(self, "_preview_scheduled", self._update_preview)
        later(self, "_plots_scheduled", self._update_plots)

    def _show_panes(self):
        """Show the plots that have something to draw (toggled, never rebuilt), else what is needed."""
        s = self.state
        hip = s.hip_image is not None
        if hip and self.active and not self.plot_slot.objects:
            self.plot_slot.objects = [self.plot]  # built now, shown: its handles take drags (see __init__)
        for pane in (self.instructions, self.numbers, self.reset, self.legend, self.corrections):
            pane.visible = hip
        self.heatmap.visible = hip and s.fe_result is not None
        self.wb_card.visible = s.whole_body_image is not None
        self.fri.visible = hip
        if not hip:  # the one sentence says it (not also "load a patient first" above an empty table)
            self.status.visible = False
        self.needs.object = "" if hip else "Load a hip scan (step 1, Patient) to see its contour and stress here."
        self.needs.visible = not hip

    def _update_plots(self):
        """Send each plot layer whose data changed (overlay, handles, images, landmarks); the stress preview goes
        before them (:meth:`_refresh`)."""
        s = self.state
        hc = s.current_head_circle()
        key = (id(s.geometry), hc)
        if key != self._shown:
            self._shown = key
            self._pipe.send(key)
        if s.hip_image is not self._shown_img:
            self._shown_img = s.hip_image
            self._img_pipe.send(s.hip_image)
        centre = (round(hc[0], 2), round(hc[1], 2)) if hc is not None else None
        if centre is None:
            rows, cols = s.hip_image.shape if s.hip_image is not None else (0, 0)
            centre = (cols / 2, rows / 3)
        handles = (centre, self._neck_handles())
        if handles != self._shown_centre:
            self._shown_centre = handles
            self.centre_handles.send(handles)
        if s.whole_body_image is not self._shown_wb:
            self._shown_wb = s.whole_body_image
            self._wb_pipe.send(s.whole_body_image)
        lm = self._current_landmarks()
        if lm != self._shown_lm:
            self._shown_lm = lm
            self.landmark_handles.send(lm)

    def _update_preview(self):
        """Send the stress preview's data if the FE result changed (while the step is shown: shown again,
        :meth:`_refresh` sends the result then)."""
        fe = self.state.fe_result
        if fe is self._shown_fe or not self.active:
            return
        t0 = time.perf_counter()
        self._shown_fe = fe
        self.preview.show(fe)
        if os.environ.get("HIPAPP_TIMING"):
            print(
                f"hipapp timing: stress preview data set in {time.perf_counter() - t0:.3f} s at {time.time():.3f}",
                file=sys.stderr,
                flush=True,
            )

    def __panel__(self):
        side = pn.Column(
            self.needs, self.instructions, self.numbers, self.error, self.reset, self.status, self.legend,
            self.corrections, self.fri, self.heatmap, self.summary, width=390,
        )
        return pn.Column(pn.Row(self.plot_slot, side), self.wb_card, sizing_mode="stretch_width")


def _xy(p) -> str:
    return f"{float(p[0]):.1f}, {float(p[1]):.1f} px"


def correction_line(record) -> str:
    """One manual correction in words (the core's :func:`correction_words`), with the automatic value it replaced.

    >>> correction_line({"kind": "head_circle", "value": [120.0, 95.5, 45.6], "previous": [118.0, 96.0, 44.0]})
    'Femoral-head circle set by hand: centre at 120.0, 95.5 px, radius 45.6 px (automatic: centre at 118.0, 96.0 px, radius 44.0 px)'
    >>> correction_line({"kind": "neck_region", "value": [[10, 20], [30, 40]], "previous": None})
    'Neck region ends set by hand: 10.0, 20.0 px and 30.0, 40.0 px'
    >>> correction_line({"kind": "landmark", "value": {"right_knee": [10, 20]}, "previous": None})
    'Whole-body landmark moved by hand: right knee to 10.0, 20.0 px'
    """
    kind, v, prev = record.get("kind"), record.get("value"), record.get("previous")
    if kind == "neck_region" and v is not None:
        text = "neck region ends set by hand: " + " and ".join(_xy(p) for p in v)
        auto = None if not prev else " and ".join(_xy(p) for p in prev)
    else:
        text = correction_words({"kind": kind, "value": v})
        auto = None
        if kind == "head_circle" and prev is not None and len(prev) == 3:
            auto = f"centre at {_xy(prev)}, radius {float(prev[2]):.1f} px"
    if auto:
        text += f" (automatic: {auto})"
    return text[:1].upper() + text[1:]


def _method_words(note: str) -> str:
    """The segmentation's head-circle note as the method used (the core's words after 'head circle:')."""
    text = note.split(":", 1)[1].strip()
    return text.replace("corners+apex", "fitted through the two head-neck corners and the apex")


def _legend_html() -> str:
    items = []
    for kind, colour, dash, words in LEGEND:
        if kind == "line":
            mark = (f'<span style="display:inline-block;width:26px;border-top:3px {dash} {colour};'
                    'vertical-align:middle;margin-right:6px"></span>')
        else:
            mark = (f'<span style="display:inline-block;width:11px;height:11px;border-radius:50%;'
                    f'background:{colour};border:1px solid black;margin:0 13px 0 2px;vertical-align:middle"></span>')
        items.append(f"<div>{mark}{html.escape(words)}</div>")
    return ('<div style="font-size:0.85em;background:#333;color:#eee;padding:4px 8px;border-radius:4px">'
            "<b>On the image</b>" + "".join(items) + "</div>")

