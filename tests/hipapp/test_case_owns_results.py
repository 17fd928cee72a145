"""The case owns its results (issue 19), in hipapp's model and views, without a browser.

Patient A (the demo: hip + whole body, the fall ensemble on) is assessed and
its report written; then patient B is loaded.  From the moment B's scan is
in, no view shows anything of A: not A's case hash, not A's ensemble, not
A's "Written" box; B's report is refused in A's folder until the user
chooses to replace it.  The GUI's case hash is the CLI's for the same
inputs, with the ensemble on as well.
"""
from __future__ import annotations

import json

import panel as pn
import pytest

from hipapp.app import App
from hipapp.state import AppState
from hipfrac_core.cli import main as hipfrac
from hipfrac_core.demo import demo_dir
from hipfrac_core.phantoms import io

N = 64  # the ensemble's size: its ownership, not its statistics, is under test


def _visible_texts(app: App) -> list[str]:
    """The text of every visible HTML, Markdown and Alert pane of every step."""
    out = []
    for view in app.views.values():
        for pane in view.__panel__().select(lambda o: isinstance(o, (pn.pane.HTML, pn.pane.Markdown))):
            if pane.visible and pane.object:
                out.append(str(pane.object))
    return out


def _assert_nothing_of(app: App, a_hash: str, a_panes: dict[str, str]) -> None:
    s = app.state
    texts = _visible_texts(app)
    assert not any(a_hash[:12] in t for t in texts), "A's case hash is still on screen"
    ens = app.views["stress"].ensemble  # the ensemble view of the Stress step
    for name, text in a_panes.items():
        assert getattr(ens, name).object != text, f"A's ensemble {name} is still shown"
    assert s.ensemble_status.case_hash != a_hash
    assert s.written is None and not app.views["report"].result.visible
    # the model itself holds nothing of A: every step's outcome was computed for B (or refused B's inputs)
    assert all(o.case_hash != a_hash for o in s.outcomes.values()), {k: o.case_hash for k, o in s.outcomes.items()}


def test_patient_b_never_shows_patient_a(phantom, tmp_path):
    s = AppState(ensemble_n=N, ensemble_auto=True)
    app = App(state=s, demo=False)
    s.load_demo()
    done = s.wait_ensemble(180)
    a_hash = s.case_hash()
    assert done.phase == "done" and done.case_hash == a_hash  # include_ensemble: the ensemble is the case's
    ens = app.views["stress"].ensemble
    ens._refresh()
    a_panes = {"intro": ens.intro.object, "share": ens.share.object}
    assert "Femoral neck" in a_panes["intro"] and a_panes["share"]
    shared = tmp_path / "shared"
    report = app.views["report"]
    report.folder.value = str(shared)
    report._write()
    assert report.result.visible and report.result.alert_type == "success" and a_hash[:12] in report.result.object
    assert json.loads((shared / "report.json").read_text())["case_hash"] == a_hash

    # patient B: a hip scan of someone else (no whole body), then their data
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_id="B-2"), "b.dcm")
    _assert_nothing_of(app, a_hash, a_panes)
    s.param.update(sex="male", height_m=1.75, mass_kg=80.0)
    _assert_nothing_of(app, a_hash, a_panes)
    b_hash = s.case_hash()
    done_b = s.wait_ensemble(180)
    assert done_b.phase == "done" and done_b.case_hash == b_hash != a_hash
    ens._refresh()
    _assert_nothing_of(app, a_hash, a_panes)
    assert "Femoral neck" in ens.intro.object  # B's own ensemble is shown

    # B's report into A's folder: refused, A's report untouched; then replaced when chosen
    report.folder.value = str(shared)
    report._write()
    assert report.result.visible and report.result.alert_type == "danger"
    assert "holds the report of another case" in report.result.object and a_hash[:12] in report.result.object
    assert json.loads((shared / "report.json").read_text())["case_hash"] == a_hash
    s.replace_report = True
    report._write()
    assert report.result.alert_type == "success" and b_hash[:12] in report.result.object
    assert json.loads((shared / "report.json").read_text())["case_hash"] == b_hash
    assert s.replace_report is False  # chosen for that one write only


def test_a_written_box_belongs_to_its_case(phantom, tmp_path):
    s = AppState(include_ensemble=False)
    app = App(state=s, demo=False)
    report = app.views["report"]
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_id="A-1"), "a.dcm")
    s.param.update(sex="female", height_m=1.6, mass_kg=62.0)
    report.folder.value = str(tmp_path / "a")
    report._write()
    assert report.result.visible and report.result.alert_type == "success"
    h = s.case_hash()
    s.mass_kg = 63.0  # another case of the same scan
    assert s.case_hash() != h and s.written is None and not report.result.visible
    s.mass_kg = 62.0  # back to the inputs of the written case: its folder, not a stale box
    assert s.case_hash() == h and not report.result.visible


def _demo_cli_args(out) -> list[str]:
    d = demo_dir()
    p = json.loads((d / "patient.json").read_text())
    return ["assess", "--hip", str(d / p["hip"]), "--whole-body", str(d / p["whole_body"]), "--sex", p["sex"],
            "--height", str(p["height_m"]), "--weight", str(p["mass_kg"]), "--age", str(p["age_years"]),
            "--neck-abmd", str(p["neck_abmd_g_cm2"]), "--out", str(out), "--json"]


@pytest.mark.parametrize("ensemble", [False, True], ids=["single fall", "ensemble"])
def test_the_gui_and_the_cli_name_the_same_inputs_alike(ensemble, tmp_path, capsys):
    s = AppState(include_ensemble=ensemble, ensemble_n=N, auto_compute=False)
    s.load_demo()
    args = _demo_cli_args(tmp_path / "cli") + (["--ensemble", str(N)] if ensemble else [])
    assert hipfrac(args) == 0
    cli = json.loads(capsys.readouterr().out)
    assert s.case_hash() == cli["case_hash"]
    rep = json.loads(s.report_bytes()["json"])
    assert rep["case_hash"] == cli["case_hash"]
    if ensemble:
        cli_rep = json.loads((tmp_path / "cli" / "report.json").read_text())
        assert rep["ensemble"]["case_hash"] == cli_rep["ensemble"]["case_hash"] == cli["case_hash"]
        assert rep["ensemble"]["prior"] == cli_rep["ensemble"]["prior"]  # the same resolved prior, not null


def test_the_stress_step_says_standard_fall_only_for_the_thesis_defaults():
    """The Stress step (its conditions box and the ensemble's words) lists the fall used; "standard" only
    for Section 4.2's defaults (issue 19)."""
    s = AppState(ensemble_n=16)
    app = App(state=s, demo=False)
    s.load_demo()
    s.compute_ensemble()
    stress = app.views["stress"]
    stress.active = True
    stress._refresh()
    stress.ensemble._refresh()
    assert "standard" in stress.conditions.object.lower()
    s.alpha_deg = 15.0
    s.compute_ensemble()
    stress._refresh()
    stress.ensemble._refresh()
    words = " ".join(str(p.object) for p in (stress.conditions, stress.ensemble.intro, stress.ensemble.caption,
                                               stress.ensemble.share, stress.ensemble.prior))
    assert "15, " in stress.conditions.object  # the angles as used
    assert "standard fall" not in words.lower() and "standard sideways fall" not in words.lower()
    s.alpha_deg = float(AppState.param.alpha_deg.default)  # back to the thesis defaults
    stress._refresh()
    assert "standard" in stress.conditions.object.lower()


def test_identifiers_are_chosen_per_patient(phantom):
    """'Include patient identifiers' ticked for A does not carry over to B (issue 20): B's report is
    de-identified until B's operator asks; with "Same patient" the choice stays."""
    s = AppState(include_ensemble=False)
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_name="FIRST^ANNA", patient_id="A-1"), "a.dcm")
    s.param.update(sex="female", height_m=1.6, mass_kg=62.0)
    s.include_identifiers = True
    assert "FIRST^ANNA" in s.report_bytes()["json"].decode()
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_name="SECOND^BEA", patient_id="B-2"), "b.dcm")
    s.param.update(sex="female", height_m=1.6, mass_kg=62.0)
    assert s.include_identifiers is False
    text = s.report_bytes()["json"].decode()
    assert "SECOND^BEA" not in text and "B-2" not in text and "FIRST^ANNA" not in text
    s.include_identifiers = True
    s.same_patient = True
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_name="SECOND^BEA", patient_id="B-2"), "b2.dcm")
    assert s.include_identifiers is True and "SECOND^BEA" in s.report_bytes()["json"].decode()
    s.same_patient = False
    s.load_demo()
    assert s.include_identifiers is False


def test_landmark_stream_events_for_a_hip_only_patient_are_no_error(phantom):
    """The whole-body landmark layer's stream fires for a hip-only patient too, with lists or numpy
    arrays: no false "load a whole-body image" error and no ValueError (issue 20)."""
    import numpy as np

    from hipapp.views.contour import ContourView

    s = AppState(include_ensemble=False)
    view = ContourView(state=s)
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_id="A-1"), "a.dcm")
    for data in ({"x": [], "y": [], "name": []}, {"x": np.array([]), "y": np.array([]), "name": np.array([])},
                 {"x": np.array([10.0]), "y": np.array([20.0]), "name": np.array(["knee"])}):
        view._on_landmark_drag(data)
        assert not view.error.visible, view.error.object
    s.same_patient = True
    from hipfrac_core.phantoms.whole_body import make_whole_body_phantom

    wb = io.dicom_bytes(make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62.0).image, patient_id="A-1")
    s.load_upload("whole_body", wb, "wb.dcm")
    name = s.landmark_names()[0]
    x, y = view._current_landmarks()[name]
    view._on_landmark_drag({"x": np.array([x + 5.0]), "y": np.array([y]), "name": np.array([name])})
    assert not view.error.visible, view.error.object
    assert s.landmarks.get(name) == pytest.approx((x + 5.0, y), abs=0.01)  # numpy columns move it like lists


def test_a_refused_typed_value_does_not_outlive_a_new_patient_or_the_defaults(phantom):
    """A refused value (red "not used" note) stays only until the inputs are set anew: a new patient's
    form and "Thesis defaults" show the values in use (issue 20)."""
    from hipapp.views.fall import FallView
    from hipapp.views.patient import PatientView

    s = AppState(include_ensemble=False)
    patient, fall = PatientView(state=s), FallView(state=s)
    s.load_demo()
    height = patient.numbers["height_m"]
    height.widget.value = 3.0  # outside 0.5-2.5 m: refused, not used
    assert height.message.visible and s.height_m != 3.0
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_id="B-2"), "b.dcm")
    assert not height.message.visible and height.widget.value == s.height_m
    alpha = fall.angles[0]
    alpha.widget.value = 89.0  # out of range for alpha
    assert alpha.message.visible
    s.reset_fall_defaults()
    assert not alpha.message.visible and alpha.widget.value == s.alpha_deg


def test_the_contour_summary_shows_the_neck_abmd_the_report_uses(phantom):
    """A typed neck aBMD is the one the report uses; the Contour step shows it, with its source (issue 20)."""
    from hipapp.views.contour import ContourView

    s = AppState(include_ensemble=False)
    view = ContourView(state=s)
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_id="A-1"), "a.dcm")
    s.param.update(sex="female", height_m=1.6, mass_kg=62.0, neck_abmd_g_cm2=0.907)
    view.active = True
    view._refresh()
    assert "0.907 g/cm²" in view.summary.object and "reported" in view.summary.object
    rep = json.loads(s.report_bytes()["json"])
    assert rep["bmd"]["neck_abmd_g_cm2"] == pytest.approx(0.907)  # the same value in the report
