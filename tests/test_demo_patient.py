"""The demo patient: bundled assets, deterministic regeneration into a cache, `hipfrac demo`."""
import hashlib
import json

import pytest

import hipfrac_core.demo as demo
from hipfrac_core.cli import main


def _digest(d):
    return {f: hashlib.sha256((d / f).read_bytes()).hexdigest() for f in demo.DEMO_FILES}


def test_assets_are_used_in_a_checkout():
    assert demo.demo_dir() == demo.repo_demo_dir()
    p = demo.demo_patient()
    assert p.sex == "female" and p.whole_body is not None and 0.4 < p.neck_abmd_g_cm2 < 1.2


def test_regeneration_is_byte_identical_to_the_assets(tmp_path, monkeypatch):
    # A non-editable install has no assets/: the demo is generated into the cache, deterministically.
    assets = demo.repo_demo_dir()
    monkeypatch.setattr(demo, "repo_demo_dir", lambda: tmp_path / "no-assets")
    monkeypatch.setenv("HIPFRAC_CACHE", str(tmp_path / "cache"))
    d = demo.demo_dir()
    assert d.parent == tmp_path / "cache"
    assert _digest(d) == _digest(assets)
    assert demo.demo_dir() == d  # second call reuses the cache
    assert not [p for p in d.parent.iterdir() if p.name.startswith(".demo-")]


def test_hipfrac_demo_writes_the_three_files(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["ok"] is True
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html", "report.json", "report.pdf"]
    assert set(out["fri"]) == {"subject_specific", "fixed_head", "kroonenberg", "yoshikawa"}
    # the summary names the case, and it is the report's case
    report = json.loads((tmp_path / "report.json").read_text())
    assert len(out["case_hash"]) == 64 and out["case_hash"] == report["case_hash"]
    assert out["route"] == report["body"]["route"] == "whole_body_dxa"


def test_demo_refuses_an_unusable_output_folder_before_computing(tmp_path, capsys, monkeypatch):
    import hipfrac_core.assessment as assessment

    def must_not_run(*a, **k):
        raise AssertionError("assess ran although the output folder is unusable")

    monkeypatch.setattr(assessment, "assess", must_not_run)
    monkeypatch.setattr(demo, "demo_patient", must_not_run)
    target = tmp_path / "a-file"
    target.write_text("not a folder")
    rc = main(["demo", "--out", str(target), "--json"])
    captured = capsys.readouterr()
    assert rc == 2 and "expected a folder" in json.loads(captured.out)["error"]
    assert len(captured.err.strip().splitlines()) == 1 and "Traceback" not in captured.err


def test_hipfrac_assess_cli_and_its_errors(tmp_path, capsys):
    d = demo.demo_dir()
    p = json.loads((d / "patient.json").read_text())
    rc = main(["assess", "--hip", str(d / "hip.dcm"), "--sex", "female", "--height", "1.6", "--weight", "62",
               "--stt", "45", "--out", str(tmp_path), "--json", "--no-nonsubject-specific"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0, out
    assert set(out["fri"]) == {"subject_specific", "fixed_head", "regression"}  # Figs. 5.6 and 6.12
    assert p["sex"] == "female"
    report = json.loads((tmp_path / "report.json").read_text())
    assert out["case_hash"] == report["case_hash"] and out["route"] == "de_leva"
    assert report["patient"]["stt_m_input"] == pytest.approx(0.045)  # --stt is in mm, the core gets m
    # the text output names the case too
    rc = main(["assess", "--hip", str(d / "hip.dcm"), "--sex", "female", "--height", "1.6", "--weight", "62",
               "--stt", "45", "--out", str(tmp_path / "text"), "--no-nonsubject-specific"])
    text = capsys.readouterr().out
    assert rc == 0 and f"case {out['case_hash']}" in text and "FRI subject_specific" in text
    rc = main(["assess", "--hip", str(d / "hip.dcm"), "--sex", "female", "--height", "160", "--weight", "62",
               "--out", str(tmp_path / "x"), "--json"])
    err = json.loads(capsys.readouterr().out)
    assert rc == 2 and err["ok"] is False and "height_m must be a number in [0.5, 2.5]" in err["error"]
