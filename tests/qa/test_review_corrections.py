"""``hipfrac qa review --head-circle`` checks the correction before saving it; the cohort then uses it (issue 20).

One cohort-generator subject (S002 of ``generate_subjects(seed=0)``), queued
as ``hipfrac qa queue --image-root`` does.  A head circle off the head is
refused with exit 2 and one line, and the store is left as it was; a
plausible correction -- the centre moved 8 px, which the segmentation
failed on before ("cut off by the image's top, left border") -- is saved,
and ``hipfrac cohort --db`` assesses the patient with it.
"""
from __future__ import annotations

import json

import pytest

from hipfrac_core.cli import main
from hipfrac_core.cohort.synthetic import generate_subjects
from hipfrac_core.cohort.synthetic_images import make_subject_images
from hipfrac_core.qa.queue import queue_manifest
from hipfrac_core.store import Store

FAST = ["--workers", "0", "--no-stats", "--no-progress", "--no-nonsubject-specific"]


@pytest.fixture
def queued(tmp_path):
    """(folder, manifest, db, review item id, automatic circle (x, y, r) px)."""
    subject = next(s for s in generate_subjects(2, seed=0) if s.patient_id == "S002")
    paths = make_subject_images(subject, tmp_path)
    manifest = tmp_path / "manifest.csv"
    manifest.write_text("patient_id,hip,sex,height_m,mass_kg\n"
                        f"S002,{paths['hip'].rsplit('/', 1)[-1]},{subject.sex},{subject.height_m},{subject.mass_kg}\n")
    db = tmp_path / "store.sqlite"
    with Store(db, image_root=tmp_path) as store:
        run = queue_manifest(manifest, store, workers=0)
        (item_id, *_rest), = run.added
        auto = store.automatic_value(store.open_review(item_id).segmentation_id)
    circle = (*auto["head_center_px"], auto["head_radius_px"])
    return tmp_path, manifest, db, item_id, circle


def _snapshot(db, item_id):
    with Store(db) as s:
        item = s.open_review(item_id)
        return item.version, item.status, item.value, len(s.audit_log()), s.quantities()


def _review(db, item_id, circle, root, capsys):
    capsys.readouterr()
    code = main(["qa", "review", str(item_id), "--db", str(db), "--reviewer", "dr.a", "--head-circle",
                 ",".join(f"{v:.2f}" for v in circle), "--image-root", str(root)])
    return code, capsys.readouterr()


def test_a_correction_the_segmentation_cannot_use_is_refused_and_nothing_saved(queued, capsys):
    root, _, db, item_id, (x, y, r) = queued
    before = _snapshot(db, item_id)
    code, out = _review(db, item_id, (x, y + 1.5 * r, r), root, capsys)
    assert code == 2
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "head-circle correction refused" in lines[0] and "move it onto the head" in lines[0]
    assert "cut off" not in lines[0] and "saved" not in out.out
    assert _snapshot(db, item_id) == before  # version, status, value, audit log and measurements unchanged


def test_a_saved_correction_never_fails_the_cohort(queued, tmp_path, capsys):
    root, manifest, db, item_id, (x, y, r) = queued
    moved = (x - 5.66, y + 5.66, r)  # 8 px down and medially (image left): failed with "cut off" before
    code, out = _review(db, item_id, moved, root, capsys)
    assert code == 0, out.err
    status = _snapshot(db, item_id)
    assert status[1] == "corrected" and "head_radius_mm" in status[4]
    capsys.readouterr()
    code = main(["cohort", str(manifest), "--out", str(tmp_path / "run"), *FAST, "--json", "--db", str(db)])
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and (res["n_ok"], res["n_failed"]) == (1, 0)
    rec = json.loads((tmp_path / "run" / "patients" / "S002.json").read_text())
    assert [c["kind"] for c in rec["record"]["corrections"]] == ["head_circle"]
    assert rec["record"]["corrections"][0]["value"] == pytest.approx([round(v, 2) for v in moved])
