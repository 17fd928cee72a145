"""hipfrac assess --db adds each visit to the patient's record; hipfrac history lists them; the ID is never stored."""
import json
import sqlite3
from pathlib import Path

from hipfrac_core.cli import main as hipfrac

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "demo"
BASE = ["assess", "--hip", str(ASSETS / "hip.dcm"), "--sex", "female", "--height", "1.6", "--neck-abmd", "0.76"]


def test_two_visits_make_a_history_under_a_keyed_hash(tmp_path, capsys):
    db = tmp_path / "store.sqlite"
    for i, mass in enumerate(("62", "66")):
        assert hipfrac([*BASE, "--weight", mass, "--out", str(tmp_path / f"r{i}"), "--db", str(db), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        key = out["store"]["patient_key"]
        assert key.startswith("hmac-")
    assert hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db), "--json"]) == 0
    hist = json.loads(capsys.readouterr().out)
    assert hist["patient_key"] == key and len(hist["assessments"]) == 2
    assert len({a["case_hash"] for a in hist["assessments"]}) == 2  # two visits, two cases
    # the DICOM Patient ID and name reach no table (identifiers were not opted in)
    con = sqlite3.connect(db)
    tables = [t for (t,) in con.execute("select name from sqlite_master where type='table'")]
    text = repr([con.execute(f"select * from {t}").fetchall() for t in tables])
    assert "DEMO-0001" not in text and "DEMO^PATIENT" not in text


def test_the_same_inputs_twice_are_one_visit(tmp_path, capsys):
    """hipfrac assess --db run twice on the same inputs (another output folder) files one visit (issue 19)."""
    db = tmp_path / "store.sqlite"
    runs = []
    for i in range(2):
        assert hipfrac([*BASE, "--weight", "62", "--out", str(tmp_path / f"r{i}"), "--db", str(db), "--json"]) == 0
        runs.append(json.loads(capsys.readouterr().out))
    assert runs[0]["case_hash"] == runs[1]["case_hash"]
    assert runs[0]["store"]["new"] is True and runs[1]["store"]["new"] is False
    assert runs[0]["store"]["assessment_id"] == runs[1]["store"]["assessment_id"]
    assert hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db), "--json"]) == 0
    hist = json.loads(capsys.readouterr().out)
    assert [a["case_hash"] for a in hist["assessments"]] == [runs[0]["case_hash"]]
    con = sqlite3.connect(db)
    assert con.execute("select count(*) from assessments").fetchone() == (1,)


def test_an_explicit_key_and_a_missing_one(tmp_path, capsys):
    db = tmp_path / "store.sqlite"
    assert hipfrac([*BASE, "--weight", "62", "--out", str(tmp_path / "r"), "--db", str(db), "--patient", "P-001",
                    "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["store"]["patient_key"] == "P-001"
    assert hipfrac(["history", "P-001", "--db", str(db), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["assessments"]) == 1


def _dated_copy(tmp_path, date: str) -> Path:
    """The demo hip scan (Patient ID DEMO-0001) taken on another day (``YYYYMMDD``): another scan, same patient."""
    import pydicom

    ds = pydicom.dcmread(ASSETS / "hip.dcm")
    for tag in ("StudyDate", "SeriesDate", "ContentDate", "AcquisitionDate"):
        setattr(ds, tag, date)
    out = tmp_path / f"hip-{date}.dcm"
    ds.save_as(out)
    return out


def _pdf_text(path: Path) -> str:
    import subprocess

    return subprocess.run(["pdftotext", "-layout", str(path), "-"], check=True, capture_output=True,
                          text=True).stdout


def test_the_second_visits_report_has_the_trend_and_history_lists_every_number(tmp_path, capsys):
    db = tmp_path / "store.sqlite"
    reports = []
    for date, mass in (("20250110", "62"), ("20261211", "70")):
        hip = _dated_copy(tmp_path, date)
        out = tmp_path / f"r{date}"
        assert hipfrac(["assess", "--hip", str(hip), "--sex", "female", "--height", "1.6", "--weight", mass,
                        "--neck-abmd", "0.76", "--out", str(out), "--db", str(db), "--json"]) == 0
        summary = json.loads(capsys.readouterr().out)
        reports.append((out, summary))
    (first, s1), (second, s2) = reports
    assert s1["store"]["visits"] == 1 and s2["store"]["visits"] == 2

    # a first visit: no trend anywhere
    assert "trend" not in json.loads((first / "report.json").read_text())
    assert "Trend over visits" not in _pdf_text(first / "report.pdf")
    assert "Trend over visits" not in (first / "report.html").read_text()

    # the second: both visits, by date, this one marked, in all three files
    rep = json.loads((second / "report.json").read_text())
    visits = rep["trend"]["visits"]
    assert [v["visit_date"] for v in visits] == ["2025-01-10", "2026-12-11"]
    assert [v["current"] for v in visits] == [False, True]
    assert visits[1]["neck_fri"] == rep["fe"]["subject_specific"]["fri"]["neck"]
    assert visits[1]["impact_force_N"] == rep["loads"]["subject_specific"]["impact_force_N"]
    assert visits[1]["t_score"] == rep["bmd"]["t_score"]["value"]
    assert visits[0]["neck_abmd_g_cm2"] == 0.76
    for text in (_pdf_text(second / "report.pdf"), (second / "report.html").read_text()):
        assert "Trend over visits" in text
        assert "2025-01-10" in text and "2026-12-11" in text
        assert "Neck aBMD (g/cm^2)" in text and "Impact force (N)" in text
        # no identifiers: neither the Patient ID nor the pseudonymous key reach the report
        assert "DEMO-0001" not in text and s2["store"]["patient_key"] not in text
    assert "DEMO-0001" not in json.dumps(rep) and s2["store"]["patient_key"] not in json.dumps(rep)
    assert '<img alt="neck aBMD and neck FRI over the visits"' in (second / "report.html").read_text()

    # hipfrac history --json: date, neck aBMD, T-score, the FRIs and the impact force of each visit
    assert hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["assessments"]
    assert [r["visit_date"] for r in rows] == ["2025-01-10", "2026-12-11"]
    for r, v in zip(rows, visits):
        assert r["neck_abmd_g_cm2"] == v["neck_abmd_g_cm2"] and r["t_score"] == v["t_score"]
        assert set(r["fri"]) >= {"subject_specific"} and r["fri"]["subject_specific"]["neck"] == v["neck_fri"]
        assert r["impact_force_N"] == v["impact_force_N"]
    assert rows[0]["impact_force_N"] != rows[1]["impact_force_N"]  # 8 kg more: another fall
    # the text listing says the same in words
    assert hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db)]) == 0
    text = capsys.readouterr().out
    assert "T-score" in text and "impact force" in text and "2026-12-11" in text


def test_db_without_a_key_for_an_image_without_patient_id_is_refused_before_any_work(tmp_path, capsys):
    import numpy as np

    from hipfrac_core.phantoms.hip import make_hip_phantom

    hip = tmp_path / "hip.npy"
    np.save(hip, make_hip_phantom(side="left", seed=3).image.pixels)
    out = tmp_path / "r"
    code = hipfrac(["assess", "--hip", str(hip), "--hip-spacing-mm", "0.5", "--sex", "female", "--height", "1.6",
                    "--weight", "62", "--out", str(out), "--db", str(tmp_path / "s.sqlite")])
    assert code == 2
    err = capsys.readouterr().err
    assert "--patient KEY" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (out / "report.json").exists()


def test_a_report_that_cannot_be_published_leaves_no_visit(tmp_path, capsys, monkeypatch):
    import hipfrac_core.report as report
    from hipfrac_core.errors import OutputError

    db = tmp_path / "store.sqlite"
    assert hipfrac([*BASE, "--weight", "62", "--out", str(tmp_path / "r0"), "--db", str(db), "--patient", "P-9",
                    "--json"]) == 0
    capsys.readouterr()

    def full_disk(*args, **kwargs):
        raise OutputError("cannot write report.pdf: no space left on device")

    monkeypatch.setattr(report, "write_report", full_disk)
    assert hipfrac([*BASE, "--weight", "66", "--out", str(tmp_path / "r1"), "--db", str(db), "--patient", "P-9",
                    "--json"]) == 2
    capsys.readouterr()
    assert hipfrac(["history", "P-9", "--db", str(db), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["assessments"]) == 1  # only the visit whose report exists
