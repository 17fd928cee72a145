"""The Contour step's stress preview follows a drag by new data in the same figure (issue 25).

The preview used to be re-drawn through HoloViews after the contour's own
layers; now one Bokeh figure is built once and a new FE result replaces
its image (the FE field sampled by the report's rasteriser), outlines,
colour scale, ranges and title.  Checked here: the image is the element
field itself, the colour rule is the stress maps' one, a drag changes the
data and no model, a hidden step computes nothing, and the preview is
sent before the contour's layers.  The page side is
``benchmarks/bench_app_latency.py``.
"""

from __future__ import annotations

import holoviews as hv
import numpy as np
import pytest
from bokeh.document import Document
from matplotlib.tri import Triangulation

from hipapp.state import AppState
from hipapp.views.contour import HEATMAP_PREVIEW, ContourView
from hipapp.views.stress import FRAME_ASPECT, element_von_mises_pa, field_grid
from hipapp.views.stress_preview import TURBO_PALETTE, StressPreview, preview_frame
from hipfrac_core.femur.heatmap import color_limits
from hipfrac_core.report.raster import colour_rule_rgb

hv.extension("bokeh", logo=False)


@pytest.fixture(scope="module")
def loaded(phantom):
    s = AppState(include_ensemble=False)
    s.param.update(hip_image=phantom.image)
    assert s.fe_result is not None, s.message("stress")
    return s


def test_the_image_is_the_element_field(loaded):
    """Each grid point inside the mesh shows the stress of the triangle holding it; outside, nothing."""
    fe = loaded.fe_result
    xs, ys, field = field_grid(fe)
    assert field.dtype == np.float32 and field.shape == (len(ys), len(xs))
    xy = np.asarray(fe.mesh.nodes_m, float) * 1e3
    finder = Triangulation(xy[:, 0], xy[:, 1], np.asarray(fe.mesh.triangles)[:, :3]).get_trifinder()
    gx, gy = np.meshgrid(xs, ys)
    idx = np.asarray(finder(gx, gy))
    vm = (element_von_mises_pa(fe) * 1e-6).astype(np.float32)
    inside = idx >= 0
    assert inside.sum() > 1000
    # a grid point on an edge shared by two triangles may take either: all but a few points agree exactly
    same = np.isfinite(field) & inside & (field == vm[np.clip(idx, 0, None)])
    assert same.sum() >= 0.995 * inside.sum()
    assert np.isnan(field[~inside]).mean() > 0.995


def test_the_colour_rule_is_the_stress_maps_one(loaded):
    """turbo in the report's 256 colours, from 0 to the 99th percentile of element stress (the PDF's rule)."""
    fe = loaded.fe_result
    frame = preview_frame(fe)
    _, p99, vmax = color_limits(element_von_mises_pa(fe) * 1e-6)
    assert frame["high"] == pytest.approx(p99) and p99 < vmax
    assert len(TURBO_PALETTE) == 256
    table = colour_rule_rgb(np.array([0.0, 0.5, 1.0, 2.0]), 1.0)
    hexes = ["#%02x%02x%02x" % tuple(int(c) for c in rgb) for rgb in table]
    assert TURBO_PALETTE[0] == hexes[0] and TURBO_PALETTE[128] == hexes[1] and TURBO_PALETTE[-1] == hexes[2] == hexes[3]
    preview = StressPreview()
    preview.show(fe)
    assert preview.mapper.low == 0.0 and preview.mapper.high == pytest.approx(p99)
    assert list(preview.mapper.palette) == list(TURBO_PALETTE)


def test_the_frame_holds_the_field_with_square_millimetres(loaded):
    fe = loaded.fe_result
    preview = StressPreview(frame_width=300)
    preview.show(fe)
    fig, img = preview.figure, preview.image.data
    assert fig.frame_height == round(300 * FRAME_ASPECT)
    x0, x1, top, bottom = preview.x_range.start, preview.x_range.end, preview.y_range.end, preview.y_range.start
    assert bottom > top  # y points down, as on the contour plot
    assert (bottom - top) / (x1 - x0) == pytest.approx(FRAME_ASPECT, rel=1e-9)
    assert x0 <= img["x"][0] and img["x"][0] + img["dw"][0] <= x1 + 1e-9
    assert top <= img["y"][0] and img["y"][0] + img["dh"][0] <= bottom + 1e-9
    assert "fall model loads" in fig.title.text and "3-node triangles" in fig.title.text


def _ids(model) -> set[str]:
    return {m.id for m in model.references()}


def test_a_drag_sends_new_data_to_the_same_figure(loaded, phantom):
    """The preview's models are built once: a drag replaces their data, before the contour's layers."""
    s = AppState(include_ensemble=False)
    view = ContourView(state=s)
    s.param.update(hip_image=phantom.image)
    doc = Document()
    root = view.heatmap.get_root(doc)  # the preview's pane as the page has it
    doc.add_root(root)
    fig = view.preview.figure
    assert fig.name == HEATMAP_PREVIEW and fig.document is doc
    models, before = _ids(fig), view.preview.image.data["image"][0]
    np.testing.assert_array_equal(before, preview_frame(s.fe_result)["image"]["image"][0])
    order = []
    for name in ("_update_preview", "_update_plots"):
        fn = getattr(view, name)
        setattr(view, name, lambda fn=fn, name=name: (order.append(name), fn()))
    hc = s.current_head_circle()
    fri = dict(s.fe_result.fri)
    s.set_head_circle(hc[0] + 3.0, hc[1] + 2.0, hc[2])
    assert dict(s.fe_result.fri) != fri  # the FE really re-ran
    after = view.preview.image.data["image"][0]
    assert not np.array_equal(np.nan_to_num(after), np.nan_to_num(before))
    np.testing.assert_array_equal(after, preview_frame(s.fe_result)["image"]["image"][0])
    assert view.preview.figure is fig and _ids(fig) == models  # no model rebuilt
    assert order[:2] == ["_update_preview", "_update_plots"]  # the preview first, right after the FRIs
    view.heatmap._cleanup(root)


def test_a_hidden_step_computes_no_preview(phantom):
    s = AppState(include_ensemble=False)
    view = ContourView(state=s, active=False)
    s.param.update(hip_image=phantom.image)
    assert s.fe_result is not None
    assert view.preview.shown["title"] == "von Mises stress"  # still the empty frame
    view.active = True  # shown: the current result, at once
    assert view.preview.shown["title"] != "von Mises stress"
    np.testing.assert_array_equal(view.preview.image.data["image"][0], preview_frame(s.fe_result)["image"]["image"][0])
