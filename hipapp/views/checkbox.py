"""A tick box whose words tick it: the GUI's one checkbox widget.

Bokeh 3.9's ``Checkbox`` (what ``pn.widgets.Checkbox`` renders) draws its
label as a ``<div>`` beside the ``<input>``, not as a ``<label>``: clicking
the words did nothing, and a user who clicked "Same patient ..." saw the box
stay empty (the next whole-body upload then started a new patient and
cleared the hip scan).  Bokeh's ``CheckboxGroup`` renders each option as
``<label><input type="checkbox"><span>words</span></label>``, so the words
are the box's own label (a click on them ticks it, and a screen reader names
the box by them).  :class:`LabelledCheckbox` is a one-option group bound to
one Boolean parameter of a model.
"""
from __future__ import annotations

import panel as pn
import param

__all__ = ["LabelledCheckbox"]


class LabelledCheckbox(pn.viewable.Viewer):
    """A checkbox bound both ways to ``owner.<pname>`` (a ``param.Boolean``), labelled by ``label``.

    >>> class Model(param.Parameterized):
    ...     same = param.Boolean(default=False)
    >>> m = Model()
    >>> box = LabelledCheckbox(m, "same", "Same patient")
    >>> box.widget.value = [True]  # the browser's tick
    >>> m.same, box.value
    (True, True)
    >>> m.same = False
    >>> box.widget.value
    []
    """

    value = param.Boolean(default=False, doc="Ticked.")

    def __init__(self, owner: param.Parameterized, pname: str, label: str, *, css_class: str | None = None,
                 **widget_params):
        super().__init__(value=bool(getattr(owner, pname)))
        self.owner, self.pname, self.label = owner, pname, label
        self.widget = pn.widgets.CheckBoxGroup(
            options={label: True}, label=label, value=[True] if self.value else [], inline=False,
            css_classes=[css_class] if css_class else [], margin=(5, 10),
            stylesheets=["label { cursor: pointer; }"], **widget_params)
        self.widget.param.watch(self._ticked, "value")
        owner.param.watch(self._changed, [pname])
        self.param.watch(self._set, "value")

    def _ticked(self, event):
        self.value = bool(event.new)

    def _set(self, event):
        if getattr(self.owner, self.pname) != event.new:
            self.owner.param.update(**{self.pname: event.new})
        if bool(self.widget.value) != event.new:
            self.widget.value = [True] if event.new else []

    def _changed(self, event):
        self.value = bool(event.new)

    @property
    def disabled(self):
        return self.widget.disabled

    @disabled.setter
    def disabled(self, value):
        self.widget.disabled = value

    def __panel__(self):
        return self.widget
