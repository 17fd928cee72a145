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
"""
from __future__ import annotations

from typing import Any, Callable

import holoviews as hv
from holoviews.core.util import dimension_sanitizer

__all__ = ["DragHandles"]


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
