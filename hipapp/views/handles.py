"""Draggable handles: one ``hv.Points`` layer with a ``PointDraw`` stream, and the one way to send it new positions.

The Contour step's head-centre and neck-region handles, its whole-body
landmarks, and so the review page's editor, all go through
:class:`DragHandles` (issue 20).

Why it keeps the handles' value columns itself
----------------------------------------------
The handles carry a value column that says which handle is which (``role``,
``name``).  Bokeh's data for the glyph holds only what it draws (x, y and
the mapped colour); HoloViews' ``PointDrawCallback.initialize`` adds the
value columns to the ColumnDataSource once, when the plot is built.  When
new handles with a different number of points are sent, HoloViews replaces
the source's data wholesale (``cds_column_replace`` in
``holoviews.plotting.bokeh.plot.ElementPlot._update_datasource``) and the
value column is gone.  The next drag then reaches
``PointDrawCallback._process_msg``, whose ``_update_cds_vdims`` writes the
missing column straight into the live ``source.data`` -- inside
``Callback.process_on_change``, a coroutine Panel runs outside the Bokeh
document lock -- and Bokeh's ``ServerSession._document_patched``
(bokeh/server/session.py) raises ``RuntimeError: _pending_writes should be
non-None ...``: the stream is never updated and the drag is lost, as is
every later one (the column stays missing).

It happened on the first scan of the review page: the page is built with a
placeholder (one handle), and the scan's three handles are sent before the
browser has connected, when HoloViews puts the plot's refresh off to a later
tick (``Plot.refresh`` while ``panel.state`` says the document is blocked).

So the layer's elements carry a plot hook that, after every build or update
of the plot -- whenever HoloViews runs it, always with the document lock
held -- puts the value columns into the source if they are missing or
stale.  Before the first plot exists, :meth:`DragHandles.send` only stores
the new positions (the plot, when built, reads them); after it, it sends
them as a stream event.

Why a pause before moving must still be a drag
----------------------------------------------
BokehJS 3 sorts a pointer gesture by its first 300 ms
(``UIGestures.press_threshold`` in ``core/ui_gestures``): a pointer held
down that has not yet moved 5 px by then becomes a *press*, and every later
move of that gesture is ignored (the ``"pressing"`` phase of
``UIGestures._pointer_move``).  So a clinician who presses on the cyan dot,
pauses to aim, then drags, moved nothing, and nothing said so; the same
happened to the browser tests whenever a loaded machine made the first
5 px of a drag slower than 300 ms.  No tool of hipapp's plots uses press
gestures, so the figure that carries the handles sets the page's press
threshold out of reach, before any press on it can start: when its canvas is
first laid out (``inner_width`` set by the browser) and whenever the pointer
enters it (which precedes every press, touch included).
"""
from __future__ import annotations

from typing import Any, Callable

import holoviews as hv
from bokeh.models import CustomJS
from holoviews.core.util import dimension_sanitizer

__all__ = ["DragHandles", "HOLD_THEN_DRAG_JS"]

#: Browser code: a pointer held still before it moves is still a drag (see the module doc).  The
#: threshold is a static of BokehJS's gesture recogniser, read when each press starts.
HOLD_THEN_DRAG_JS = """
const gestures = Bokeh.require("core/ui_gestures").UIGestures;
gestures.press_threshold = 2147483647;  // ms: longer than any hand holds still (the largest setTimeout delay)
"""


class DragHandles:
    """A ``PointDraw`` layer fed by :meth:`send`.

    Parameters
    ----------
    element : callable
        ``element(data) -> hv.Points`` (``data`` None for the placeholder
        before the first send); its value dimensions are kept in the plot's
        data (see the module doc).  It must not set ``hooks`` itself.
    on_drag : callable
        Subscriber of the PointDraw stream: called with ``data`` (columns
        ``x``, ``y`` and the value dimensions) on each drag.
    num_objects : int
        Passed to ``PointDraw`` (0: no limit).

    >>> h = DragHandles(lambda d: hv.Points({"x": [1.0], "y": [2.0], "role": ["a"]}, vdims=["role"]),
    ...                 on_drag=lambda **kw: None)
    >>> h.rendered, h.send((3, 4)), h.pipe.data
    (False, None, (3, 4))
    """

    def __init__(self, element: Callable[[Any], hv.Points], *, on_drag: Callable[..., Any], num_objects: int = 0):
        self._element = element
        self.pipe = hv.streams.Pipe(data=None)
        self.dmap = hv.DynamicMap(self._make, streams=[self.pipe])
        self.draw = hv.streams.PointDraw(source=self.dmap, num_objects=num_objects, add=False, drag=True)
        self.draw.add_subscriber(on_drag)
        #: True once a plot of the handles has been built (its hook ran).
        self.rendered = False

    def _make(self, data=None):
        return self._element(data).opts(hooks=[self._keep_value_columns])

    def _keep_value_columns(self, plot, element) -> None:
        """Plot hook (after each build or update, the document locked): the source holds the value columns."""
        self.rendered = True
        _hold_then_drag(plot.state)
        source = plot.handles.get("source")
        if source is None:
            return
        for d in element.vdims:
            name = dimension_sanitizer(d.name)
            values = element.dimension_values(d).tolist()  # a list, as the browser sends it back
            if name not in source.data or list(source.data[name]) != values:
                source.data[name] = values

    def send(self, data) -> None:
        """New handle positions: a stream event once a plot shows them; before that, stored for the first plot."""
        if self.rendered:
            self.pipe.send(data)
        else:
            self.pipe.update(data=data)


def _hold_then_drag(figure) -> None:
    """Make a pause before moving a drag on ``figure``'s page (see the module doc); once per figure."""
    if any(getattr(cb, "tags", None) == ["hipapp-hold-then-drag"]
           for cb in figure.js_event_callbacks.get("mouseenter", [])):
        return
    # one CustomJS per figure and trigger: a Bokeh model belongs to one document only
    figure.js_on_event("mouseenter", CustomJS(code=HOLD_THEN_DRAG_JS, tags=["hipapp-hold-then-drag"]))
    figure.js_on_change("inner_width", CustomJS(code=HOLD_THEN_DRAG_JS))
