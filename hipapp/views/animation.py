"""Step 4, Fall animation: the meshcat scene of the fall, embedded offline."""
from __future__ import annotations

import html

import panel as pn
import param

from .. import viewer3d
from ..state import AppState, HipfracError, internal_error, refusal_text
from ._common import fmt, message_pane

__all__ = ["AnimationView"]


class AnimationView(pn.viewable.Viewer):
    """Meshcat 3-D view of the three links falling to impact, with hipapp's play/pause/replay and time slider.

    The scene is rebuilt only when the fall trajectory changed and the tab
    is visible (``active``), since the page is about 1 MB (it carries the
    viewer JavaScript so it works without internet).
    """

    state = param.ClassSelector(class_=AppState)
    active = param.Boolean(default=False, doc="True while the tab is shown.")
    height_px = param.Integer(default=540)

    def __init__(self, **params):
        super().__init__(**params)
        self.status = message_pane(None)
        self.info = pn.pane.HTML(css_classes=["hipapp-animation-info"])
        self.frame = pn.pane.HTML(sizing_mode="stretch_width", min_height=self.height_px, css_classes=["hipapp-meshcat"])
        self._shown_fall = None
        self.state.param.watch(lambda *e: self._refresh(), ["revision"])
        self.param.watch(lambda *e: self._refresh(), ["active"])
        self._refresh()

    def _refresh(self):
        s = self.state
        new = message_pane(s.message("animation"))
        self.status.object, self.status.alert_type, self.status.visible = new.object, new.alert_type, new.visible
        bl = s.body_level
        if bl is None:
            self.frame.object, self._shown_fall, self.info.object = "", None, ""
            return
        if not self.active or bl.fall is self._shown_fall:
            return
        try:
            scene = viewer3d.FallScene.from_fall(bl.fall)
            page = scene.static_html()
        except HipfracError as exc:  # a fall the scene refuses (the core's line)
            new = message_pane(f"3-D view: {refusal_text(exc)}")
            self.status.object, self.status.alert_type, self.status.visible = new.object, new.alert_type, True
            return
        except Exception as exc:  # a bug: logged and said to be one, and the other steps keep working
            new = message_pane(internal_error(exc, during="building the 3-D fall scene"))
            self.status.object, self.status.alert_type, self.status.visible = new.object, new.alert_type, True
            return
        self.frame.object = viewer3d.srcdoc_iframe(page, height_px=self.height_px)
        self._shown_fall = bl.fall
        impact = "no impact within the simulated time" if scene.impact_index is None else (
            f"the hip lands {fmt(scene.impact_time_s, 4, 's')} after the fall starts, where the red disc is")
        self.info.object = (
            f"<p>Shank (blue), thigh (green), head-arms-trunk (red), hip contact point (orange) on a "
            f"{viewer3d.GRID_STEP_M:g} m ground grid; {html.escape(impact)}. The fall plays once when this step "
            f"opens, {scene.slow_motion:g}× slower than real time; use Play, Pause, Replay and the time slider "
            "below the view. Drag to turn the view, scroll to zoom.</p>"
        )

    def __panel__(self):
        return pn.Column(self.status, self.info, self.frame, sizing_mode="stretch_width")
