"""The App object and the `hipapp` command's options, without a browser."""
from __future__ import annotations

import panel as pn
import pytest

from hipapp.app import App, _parser, address_warning, is_loopback
from hipapp.state import AppState


def test_command_defaults_bind_localhost_with_demo():
    args = _parser().parse_args([])
    assert args.address == "127.0.0.1" and args.port == 5006 and args.demo and not args.no_browser
    args = _parser().parse_args(["--port", "0", "--no-browser", "--no-demo", "--address", "0.0.0.0"])
    assert args.port == 0 and args.no_browser and not args.demo


@pytest.mark.parametrize("addr, loop", [("127.0.0.1", True), ("127.1.2.3", True), ("::1", True),
                                        ("localhost", True), ("0.0.0.0", False), ("192.168.1.20", False)])
def test_non_loopback_address_warns(addr, loop):
    assert is_loopback(addr) is loop
    w = address_warning(addr)
    assert (w is None) is loop
    if w:
        assert addr in w and "127.0.0.1" in w


def test_app_has_six_steps_and_starts_empty_without_demo():
    app = App(demo=False)
    layout = app.__panel__()
    assert [t for t in app.tabs._names] == ["1 Patient", "2 Contour", "3 Fall", "4 Animation", "5 Stress", "6 Report"]
    assert layout is not None and app.state.hip_image is None
    assert "load a patient first" in app.state.message("stress")


def test_app_in_a_notebook_loads_the_demo_on_display():
    app = App()  # Jupyter: the demo loads when the cell displays the app
    app.__panel__()
    assert app.state.patient_source == "demo" and app.state.hip_image is not None
    assert app.state.geometry is not None


def test_report_written_into_the_chosen_folder_only(tmp_path):
    s = AppState()
    s.load_demo()
    x, y, r = s.current_head_circle()
    s.set_head_circle(x + 1.0, y, r)
    out = tmp_path / "reports"
    paths = s.export_report(str(out))
    assert {p.suffix for p in paths.values()} == {".pdf", ".json", ".html"}
    for p in paths.values():
        assert p.parent.resolve() == out.resolve() and p.stat().st_size > 0
    data = s.report_bytes()
    assert set(data) == {"pdf", "json", "html"}
    assert b"head_circle" in data["json"]  # the manual correction is recorded in the report
    import json

    rep = json.loads(data["json"])
    assert rep["case_hash"] == s.case_hash()  # the GUI names the case as the report does


def _texts(layout):
    """Every text a user can read in a Panel layout: pane contents and widget labels."""
    out = []
    for obj in layout.select(lambda o: True):
        if isinstance(obj, pn.pane.base.PaneBase) and isinstance(getattr(obj, "object", None), str):
            out.append(obj.object)
        elif isinstance(obj, pn.widgets.Widget):
            out.append(obj.name)
    return out


def test_patient_step_lists_the_case(phantom):
    from hipapp.views.patient import SAME_PATIENT_LABEL, PatientView
    from hipfrac_core.phantoms import io

    s = AppState()
    view = PatientView(state=s)
    s.load_demo()
    layout = view.__panel__()
    text = " ".join(_texts(layout))
    assert text.count("Hip DXA") == 1 and text.count("Whole-body DXA") == 1
    assert SAME_PATIENT_LABEL in text
    assert s.case_hash()[:12] in text
    assert s.body_setup.route.label in text
    assert f"{s.body_setup.body.stt_m * 1e3:.1f}</span> mm" in text
    assert view.remove["hip"].visible and view.remove["whole_body"].visible
    # a new hip scan: the case is listed anew, the whole-body scan is gone from the list
    s.load_upload("hip", io.dicom_bytes(phantom.image), "other.dcm")
    assert "uploaded file other.dcm" in view.image_info["hip"].object
    assert "not loaded" in view.image_info["whole_body"].object and not view.remove["whole_body"].visible
    assert s.case_hash()[:12] in view.info.object
    view.remove["hip"].clicks += 1  # the remove button
    assert s.hip_image is None and "not loaded" in view.image_info["hip"].object


def test_patient_step_refusal_and_bug_are_told_apart(monkeypatch, caplog):
    import hipapp.patient_inputs as patient_inputs
    import hipapp.state as st
    from hipapp.views.patient import PatientView

    s = AppState()
    view = PatientView(state=s)
    view.files["hip"].param.update(filename="notes.png", value=b"not an image" * 20)
    assert view.error.visible and "could not read" in view.error.object
    assert "internal error" not in view.error.object and "Error:" not in view.error.object

    def broken():
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(patient_inputs, "demo_patient", broken)
    view._load_demo()
    assert view.error.visible and view.error.object.startswith(st.INTERNAL_ERROR)
    # the bug's words, not its class name (that is in the log)
    assert "division by zero" in view.error.object and "ZeroDivisionError" not in view.error.object
    assert "not available" not in view.error.object
    assert any(r.exc_info and r.exc_info[0] is ZeroDivisionError for r in caplog.records)


def test_report_of_a_new_patient_has_no_trace_of_the_demo(tmp_path, phantom):
    import json

    from hipfrac_core.phantoms import io

    s = AppState()
    s.load_demo()
    s.include_identifiers = True
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_name="NEW^PATIENT", patient_id="NEW-7"), "new.dcm")
    assert s.include_identifiers is False  # chosen per patient (issue 20): the new one's operator asks again
    s.include_identifiers = True
    rep = json.loads(s.report_bytes()["json"])
    assert rep["case_hash"] == s.case_hash()
    text = json.dumps(rep)
    assert "NEW-7" in text  # identifiers were asked for: this patient's
    assert "DEMO" not in text.upper()  # and nothing of the demo patient's
    assert rep["inputs"]["whole_body"] is None
