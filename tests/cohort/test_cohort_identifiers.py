"""Issue 21: a cohort's files name patients by the manifest's patient_id, never by an image's folder or file name,
and the files that hold identifiers are the owner's alone (mode 0600)."""
from __future__ import annotations

import json
import shutil
import stat

import pandas as pd
import pytest

from hipfrac_core.cli import main
from hipfrac_core.cohort.manifest import read_manifest, write_manifest

# image folders (and a file) named as hospitals name them: after the person
PERSON_FOLDERS = ("DOE_JANE_19440101", "ROE_RICHARD_19380615")
MISSING = "SMITH_ANNE_19500202"


@pytest.fixture(scope="module")
def person_named_cohort(tmp_path_factory):
    """Two synthetic patients whose images live in folders named after people, plus one whose image is missing."""
    from hipfrac_core.cohort.synthetic_images import make_synthetic_cohort

    gen = tmp_path_factory.mktemp("gen")
    rows = read_manifest(make_synthetic_cohort(2, gen, seed=5, progress=False))
    study = tmp_path_factory.mktemp("study")
    moved = []
    for row, person in zip(rows, PERSON_FOLDERS):
        folder = study / person
        folder.mkdir()
        hip, wb = folder / "hip.dcm", folder / f"{person}_whole_body.dcm"
        shutil.copyfile(row.hip, hip)
        shutil.copyfile(row.whole_body, wb)
        moved.append({**row.to_dict(), "hip": str(hip), "whole_body": str(wb)})
    moved.append({**moved[0], "patient_id": "P-MISSING", "hip": str(study / MISSING / "hip.dcm"), "whole_body": None})
    return write_manifest(moved, study / "manifest.csv", relative_to=study), [r["patient_id"] for r in moved]


#: What must appear in no output file: the person-named folders and the image file names.
NAMES = (*PERSON_FOLDERS, MISSING, "hip.dcm", "_whole_body.dcm")


def test_no_image_folder_or_file_name_in_any_output_file(person_named_cohort, tmp_path, capsys):
    manifest, ids = person_named_cohort
    out = tmp_path / "out"
    rc = main(["cohort", str(manifest), "--out", str(out), "--workers", "0", "--no-progress", "--json",
               "--no-nonsubject-specific"])
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert rc == 3 and res["n_ok"] == 2 and res["n_failed"] == 1, cap.err
    files = [p for p in out.rglob("*") if p.is_file()]
    assert {p.name for p in files} >= {"results.csv", *(f"{i}.json" for i in ids)}
    for p in files:
        data = p.read_bytes()
        leaked = [name for name in NAMES if name.encode() in data]
        assert not leaked, f"{p.relative_to(out)} holds {leaked}"
    # nor on stderr (progress and failure lines outlive the run in logs)
    assert not [name for name in NAMES if name in cap.err], cap.err
    # patients are named by patient_id, and the failure still says which manifest column to fix
    df = pd.read_csv(out / "results.csv").set_index("patient_id")
    assert list(df.index) == ids and set(df.hip) == {"<hip image>"}
    assert "manifest column 'hip'" in df.loc["P-MISSING", "error"]
    rec = json.loads((out / "patients" / f"{ids[0]}.json").read_text())
    assert rec["manifest"]["hip"] == "<hip image>" and rec["record"]["patient"]["patient_id"] == ids[0]


def test_files_with_identifiers_are_the_owners_alone(person_named_cohort, tmp_path, capsys):
    manifest, ids = person_named_cohort
    out = tmp_path / "out"
    main(["cohort", str(manifest), "--out", str(out), "--workers", "0", "--no-progress", "--json",
          "--no-nonsubject-specific", "--include-paths"])
    capsys.readouterr()
    private = [out / "results.csv", *(out / "patients" / f"{i}.json" for i in ids)]
    assert {oct(stat.S_IMODE(p.stat().st_mode)) for p in private} == {oct(0o600)}
    # --include-paths is the opt-in: then the absolute paths are there
    assert str(manifest.parent / PERSON_FOLDERS[0] / "hip.dcm") in (out / "results.csv").read_text()
    # the statistics hold no identifiers: the usual mode
    stats = [p for p in (out / "statistics").iterdir() if p.is_file()]
    assert stats and all(stat.S_IMODE(p.stat().st_mode) != 0o600 for p in stats)
