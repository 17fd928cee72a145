"""The Contour step's small von Mises preview: one Bokeh figure whose glyph data follow each FE result.

After a drag of the head circle the preview must follow the new FRIs at
once (issue 25: within 0.5 s of the drag).  Re-drawing it through
HoloViews (a DynamicMap of an image, outlines and a colour bar) cost
0.1-0.5 s of server time per drag on a loaded 2-core machine (Bokeh
re-walks the session's whole document when new models arrive), and it
waited behind the contour's own layers.  Here the figure is built once and a new FE result
only replaces its data: the element field sampled on a grid by the
report's direct rasteriser (:func:`hipapp.views.stress.field_grid`),
sent as one float32 image that the browser colour-maps, the ROI outlines,
the colour scale's top, the axis ranges and the title -- a few ms of
Python and about 210 kB over the websocket, where the re-draw sent 415 kB
(``benchmarks/bench_app_latency.py`` compares both in one run).

The colours follow the one rule of the stress maps
(:func:`hipfrac_core.femur.heatmap.color_limits`): ``turbo`` from 0 to the
99th percentile of the element stress, higher values in the top colour,
in the 256 colours of the report's table
(:func:`hipfrac_core.report.raster.colour_rule_rgb`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from bokeh.models import ColorBar, ColumnDataSource, HoverTool, LinearColorMapper, Range1d
from bokeh.plotting import figure

from hipfrac_core.femur.heatmap import color_limits
from hipfrac_core.report.raster import colour_rule_rgb

from .stress import _ELEMENT_WORDS, CASE_SHORT, FRAME_ASPECT, element_von_mises_pa, field_grid, frame_ranges

__all__ = ["StressPreview", "preview_frame", "TURBO_PALETTE"]

#: The stress maps' 256 colours (the report's ``turbo`` table), as Bokeh takes a palette.
TURBO_PALETTE = tuple(
    "#%02x%02x%02x" % tuple(int(c) for c in rgb) for rgb in colour_rule_rgb((np.arange(256) + 0.5) / 256, 1.0)
)
_EMPTY_TITLE = "von Mises stress"


def preview_frame(fe: Any) -> dict[str, Any]:
    """What the preview shows of an FE result (None: an empty frame), as the data its Bokeh models take.

    Returns
    -------
    dict
        ``image``: the columns of the image glyph (``image`` a float32 (rows, cols) array of von Mises
        stress in MPa, NaN outside the mesh; ``x``, ``y``, ``dw``, ``dh`` its bounds in mm, y down);
        ``outlines``: the ROI outlines' ``xs``, ``ys`` (mm); ``high``: the colour scale's top (MPa, the
        99th percentile); ``x_range``, ``y_range``: the axis ranges (mm; y from bottom to top of the
        screen, i.e. inverted); ``title``.
    """
    if fe is None:
        return {
            "image": {"image": [np.full((1, 1), np.nan, np.float32)], "x": [0.0], "y": [0.0], "dw": [1.0], "dh": [1.0]},
            "outlines": {"xs": [], "ys": []},
            "high": 1.0,
            "x_range": (0.0, 1.0),
            "y_range": (0.0, 1.0),
            "title": _EMPTY_TITLE,
        }
    xs, ys, field = field_grid(fe)
    step = float(xs[1] - xs[0]) if len(xs) > 1 else 1.0
    # the image covers the grid points' pixels: grid point j is the centre of pixel column j
    x0, y0 = float(xs[0]) - step / 2, float(ys[0]) - step / 2
    dw, dh = step * field.shape[1], step * field.shape[0]
    _, p99, _ = color_limits(element_von_mises_pa(fe) * 1e-6)
    out_x, out_y = [], []
    for p in (fe.mesh.roi_polygons_m or {}).values():
        p = np.asarray(p, float) * 1e3
        if len(p) >= 3:
            closed = np.vstack([p, p[:1]])
            out_x.append(closed[:, 0])
            out_y.append(closed[:, 1])
    x_range, y_range = frame_ranges((x0, x0 + dw), (y0, y0 + dh))
    title = f"{_EMPTY_TITLE}, {CASE_SHORT.get(fe.case, fe.case)}, {_ELEMENT_WORDS.get(fe.element, fe.element)}"
    return {
        "image": {"image": [field], "x": [x0], "y": [y0], "dw": [dw], "dh": [dh]},
        "outlines": {"xs": out_x, "ys": out_y},
        "high": float(p99),
        "x_range": x_range,
        "y_range": y_range,
        "title": title,
    }


class StressPreview:
    """The preview's figure (:attr:`figure`, Bokeh name ``name``), built once; :meth:`show` sends a new result.

    Parameters
    ----------
    frame_width : int
        Width of the plotting frame (screen px); its height is ``FRAME_ASPECT`` times that.
    name : str
        The figure's Bokeh name (the page's tests and benchmarks find it by it).
    """

    def __init__(self, *, frame_width: int = 300, name: str = "contour-heatmap") -> None:
        first = preview_frame(None)
        self.mapper = LinearColorMapper(
            palette=list(TURBO_PALETTE), low=0.0, high=first["high"], nan_color=(0, 0, 0, 0)
        )
        self.image = ColumnDataSource(first["image"])
        self.outlines = ColumnDataSource(first["outlines"])
        # y points down (image rows, like the contour plot): the y range runs from the bottom value up
        self.x_range = Range1d(*first["x_range"])
        self.y_range = Range1d(first["y_range"][1], first["y_range"][0])
        fig = figure(
            name=name,
            title=first["title"],
            frame_width=frame_width,
            frame_height=int(round(frame_width * FRAME_ASPECT)),
            # the frame sizes the figure, as HoloViews draws the Stress step's map (no sizing mode: "fixed"
            # wants a width and a height, and Bokeh warns of it on every document)
            width=None,
            height=None,
            min_border_left=10,
            x_range=self.x_range,
            y_range=self.y_range,
            tools="pan,box_zoom,wheel_zoom,save,reset",
            x_axis_label="x (mm)",
            y_axis_label="y (mm)",
            match_aspect=False,
            toolbar_location="right",
        )
        img = fig.image(image="image", x="x", y="y", dw="dw", dh="dh", source=self.image, color_mapper=self.mapper)
        fig.multi_line(xs="xs", ys="ys", source=self.outlines, line_color="black", line_width=1.5)
        fig.add_tools(
            HoverTool(renderers=[img], tooltips=[("x, y", "$x{0.0}, $y{0.0} mm"), ("von Mises", "@image{0.00} MPa")])
        )
        fig.add_layout(
            ColorBar(
                color_mapper=self.mapper,
                title="von Mises (MPa)",
                bar_line_color="black",
                label_standoff=8,
                title_standoff=2,
                major_label_text_font_size="11px",
            ),
            "right",
        )
        fig.grid.visible = False
        self.figure = fig
        self.shown: dict[str, Any] = first

    def show(self, fe: Any) -> None:
        """Replace the figure's data by those of ``fe`` (None: an empty frame); the models stay."""
        new = preview_frame(fe)
        self.image.data = new["image"]
        self.outlines.data = new["outlines"]
        self.mapper.high = new["high"]
        (x0, x1), (y0, y1) = new["x_range"], new["y_range"]
        self.x_range.update(start=x0, end=x1, reset_start=x0, reset_end=x1)
        self.y_range.update(start=y1, end=y0, reset_start=y1, reset_end=y0)
        self.figure.title.text = new["title"]
        self.shown = new
