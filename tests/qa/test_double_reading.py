"""Double reading with adjudication (issue 21) on SQLite and PostgreSQL: each reader's decision is kept as theirs."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.cohort.reviews import ReviewDecision
from hipfrac_core.errors import ConflictError, InputError
from hipfrac_core.store import Store
from hipfrac_core.store.decisions import TOLERANCE_PX
from tests.store import conftest as _engines

# the store tests' engines (SQLite and a throwaway PostgreSQL server): one definition for both folders
pg_server, pg_url, db = _engines.pg_server, _engines.pg_url, _engines.db

AUTO = {"head_center_px": [50.0, 40.0], "head_radius_px": 20.0}


def _item(s: Store):
    key = s.add_patient("P-double")
    scan = s.add_scan(key, "a" * 64, kind="hip")
    return s.add_segmentation(scan, AUTO, {"priority": 0.5}, case_hash="c" * 64)


def test_readers_who_agree_give_the_effective_decision(db):
    with Store(db) as s:
        item = _item(s)
        s.save_review(item, reviewer="dr.a", status="corrected", value={"head_circle": [52.0, 40.0, 21.0]})
        # opened before dr.a saved: dr.b's decision is still saved, beside dr.a's, not refused or over it
        got = s.save_review(item, reviewer="dr.b", status="corrected",
                            value={"head_circle": [52.0 + TOLERANCE_PX / 2, 40.0, 21.0 + TOLERANCE_PX / 2]})
        assert (got.status, got.value, got.reviewer) == ("corrected", {"head_circle": [52.0, 40.0, 21.0]},
                                                         "dr.a, dr.b")
        assert [(d["reviewer"], d["status"]) for d in s.reader_decisions(item.id)] == [
            ("dr.a", "corrected"), ("dr.b", "corrected")]
        other = s.add_segmentation(item.scan_id, AUTO, {"priority": 0.1})
        s.save_review(other, reviewer="dr.a", status="accepted")
        # an accept keeps the automatic circle: a correction within the tolerance of it agrees
        got = s.save_review(other, reviewer="dr.b", status="corrected", value={"head_circle": [51.0, 41.0, 21.0]})
        assert got.status == "accepted" and ReviewDecision.from_item(got).rejected is False


def test_readers_who_disagree_make_a_disputed_item_the_cohort_skips(db, capsys):
    with Store(db) as s:
        item = _item(s)
        s.save_review(item, reviewer="dr.a", status="accepted")
        got = s.save_review(item, reviewer="dr.b", status="corrected",
                            value={"head_circle": [50.0 + TOLERANCE_PX + 1, 40.0, 20.0]})
        assert got.status == "disputed" and got.value is None
        assert [i.id for i in s.queue(status="disputed")] == [item.id]
        decision = ReviewDecision.from_item(s.latest_review(got.patient_key, "a" * 64))
        assert decision.rejected and decision.case_part() == {"status": "disputed"}
        reason = decision.rejection_reason()
        assert reason.startswith("segmentation disputed (readers disagree: dr.a accepted; dr.b corrected")
        assert f"hipfrac qa review {item.id} --adjudicate" in reason
        # dr.a's decision is still dr.a's
        assert [(d["reviewer"], d["status"]) for d in s.reader_decisions(item.id)] == [
            ("dr.a", "accepted"), ("dr.b", "corrected")]
    assert hipfrac(["qa", "queue", "--db", db, "--status", "disputed"]) == 0
    assert "disputed" in capsys.readouterr().out
    assert hipfrac(["qa", "status", "--db", db, "--json"]) == 0
    assert '"disputed": 1' in capsys.readouterr().out


def test_an_adjudicator_decides_a_disputed_item_with_an_audit_row(db, capsys):
    with Store(db) as s:
        item = _item(s)
        s.save_review(item, reviewer="dr.a", status="accepted")
        with pytest.raises(InputError, match="is not disputed"):  # nothing to adjudicate while readers agree
            s.save_review(item, reviewer="dr.c", status="rejected", adjudicate=True)
        s.save_review(item, reviewer="dr.b", status="rejected", comment="motion")
    assert hipfrac(["qa", "review", str(item.id), "--db", db, "--reviewer", "dr.c", "--reject", "pelvis hides it",
                    "--adjudicate"]) == 0
    assert "dr.c's adjudication (rejected) saved; the item is rejected" in capsys.readouterr().out
    with Store(db) as s:
        now = s.open_review(item.id)
        assert (now.status, now.reviewer, now.comment) == ("rejected", "dr.c", "pelvis hides it")
        row = s.audit_log(review_item_id=item.id)[-1]
        assert (row.who, row.what) == ("dr.c", "adjudicated: rejected") and row.os_user and row.host
        # a reader changing their mind later does not overturn the adjudication
        s.save_review(s.open_review(item.id), reviewer="dr.b", status="accepted")
        assert s.open_review(item.id).status == "rejected"
        assert s.decisions(item.id) == [("accepted", None, "dr.a"), ("rejected", None, "dr.b"),
                                        ("accepted", None, "dr.b")]
        assert s.verify_audit() == []


def test_a_reviewer_re_saving_from_a_stale_version_is_refused(db, capsys):
    with Store(db) as s:
        item = _item(s)
        s.save_review(item, reviewer="dr.a", status="accepted")  # version 2
        s.save_review(s.open_review(item.id), reviewer="dr.b", status="accepted")  # version 3: not dr.a's
    # dr.a named version 1 (before their own save): refused; dr.b's save in between alone would not be
    assert hipfrac(["qa", "review", str(item.id), "--db", db, "--reviewer", "dr.a", "--reject", "blur",
                    "--version", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "saved by dr.a" in err and "named with --version" in err
    assert "after you opened it" not in err  # the script opened nothing
    assert hipfrac(["qa", "review", str(item.id), "--db", db, "--reviewer", "dr.a", "--reject", "blur",
                    "--version", "2"]) == 0
    with Store(db) as s:
        mine = [d for d in s.reader_decisions(item.id) if d["reviewer"] == "dr.a"]
        assert [(d["status"], d["comment"]) for d in mine] == [("rejected", "blur")]
        assert s.open_review(item.id).status == "disputed"
        with pytest.raises(ConflictError, match="after you opened it"):  # an item opened through the API
            s.save_review(item, reviewer="dr.a", status="accepted")


def test_50_concurrent_saves_by_distinct_reviewers_keep_50_decisions(db):
    with Store(db) as s:
        item = _item(s)  # every reader saves from the item as it was opened before anyone saved

        def save(k: int):
            return s.save_review(item, reviewer=f"dr.{k:02d}", status="accepted", value={"k": k})

        with ThreadPoolExecutor(max_workers=8) as pool:
            list(pool.map(save, range(50)))
        decisions = s.reader_decisions(item.id)
        assert sorted(d["reviewer"] for d in decisions) == [f"dr.{k:02d}" for k in range(50)]
        assert sorted(d["item_version"] for d in decisions) == list(range(2, 52))  # each save one version
        now = s.open_review(item.id)
        assert now.version == 51 and now.status == "accepted"
        assert len([a for a in s.audit_log(review_item_id=item.id)]) == 50
        assert s.verify_audit() == []  # 50 appenders at once still make one unbroken chain
