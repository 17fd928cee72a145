"""Step 3, Fall: initial conditions, fall height, torque recording and impact model;
forces and the force-time plot."""
from __future__ import annotations

import html

import holoviews as hv
import numpy as np
import panel as pn
import param

from hipfrac_core.units import format_size

from ..state import (
    MAX_RECORDING_BYTES,
    THESIS_FALL_DEFAULTS,
    AppState,
    HipfracError,
    internal_error,
    plain_words,
    refusal_text,
)
from ..words import oversize_text
from ._common import NumberField, fmt, message_pane, table_html
from .upload_guard import UploadGuard

__all__ = ["FallView"]


#: What the user sees for the core's option keys.
TORQUE_WORDS = {"Passive joints": "passive", "Joint stiffness": "stiffness", "From a recording": "recorded"}
KC_WORDS = {"Soft-tissue thickness": "stt", "Body weight": "bw", "Body height": "bh", "Body mass index": "bmi"}
EMPIRICAL_WORDS = {"kroonenberg": "van den Kroonenberg (Eq. 6.1)", "yoshikawa": "Yoshikawa (Eq. 6.2)",
                   "regression": "regression on height, weight and STT (Eq. 6.3/6.4)"}


def _kappa_default_words():
    """What an empty kappa means, in words: the core's FallOptions default."""
    from hipfrac_core.body.fall import FallOptions

    k = getattr(FallOptions, "kappa_deg", None)
    if isinstance(k, (int, float)):
        return f"{k:g} deg, the thesis's value"
    return "the thesis's constant trunk angle"


class FallView(pn.viewable.Viewer):
    """Controls with units and ranges; results update as they change."""

    state = param.ClassSelector(class_=AppState)

    def __init__(self, **params):
        super().__init__(**params)
        s = self.state
        w = pn.widgets

        def num(pname, label, unit, step, empty=None):
            return NumberField(s, pname, label, unit, step=step, width=200, empty=empty)

        d = THESIS_FALL_DEFAULTS
        self.angles = [
            num("alpha_deg", "α initial", "deg", 0.1), num("beta_deg", "β initial", "deg", 0.1),
            num("gamma_deg", "γ initial", "deg", 0.1),
        ]
        self.rates = [
            num("alpha_rate_deg_s", "dα/dt", "deg/s", 1), num("beta_rate_deg_s", "dβ/dt", "deg/s", 1),
            num("gamma_rate_deg_s", "dγ/dt", "deg/s", 1),
        ]
        self.kappa = num("kappa_deg", "κ trunk angle", "deg", 0.5, empty=_kappa_default_words())
        del d
        self.torques = w.Select.from_param(s.param.torques, name="Joint torques (default: passive joints)", width=200,
                                          options=TORQUE_WORDS, css_classes=["hipapp-torques"])
        self.kc = w.Select.from_param(s.param.kc_source, name="K, C from (Tables 4.1/4.2)", width=200,
                                      options=KC_WORDS, css_classes=["hipapp-kc"])
        self.stiffness = num("stiffness_kn_per_m", "Given hip stiffness K", "kN/m", 1, empty="from the correlation")
        self.damping = num("damping_kn_s_per_m", "Given hip damping C", "kN·s/m", 0.1, empty="from the correlation")
        self.fall_from = w.RadioButtonGroup.from_param(
            s.param.fall_from, name="Fall from",
            options={"Standing (Section 4.2)": "standing", "Drop from a hip height (Section 4.4)": "drop"},
            orientation="vertical", width=220, css_classes=["hipapp-fall_from"])
        self.drop_height = num("drop_height_m", "Hip drop height", "m", 0.01)
        self.numbers = [*self.angles, *self.rates, self.kappa, self.drop_height]
        self.recording_file = w.FileInput(accept=".csv", name="Torque recording (CSV)", width=220,
                                          css_classes=["hipapp-recording-file"])
        self.recording_file.param.watch(lambda e: self._upload_recording(), "value")
        # a file over the limit is refused in the browser, never sent
        self.recording_guard = UploadGuard(target_class="hipapp-recording-file", limit=MAX_RECORDING_BYTES)
        self.recording_guard.param.watch(self._recording_refused_in_browser, "refused")
        self.recording_clear = w.Button(name="Remove recording", width=200)
        self.recording_clear.on_click(lambda e: self.state.clear_fall_recording())
        self.recording_error = pn.pane.Alert("", alert_type="danger", visible=False, width=220,
                                             css_classes=["hipapp-recording-error"])
        self.recording_info = pn.pane.HTML(width=220, css_classes=["hipapp-recording-info"])
        s.param.watch(lambda *e: self._refresh_inputs(), ["fall_from", "torques", "fall_recording"])
        self._refresh_inputs()
        self.defaults = w.Button(name="Thesis defaults (Section 4.2)", css_classes=["hipapp-fall-defaults"])
        self.defaults.on_click(lambda e: self.state.reset_fall_defaults())
        self.status = message_pane(None)
        self.results = pn.pane.HTML(css_classes=["hipapp-fall-results"], sizing_mode="stretch_width")
        # Pipe + DynamicMap: the plot updates in place, and only when the fall changed.
        self._pipe = hv.streams.Pipe(data=None)
        self._shown = None
        self.plot = pn.pane.HoloViews(hv.DynamicMap(self._force_plot, streams=[self._pipe]),
                                      sizing_mode="stretch_width", min_height=320, linked_axes=False)
        s.param.watch(lambda *e: self._refresh(), ["revision"])
        self._refresh()

    def _upload_recording(self):
        f = self.recording_file
        if f.value is None:
            return
        self.recording_error.visible = False
        try:
            self.state.load_fall_recording(f.value, f.filename or "recording.csv")
        except (HipfracError, OSError) as exc:
            self._recording_failed(refusal_text(exc))
        except Exception as exc:  # a bug in hipfrac: logged, and said to be one
            self._recording_failed(internal_error(exc, during="reading a fall recording"))

    def _recording_refused_in_browser(self, event):
        if event.new:
            info = event.new
            self._recording_failed(oversize_text(int(info.get("size", 0)), str(info.get("name") or "recording.csv"),
                                                 "recording", MAX_RECORDING_BYTES))

    def _recording_failed(self, text):
        self.recording_error.object = html.escape(text)
        self.recording_error.visible = True

    def _refresh_inputs(self):
        s = self.state
        self.drop_height.disabled = s.fall_from != "drop"
        rec = s.fall_recording
        used = s.torques == "recorded"
        self.recording_clear.visible = rec is not None
        if rec is None:
            txt = ("<small>For joint torques from a recording: a CSV file with the time in seconds and either the "
                   "three joint angles (in radians or degrees) or the ankle, knee, hip and head marker positions "
                   f"(in metres), one row per frame, its first row naming the columns as the user guide shows; "
                   f"up to {format_size(MAX_RECORDING_BYTES)}.</small>")
        else:
            txt = (f"<small><b>{html.escape(rec.filename)}</b>: {rec.kind}, {rec.n_samples} samples, "
                   f"{rec.duration_s:.3f} s; {'in use' if used else 'not used (joint torques are not from a recording)'}.")
            if used and s.fall_from == "drop":
                txt += " The fall starts from the recording's first posture and velocities, not the drop height."
            txt += "</small>"
        self.recording_info.object = txt

    def _refresh(self):
        s = self.state
        new = message_pane(s.message("fall"))
        self.status.object, self.status.alert_type, self.status.visible = new.object, new.alert_type, new.visible
        stage = s.body_stage
        bl = s.body_level
        if bl is None:
            self.results.object = ""
            if self._shown is not None:
                self._shown = None
                self._pipe.send(None)
            return
        em = bl.effective_mass
        fall = bl.fall
        rows = [
            ["Impact velocity", fmt(bl.impact_velocity_m_s, 4, "m/s")],
            ["Effective mass (upper / lower / total)",
             f"{fmt(em.upper_kg, 3)} / {fmt(em.lower_kg, 3)} / {fmt(em.total_kg, 3)} kg"],
            ["Stiffness K", fmt(bl.stiffness_n_per_m / 1e3, 4, "kN/m")],
            ["Damping C", fmt(bl.damping_n_s_per_m / 1e3, 4, "kN·s/m")],
            ["Peak impact force", f'<span class="hipapp-peak-force">{bl.peak_impact_force_n:.1f}</span> N'],
            ["Joint force at peak", f'<span class="hipapp-joint-force">{bl.joint_force_at_peak_n:.1f}</span> N'],
            ["Time to impact", fmt(fall.impact_time_s, 4, "s")],
            ["Time to peak", fmt(bl.impact.time_to_peak_s, 3, "s")],
            ["Body model", html.escape(stage.setup.route.label)],
        ]
        for k, v in stage.empirical.items():
            rows.append([f"Empirical force: {html.escape(EMPIRICAL_WORDS.get(k, k))}", fmt(v, 4, "N")])
        warns = list(stage.warnings)
        txt = table_html(rows)
        if warns:
            txt += ("<p><b>Check</b></p><ul>"
                    + "".join(f"<li>{html.escape(plain_words(str(x)))}</li>" for x in warns) + "</ul>")
        self.results.object = txt
        if bl is not self._shown:
            self._shown = bl
            self._pipe.send(bl)

    def _force_plot(self, data=None):
        if data is None:
            t_ms, f_n, j_n, t_peak = np.zeros(0), np.zeros(0), np.zeros(0), 0.0
        else:
            imp = data.impact
            t_ms = np.asarray(imp.t_s) * 1e3
            f_n, j_n = np.asarray(imp.force_n), np.asarray(imp.joint_force_n)
            t_peak = float(imp.time_to_peak_s) * 1e3
        f = hv.Curve((t_ms, f_n), "t (ms)", "force (N)", label="impact force (trochanter)")
        j = hv.Curve((t_ms, j_n), "t (ms)", "force (N)", label="joint force (femoral head)")
        peak = hv.VLine(t_peak).opts(color="grey", line_dash="dotted")
        return (f * j * peak).opts(
            hv.opts.Curve(line_width=2, tools=["hover"], framewise=True),
            hv.opts.Overlay(title="Force history after impact (Eqs. 4.13, 4.15)", legend_position="top_right",
                            responsive=True, min_height=320, framewise=True),
        )

    def __panel__(self):
        controls = pn.Column(
            pn.pane.Markdown("### Fall from"), self.fall_from, self.drop_height,
            pn.pane.Markdown("### Initial posture (thesis Section 4.2)"), *self.angles,
            pn.pane.Markdown("### Initial angular velocities"), *self.rates,
            pn.pane.Markdown("### Model"), self.kappa, self.torques,
            self.recording_file, self.recording_guard, self.recording_error, self.recording_info, self.recording_clear,
            self.kc, self.stiffness, self.damping, self.defaults,
            width=240,
        )
        return pn.Row(controls, pn.Column(self.status, self.results, self.plot, sizing_mode="stretch_width"),
                      sizing_mode="stretch_width")
