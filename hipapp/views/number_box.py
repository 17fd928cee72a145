"""The number box of the GUI's forms: an empty box, never "NaN", for a value that is not given.

Panel's :class:`~panel.widgets.FloatInput` sends a ``None`` value to the
browser as ``NaN`` (panel 1.9, ``FloatInput._process_param_change``), and
Bokeh's spinner prints a NaN as the text "NaN".  A box that had a number and
goes back to "not given" (a new patient, "Thesis defaults") then showed
"NaN".  :class:`FloatBox` sends ``None`` as ``null``, which the spinner
shows as an empty box with its placeholder (what an empty box means, e.g.
"not given"); what the browser sends back is unchanged (an emptied box is
``None``).
"""
from __future__ import annotations

import math
from typing import Any

import panel as pn

__all__ = ["FloatBox"]


class FloatBox(pn.widgets.FloatInput):
    """A :class:`~panel.widgets.FloatInput` whose missing value (``None``, or a NaN) shows as an empty box.

    >>> box = FloatBox(value=None, placeholder="not given")
    >>> box._process_param_change({"value": None})["value"] is None
    True
    >>> box._process_param_change({"value": float("nan")})["value"] is None
    True
    >>> box._process_param_change({"value": 0.76})["value"]
    0.76
    """

    def _process_param_change(self, params: dict[str, Any]) -> dict[str, Any]:
        missing = [k for k in ("value", "value_throttled") if k in params and _missing(params[k])]
        out = super()._process_param_change(params)
        for k in missing:
            if k in out:
                out[k] = None
        return out


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))
