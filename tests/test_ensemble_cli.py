"""``hipfrac assess --ensemble N [--fall-prior FILE] [--seed S] [--sensitivity]`` (issue 15).

The ensemble is an option of the case: it enters the case hash, the same
seed gives the same numbers, and a prior that cannot be used, or an N that
is not a number of falls, is refused with one line (exit 2) before anything
is computed.
"""

import copy
import json

import jsonschema
import pytest

from hipfrac_core.assessment import AssessOptions
from hipfrac_core.body.fall_prior import DEFAULT_PRIOR_PATH
from hipfrac_core.cli import main
from hipfrac_core.demo import demo_dir
from hipfrac_core.ensemble import COMPONENTS
from hipfrac_core.report import validate_report

N = 16


def _argv(out, *extra):
    d = demo_dir()
    p = json.loads((d / "patient.json").read_text())
    return [
        "assess",
        "--hip",
        str(d / p["hip"]),
        "--whole-body",
        str(d / p["whole_body"]),
        "--sex",
        p["sex"],
        "--height",
        str(p["height_m"]),
        "--weight",
        str(p["mass_kg"]),
        "--age",
        str(p["age_years"]),
        "--neck-abmd",
        str(p["neck_abmd_g_cm2"]),
        "--out",
        str(out),
        "--json",
        *extra,
    ]


def _run(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, json.loads(cap.out), cap.err


@pytest.fixture(scope="module")
def seeded(tmp_path_factory):
    """Two runs with seed 3 and one with seed 4 (module-scoped: each assessment takes about a second)."""
    import contextlib
    import io

    outs = {}
    for key, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        out = tmp_path_factory.mktemp(f"ens_{key}")
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = main(_argv(out, "--ensemble", str(N), "--seed", seed))
        assert rc == 0
        outs[key] = (json.loads(buf.getvalue()), out)
    return outs


def test_same_seed_same_numbers_and_the_ensemble_names_the_case(seeded):
    (a, out_a), (b, _), (c, _) = seeded["a"], seeded["b"], seeded["c"]
    ea, eb, ec = a["ensemble"], b["ensemble"], c["ensemble"]
    assert ea == eb  # every number, exactly
    assert a["case_hash"] == b["case_hash"] == ea["case_hash"]
    assert ea["n"] >= N and ea["seed"] == 3 and ec["seed"] == 4
    # another seed: other members, other numbers, another case
    assert ec["load_cases"]["subject_specific"]["neck"] != ea["load_cases"]["subject_specific"]["neck"]
    assert c["case_hash"] != a["case_hash"]
    # the summary's ensemble is report.json's, which follows the schema
    rep = json.loads((out_a / "report.json").read_text())
    assert rep["ensemble"] == ea and rep["case_hash"] == a["case_hash"]
    validate_report(rep)
    assert rep["options"]["ensemble_n"] == N and rep["options"]["fall_prior"] == ea["prior"]


def test_the_ensemble_object_has_every_case_and_roi(seeded):
    e = seeded["a"][0]["ensemble"]
    assert set(e["load_cases"]) == {"subject_specific", "fixed_head"}
    # the resolved prior: the derived spreads are numbers, not the names of their derivations
    assert isinstance(e["prior"]["components"]["initial_angles"]["cv"]["alpha"], float)
    for case, by_roi in e["load_cases"].items():
        assert set(by_roi) == {"neck", "intertrochanter", "subtrochanter", "whole"}
        for roi, s in by_roi.items():
            q = [s["fri_quantiles"][k] for k in ("5", "25", "50", "75", "95")]
            assert q == sorted(q) and q[0] < q[-1], (case, roi)  # the default prior spreads the FRI
            assert 0 <= s["p_fri_gt_1"] <= 1 and s["p_fri_gt_1_se"] >= 0


def test_no_ensemble_no_object_and_the_case_hash_of_before():
    # a case without an ensemble keeps the hash it had before the ensemble options existed
    plain = AssessOptions().model_options()
    assert not {"ensemble_n", "ensemble_seed", "fall_prior"} & set(plain)
    with_ens = AssessOptions(ensemble_n=N).model_options()
    assert with_ens["ensemble_n"] == N and with_ens != plain
    prior = json.loads(DEFAULT_PRIOR_PATH.read_text())
    other = copy.deepcopy(prior)
    other["components"]["kappa"]["high_deg"] = 5.0
    assert (
        AssessOptions(ensemble_n=N, fall_prior=prior).model_options()
        != AssessOptions(ensemble_n=N, fall_prior=other).model_options()
    )


@pytest.mark.parametrize("load_model", ["uniform", "normal"])
def test_a_zero_spread_prior_reproduces_the_single_fall(load_model, tmp_path, capsys):
    """Through run_case: the ensemble is loaded with the case's FE options (``--load-model``)."""
    prior = json.loads(DEFAULT_PRIOR_PATH.read_text())
    prior["scale"] = 0.0
    f = tmp_path / "zero.json"
    f.write_text(json.dumps(prior))
    rc, out, _ = _run(
        capsys, _argv(tmp_path / "out", "--ensemble", "8", "--fall-prior", str(f), "--load-model", load_model)
    )
    assert rc == 0
    e = out["ensemble"]
    assert e["fe"]["load_model"] == load_model and e["fe"]["element"] == "p1"
    for case in ("subject_specific", "fixed_head"):
        for roi, v in out["fri"][case].items():
            s = e["load_cases"][case][roi]
            assert s["fri_quantiles"]["5"] == pytest.approx(v, rel=1e-9)
            assert s["fri_quantiles"]["95"] == pytest.approx(v, rel=1e-9)
            assert s["p_fri_gt_1"] == float(v > 1)
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    validate_report(rep)
    assert rep["ensemble"]["fe"] == e["fe"]


def _prior_file(tmp_path, change):
    d = json.loads(DEFAULT_PRIOR_PATH.read_text())
    change(d)
    f = tmp_path / "prior.json"
    f.write_text(json.dumps(d))
    return f


BAD_PRIORS = {
    "missing": (lambda p: p / "nope.json", "does not exist"),
    "not json": (lambda p: (p / "x.json").write_text("{oops") and p / "x.json", "not JSON"),
    "latin-1": (
        lambda p: (p / "l1.json").write_bytes('{"description": "Müller"}'.encode("latin-1")) and p / "l1.json",
        "not UTF-8 text",
    ),
    "a list": (lambda p: (p / "list.json").write_text("[1, 2]") and p / "list.json", "not a hipfrac fall prior"),
    "components not an object": (
        lambda p: _prior_file(p, lambda d: d.update(components=[1])),
        "unknown fall-prior components",
    ),
    "schema": (lambda p: _prior_file(p, lambda d: d.update(schema="other")), "version-1"),
    "component": (lambda p: _prior_file(p, lambda d: d["components"].update(wind={"enabled": True})), "wind"),
    "negative": (
        lambda p: _prior_file(p, lambda d: d["components"]["stt_error"]["sd_m"].update(measured=-0.002)),
        "stt_error.sd_m.measured must be >= 0",
    ),
    "share": (
        lambda p: _prior_file(p, lambda d: d["components"]["torque_model"].update(p_stiffness=1.5)),
        "p_stiffness is a share",
    ),
    "range": (
        lambda p: _prior_file(p, lambda d: d["components"]["kappa"].update(low_deg=20.0)),
        "must not exceed high_deg",
    ),
    "missing key": (
        lambda p: _prior_file(p, lambda d: d["components"]["impact_angle"].pop("high_deg")),
        "missing key 'high_deg'",
    ),
    "enabled": (
        lambda p: _prior_file(p, lambda d: d["components"]["kappa"].update(enabled="yes")),
        "kappa.enabled must be true or false",
    ),
}


@pytest.mark.parametrize("case", list(BAD_PRIORS))
def test_a_bad_prior_is_refused_with_one_line_before_computing(case, tmp_path, capsys):
    make, expect = BAD_PRIORS[case]
    f = make(tmp_path)
    out = tmp_path / "out"
    rc, js, err = _run(capsys, _argv(out, "--ensemble", "8", "--fall-prior", str(f)))
    lines = err.strip().splitlines()
    assert rc == 2 and js["ok"] is False and expect in js["error"], js
    assert len(lines) == 1 and lines[0].startswith("hipfrac: error: ") and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())  # refused before anything was computed or written


@pytest.mark.parametrize("n", ["0", "-5", "1", "2.5", "many", "100000"])
def test_a_bad_number_of_falls_is_refused(n, tmp_path, capsys):
    rc, js, err = _run(capsys, _argv(tmp_path / "out", "--ensemble", n))
    assert rc == 2 and "--ensemble" in js["error"] and repr(n) in js["error"]
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    "extra",
    [
        ["--seed", "1"],
        ["--sensitivity"],
        ["--fall-prior", str(DEFAULT_PRIOR_PATH)],
        ["--ensemble", "8", "--seed", "-1"],
    ],
)
def test_ensemble_options_without_an_ensemble_or_out_of_range_are_refused(extra, tmp_path, capsys):
    rc, js, _ = _run(capsys, _argv(tmp_path / "out", *extra))
    assert rc == 2 and js["ok"] is False
    assert ("needs --ensemble" in js["error"]) or ("--seed" in js["error"] and "'-1'" in js["error"])


def test_sensitivity_gives_sobol_indices_and_measurement_uncertainty(tmp_path, capsys, monkeypatch):
    import functools

    import hipfrac_core.ensemble.case as case_mod

    # The combined figure's Monte Carlo with a few draws per block instead of 16 + 8 (its default, which
    # docs/model.md runs): 5 femur draws fit 3 slopes and an intercept with the undisturbed case, 4 body
    # draws 2 slopes, each with residual degrees of freedom; what the CLI does with the result is the same.
    monkeypatch.setattr(
        case_mod,
        "combined_measurement_uncertainty",
        functools.partial(case_mod.combined_measurement_uncertainty, draws_femur=5, draws_body=4),
    )
    rc, out, _ = _run(capsys, _argv(tmp_path / "out", "--ensemble", str(N), "--sensitivity"))
    assert rc == 0
    e = out["ensemble"]
    s = e["sensitivity"]
    assert s["case"] == "subject_specific" and s["roi"] == "neck"
    assert set(s["indices"]) <= set(COMPONENTS) and "impact_angle" in s["indices"]
    for name, v in s["indices"].items():
        assert -0.5 < v["S1"] < 1.5 and -0.5 < v["ST"] < 1.5, name
    # the components switched off in the default prior (protected falls: share 0) take no index
    assert "protected_fall" not in s["indices"]
    mu = e["measurement_uncertainty"]
    # STT is not varied again: its error is the prior's stt_error, in every member already (issue 22)
    assert set(mu["factors"]) == {"abmd", "head_circle", "pixel_spacing"} and "stt" in mu["not_drawn"]
    # one combined figure in pp per load case and ROI, its components beside it, the method named
    for case, by_roi in mu["load_cases"].items():
        for roi, v in by_roi.items():
            assert v["p_fri_gt_1_pp"] >= 0 and set(v["components_pp"]) == set(mu["inputs"]), (case, roi)
            assert v["p_fri_gt_1_pp"] ** 2 == pytest.approx(sum(c**2 for c in v["components_pp"].values()))
    assert "common random numbers" in mu["method"] and mu["cost"]["assessments"] == sum(mu["draws"].values())
    assert mu["draws"] == {"femur": 5, "body": 4}  # the draws asked for above reach the report
    # a denser femoral neck lowers the ensemble's median neck FRI
    ab = mu["factors"]["abmd"]
    assert ab["plus"]["subject_specific"]["neck"]["median_fri"] < ab["minus"]["subject_specific"]["neck"]["median_fri"]
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    validate_report(rep)
    bad = copy.deepcopy(rep)
    bad["ensemble"]["load_cases"]["fixed_head"]["neck"]["p_fri_gt_1"] = 1.5
    with pytest.raises(jsonschema.ValidationError):
        validate_report(bad)


def test_run_femur_fe_passes_the_load_model_and_direction_through():
    """The Fig. 6.12 comparison of docs/model.md: run_femur_fe(load_model=..., direction_angle_deg=...)."""
    import numpy as np

    from hipfrac_core.assessment import assess
    from hipfrac_core.demo import demo_patient
    from hipfrac_core.errors import InputError
    from hipfrac_core.femur.analysis import run_femur_fe

    a = assess(demo_patient())
    F, J = a.body_level.peak_impact_force_n, a.body_level.joint_force_at_peak_n
    kw = dict(mesh=a.fe["subject_specific"].mesh, neck_abmd_g_cm2=a.patient.neck_abmd_g_cm2)
    uni = run_femur_fe(a.hip_image, a.geometry, impact_force_n=F, joint_force_n=J, **kw)
    assert uni.fri == pytest.approx(a.fe["subject_specific"].fri, rel=1e-12)  # the default is unchanged
    nor = run_femur_fe(a.hip_image, a.geometry, impact_force_n=F, joint_force_n=J, load_model="normal", **kw)
    d = nor.to_dict()["loads"]
    assert d["load_model"] == "normal" and max(d["residual_tangential_N"].values()) < 1e-6 * F
    assert nor.fri["neck"] != pytest.approx(uni.fri["neck"], rel=1e-3)
    tilted = run_femur_fe(a.hip_image, a.geometry, impact_force_n=F, joint_force_n=J, direction_angle_deg=20.0, **kw)
    f0, f20 = np.asarray(uni.loads.forces_n["trochanter"]), np.asarray(tilted.loads.forces_n["trochanter"])
    cos = float(f0 @ f20 / (np.linalg.norm(f0) * np.linalg.norm(f20)))
    assert cos == pytest.approx(np.cos(np.radians(20.0)), abs=1e-9)
    for bad in (
        dict(load_model="curved"),
        dict(direction_angle_deg=95.0),
        dict(direction_angle_deg=float("nan")),
        dict(load_model="normal", element="p2"),
    ):
        with pytest.raises(InputError):
            run_femur_fe(a.hip_image, a.geometry, impact_force_n=F, joint_force_n=J, **{**kw, **bad})
