"""How ``hipfrac`` fails (issue 11).

* A refused input -- a bad option value, options that conflict, an image
  without spacing -- exits 2 with exactly one line ``hipfrac: error: ...`` on
  stderr, no traceback, nothing on stdout; under ``--json`` stdout is one
  ``{"ok": false, "error": ...}`` object carrying the same message.
* A coding error anywhere in a subcommand -- also a plain ``ValueError`` of
  the kind numpy raises -- exits 1 with the traceback and a last line saying
  it is a bug: never dressed as bad input.
* ``fall --whole-body`` with an image whose estimate fails runs on de Leva
  and says so (the one body rule of ``hipfrac_core.body.route``).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hipfrac_core.cli import BUG_LINE, main
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.phantoms.hip import make_hip_phantom
from hipfrac_core.phantoms.io import write_dicom, write_png
from hipfrac_core.phantoms.whole_body import make_whole_body_phantom

PERSON = ["--sex", "female", "--height", "1.6", "--weight", "62"]


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """A hip DICOM, plus a hip and a whole-body PNG without any pixel spacing."""
    d = tmp_path_factory.mktemp("images")
    hip = make_hip_phantom(seed=2, side="left").image
    wb = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62.0, seed=0, spacing_mm=4.0).image
    return {"dir": d, "hip": str(write_dicom(hip, d / "hip.dcm")),
            "hip_png": str(write_png(hip, d / "hip_plain.png", metadata=False)),
            "wb_png": str(write_png(wb, d / "wb_plain.png", metadata=False))}


def _refusals(images, out: Path):
    hip, hip_png, wb_png = images["hip"], images["hip_png"], images["wb_png"]
    assess = ["assess", "--hip", hip, *PERSON, "--out", str(out)]
    return {
        "fall --stt in metres": (["fall", *PERSON, "--stt", "0.035"], ["--stt", "2-150 mm", "0.035"]),
        "fall --stt not finite": (["fall", *PERSON, "--stt", "nan"], ["--stt"]),
        "fall volunteer + sex": (["fall", "--subject", "thesis-1", "--sex", "female"], ["--subject", "--sex"]),
        "fall volunteer + segments": (["fall", "--subject", "thesis-1", "--segments", "b.json"],
                                      ["--subject", "--segments"]),
        "fall segments + height": (["fall", "--segments", "b.json", "--height", "1.7"], ["--segments", "--height"]),
        "fall recording without recorded": (["fall", "--subject", "thesis-1", "--recording", "r.csv"],
                                            ["--torques recorded"]),
        "fall stiffness without damping": (["fall", "--subject", "thesis-1", "--stiffness", "4e4"],
                                           ["--stiffness", "--damping"]),
        "fall damping without stiffness": (["fall", "--subject", "thesis-1", "--damping", "500"],
                                           ["--stiffness", "--damping"]),
        "fall kc with K and C": (["fall", "--subject", "thesis-1", "--kc", "bmi", "--stiffness", "4e4",
                                  "--damping", "500"], ["--kc", "--stiffness"]),
        "fall spacing without image": (["fall", *PERSON, "--spacing-mm", "2"], ["--spacing-mm", "--whole-body"]),
        "fall height not a number": (["fall", "--sex", "female", "--height", "tall", "--weight", "62"],
                                     ["--height", "'tall'"]),
        "fall height in cm": (["fall", "--sex", "female", "--height", "160", "--weight", "62"], ["height_m", "160"]),
        "assess --stt in metres": ([*assess, "--stt", "0.03"], ["--stt", "2-150 mm"]),
        "assess head circle R = 0": ([*assess, "--head-circle", "70,80,0"], ["--head-circle", "R > 0"]),
        "assess head circle junk": ([*assess, "--head-circle", "junk"], ["--head-circle", "'junk'"]),
        "assess hip without spacing": (["assess", "--hip", hip_png, *PERSON, "--out", str(out)],
                                       ["hip image", "--hip-spacing-mm"]),
        "assess whole body without spacing": ([*assess, "--whole-body", wb_png],
                                              ["whole-body image", "--wb-spacing-mm"]),
        "assess negative spacing": ([*assess, "--hip-spacing-mm", "-0.5"], ["--hip-spacing-mm", "> 0"]),
        "fe head circle R < 0": (["fe", hip, "--impact-force", "3000", "--case", "fixed-head",
                                  "--head-circle", "70,80,-5"], ["--head-circle", "R > 0"]),
        "fe head circle two numbers": (["fe", hip, "--impact-force", "3000", "--case", "fixed-head",
                                        "--head-circle", "70,80"], ["--head-circle", "X,Y,R"]),
        "fe subject-specific without joint force": (["fe", hip, "--impact-force", "3000", "--case",
                                                     "subject-specific"], ["--joint-force"]),
        "fe negative force": (["fe", hip, "--impact-force", "-3000", "--case", "fixed-head"],
                              ["--impact-force", ">= 0"]),
        "fe image without spacing": (["fe", hip_png, "--impact-force", "3000", "--case", "fixed-head"],
                                     ["hip image", "--spacing-mm"]),
        "segment head circle R = 0": (["segment", hip, "--head-circle", "70,80,0"], ["--head-circle", "R > 0"]),
        "segment head circle junk": (["segment", hip, "--head-circle", "x,y,z"], ["--head-circle"]),
        "segment missing file": (["segment", str(images["dir"] / "nope.dcm")], ["nope.dcm"]),
        "unknown option": (["segment", hip, "--colour", "red"], ["--colour"]),
    }


CASES = sorted(_refusals({"hip": "h", "hip_png": "p", "wb_png": "w", "dir": Path(".")}, Path("o")))


def _stderr_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert "Traceback" not in err
    assert lines[0].startswith("hipfrac: error: ")
    return lines[0][len("hipfrac: error: "):]


@pytest.mark.parametrize("case", CASES)
def test_a_refusal_is_one_line_and_exit_2(case, images, tmp_path, capsys):
    argv, fragments = _refusals(images, tmp_path / "report")[case]
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 2, captured
    msg = _stderr_line(captured.err)
    for f in fragments:
        assert f in msg, (f, msg)
    assert captured.out == ""
    assert not (tmp_path / "report").exists()  # refused before anything was computed or written


@pytest.mark.parametrize("case", CASES)
def test_a_refusal_under_json_is_one_json_object(case, images, tmp_path, capsys):
    argv, _ = _refusals(images, tmp_path / "report")[case]
    rc = main([*argv, "--json"])
    captured = capsys.readouterr()
    assert rc == 2
    obj = json.loads(captured.out)  # exactly one JSON document on stdout
    assert obj["ok"] is False and obj["error"] == _stderr_line(captured.err)


def test_an_unusable_output_folder_is_refused_before_computing(images, tmp_path, capsys, monkeypatch):
    import hipfrac_core.assessment as assessment

    def must_not_run(*a, **k):
        raise AssertionError("assess ran although the output folder is unusable")

    monkeypatch.setattr(assessment, "assess", must_not_run)
    target = tmp_path / "a-file"
    target.write_text("x")
    rc = main(["assess", "--hip", images["hip"], *PERSON, "--out", str(target)])
    assert rc == 2 and "expected a folder" in _stderr_line(capsys.readouterr().err)


def test_the_console_script_exits_2_with_one_line(tmp_path):
    exe = Path(sys.executable).with_name("hipfrac")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-c", "import sys; from hipfrac_core.cli import main; "
                                                              "sys.exit(main())"]
    proc = subprocess.run([*cmd, "fall", *PERSON, "--stt", "0.035"], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""
    assert "--stt" in _stderr_line(proc.stderr)


# --------------------------------------------------------------------------- bugs
def _boom(*args, **kwargs):
    return 1 / 0


@pytest.mark.parametrize("as_json", [False, True])
def test_an_internal_error_is_a_bug_with_its_traceback(monkeypatch, capsys, as_json):
    import hipfrac_core.body.level as level

    monkeypatch.setattr(level, "run_body_level", _boom)
    rc = main(["fall", "--subject", "thesis-1", *(["--json"] if as_json else [])])
    captured = capsys.readouterr()
    assert rc == 1
    assert "Traceback" in captured.err and "ZeroDivisionError" in captured.err
    assert captured.err.strip().splitlines()[-1] == BUG_LINE
    if as_json:
        obj = json.loads(captured.out)
        assert obj["ok"] is False and obj["internal_error"] is True and "ZeroDivisionError" in obj["error"]
    else:
        assert captured.out == ""


def test_a_plain_value_error_from_the_core_is_a_bug_not_bad_input(images, monkeypatch, capsys):
    """The kind numpy raises: it must not come back as a one-line refusal of the user's image."""
    import hipfrac_core.pipeline as pipeline

    def numpy_like(*args, **kwargs):
        raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

    monkeypatch.setattr(pipeline, "segment_stage", numpy_like)
    rc = main(["segment", images["hip"], "--json"])
    captured = capsys.readouterr()
    assert rc == 1 and "Traceback" in captured.err and captured.err.strip().splitlines()[-1] == BUG_LINE
    assert json.loads(captured.out)["internal_error"] is True


def test_an_internal_error_in_assess_is_a_bug(images, tmp_path, monkeypatch, capsys):
    import hipfrac_core.assessment as assessment

    monkeypatch.setattr(assessment, "assess", _boom)
    rc = main(["assess", "--hip", images["hip"], *PERSON, "--out", str(tmp_path / "r")])
    captured = capsys.readouterr()
    assert rc == 1 and "ZeroDivisionError" in captured.err and captured.err.strip().splitlines()[-1] == BUG_LINE


# --------------------------------------------------------------------------- the one body rule
@pytest.fixture(scope="module")
def noise_whole_body(tmp_path_factory):
    """A whole-body-sized image of noise: readable, but no body can be found in it."""
    img = DXAImage.from_array(np.random.default_rng(0).random((800, 300)), spacing_mm=2.4, scan_type="whole_body")
    return str(write_dicom(img, tmp_path_factory.mktemp("noise") / "noise_wb.dcm"))


def test_fall_whole_body_estimate_failure_falls_back_to_de_leva(noise_whole_body, capsys):
    from hipfrac_core.body.route import BodyRoute

    rc = main(["fall", "--whole-body", noise_whole_body, *PERSON, "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["ok"] is True
    assert d["route"] == BodyRoute.DE_LEVA_FALLBACK.value and d["route_label"] == BodyRoute.DE_LEVA_FALLBACK.label
    assert any("could not be used" in w and "de Leva" in w for w in d["warnings"])
    assert any(n.startswith("fallback:") for n in d["notes"])
    # the same numbers as the plain de Leva route: the fallback is that body, not something else
    main(["fall", *PERSON, "--json"])
    plain = json.loads(capsys.readouterr().out)
    assert plain["route"] == "de_leva" and d["peak_impact_force_N"] == plain["peak_impact_force_N"]
    rc = main(["fall", "--whole-body", noise_whole_body, *PERSON])
    text = capsys.readouterr().out
    assert rc == 0 and f"body: {BodyRoute.DE_LEVA_FALLBACK.label}" in text and "warning: the whole-body image" in text


def test_fall_whole_body_fallback_keeps_a_measured_stt(noise_whole_body, monkeypatch, capsys):
    """A falsy estimate (here made so) still takes the measured STT, and says where it came from."""
    import hipfrac_core.pipeline as pipeline
    from hipfrac_core.body.from_dxa import WholeBodyEstimate

    monkeypatch.setattr(pipeline, "body_estimate",
                        lambda *a, **k: WholeBodyEstimate(body=None, ok=False, reason="landmarks not found"))
    rc = main(["fall", "--whole-body", noise_whole_body, *PERSON, "--stt", "30", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["route"] == "de_leva_fallback" and d["stt_source"] == "measured"
    assert d["stt_m"] == pytest.approx(0.030)
    assert any("landmarks not found" in w for w in d["warnings"])


# --------------------------------------------------------------------------- phantoms
@pytest.mark.parametrize("argv, fragment", [
    (["phantom", "hip", "--nsa", "300"], "neck_shaft_angle_deg"),
    (["phantom", "hip", "--spacing-mm", "0"], "--spacing-mm"),
    (["phantom", "whole-body", "--sex", "female", "--height", "3", "--weight", "62"], "height_m"),
    (["phantom", "whole-body", "--sex", "female", "--height", "1.6", "--weight", "62", "--noise", "-1"], "--noise"),
])
def test_phantom_parameter_refusals(argv, fragment, tmp_path, capsys):
    out = tmp_path / "p.dcm"
    rc = main([*argv, "--out", str(out)])
    assert rc == 2 and fragment in _stderr_line(capsys.readouterr().err)
    assert not out.exists()


def test_a_value_error_deep_in_a_phantom_is_a_bug(tmp_path, monkeypatch, capsys):
    import hipfrac_core.phantoms.hip as hip

    def numpy_like(*args, **kwargs):
        raise ValueError("setting an array element with a sequence")

    monkeypatch.setattr(hip, "dxa_blur", numpy_like)
    rc = main(["phantom", "hip", "--out", str(tmp_path / "h.dcm")])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" in err and err.strip().splitlines()[-1] == BUG_LINE


def test_an_uncalibrated_hip_names_the_flags_only_on_the_command_line(tmp_path, capsys):
    """The core says what to give in words; the command line adds the flags that give it."""
    from hipfrac_core.femur.calibration import NOT_CALIBRATED

    hip = make_hip_phantom(seed=2, side="left").image
    rel = DXAImage.from_array(hip.pixels / hip.pixels.max(), spacing_mm=hip.spacing_mm, intensity="relative")
    path = write_dicom(rel, tmp_path / "relative.dcm")
    code = main(["fe", str(path), "--impact-force", "3000", "--case", "fixed-head"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "not calibrated" in err[0] and "--neck-abmd" in err[0] and "--calibration SLOPE,INTERCEPT" in err[0]
    assert "--" not in NOT_CALIBRATED and "_" not in NOT_CALIBRATED and "=" not in NOT_CALIBRATED
