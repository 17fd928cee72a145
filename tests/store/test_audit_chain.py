"""The tamper-evident audit log (issue 21) on SQLite and PostgreSQL: hash chain, head, triggers, warnings."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import text

from hipfrac_core.cli import qa
from hipfrac_core.store import Store
from hipfrac_core.store import audit as al
from hipfrac_core.store import migrations as mg
from hipfrac_core.store.engine import make_engine

ROOT = Path(__file__).resolve().parents[2]


def _fill(s: Store, n_reviews: int = 3) -> list[int]:
    """A store with a few review saves and an export row; returns the review item ids."""
    key = s.add_patient("P-audit")
    scan = s.add_scan(key, "e" * 64, kind="hip")
    ids = []
    for k in range(n_reviews):
        item = s.add_segmentation(scan, {"head_radius_px": 8.0 + k}, {"priority": k / 10}, case_hash="c" * 64)
        s.save_review(item, reviewer=f"dr.{k}", status="accepted")
        ids.append(item.id)
    s.record_audit(who="hipfrac-cli", what="export", new={"items": n_reviews})
    return ids


def _verify(db: str, capsys) -> tuple[int, dict]:
    p = argparse.ArgumentParser()
    qa.register(p.add_subparsers())
    args = p.parse_args(["qa", "verify", "--db", db, "--json"])
    capsys.readouterr()
    code = args.func(args)
    return code, json.loads(capsys.readouterr().out)


def _raw(db: str, *statements: str) -> None:
    eng = make_engine(db)
    with eng.begin() as c:
        for stmt in statements:
            c.execute(text(stmt))
    eng.dispose()


def _drop_update_trigger(db: str) -> str:
    """The raw SQL that drops the trigger refusing UPDATE (the one DELETE shares on PostgreSQL)."""
    return ("DROP TRIGGER audit_log_no_update" if "://" not in db
            else "DROP TRIGGER audit_log_no_change ON audit_log")


def _cli(*argv: str) -> subprocess.CompletedProcess:
    """``hipfrac ...`` in a subprocess, stderr merged into stdout (to see which came first)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "hipfrac_core.cli", *argv], cwd=ROOT, env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=300)


def test_an_intact_store_verifies_clean_and_records_os_user_and_host(db, capsys):
    with Store(db) as s:
        _fill(s)
        log = s.audit_log()
        assert s.audit_problem is None
    user, host = al.os_identity()
    assert user and host and all((a.os_user, a.host) == (user, host) for a in log)
    code, out = _verify(db, capsys)
    assert code == 0 and out["ok"] and out["problems"] == [] and out["audit_rows"] == len(log) == 4


def test_an_edited_row_is_named_and_every_open_warns(db, capsys, tmp_path):
    with Store(db) as s:
        _fill(s)
        target = s.audit_log()[1].id
    # the trigger that refuses UPDATE is dropped, then a reviewer's name is changed behind hipfrac's back
    _raw(db, _drop_update_trigger(db), f"UPDATE audit_log SET who = 'dr.nobody' WHERE id = {target}")
    code, out = _verify(db, capsys)
    assert code == 1 and not out["ok"] and out["first_bad_row"] == target
    assert out["problems"][0] == {"row": target, "problem": "content changed",
                                  "detail": out["problems"][0]["detail"]}
    assert any(p["problem"] == "trigger missing" for p in out["problems"])
    with Store(db) as s:
        assert s.audit_problem is not None and s.audit_problem.kind == "trigger missing"
    line = [ln for ln in capsys.readouterr().err.splitlines() if ln]
    assert len(line) == 1 and "not intact" in line[0] and "hipfrac qa verify" in line[0]
    # a command's output comes after the warning: whoever reads the export has been told first
    got = _cli("qa", "export", "--db", db, "--out", str(tmp_path / "exp"))
    lines = got.stdout.splitlines()
    assert got.returncode == 0, got.stdout
    warn = next(k for k, ln in enumerate(lines) if "hipfrac qa verify" in ln)
    wrote = next(k for k, ln in enumerate(lines) if ln.startswith("wrote "))
    assert warn < wrote
    # the command line says the same, in words, and exits 1
    got = _cli("qa", "verify", "--db", db)
    assert got.returncode == 1 and f"first: row {target}: content changed" in got.stdout
    assert "warning" not in got.stdout  # verify gives its own verdict, not the open's warning as well


def test_an_edit_with_the_trigger_put_back_is_still_found(db, capsys):
    with Store(db) as s:
        _fill(s)
        target = s.audit_log()[0].id
    drop = _drop_update_trigger(db)
    put_back = ("CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log BEGIN SELECT RAISE(ABORT, 'x'); END"
                if "://" not in db else "CREATE TRIGGER audit_log_no_change BEFORE UPDATE OR DELETE ON audit_log "
                                        "FOR EACH ROW EXECUTE FUNCTION hipfrac_audit_append_only()")
    _raw(db, drop, f"UPDATE audit_log SET new_value_json = '\"rejected\"' WHERE id = {target}", put_back)
    code, out = _verify(db, capsys)
    assert code == 1 and out["problems"] == [{"row": target, "problem": "content changed",
                                              "detail": out["problems"][0]["detail"]}]


def test_a_row_deleted_in_the_middle_or_at_the_end_is_found(db, capsys):
    with Store(db) as s:
        _fill(s)
        ids = [a.id for a in s.audit_log()]
    drop = "DROP TRIGGER audit_log_no_delete" if "://" not in db else "DROP TRIGGER audit_log_no_change ON audit_log"
    _raw(db, drop, f"DELETE FROM audit_log WHERE id = {ids[1]}")
    code, out = _verify(db, capsys)
    assert code == 1 and out["problems"][0]["row"] == ids[2] and out["problems"][0]["problem"] == "row missing"
    assert f"between row {ids[0]} and row {ids[2]}" in out["problems"][0]["detail"]
    with Store(db, warn_audit=False) as s:  # the count no longer matches the head: found on opening too
        assert s.audit_problem is not None and s.audit_problem.kind in ("row missing", "trigger missing")
    _raw(db, f"DELETE FROM audit_log WHERE id = {ids[-1]}")  # the newest row: the rest of the chain is whole
    code, out = _verify(db, capsys)
    assert code == 1 and {"row": ids[-1], "problem": "row missing"} in [
        {k: p[k] for k in ("row", "problem")} for p in out["problems"]]


def test_appends_after_a_deletion_keep_the_gap_visible(db, capsys):
    with Store(db) as s:
        _fill(s, 1)
        last = s.audit_log()[-1].id
    drop = "DROP TRIGGER audit_log_no_delete" if "://" not in db else "DROP TRIGGER audit_log_no_change ON audit_log"
    _raw(db, drop, f"DELETE FROM audit_log WHERE id = {last}")
    with Store(db, warn_audit=False) as s:
        s.record_audit(who="hipfrac-cli", what="export")  # links to the head, i.e. to the deleted row
        new = s.audit_log()[-1].id
    code, out = _verify(db, capsys)
    assert code == 1 and out["problems"][0]["row"] == new and out["problems"][0]["problem"] == "row missing"


def test_a_withdrawn_assessment_is_an_audit_row(db, capsys):
    with Store(db) as s:
        key = s.add_patient("P-w")
        aid = s.add_assessment({"case_hash": "f" * 64, "fe": {}, "loads": {}}, patient_key=key)
        s.withdraw_assessment(aid)
        assert s.history(key) == []
        row = s.audit_log()[-1]
        assert (row.what, row.new_value, row.case_hash) == ("assessment withdrawn", {"assessment_id": aid}, "f" * 64)
    assert _verify(db, capsys)[0] == 0


def test_a_migrated_old_store_verifies_clean_with_its_pseudonyms(db, capsys):
    from sqlalchemy import insert

    from hipfrac_core.store import keys as kf
    from hipfrac_core.store.schema import metadata_for

    eng = make_engine(db)
    t = metadata_for(3).tables
    with eng.begin() as c:  # a schema-3 store as hipfrac wrote it, with audit rows (no hash columns yet)
        mg.create_schema(c, version=3)
        settings = mg.read_settings(c)
        c.execute(insert(t["audit_log"]), [
            {"who": "dr.old", "at_utc": mg.utc_now(), "what": "review saved: accepted", "software_version": "0.0"},
            {"who": "hipfrac-cli", "at_utc": mg.utc_now(), "what": "export", "software_version": "0.0",
             "new_value_json": '{"items": 1}'}])
    eng.dispose()
    key = kf.KeySource().load(settings[mg.STORE_ID_KEY], settings[mg.KEY_CHECK_KEY])
    assert key is not None
    with Store(db) as s:  # migrates 3 -> the current schema
        assert s.audit_problem is None
        log = s.audit_log()
        assert [(a.who, a.what) for a in log[:2]] == [("dr.old", "review saved: accepted"), ("hipfrac-cli", "export")]
        assert log[0].os_user is None and log[-1].what == "schema upgraded" and log[-1].os_user
        assert s.patient_key("PID-1") == kf.pseudonym(key, "PID-1")  # old pseudonyms untouched
    code, out = _verify(db, capsys)
    assert code == 0 and out["audit_rows"] == 3
    # and the migration put the triggers back: the migrated rows are append-only again
    from sqlalchemy.exc import DBAPIError
    with pytest.raises(DBAPIError):
        _raw(db, "UPDATE audit_log SET who = 'x'")
