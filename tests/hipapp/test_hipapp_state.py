"""Unit tests of hipapp's model (no browser, no panel server).

They drive :class:`hipapp.state.AppState` with a generated hip phantom and
the demo patient, so the segmentation/FE/fall steps run the real core.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import sys

import numpy as np
import pytest

import hipapp.state as st
from hipapp.state import INTERNAL_ERROR, MAX_UPLOAD_BYTES, THESIS_FALL_DEFAULTS, AppState, InputError
from hipfrac_core.body.fall import THESIS_INITIAL_CONDITIONS, FallOptions
from hipfrac_core.body.route import STT_RANGE_M, BodyRoute
from hipfrac_core.errors import HipfracError, ImageError
from hipfrac_core.phantoms import io


@pytest.fixture
def state(phantom):
    s = AppState()
    s.param.update(hip_image=phantom.image)
    return s


def _edited_demo():
    """The demo patient, with every kind of input changed away from its default by the user."""
    s = AppState()
    s.load_demo()
    s.param.update(sex="male", height_m=1.75, mass_kg=80.0, age_years=81.0, stt_mm=25.0, patient_id="P-0001",
                   alpha_deg=12.0, kc_source="bmi")
    x, y, r = s.current_head_circle()
    s.set_head_circle(x + 2.0, y, r)
    name, (lx, ly) = next((k, v) for k, v in s.whole_body_estimate.landmarks_px.items() if k in s.landmark_names())
    s.set_landmark(name, lx, ly + 3.0)
    return s


def test_model_does_not_import_panel():
    import subprocess

    code = "import hipapp, hipapp.state, hipapp.viewer3d, sys; print('panel' in sys.modules, 'bokeh' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_no_string_imports_of_the_core():
    from pathlib import Path

    for path in Path(st.__file__).parent.rglob("*.py"):
        text = path.read_text()
        assert "import_module" not in text and "core_function" not in text, path


def test_empty_state_says_load_a_patient():
    s = AppState()
    out = s.recompute()
    assert out["patient"].message.startswith("no hip image")
    for step in ("contour", "fall", "stress", "report"):
        assert out[step].value is None and "load a patient first" in out[step].message


def test_invalid_inputs_rejected_with_messages():
    s = AppState()
    with pytest.raises(ValueError, match="height_m"):
        s.height_m = 3.5
    with pytest.raises(ValueError, match="mass_kg"):
        s.mass_kg = -4
    with pytest.raises(ValueError, match="age_years"):
        s.age_years = 131.0
    with pytest.raises(ValueError, match="fe_case"):
        s.fe_case = "fixed-knee"
    with pytest.raises(InputError, match="load a hip image before correcting the head circle"):
        s.set_head_circle(10, 10, 5)
    with pytest.raises(InputError, match="the image kind must be 'hip' or 'whole_body', got 'knee'"):
        s.load_upload("knee", b"x", "a.png")
    with pytest.raises(InputError, match="unknown correction kind 'nose'"):
        s.reset_corrections("nose")
    assert s.height_m == 1.60 and s.mass_kg == 62.0  # rejected values never stick


def test_bounds_are_the_cores_one_range_table():
    from hipfrac_core.limits import RANGES

    s = AppState()
    for name in ("height_m", "mass_kg", "age_years", "neck_abmd_g_cm2", "spacing_mm"):
        assert s.param[name].bounds == RANGES[name].bounds, name
    assert s.param.age_years.bounds == (0.0, 130.0)
    s.age_years = 130.0  # accepted here as by the core and the CLI


def test_stt_bounds_are_the_cores_one_range():
    s = AppState()
    lo_mm, hi_mm = (v * 1e3 for v in STT_RANGE_M)
    s.stt_mm = lo_mm  # both ends accepted, and the Patient the core builds takes them
    s.stt_mm = hi_mm
    for bad in (lo_mm * 0.5, hi_mm * 1.1):
        with pytest.raises(ValueError, match="stt_mm"):
            s.stt_mm = bad
    assert s.stt_mm == hi_mm


def test_uploads_size_checked_and_bad_files_explained():
    s = AppState()
    with pytest.raises(InputError, match=r"the Hip DXA file 'a.dcm' is empty"):
        s.load_upload("hip", b"", "a.dcm")
    big = bytes(MAX_UPLOAD_BYTES + 1)
    with pytest.raises(InputError, match=r"is 64\.000 MiB \(67,108,865 bytes\); the limit is 64\.000 MiB \(67,108,864 bytes\)$"):
        s.load_upload("hip", big, "big.dcm")
    with pytest.raises(InputError, match=r"could not read 'notes.png' as a Hip DXA scan") as exc:
        s.load_upload("hip", b"this is not an image at all" * 10, "notes.png")
    assert "Error" not in str(exc.value)  # the core's line, not a class name
    assert s.hip_image is None


def test_upload_dicom_reads_spacing_and_side(phantom):
    data = io.dicom_bytes(phantom.image, patient_name="DOE^JANE", patient_id="SECRET-42")
    s = AppState(auto_compute=False)
    s.load_upload("hip", data, "hip.dcm")
    img = s.hip_image
    assert img.spacing_mm == pytest.approx(phantom.image.spacing_mm)
    assert img.shape == phantom.image.shape
    assert img.provenance.identifiers is None  # de-identified unless asked
    assert s.patient_source == "upload"


def test_file_without_spacing_refused_then_read_with_the_typed_spacing(phantom):
    s = _edited_demo()
    demo_hip = s.hip_image
    data = io.png_bytes(phantom.image, metadata=False)
    with pytest.raises(InputError, match="has no pixel spacing in the file; type its pixel spacing") as exc:
        s.load_upload("hip", data, "scan.png")
    assert "spacing_mm" not in str(exc.value)  # no Python names for the user
    assert s.hip_image is demo_hip and s.sex == "male"  # a refused file changes nothing
    s.spacing_mm = 0.5
    s.apply_spacing()
    assert s.hip_image.spacing_mm == 0.5 and s.hip_image is not demo_hip
    assert s.whole_body_image is None and s.sex == s.param.sex.default  # a new case ...
    assert s.spacing_mm == 0.5  # ... whose file was read with this spacing
    assert [d["spacing_from"] for d in s.loaded_images()] == ["typed by you"]
    s.spacing_mm = None
    with pytest.raises(InputError, match="type the pixel spacing"):
        s.apply_spacing()


def test_head_circle_validation(state, phantom):
    rows, cols = phantom.image.shape
    with pytest.raises(InputError, match=r"outside the image"):
        state.set_head_circle(cols + 5, 10, 20)
    with pytest.raises(InputError, match=r"head radius 1.0 px is outside the valid range \[2, "):
        state.set_head_circle(50, 50, 1.0)
    with pytest.raises(InputError, match="finite"):
        state.set_head_circle(float("nan"), 50, 10)
    assert state.head_circle is None


def test_corrections_kept_across_other_changes_not_across_patients(phantom):
    s = AppState(auto_compute=False)
    s.load_upload("hip", io.dicom_bytes(phantom.image), "hip.dcm")
    s.set_head_circle(100.0, 80.0, 30.0)
    s.param.update(alpha_deg=12.0, fe_case="fixed-head", element="p2", sex="male", stt_mm=20.0)
    assert s.head_circle == (100.0, 80.0, 30.0)
    s.recompute()
    recs = s.correction_records()
    assert recs and recs[0]["kind"] == "head_circle" and recs[0]["value"] == [100.0, 80.0, 30.0]
    # the same file opened again for a new patient: a new case, without the old correction
    s.load_upload("hip", io.dicom_bytes(phantom.image), "hip.dcm")
    assert s.head_circle is None and s.sex == "female" and s.stt_mm is None
    s.set_head_circle(100.0, 80.0, 30.0)
    s.reset_corrections("head_circle")
    assert s.head_circle is None and s.correction_records() == []


def test_new_hip_after_demo_starts_a_new_case(phantom):
    s = _edited_demo()
    demo = {n: getattr(s, n) for n in ("sex", "height_m", "mass_kg", "age_years", "stt_mm", "neck_abmd_g_cm2",
                                       "patient_id", "alpha_deg", "kc_source")}
    assert all(v != s.param[n].default for n, v in demo.items())  # the test is not vacuous
    assert s.whole_body_image is not None and s.head_circle is not None and s.landmarks
    demo_hash, demo_stage = s.case_hash(), s.body_stage
    assert demo_stage.setup.route is BodyRoute.WHOLE_BODY_DXA

    s.load_upload("hip", io.dicom_bytes(phantom.image), "other-hip.dcm")

    assert s.whole_body_image is None and s.patient_source == "upload"
    for name in (*demo, "spacing_mm", "head_circle", "neck_region", "landmarks", "fall_recording", "torques"):
        assert getattr(s, name) == s.param[name].default, name
    assert s.correction_records() == [] and s.core_corrections() == ()
    # the fall is the new patient's: a de Leva body of the default data, not the demo's segments
    assert s.body_stage is not demo_stage and s.body_setup.route is BodyRoute.DE_LEVA
    assert s.body_level.body.mass_kg == s.param.mass_kg.default
    assert s.body_level.peak_impact_force_n != demo_stage.level.peak_impact_force_n
    # calibrated by the new image itself, not by the demo patient's reported aBMD
    assert s.fe_result is not None and s.fe_result.calibration.method == "calibrated-image"
    assert s.patient().patient_id is None
    assert s.case_hash() != demo_hash
    assert [d["kind"] for d in s.loaded_images()] == ["hip"]
    assert "other-hip.dcm" in s.loaded_images()[0]["source"]


def test_same_patient_keeps_the_other_scan_and_the_data(phantom):
    s = _edited_demo()
    kept = {n: getattr(s, n) for n in ("sex", "height_m", "mass_kg", "age_years", "stt_mm", "neck_abmd_g_cm2",
                                       "patient_id", "alpha_deg", "kc_source", "landmarks")}
    wb, demo_hash, demo_level = s.whole_body_image, s.case_hash(), s.body_level

    s.same_patient = True
    s.load_upload("hip", io.dicom_bytes(phantom.image), "hip-again.dcm")

    assert s.whole_body_image is wb
    assert {n: getattr(s, n) for n in kept} == kept
    assert s.head_circle is None  # that correction was made on the other hip image
    assert s.body_level is demo_level  # the same body and fall: served from the cache
    assert s.body_setup.route is BodyRoute.WHOLE_BODY_DXA
    assert s.case_hash() != demo_hash  # the hip image is an input of the case
    assert s.patient_source == "demo + upload"
    assert [d["kind"] for d in s.loaded_images()] == ["hip", "whole_body"]


def test_remove_image(phantom):
    s = _edited_demo()
    hc, sex = s.head_circle, s.sex
    s.remove_image("whole_body")
    assert s.whole_body_image is None and s.landmarks == {}
    assert s.hip_image is not None and s.head_circle == hc and s.sex == sex  # the rest of the case stays
    assert s.body_setup.route is BodyRoute.DE_LEVA and s.fe_result is not None
    assert [d["kind"] for d in s.loaded_images()] == ["hip"]
    with pytest.raises(InputError, match="there is no Whole-body DXA image to remove"):
        s.remove_image("whole_body")
    s.remove_image("hip")
    assert s.hip_image is None and s.head_circle is None and s.patient_source == ""
    assert "load a patient first" in s.message("stress")


def test_bug_in_a_core_function_is_an_internal_error(phantom, monkeypatch, caplog):
    import hipfrac_core.pipeline as pipeline

    def broken(*args, **kwargs):
        return 1 / 0

    # the stage graph calls the pipeline's stage (a fresh graph per session: the patched one is really called)
    monkeypatch.setattr(pipeline, "segment_stage", broken)
    state = AppState(auto_compute=False)
    state.hip_image = phantom.image
    with caplog.at_level(logging.ERROR, logger="hipapp"):
        out = state.recompute()
    msg = out["contour"].message
    assert msg == f"{INTERNAL_ERROR}: division by zero (details in the server log)" and out["contour"].internal
    assert out["stress"].internal and out["stress"].message.startswith(INTERNAL_ERROR)
    assert any(r.exc_info and r.exc_info[0] is ZeroDivisionError for r in caplog.records)  # traceback logged
    # a plain ValueError from inside the core is a bug too, not a refused input
    monkeypatch.setattr(pipeline, "segment_stage", lambda *a, **k: math.sqrt(-1.0))
    out = state.recompute()
    assert out["contour"].internal and "ValueError" not in out["contour"].message and "math domain error" in out["contour"].message


def test_core_refusal_shown_in_its_own_words(phantom, monkeypatch):
    import hipfrac_core.pipeline as pipeline

    def refuse(*args, **kwargs):
        raise ImageError("the hip image is 12 px wide; expected at least 64")

    monkeypatch.setattr(pipeline, "segment_stage", refuse)
    state = AppState(auto_compute=False)
    state.hip_image = phantom.image
    out = state.recompute()
    assert out["contour"].message == "the hip image is 12 px wide; expected at least 64"
    assert not out["contour"].internal
    assert out["stress"].message == "needs the contour step: the hip image is 12 px wide; expected at least 64"


def test_body_level_goes_through_the_cores_one_rule(phantom):
    s = AppState()
    s.load_upload("hip", io.dicom_bytes(phantom.image), "hip.dcm")
    assert s.body_setup.route is BodyRoute.DE_LEVA and s.body_setup.stt_source == "estimated from BMI"
    s.stt_mm = 25.0  # a measured STT replaces the estimate, and says so
    assert s.body_setup.body.stt_m == pytest.approx(0.025) and s.body_setup.stt_source == "measured"
    assert s.body_level.body.stt_m == pytest.approx(0.025)
    # a whole-body image whose estimate fails: the de Leva fallback with a warning, not a crash
    s.same_patient = True
    s.load_upload("whole_body", io.png_bytes(phantom.image.replace(scan_type="whole_body")), "wb.png")
    assert not s.whole_body_estimate
    assert s.body_setup.route is BodyRoute.DE_LEVA_FALLBACK and s.message("fall") is None
    assert any("could not be used" in w for w in s.body_stage.warnings)
    assert s.body_level.body.stt_m == pytest.approx(0.025)  # the measured STT still wins


def test_segmentation_then_correction_recorded(state, phantom):
    state.recompute()
    auto = state.auto_geometry
    assert auto is not None and auto.head_center_px is not None
    x, y, r = state.current_head_circle()
    state.set_head_circle(x + 4.0, y - 2.0, r + 1.0)
    g = state.geometry
    assert tuple(np.round(g.head_center_px, 2)) == (round(x + 4.0, 2), round(y - 2.0, 2))
    assert g.head_radius_px == pytest.approx(round(r + 1.0, 2))
    rec = [c for c in state.correction_records() if c["kind"] == "head_circle"]
    assert rec and rec[0]["previous"] is not None
    assert rec[0]["previous"][0] == pytest.approx(x)
    # the automatic result stays available for reset / comparison
    assert state.auto_geometry.head_center_px == auto.head_center_px


def test_drag_reruns_only_femur_level_and_changes_fri(state, phantom):
    state.recompute()
    assert state.fe_result is not None, state.message("stress")
    fri0 = dict(state.fe_result.fri)
    state.graph.computed()
    x, y, r = state.current_head_circle()
    state.set_head_circle(x + 3.0, y + 3.0, r)
    assert state.graph.computed() == ["segmentation", "fe"]  # body level not re-run
    assert state.fe_result.fri != fri0
    # changing an initial angle re-runs the fall but not the segmentation
    f0 = state.body_level.peak_impact_force_n
    state.alpha_deg = 20.0
    assert state.graph.computed() == ["body", "fe"]
    assert state.body_level.peak_impact_force_n != f0
    assert state.head_circle is not None  # the correction survived


def test_stress_loads_are_the_body_stage_loads(state):
    state.recompute()
    lvl = state.body_level
    fe = state.fe_result
    assert fe.case == "subject-specific"
    assert fe.impact_force_n == pytest.approx(lvl.peak_impact_force_n)
    assert fe.joint_force_n == pytest.approx(lvl.joint_force_at_peak_n)
    ss = state.subject_specific_fri()
    assert ss == dict(fe.fri)
    state.fe_case = "fixed-head"  # the model's impact force, the head fixed (Fig. 5.6b)
    assert state.fe_result.joint_force_n is None
    assert state.fe_result.impact_force_n == pytest.approx(lvl.peak_impact_force_n)
    assert state.fe_result.fri != ss and state.subject_specific_fri() == ss


def test_fall_defaults_are_the_cores_one_copy():
    assert dict(THESIS_FALL_DEFAULTS) == THESIS_INITIAL_CONDITIONS
    s = AppState()
    assert {k: s.param[k].default for k in THESIS_INITIAL_CONDITIONS} == THESIS_INITIAL_CONDITIONS
    s.param.update(alpha_deg=1.0, beta_rate_deg_s=-5.0, fall_from="drop", torques="stiffness")
    s.reset_fall_defaults()
    assert {k: getattr(s, k) for k in THESIS_INITIAL_CONDITIONS} == THESIS_INITIAL_CONDITIONS
    assert s.fall_from == "standing" and s.torques == FallOptions.torques
    fall = s.body_level_options().fall
    assert dataclasses.asdict(fall) == dataclasses.asdict(FallOptions())  # nothing but the core's defaults


def test_only_one_of_stiffness_and_damping_explained():
    s = AppState()
    s.stiffness_kn_per_m = 50.0
    with pytest.raises(InputError, match="give both the hip stiffness K and the damping C") as exc:
        s.body_level_options()
    assert "_n_per_m" not in str(exc.value)


def test_case_hash_names_the_inputs_not_the_identifiers(state):
    h0 = state.case_hash()
    assert len(h0) == 64
    state.patient_id = "P-0042"
    assert state.case_hash() == h0  # an identifier is not an input
    state.mass_kg = 70.0
    h1 = state.case_hash()
    assert h1 != h0
    x, y, r = state.current_head_circle()
    state.set_head_circle(x + 1.0, y, r)
    assert state.case_hash() not in (h0, h1)


def test_report_export_refuses_an_empty_folder_and_defaults_to_the_cases_own(state, tmp_path, monkeypatch):
    from hipfrac_core.report import default_report_folder

    with pytest.raises(InputError, match="output folder"):
        state.export_report("")
    monkeypatch.setenv("HIPAPP_OUTPUT", str(tmp_path))
    assert state.report_folder() == default_report_folder(state.case_hash(), root=tmp_path)
    x, y, r = state.current_head_circle()
    state.set_head_circle(x + 1.0, y, r)  # another case: another folder
    assert state.report_folder() == default_report_folder(state.case_hash(), root=tmp_path)
    state.output_folder = str(tmp_path / "mine")  # the user's choice wins
    assert state.report_folder() == tmp_path / "mine"


def test_report_export_refuses_a_file_as_folder(state, tmp_path):
    f = tmp_path / "report.txt"
    f.write_text("x")
    with pytest.raises(HipfracError, match="is a file, expected a folder"):
        state.export_report(str(f))


def test_neck_region_validation(state, phantom):
    rows, cols = phantom.image.shape
    with pytest.raises(InputError, match="neck region must be two"):
        state.set_neck_region([(1, 2)])
    with pytest.raises(InputError, match="outside the image"):
        state.set_neck_region([(10, 10), (cols + 10, 10)])
    with pytest.raises(InputError, match="at least 2 px apart"):
        state.set_neck_region([(10, 10), (10.5, 10)])
    assert state.neck_region is None


def test_neck_region_correction_recorded(state):
    state.recompute()
    g = state.auto_geometry
    (ax, ay), (bx, by) = g.neck_section_px
    mx, my = (ax + bx) / 2, (ay + by) / 2
    hx, hy, _ = state.current_head_circle()
    state.set_neck_region([(hx + 0.6 * (mx - hx), hy + 0.6 * (my - hy)), (mx + 0.5 * (mx - hx), my + 0.5 * (my - hy))])
    kinds = [c["kind"] for c in state.correction_records()]
    assert "neck_region" in kinds
    assert state.geometry is not None  # a result (ok, or falsy with a reason), never an exception
    assert state.geometry.ok or state.geometry.reason


def test_whole_body_landmark_correction_changes_body_and_is_kept():
    s = AppState()
    s.load_demo()
    est = s.whole_body_estimate
    assert est is not None and est.landmarks_px, s.message("wb")
    name = "left_knee" if "left_knee" in est.landmarks_px else sorted(set(est.landmarks_px) & set(s.landmark_names()))[0]
    with pytest.raises(InputError, match="unknown landmark 'nose'"):
        s.set_landmark("nose", 1.0, 1.0)
    x, y = est.landmarks_px[name]
    with pytest.raises(InputError, match="outside the whole-body image"):
        s.set_landmark(name, -5.0, y)
    body0 = s.body_setup.body
    s.set_landmark(name, float(x), float(y) + 6.0)
    assert s.landmarks[name] == (round(float(x), 2), round(float(y) + 6.0, 2))
    assert any(r["kind"] == "landmark" for r in s.correction_records())
    assert s.body_setup.body != body0  # the segments follow the moved landmark
    assert s.body_level.body == s.body_setup.body  # and the fall uses them
    s.alpha_deg = 15.0
    assert name in s.landmarks  # kept across other changes
    assert any(c.kind == "whole_body_landmarks" for c in s.core_corrections())
