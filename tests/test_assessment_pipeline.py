"""assess(): the two levels joined (Figure 3.1), checked against the stages' own numbers and closed forms."""
import json
import math

import numpy as np
import pytest

from hipfrac_core.assessment import Assessment, AssessOptions, FEOptions, Patient, assess
from hipfrac_core.body.route import BodyRoute
from hipfrac_core.case import CaseInputs
from hipfrac_core.demo import demo_patient
from hipfrac_core.femur.geometry import Correction
from hipfrac_core.stages import StageGraph


@pytest.fixture(scope="module")
def demo():
    return assess(demo_patient())


def test_demo_assessment_is_complete(demo):
    assert demo, (demo.failed_step, demo.reason)
    rec = demo.record
    assert set(rec["fe"]) == {"subject_specific", "fixed_head", "kroonenberg", "yoshikawa"}
    for case, fe in rec["fe"].items():
        assert set(fe["fri"]) == {"neck", "intertrochanter", "subtrochanter", "whole"}
        assert all(math.isfinite(v) and v > 0 for v in fe["fri"].values()), case
    assert rec["body"]["route"] == BodyRoute.WHOLE_BODY_DXA.value
    assert rec["body"]["route_label"] == BodyRoute.WHOLE_BODY_DXA.label
    assert rec["case_hash"] == demo.case_hash and len(demo.case_hash) == 64
    assert rec["inputs"]["hip"]["sha256"] == demo.hip_image.provenance.sha256
    assert rec["software"]["hipfrac"] and rec["software"]["numpy"]


def test_loads_are_the_body_level_and_empirical_forces(demo):
    lvl, rec = demo.body_level, demo.record
    ss = rec["fe"]["subject_specific"]
    assert ss["impact_force_N"] == pytest.approx(lvl.peak_impact_force_n)
    assert ss["joint_force_N"] == pytest.approx(lvl.joint_force_at_peak_n)
    assert ss["case"] == "subject-specific" and rec["fe"]["yoshikawa"]["case"] == "fixed-head"
    # Eq. (6.2) as corrected in the errata: F = 8.25 W sqrt(h/170), W in N, h in cm
    p = demo.patient
    yosh = 8.25 * p.mass_kg * 9.81 * math.sqrt(100 * p.height_m / 170)
    assert rec["fe"]["yoshikawa"]["impact_force_N"] == pytest.approx(yosh, rel=1e-3)


def test_fixed_head_fri_is_linear_in_the_impact_force(demo):
    # Linear elasticity: the same mesh and constraints, so every ROI's FRI scales with the force.
    k, y = demo.record["fe"]["kroonenberg"], demo.record["fe"]["yoshikawa"]
    ratio = k["impact_force_N"] / y["impact_force_N"]
    for roi in k["fri"]:
        assert k["fri"][roi] / y["fri"][roi] == pytest.approx(ratio, rel=1e-6)


def test_tscore_follows_eq_2_1(demo):
    b = demo.record["bmd"]
    assert b["neck_abmd_g_cm2"] == pytest.approx(demo.patient.neck_abmd_g_cm2)
    assert b["t_score"]["value"] == pytest.approx((b["neck_abmd_g_cm2"] - 0.858) / 0.120)


def test_json_roundtrip_and_rerun_reproduce_the_numbers(demo):
    d = json.loads(json.dumps(demo.to_dict(include_paths=True)))
    back = Assessment.from_dict(d)
    assert back.fri() == demo.fri() and back.geometry is None
    again = back.rerun()
    assert again.reproducible_dict() == demo.reproducible_dict()


def test_deidentified_dict_has_no_paths_or_ids(demo):
    d = demo.to_dict()
    text = json.dumps(d)
    assert "hip.dcm" not in text and "DEMO^PATIENT" not in text and "patient_id" not in d["patient"]
    with pytest.raises(ValueError, match="saved without image paths"):
        Assessment.from_dict(d).rerun()


def test_stage_graph_reruns_only_the_stages_whose_inputs_changed(demo):
    """A head-circle correction re-runs the femur level only; any body input re-runs the body level."""
    graph = StageGraph()
    first = assess(demo.patient, graph=graph)
    assert graph.computed() == ["image", "image", "whole_body", "body", "segmentation"] + ["fe"] * len(first.fe)
    g = first.geometry
    cx, cy = g.head_center_px
    r = g.head_radius_px * 0.97
    corr = (Correction("head_circle", [cx + 1.0, cy, r]),)
    b = assess(demo.patient, corrections=corr, graph=graph)
    assert b, b.reason
    assert graph.computed() == ["segmentation"] + ["fe"] * len(b.fe)  # the body level came from the graph
    assert b.geometry.head_radius_px == pytest.approx(r)
    assert b.record["corrections"][0]["kind"] == "head_circle"
    assert b.record["body_level"] == demo.record["body_level"]
    assert set(b.record["fe"]) == set(demo.record["fe"])  # still the whole-body route: no regression case
    assert b.case_hash != demo.case_hash  # a correction is an input of the case
    # any input of the body level re-runs it (never the kept one of another patient)
    from hipfrac_core.body.fall import FallOptions
    from hipfrac_core.body.level import BodyLevelOptions

    for other, opts in ((demo.patient.replace(mass_kg=80.0), None), (demo.patient.replace(stt_m=0.030), None),
                        (demo.patient, AssessOptions(body_level=BodyLevelOptions(fall=FallOptions(alpha_deg=20.0))))):
        c = assess(other, options=opts, graph=graph)
        assert "body" in graph.computed()
        assert c.record["body_level"] != demo.record["body_level"]
    with pytest.raises(ValueError, match="unknown correction kind"):
        assess(demo.patient, corrections=(Correction("head", [1, 2, 3]),))


def test_without_whole_body_the_regression_route_is_reported():
    p = demo_patient().replace(whole_body=None, stt_m=0.040)
    a = assess(p, options=AssessOptions(nonsubject_specific=False))
    assert a, a.reason
    assert set(a.record["fe"]) == {"subject_specific", "fixed_head", "regression"}
    # Eq. (6.3): F[kN] = 0.811 BH^0.261 BW^0.769 / STT^0.504 (BH m, BW kg, STT mm)
    f = 1e3 * 0.811 * p.height_m**0.261 * p.mass_kg**0.769 / 40.0**0.504
    assert a.record["fe"]["regression"]["impact_force_N"] == pytest.approx(f, rel=1e-3)
    assert any("de Leva" in w for w in a.warnings)
    assert a.record["body"]["stt_m"] == pytest.approx(0.040)


def test_bad_inputs_are_named(tmp_path):
    with pytest.raises(ValueError, match="sex must be 'female' or 'male'"):
        Patient(hip="x", sex="f", height_m=1.6, mass_kg=60)
    with pytest.raises(ValueError, match=r"height_m must be a number in \[0.5, 2.5\] \(m\), got 160"):
        Patient(hip="x", sex="female", height_m=160, mass_kg=60)
    with pytest.raises(ValueError, match=r"mass_kg must be a number in \[10, 400\] \(kg\), got '60'"):
        Patient(hip="x", sex="female", height_m=1.6, mass_kg="60")
    # numpy scalars (a pandas manifest column) are numbers
    assert Patient(hip="x", sex="female", height_m=np.float32(1.6), mass_kg=np.int64(60)).mass_kg == 60
    with pytest.raises(ValueError, match="does not exist|not found|No such file|cannot"):
        assess(Patient(hip=tmp_path / "missing.dcm", sex="female", height_m=1.6, mass_kg=60))


def test_uncalibrated_image_without_reported_abmd_is_falsy(demo):
    from hipfrac_core.imaging.image import DXAImage

    img = demo.hip_image
    rel = DXAImage.from_array(img.pixels * 1000.0, spacing_mm=img.spacing_mm, intensity="relative",
                              scan_type="hip", side=img.side)
    a = assess(demo.patient.replace(hip=rel, neck_abmd_g_cm2=None))
    assert not a and a.failed_step == "calibration" and a.reason
    ok = assess(demo.patient.replace(hip=rel))  # reported aBMD calibrates it
    assert ok, ok.reason


def test_failed_segmentation_is_falsy_and_says_why(demo, tmp_path):
    from hipfrac_core.imaging.image import DXAImage

    noise = DXAImage.from_array(np.random.default_rng(0).random((200, 200)) * 0.05, spacing_mm=0.5,
                                intensity="areal_bmd_g_cm2", scan_type="hip", side="left")
    a = assess(demo.patient.replace(hip=noise))
    assert not a and a.failed_step.startswith("segmentation") and a.reason
    assert a.record["fe"] == {} and a.record["status"]["ok"] is False
    # a failed assessment still gives a valid report that says what failed
    from hipfrac_core.report import write_report

    files = write_report(a, tmp_path)
    assert "segmentation" in json.loads(files["json"].read_text())["status"]["failed_step"]


def test_case_hash_is_the_inputs(demo, tmp_path):
    """Same inputs -> same hash (path or loaded image alike); any changed input -> a new hash."""

    p, o = demo.patient, demo.options
    h = CaseInputs(p, o).hash
    assert h == demo.case_hash
    # the loaded images stand for the same files
    assert CaseInputs(p.replace(hip=demo.hip_image, whole_body=demo.whole_body_image), o).hash == h
    # identifiers are not inputs
    assert CaseInputs(p.replace(patient_id="someone-else"), o).hash == h
    assert CaseInputs(p, AssessOptions(include_identifiers=True)).hash == h
    changed = [p.replace(mass_kg=p.mass_kg + 0.1), p.replace(age_years=71.0), p.replace(stt_m=0.031),
               p.replace(neck_abmd_g_cm2=0.9), p.replace(whole_body=None)]
    hashes = {CaseInputs(q, o).hash for q in changed}
    assert h not in hashes and len(hashes) == len(changed)
    assert CaseInputs(p, AssessOptions(fe=FEOptions(element="p2"))).hash != h
    assert CaseInputs(p, o, (Correction("head_circle", [1.0, 2.0, 3.0]),)).hash != h
    # a file with one changed byte is another image
    data = bytearray(open(p.hip, "rb").read())
    data[-1] ^= 1
    (tmp_path / "hip.dcm").write_bytes(bytes(data))
    assert CaseInputs(p.replace(hip=tmp_path / "hip.dcm"), o).hash != h


def test_one_body_rule_measured_stt_is_noted_on_every_route(demo):
    """A measured STT replaces the estimate and is recorded, for a whole-body and a de Leva body alike."""
    for wb in (demo.whole_body_image, None):
        p = demo.patient.replace(stt_m=0.030, whole_body=wb)
        b = StageGraph().body(CaseInputs(p, AssessOptions()))
        assert b.setup.body.stt_m == pytest.approx(0.030) and b.setup.stt_source == "measured"
        assert any("measured" in n and "30.0 mm" in n for n in b.setup.body.notes)
        assert not any(n.startswith("STT assumed") for n in b.setup.body.notes)
    with pytest.raises(ValueError, match="2-150 mm"):
        Patient(hip="x", sex="female", height_m=1.6, mass_kg=60, stt_m=0.3)


def test_failed_whole_body_estimate_falls_back_to_de_leva_with_a_note(demo):
    from hipfrac_core.imaging.image import DXAImage

    blank = DXAImage.from_array(np.full((400, 160), 0.1), spacing_mm=4.0, intensity="relative",
                                scan_type="whole_body")
    a = assess(demo.patient.replace(whole_body=blank))
    body = a.record["body"]
    assert body["route"] == BodyRoute.DE_LEVA_FALLBACK.value and "could not be used" in body["route_label"]
    assert any(n.startswith("fallback:") for n in body["notes"])
    assert any("could not be used" in w for w in a.warnings)
    assert "regression" in a.record["fe"]  # a de Leva body: the regression route is reported


def test_options_with_body_level_survive_json():
    from hipfrac_core.body.fall import FallOptions
    from hipfrac_core.body.level import BodyLevelOptions
    from hipfrac_core.io_utils import to_jsonable

    o = AssessOptions(body_level=BodyLevelOptions(fall=FallOptions(alpha_deg=12.0, kappa_deg=5.0), kc_source="bmi",
                                                  stiffness_n_per_m=3.0e4, damping_n_s_per_m=700.0),
                      fe=FEOptions(element="p2"), tscore_reference="nhanes3-total-hip")
    d = json.loads(json.dumps(to_jsonable(o.to_dict())))
    assert d["body_level"]["value"]["stiffness_N_per_m"] == 3.0e4  # one suffix spelling in JSON
    back = AssessOptions.from_dict(d)
    assert back == o
    with pytest.raises(ValueError, match="tscore_reference must be one of"):
        AssessOptions(tscore_reference="nope")


def test_a_fall_that_never_lands_is_falsy(demo, tmp_path):
    from hipfrac_core.body.fall import FallOptions
    from hipfrac_core.body.level import BodyLevelOptions
    from hipfrac_core.report import write_report

    # 5 ms of simulated time is not enough to reach the ground
    opts = AssessOptions(body_level=BodyLevelOptions(fall=FallOptions(t_max_s=0.005)))
    a = assess(demo.patient, options=opts)
    assert not a and a.failed_step == "fall simulation" and a.record["fe"] == {}
    write_report(a, tmp_path)  # still a valid, honest report


def test_normal_pressure_load_model_reaches_the_fe(demo):
    """--load-model normal: the FE of every case uses the normal pressure (Section 5.4); it changes the
    subject-specific neck FRI (the joint force no longer bends the neck, docs/model.md §8) and the case hash."""
    a = assess(demo.patient, options=AssessOptions(fe=FEOptions(load_model="normal")))
    assert a, a.reason
    assert a.options.model_options()["fe_load_model"] == "normal" and a.case_hash != demo.case_hash
    assert a.fri()["neck"] != pytest.approx(demo.fri()["neck"], rel=1e-3)
    assert a.record["body_level"] == demo.record["body_level"]  # only the femur level changed
    with pytest.raises(ValueError, match="load model must be 'uniform' or 'normal'"):
        FEOptions(load_model="pressure")


def test_reported_abmd_calibrates_only_an_uncalibrated_image(demo):
    """A calibrated (aBMD) hip image is not rescaled by the reported neck aBMD: the FE is the same with or
    without it, and the reported value gives the T-score (issue 13: the demo was scaled x1.025)."""
    assert demo.hip_image.intensity == "areal_bmd_g_cm2"
    without = assess(demo.patient.replace(neck_abmd_g_cm2=None))
    assert without.fri() == pytest.approx(demo.fri(), rel=1e-12)
    assert demo.record["bmd"]["neck_abmd_g_cm2"] == pytest.approx(demo.patient.neck_abmd_g_cm2)
    assert without.record["bmd"]["source"].startswith("mean over the neck ROI")
    assert any("gives the T-score only" in w for w in demo.warnings)
