"""The report files: PDF text (pypdf), JSON schema, HTML, de-identification, atomic set writes, safe paths."""
import dataclasses
import json
import os
import shutil
import stat
import subprocess

import jsonschema
import pytest
from pypdf import PdfReader

import hipfrac_core.report as report
from hipfrac_core.assessment import AssessOptions, assess
from hipfrac_core.demo import demo_patient

IDS = ("DEMO^PATIENT", "DEMO-0001", "19560101")


@pytest.fixture(scope="module")
def demo():
    return assess(demo_patient())


@pytest.fixture(scope="module")
def written(demo, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return report.write_report(demo, out)


def _pdf_text(path):
    r = PdfReader(str(path))
    return len(r.pages), "\n".join(p.extract_text() for p in r.pages)


def test_three_files_and_pdf_content(demo, written):
    assert set(written) == {"json", "pdf", "html"} and all(p.stat().st_size > 1000 for p in written.values())
    n, text = _pdf_text(written["pdf"])
    assert n <= 2
    for heading in ("Fracture Risk Index (FRI) per region", "Hip image and von Mises stress",
                    "Loads from the fall simulation", "Limitations of the model (thesis Section 6.6)",
                    "Warnings", "Method and software", "What FRI > 1 means", "Section 7.2"):
        assert heading in text, heading
    for case in ("subject_specific", "kroonenberg", "yoshikawa"):
        for roi, v in demo.fri(case).items():
            assert f"{v:.3f}" in text, (case, roi)
    for unit in ("(N)", "(m/s)", "(kN/m)", "(N s/m)", "(g/cm^2)", "(kg)", "(MPa)"):
        assert unit in text
    assert f"hipfrac {demo.record['software']['hipfrac']}" in text
    assert f"{demo.record['bmd']['t_score']['value']:.1f}" in text


def test_json_follows_the_schema_and_matches_the_pdf(demo, written):
    rep = json.loads(written["json"].read_text())
    report.validate_report(rep)
    assert rep["fe"]["subject_specific"]["fri"] == pytest.approx(demo.fri())
    bad = json.loads(json.dumps(rep))
    bad["patient"]["name"] = "Jane Doe"  # nothing outside the schema's patient keys may appear
    with pytest.raises(jsonschema.ValidationError):
        report.validate_report(bad)
    bad = json.loads(json.dumps(rep))
    bad["fe"]["subject_specific"]["fri"]["neck"] = -1.0
    with pytest.raises(jsonschema.ValidationError):
        report.validate_report(bad)


def test_deidentified_by_default(written):
    for p in written.values():
        data = p.read_bytes()
        if p.suffix == ".pdf":
            _, data = _pdf_text(p)
            data = data.encode()
        for s in IDS:
            assert s.encode() not in data, (p.name, s)
        assert b"hip.dcm" not in data


def test_identifiers_only_when_asked(tmp_path):
    a = assess(demo_patient(), options=AssessOptions(include_identifiers=True))
    files = report.write_report(a, tmp_path, include_identifiers=True)
    _, text = _pdf_text(files["pdf"])
    assert "DEMO^PATIENT" in text and "DEMO^PATIENT" in files["html"].read_text()
    rep = json.loads(files["json"].read_text())
    assert rep["patient"]["identifiers"]["patient_id"] == "DEMO-0001"
    # a report with identifiers is the owner's alone (issue 21), whatever the umask
    assert {oct(stat.S_IMODE(p.stat().st_mode)) for p in files.values()} == {oct(0o600)}
    # read but not asked for in the report: still de-identified, and the mode a plain open() gives
    old = os.umask(0o022)
    try:
        files = report.write_report(a, tmp_path / "b")
    finally:
        os.umask(old)
    assert "DEMO^PATIENT" not in files["json"].read_text()
    assert {oct(stat.S_IMODE(p.stat().st_mode)) for p in files.values()} == {oct(0o644)}  # 0o666 & ~0o022


def test_crash_while_rendering_writes_nothing(demo, tmp_path, monkeypatch):
    import hipfrac_core.report.pdf as pdf

    def boom(*a, **k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(pdf, "build_pdf", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        report.write_report(demo, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_crash_mid_write_leaves_no_partial_file(demo, tmp_path, monkeypatch):
    import hipfrac_core.report.publish as publish

    out = tmp_path / "out"
    report.write_report(demo, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real_write = publish._write_staged

    def flaky_write(folder, name, data, *mode):
        if name == "report.pdf":
            real_write(folder, name, data[: len(data) // 2], *mode)  # half a PDF on disk, then the crash
            raise OSError("killed mid-export")
        return real_write(folder, name, data, *mode)

    monkeypatch.setattr(publish, "_write_staged", flaky_write)
    with pytest.raises(OSError, match="killed mid-export"):
        report.write_report(demo, out)
    # the earlier complete set, no half file, no temp file or staging folder anywhere
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert os.listdir(tmp_path) == ["out"]


def test_output_names_cannot_escape(demo, tmp_path, monkeypatch):
    from hipfrac_core.io_utils import UnsafePathError

    monkeypatch.setitem(report.REPORT_FILES, "json", "../escaped.json")
    with pytest.raises(UnsafePathError, match="escapes the output folder"):
        report.write_report(demo, tmp_path / "out", formats=("json",))
    assert not (tmp_path / "escaped.json").exists()


def test_html_is_self_contained_and_escaped(demo, tmp_path):
    rec = dict(demo.record)
    rec["warnings"] = ["<script>alert(1)</script>"]
    evil = dataclasses.replace(demo, record=rec, warnings=tuple(rec["warnings"]))
    html = report.write_report(evil, tmp_path, formats=("html",))["html"].read_text()
    assert "<script>" not in html and "&lt;script&gt;" in html
    assert html.count("data:image/png;base64,") == 4
    assert "http://" not in html and "https://" not in html


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="pdftoppm (poppler-utils) not installed")
def test_pdf_pages_render(written, tmp_path):
    import numpy as np
    from PIL import Image

    subprocess.run(["pdftoppm", "-r", "40", "-png", str(written["pdf"]), str(tmp_path / "page")], check=True)
    pages = sorted(tmp_path.glob("page*.png"))
    assert 1 <= len(pages) <= 2
    for p in pages:
        a = np.asarray(Image.open(p).convert("L"), float)
        assert a.std() > 10  # not blank: text, tables and figures


def test_identifier_rows_have_plain_labels_and_no_empty_or_duplicate_rows():
    """With identifiers on, the rows say 'Patient ID' / 'Patient name' / 'Date of birth' (not DICOM keywords),
    an empty birth date is left out, and the patient ID appears once (the user's wins over the file's)."""
    from hipfrac_core.report.content import patient_rows

    rep = {"patient": {"sex": "female", "patient_id": "P-7",
                       "identifiers": {"patient_name": "DOE^JANE", "patient_id": "FILE-ID", "patient_birth_date": ""}},
           "body": {}}
    rows = patient_rows(rep)
    labels = [r[0] for r in rows]
    assert labels.count("Patient ID") == 1 and ["Patient ID", "P-7"] in rows and ["Patient name", "DOE^JANE"] in rows
    assert "Date of birth" not in labels and not any(lab.startswith("patient_") for lab in labels)
    rep["patient"]["identifiers"]["patient_birth_date"] = "19500102"
    assert ["Date of birth", "1950-01-02"] in patient_rows(rep)
    assert not any(r[0] in ("Patient ID", "Patient name") for r in patient_rows({"patient": {"sex": "male"}, "body": {}}))


def test_the_head_circle_method_is_a_method_not_a_warning(tmp_path):
    """The head circle's method note is shown under 'Method and software', not as a warning to act on."""
    from pypdf import PdfReader

    a = assess(demo_patient())
    assert any(w.startswith("head circle:") for w in a.warnings)  # the record keeps the note
    files = report.write_report(a, tmp_path)
    text = " ".join(pg.extract_text() for pg in PdfReader(str(files["pdf"])).pages)
    warnings_part = text.split("Warnings", 1)[1].split("Limitations", 1)[0]
    assert "head circle:" not in warnings_part and "Femoral head circle" in text
    html = files["html"].read_text()
    assert "<li class=\"warn\">head circle:" not in html
