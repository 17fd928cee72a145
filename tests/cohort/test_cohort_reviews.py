"""``hipfrac cohort --db``: segmentation reviews in the case store decide each scan (issue 14).

Three hip-only phantom patients (the real ``assess``, in-process), their
scans queued for review with :func:`hipfrac_core.qa.queue.queue_manifest`
as ``hipfrac qa queue`` does, then reviewed through the store's API.  The
tests check what a reviewer's decision does to the cohort run: a corrected
head circle reaches the assessment, a rejected scan is recorded and not
assessed, a new review re-runs exactly its patient, the store's history
gets each case once, and the manifest's patient IDs never reach the store.
"""
import csv
import json
import sqlite3
from pathlib import Path

import pytest

from hipfrac_core.assessment import AssessOptions
from hipfrac_core.cli import main
from hipfrac_core.cohort.manifest import read_manifest
from hipfrac_core.cohort.reviews import open_store
from hipfrac_core.cohort.runner import run_cohort
from hipfrac_core.errors import StoreError
from hipfrac_core.phantoms.hip import make_hip_phantom
from hipfrac_core.phantoms.io import write_dicom
from hipfrac_core.qa.queue import queue_manifest

# distinctive IDs: no hex digest or generated text can contain them by chance
PIDS = ("PIDQ-7731-ANNA", "PIDQ-7732-BERT", "PIDQ-7733-CARL")
FAST = ["--workers", "0", "--no-stats", "--no-progress", "--no-nonsubject-specific"]


@pytest.fixture(scope="module")
def cohort_dir(tmp_path_factory):
    """A manifest of three hip-only phantom patients whose files are named by patient ID (as many sites do)."""
    d = tmp_path_factory.mktemp("reviewed_cohort")
    rows = []
    for k, pid in enumerate(PIDS):
        ph = make_hip_phantom(seed=31 + k, spacing_mm=0.5)
        write_dicom(ph.image, d / f"{pid}_hip.dcm", patient_id=pid)
        rows.append({"patient_id": pid, "hip": f"{pid}_hip.dcm", "sex": "female", "height_m": 1.6 + 0.02 * k,
                     "mass_kg": 58.0 + 4 * k})
    with (d / "manifest.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return d


def _cohort(manifest, out, capsys, *extra):
    capsys.readouterr()
    code = main(["cohort", str(manifest), "--out", str(out), *FAST, "--json", *extra])
    cap = capsys.readouterr()
    return code, json.loads(cap.out), cap.err


def _patient(out, pid) -> dict:
    return json.loads((Path(out) / "patients" / f"{pid}.json").read_text())


@pytest.fixture
def queued(cohort_dir, tmp_path):
    """(manifest, db path, {patient_id: open review item}) with every scan queued for review."""
    manifest, db = cohort_dir / "manifest.csv", tmp_path / "store.sqlite"
    with open_store(db) as store:
        run = queue_manifest(manifest, store, workers=0)
        items = {pid: store.open_review(item) for item, _, pid, _ in run.added}
    assert sorted(items) == sorted(PIDS)
    return manifest, db, items


def _moved_circle(store, item, dx_px=2.0, scale=0.95):
    auto = store.automatic_value(item.segmentation_id)
    (cx, cy), r = auto["head_center_px"], auto["head_radius_px"]
    return [float(cx) + dx_px, float(cy), float(r) * scale]


def _review(db, item, status, *, reviewer="dr.a", head_circle=None, comment=None):
    with open_store(db) as store:
        item = store.open_review(item.id)  # the version as it is now
        value = {"head_circle": head_circle} if head_circle is not None else None
        return store.save_review(item, reviewer=reviewer, status=status, value=value, comment=comment)


def test_corrected_review_reaches_assessment_and_rejected_scan_is_skipped(queued, tmp_path, capsys):
    manifest, db, items = queued
    a, b, c = PIDS
    with open_store(db) as store:
        circle = _moved_circle(store, items[a])
    _review(db, items[a], "corrected", head_circle=circle)
    rej = _review(db, items[b], "rejected", reviewer="dr.b", comment="femoral head cut off at the image edge")
    _review(db, items[c], "accepted")

    code, out, err = _cohort(manifest, tmp_path / "auto", capsys)  # the automatic segmentation, no store
    assert code == 0 and out["n_ok"] == 3
    code, out, err = _cohort(manifest, tmp_path / "run", capsys, "--db", str(db))
    assert code == 0, err
    assert (out["ok"], out["n_ok"], out["n_failed"], out["n_rejected"]) == (True, 2, 0, 1)

    corrected, auto = _patient(tmp_path / "run", a), _patient(tmp_path / "auto", a)
    assert [(x["kind"], x["value"]) for x in corrected["record"]["corrections"]] == [("head_circle", circle)]
    assert corrected["qa_review"] == {"item": items[a].id, "status": "corrected", "reviewer": "dr.a",
                                      "version": items[a].version + 1}
    assert corrected["record"]["fe"]["subject_specific"]["fri"] != auto["record"]["fe"]["subject_specific"]["fri"]
    assert corrected["case_hash"] != auto["case_hash"]

    rejected = _patient(tmp_path / "run", b)
    assert rejected["status"] == "rejected" and rejected["record"] is None
    assert rejected["reason"].startswith("segmentation rejected by dr.b at ")
    assert rejected["reason"].endswith(" UTC: femoral head cut off at the image edge")
    assert rej.updated_utc[:10] in rejected["reason"]
    assert "femoral head cut off" in err and b in err

    accepted = _patient(tmp_path / "run", c)
    assert accepted["record"]["corrections"] == [] and accepted["qa_review"]["status"] == "accepted"
    assert accepted["record"]["case_hash"] == _patient(tmp_path / "auto", c)["case_hash"]

    with (tmp_path / "run" / "results.csv").open() as fh:
        table = {r["patient_id"]: r for r in csv.DictReader(fh)}
    assert {p: table[p]["qa_review_status"] for p in PIDS} == {a: "corrected", b: "rejected", c: "accepted"}
    assert table[b]["qa_review_item"] == str(items[b].id) and table[b]["status"] == "rejected"


def test_rerun_after_one_new_review_reruns_exactly_that_patient(queued, tmp_path, capsys):
    manifest, db, items = queued
    a, b, c = PIDS
    _review(db, items[b], "rejected", reviewer="dr.b", comment="motion")
    out_dir = tmp_path / "run"
    code, first, _ = _cohort(manifest, out_dir, capsys, "--db", str(db))
    assert code == 0 and first["n_rejected"] == 1
    before = {p: (out_dir / "patients" / f"{p}.json").read_bytes() for p in PIDS}

    code, same, _ = _cohort(manifest, out_dir, capsys, "--db", str(db))  # no new review: nothing to do
    assert (same["n_run"], same["n_skipped"], same["n_rejected"]) == (0, 3, 1)

    with open_store(db) as store:
        circle = _moved_circle(store, items[a], dx_px=-3.0, scale=1.05)
    _review(db, items[a], "corrected", head_circle=circle)
    code, again, err = _cohort(manifest, out_dir, capsys, "--db", str(db))
    assert code == 0
    assert (again["n_run"], again["n_skipped"], again["n_changed"]) == (1, 2, 1)
    assert f"{a}: re-run: head-circle correction changed" in err
    after = {p: (out_dir / "patients" / f"{p}.json").read_bytes() for p in PIDS}
    assert after[b] == before[b] and after[c] == before[c] and after[a] != before[a]

    # the rejection undone: that patient is assessed now, and the progress says why
    with open_store(db) as store:
        store.undo_review(store.open_review(items[b].id), reviewer="dr.b")
    code, undone, err = _cohort(manifest, out_dir, capsys, "--db", str(db))
    assert (undone["n_run"], undone["n_ok"], undone["n_rejected"]) == (1, 3, 0)
    assert f"{b}: re-run: QA review changed (rejected -> not reviewed)" in err
    assert _patient(out_dir, b)["status"] == "ok"


def test_without_db_nothing_changes(queued, tmp_path, capsys):
    manifest, db, items = queued
    _review(db, items[PIDS[0]], "corrected", head_circle=[100.0, 80.0, 40.0])
    _review(db, items[PIDS[1]], "rejected", comment="no")
    out_dir = tmp_path / "run"
    code, out, _ = _cohort(manifest, out_dir, capsys)
    assert code == 0 and (out["n_ok"], out["n_rejected"]) == (3, 0)
    for p in PIDS:
        res = _patient(out_dir, p)
        assert "qa_review" not in res and "qa_review" not in res["record"] and res["record"]["corrections"] == []
    with (out_dir / "results.csv").open() as fh:
        assert not any(col.startswith("qa_review") for col in next(csv.reader(fh)))
    # a store without a decision on these scans is the same case: adding --db re-runs nobody
    code, out, _ = _cohort(manifest, out_dir, capsys, "--db", str(tmp_path / "empty.sqlite"))
    assert code == 0 and (out["n_run"], out["n_skipped"]) == (0, 3)


def test_history_gets_each_case_once_and_no_identifiers(cohort_dir, tmp_path, capsys):
    manifest, db = cohort_dir / "manifest.csv", tmp_path / "fresh.sqlite"
    for out in ("run1", "run1", "run2"):  # a re-run and a fresh output folder compute nothing new for the store
        code, res, _ = _cohort(manifest, tmp_path / out, capsys, "--db", str(db))
        assert code == 0
    with open_store(db) as store:
        hist = {p: store.history(store.patient_key(p)) for p in PIDS}
        assert all(len(h) == 1 for h in hist.values())
        assert hist[PIDS[0]][0]["case_hash"] == _patient(tmp_path / "run1", PIDS[0])["case_hash"]
        key = store.patient_key(PIDS[0])
        scan = store.scan(store.find_scan(key, _patient(tmp_path / "run1", PIDS[0])["record"]["inputs"]["hip"]
                                          ["sha256"]))
        assert scan["patient_key"] == key
        # a correction is a new case of that patient: its history grows by one
        seg = _patient(tmp_path / "run1", PIDS[0])["record"]["segmentation"]
        item = store.add_segmentation(scan["id"], seg, {"priority": 0.5})
        (cx, cy), r = seg["head_center_px"], seg["head_radius_px"]
        store.save_review(item, reviewer="dr.c", status="corrected", value={"head_circle": [cx + 2, cy, 0.95 * r]})
    code, res, _ = _cohort(manifest, tmp_path / "run1", capsys, "--db", str(db))
    assert code == 0 and res["n_run"] == 1
    with open_store(db) as store:
        assert [len(store.history(store.patient_key(p))) for p in PIDS] == [2, 1, 1]
    # the manifest's patient IDs are nowhere in the store (the files are named by them, too)
    con = sqlite3.connect(db)
    try:
        tables = [t for (t,) in con.execute("SELECT name FROM sqlite_master WHERE type='table'")]
        text = "\n".join(repr(row) for t in tables for row in con.execute(f'SELECT * FROM "{t}"'))
    finally:
        con.close()
    assert "assessments" in tables and len(text) > 1000
    assert not any(p in text for p in PIDS) and "PIDQ" not in text


def test_unusable_correction_is_a_failure_of_that_patient(queued, tmp_path, capsys):
    manifest, db, items = queued
    _review(db, items[PIDS[2]], "corrected", head_circle=[10.0, 10.0, -5.0])
    code, out, err = _cohort(manifest, tmp_path / "run", capsys, "--db", str(db))
    assert code == 3 and (out["n_ok"], out["n_failed"]) == (2, 1)
    bad = _patient(tmp_path / "run", PIDS[2])
    assert bad["error_kind"] == "refused" and f"review item {items[PIDS[2]].id}" in bad["error"]
    assert "radius > 0" in bad["error"]


def test_store_refusals_are_one_line(cohort_dir, tmp_path, capsys):
    manifest = cohort_dir / "manifest.csv"
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database, just some text " * 50)
    newer = tmp_path / "newer.sqlite"
    open_store(newer).close()
    con = sqlite3.connect(newer)
    con.execute("INSERT INTO schema_version (version, applied_utc, software_version) VALUES (99, 'x', '99')")
    con.commit()
    con.close()
    for db, words in ((junk, "not a database"), (newer, "newer hipfrac")):
        capsys.readouterr()
        code = main(["cohort", str(manifest), "--out", str(tmp_path / "out"), *FAST, "--db", str(db)])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and words in err, err
        assert not (tmp_path / "out").exists()
    with pytest.raises(StoreError, match="not a database"):
        open_store(junk)


def test_store_needs_the_default_function(cohort_dir, tmp_path):
    with open_store(tmp_path / "s.sqlite") as store, pytest.raises(TypeError, match="custom func"):
        run_cohort(read_manifest(cohort_dir / "manifest.csv"), tmp_path / "o", func=lambda r: {}, workers=0,
                   progress=False, store=store)


def test_corrections_travel_with_their_row_to_dask_workers(queued, tmp_path):
    manifest, db, items = queued
    with open_store(db) as store:
        circle = _moved_circle(store, items[PIDS[1]])
    _review(db, items[PIDS[1]], "corrected", head_circle=circle)
    with open_store(db) as store:
        run = run_cohort(read_manifest(manifest), tmp_path / "run", workers=1, processes=False, progress=False,
                         store=store, options=AssessOptions(nonsubject_specific=False))
    assert run.engine.startswith("dask") and (run.n_ok, run.n_failed) == (3, 0)
    got = {p: [c["value"] for c in _patient(tmp_path / "run", p)["record"]["corrections"]] for p in PIDS}
    assert got == {PIDS[0]: [], PIDS[1]: [circle], PIDS[2]: []}
