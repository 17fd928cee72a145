"""The GUI's patient history (hipapp.history.PatientHistory): no browser.

Visits are looked up under the store's keyed hash of the hip scan's DICOM
Patient ID (as ``hipfrac assess --db`` files them), or a key the user
types; a scan without a Patient ID has none; exporting with a store adds the
assessment and the report then has the trend.
"""
import io as _io
import json
import sqlite3

import pydicom
import pytest

from hipapp.history import NO_PATIENT_ID, PatientHistory
from hipapp.state import AppState
from hipfrac_core.cli import main as hipfrac
from hipfrac_core.phantoms import io

PID = "GUI-PAT-9"


def _scan(phantom, date: str) -> bytes:
    """The phantom hip as a DICOM file of patient PID taken on ``date`` (YYYYMMDD)."""
    ds = pydicom.dcmread(_io.BytesIO(io.dicom_bytes(phantom.image, patient_name="DOE^JANE", patient_id=PID)))
    for tag in ("StudyDate", "SeriesDate", "ContentDate", "AcquisitionDate"):
        setattr(ds, tag, date)
    buf = _io.BytesIO()
    ds.save_as(buf)
    return buf.getvalue()


def _patient(phantom, date: str, mass: float = 62.0) -> AppState:
    s = AppState()
    s.load_upload("hip", _scan(phantom, date), f"hip-{date}.dcm")
    s.param.update(sex="female", height_m=1.6, mass_kg=mass)
    return s


def test_without_a_store_nothing_is_looked_up_or_written(phantom, tmp_path):
    h = PatientHistory()
    s = _patient(phantom, "20250110")
    listing = h.visits_for(s)
    assert not listing.known and listing.visits == () and "No case store" in listing.note
    assert not h.can_record(s) and h.filing(s) == {}  # run_case gets no store: nothing is filed
    paths, visit = h.export(s, str(tmp_path / "r"))
    assert visit is None and paths["json"].is_file() and h.recorded == 0


def test_a_scan_without_a_patient_id_has_no_history(phantom, tmp_path):
    h = PatientHistory(db=str(tmp_path / "s.sqlite"))
    s = AppState()
    s.load_upload("hip", io.png_bytes(phantom.image), "hip.png")  # a PNG export: no DICOM header at all
    listing = h.visits_for(s)
    assert not listing.known and listing.note == NO_PATIENT_ID
    assert "None" not in listing.note and "patient_id" not in listing.note
    assert not h.can_record(s)
    s.param.update(sex="female", height_m=1.6, mass_kg=62.0)
    paths, visit = h.export(s, str(tmp_path / "r"))  # the report is written, nothing is filed
    assert visit is None and "trend" not in json.loads(paths["json"].read_text())
    h.patient_key = "P-17"  # a key the user typed
    listing = h.visits_for(s)
    assert listing.known and listing.visits == () and "No earlier visits" in listing.note
    assert h.can_record(s)


def test_two_exports_make_a_history_and_the_second_report_has_the_trend(phantom, tmp_path):
    db = str(tmp_path / "s.sqlite")
    h = PatientHistory(db=db)
    first = _patient(phantom, "20250110")
    assert h.visits_for(first).visits == ()
    paths, visit = h.export(first, str(tmp_path / "r1"))
    assert visit["new"] and visit["visits"] == 1 and h.recorded == 1
    assert "trend" not in json.loads(paths["json"].read_text())

    second = _patient(phantom, "20261211", mass=70.0)  # a new case of the same patient, a later scan
    listing = h.visits_for(second)
    assert [v["visit_date"] for v in listing.visits] == ["2025-01-10"] and not listing.visits[0]["this_case"]
    paths, visit = h.export(second, str(tmp_path / "r2"))
    assert visit["new"] and visit["visits"] == 2
    rep = json.loads(paths["json"].read_text())
    assert [v["visit_date"] for v in rep["trend"]["visits"]] == ["2025-01-10", "2026-12-11"]
    assert rep["trend"]["visits"][1]["current"]
    assert "Trend over visits" in paths["html"].read_text()
    listing = h.visits_for(second)
    assert [v["this_case"] for v in listing.visits] == [False, True]
    assert listing.visits[1]["neck_fri"] == rep["fe"]["subject_specific"]["fri"]["neck"]
    # pseudonymous: neither the Patient ID nor the name reached the store or the report
    con = sqlite3.connect(db)
    tables = [t for (t,) in con.execute("select name from sqlite_master where type='table'")]
    stored = repr([con.execute(f"select * from {t}").fetchall() for t in tables])
    assert PID not in stored and "DOE^JANE" not in stored
    assert PID not in paths["json"].read_text() and PID not in paths["html"].read_text()


def test_the_gui_finds_the_visits_hipfrac_assess_filed(phantom, tmp_path, capsys):
    db = str(tmp_path / "s.sqlite")
    hip = tmp_path / "hip.dcm"
    hip.write_bytes(_scan(phantom, "20240305"))
    assert hipfrac(["assess", "--hip", str(hip), "--sex", "female", "--height", "1.6", "--weight", "62",
                    "--out", str(tmp_path / "r"), "--db", db, "--json"]) == 0
    key = json.loads(capsys.readouterr().out)["store"]["patient_key"]
    s = _patient(phantom, "20261211")
    listing = PatientHistory(db=db).visits_for(s)
    assert [v["visit_date"] for v in listing.visits] == ["2024-03-05"]
    # the key the CLI printed finds the same visits
    assert PatientHistory(db=db, patient_key=key).visits_for(s).visits == listing.visits


def _two_earlier_visits(phantom, tmp_path) -> str:
    """A store holding two visits of patient PID (2024-03-05, 2025-01-10); returns its path."""
    db = str(tmp_path / "s.sqlite")
    h = PatientHistory(db=db)
    for date, mass in (("20240305", 60.0), ("20250110", 62.0)):
        s = _patient(phantom, date, mass)
        h.export(s, str(tmp_path / f"visit-{date}"))
    return db


def test_the_patient_step_lists_two_earlier_visits(phantom, tmp_path):
    from hipapp.views.patient import PatientView

    db = _two_earlier_visits(phantom, tmp_path)
    s = AppState()
    view = PatientView(state=s, db=db)
    assert view.visits.visible and view.patient_key.visible
    s.load_upload("hip", _scan(phantom, "20261211"), "today.dcm")
    text = view.visits.object
    assert "2024-03-05" in text and "2025-01-10" in text and "2 visits of this patient stored" in text
    assert "g/cm²" in text and "None" not in text and PID not in text
    # without a store the step shows no history at all
    plain = PatientView(state=AppState())
    assert not plain.visits.visible and not plain.patient_key.visible


def test_the_report_step_exports_into_the_record_and_the_patient_step_relists(phantom, tmp_path):
    from hipapp.views.patient import PatientView
    from hipapp.views.report import ReportView

    db = str(tmp_path / "s.sqlite")
    earlier = _patient(phantom, "20240305", 60.0)
    PatientHistory(db=db).export(earlier, str(tmp_path / "earlier"))
    s = _patient(phantom, "20261211")
    s.output_folder = str(tmp_path / "out")
    patient, report = PatientView(state=s, db=db), ReportView(state=s, db=db)
    assert "1 visit of this patient stored" in patient.visits.object
    assert report.store_note.visible and "patient's record" in report.store_note.object
    s.recompute()
    report._write()
    assert report.result.alert_type == "success", report.result.object
    assert "2 visits stored" in report.result.object
    assert "2 visits of this patient stored" in patient.visits.object and "this case" in patient.visits.object
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert len(rep["trend"]["visits"]) == 2
    # a download of the same case is the same visit: not stored again
    data = report._bytes()
    assert len(json.loads(data["json"])["trend"]["visits"]) == 2
    assert "2 visits of this patient stored" in patient.visits.object


def test_a_typed_key_is_dropped_for_a_new_patient(phantom):
    from hipapp.history import history_of

    s = _patient(phantom, "20261211")
    h = history_of(s, None)
    h.patient_key = "P-17"
    s.same_patient = True
    s.load_upload("hip", _scan(phantom, "20261212"), "again.dcm")
    assert h.patient_key == "P-17"  # the same patient: kept
    s.same_patient = False
    s.load_upload("hip", _scan(phantom, "20261213"), "other.dcm")
    assert h.patient_key == ""


def test_the_app_hands_its_store_to_the_patient_and_report_steps(phantom, tmp_path):
    from hipapp.app import App

    db = _two_earlier_visits(phantom, tmp_path)
    app = App(state=AppState(), demo=False, db=db)
    assert app.views["patient"].db == db and app.views["report"].db == db
    app.state.load_upload("hip", _scan(phantom, "20261211"), "today.dcm")
    assert "2 visits of this patient stored" in app.views["patient"].visits.object
    assert App(state=AppState(), demo=False).views["patient"].visits.visible is False


def test_an_export_that_cannot_be_written_files_no_visit(phantom, tmp_path, monkeypatch):
    import hipfrac_core.report as report_pkg
    from hipfrac_core.errors import OutputError

    db = str(tmp_path / "s.sqlite")
    h = PatientHistory(db=db)
    s = _patient(phantom, "20250110")

    def full_disk(*args, **kwargs):
        raise OutputError("cannot write report.pdf: no space left on device")

    monkeypatch.setattr(report_pkg, "write_report", full_disk)  # run_case publishes through it
    with pytest.raises(OutputError, match="no space left"):
        h.export(s, str(tmp_path / "r1"))
    with pytest.raises(OutputError):
        h.report_bytes(s)
    assert h.visits_for(s).visits == () and h.recorded == 0
    monkeypatch.undo()
    _, visit = h.export(s, str(tmp_path / "r2"))
    assert visit["new"] and visit["visits"] == 1 and h.recorded == 1
