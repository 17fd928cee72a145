"""Small pieces the step views share (messages, number formatting)."""
from __future__ import annotations

import html

import panel as pn

from ..state import COMPUTING, INTERNAL_ERROR
from .number_box import FloatBox

__all__ = ["message_pane", "fmt", "table_html", "NumberField", "later", "session_doc", "from_thread", "drawn_lines"]


def message_pane(text: str | None, *, kind: str | None = None) -> pn.pane.Alert:
    """An alert saying why a step has nothing to show: a missing earlier step (info) or a refusal or bug (danger)."""
    if kind is None:
        waiting = text and text.startswith(("load a patient", "load a hip image", "needs", COMPUTING))
        kind = "info" if waiting and INTERNAL_ERROR not in text else "danger"
    return pn.pane.Alert(html.escape(text or ""), alert_type=kind, visible=bool(text), sizing_mode="stretch_width")


def fmt(value, digits=3, unit=""):
    """Format a number for a table ('-' for missing)."""
    if value is None:
        return "-"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return html.escape(str(value))
    s = f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return f"{s} {unit}".strip()


def table_html(rows, *, header=None, css_class="hipapp-table") -> str:
    """A small HTML table from rows of already formatted cells."""
    out = [f'<table class="{css_class}" style="border-collapse: collapse">']
    if header:
        out.append("<tr>" + "".join(f'<th style="text-align:left;padding:2px 10px">{html.escape(str(h))}</th>' for h in header) + "</tr>")
    for row in rows:
        cells = "".join(f'<td style="padding:2px 10px">{c}</td>' for c in row)
        out.append(f"<tr>{cells}</tr>")
    out.append("</table>")
    return "".join(out)


def drawn_lines(paths) -> list:
    """The lines of an ``hv.Path`` that have points: ``[]`` (no line at all) rather than an empty line.

    BokehJS's WebGL renderer (HoloViews' default) sizes a dashed or dotted
    MultiLine's buffer as points minus lines: one empty line makes that -1,
    and the page throws "Invalid typed array length: -1" on every redraw.

    >>> import numpy as np
    >>> [len(p) for p in drawn_lines([np.zeros((0, 2)), np.ones((3, 2)), []])]
    [3]
    """
    return [p for p in paths if len(p)]


def later(owner, flag: str, fn) -> None:
    """Run ``fn`` in the next tick of a served session (once, however often asked), else now.

    A Bokeh session writes the changes of one callback when it ends; work
    put off to the next tick lets the cheap changes made so far (numbers,
    text) reach the page before the slow ones (plots).
    """
    doc = pn.state.curdoc
    if doc is None or doc.session_context is None:
        fn()
        return
    if getattr(owner, flag, False):
        return
    setattr(owner, flag, True)

    def run():
        setattr(owner, flag, False)
        fn()

    doc.add_next_tick_callback(run)


def session_doc():
    """The served Bokeh document of the session being built (None in a notebook, a test or the warm-up)."""
    doc = pn.state.curdoc
    return doc if doc is not None and doc.session_context is not None else None


def from_thread(doc, fn) -> None:
    """Run ``fn`` for a call that arrives from another thread (the fall ensemble's): in ``doc``'s next
    tick when served (the one thread-safe way into a Bokeh document), else now."""
    if doc is None:
        fn()
        return

    def run():
        from panel.io.state import set_curdoc

        with set_curdoc(doc):
            fn()

    doc.add_next_tick_callback(run)


def _num(v):
    return f"{v:g}"


class NumberField(pn.viewable.Viewer):
    """A number input bound to one bounded parameter of the model, never silently clamped.

    The widget has no browser-side limits (Bokeh would clamp a typed value
    without a word).  A typed value outside the parameter's bounds is not
    used: a message beside the widget names the valid range and unit and
    says which value the results still use.  An empty box means "not given"
    for an optional input (``allow_None``) and is refused otherwise.
    """

    def __init__(self, owner, pname, label, unit, *, step=0.1, width=200, empty=None, css_class=None):
        super().__init__()
        self.owner, self.pname, self.unit = owner, pname, unit
        p = owner.param[pname]
        self.bounds = p.bounds
        self.optional = bool(p.allow_None)
        lo, hi = self.bounds
        rng = f"{_num(lo)} to {_num(hi)}"
        label = f"{label} ({unit}, {rng}" + (f"; empty: {empty})" if empty else ")")
        # FloatBox: "not given" is an empty box with its placeholder, never "NaN" (issue 20)
        self.widget = FloatBox(name=label, value=getattr(owner, pname), step=step, width=width,
                               placeholder=empty or "", css_classes=[css_class or f"hipapp-{pname}"],
                               stylesheets=["label { white-space: normal; }"])
        self.message = pn.pane.HTML("", visible=False, width=width, margin=(0, 10, 5, 10),
                                    css_classes=["hipapp-range-msg", f"hipapp-range-msg-{pname}"],
                                    styles={"color": "#b00020", "font-size": "0.85em"})
        self.empty = empty
        self._syncing = False
        self.widget.param.watch(self._typed, "value")
        owner.param.watch(self._changed, [pname])
        if "inputs_reset" in owner.param:  # a new patient or "Thesis defaults": the box shows the value in use
            owner.param.watch(self._resync, ["inputs_reset"])

    def _in_use(self):
        v = getattr(self.owner, self.pname)
        if v is None:
            return f"the results still use {self.empty or 'the default'}"
        return f"the results still use {_num(v)} {self.unit}"

    def _say(self, text):
        self.message.object = html.escape(text) if text else ""
        self.message.visible = bool(text)

    def _typed(self, event):
        if self._syncing:
            return
        v = event.new
        lo, hi = self.bounds
        if v is None:
            if self.optional:
                self._say("")
                self.owner.param.update(**{self.pname: None})
            else:
                self._say(f"type a number from {_num(lo)} to {_num(hi)} {self.unit}; {self._in_use()}")
            return
        if not (lo <= v <= hi):
            self._say(f"{_num(v)} {self.unit} is outside the valid range {_num(lo)} to {_num(hi)} {self.unit}: "
                      f"not used, {self._in_use()}")
            return
        self._say("")
        self.owner.param.update(**{self.pname: float(v)})

    def _resync(self, *events):
        self._syncing = True
        try:
            self.widget.value = getattr(self.owner, self.pname)
        finally:
            self._syncing = False
        self._say("")

    def _changed(self, event):
        self._syncing = True
        try:
            self.widget.value = event.new
        finally:
            self._syncing = False
        self._say("")

    @property
    def disabled(self):
        return self.widget.disabled

    @disabled.setter
    def disabled(self, value):
        self.widget.disabled = value

    def __panel__(self):
        return pn.Column(self.widget, self.message, margin=0, width=self.widget.width + 20)
