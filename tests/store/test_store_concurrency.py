"""Two processes reviewing the same items at once: every save lands, none overwrites another (double reading)."""
from __future__ import annotations

import multiprocessing as mp

from hipfrac_core.store import ConflictError, Store

N_ITEMS = 50


def _reviewer(db: str, name: str, item_ids: list[int], start, out) -> None:
    """Save one review of every item (reopening on a conflict); report (saves, conflicts met)."""
    store = Store(db)
    start.wait(60)
    saves = conflicts = 0
    for k, item_id in enumerate(item_ids):
        while True:
            item = store.open_review(item_id)
            try:
                store.save_review(item, reviewer=name, status="accepted", value={"by": name, "k": k})
                saves += 1
                break
            except ConflictError:  # only a save of one's own since can refuse: never met here
                conflicts += 1
    store.close()
    out.put((name, saves, conflicts))


def test_two_processes_save_50_reviews_each_and_lose_none(db):
    with Store(db) as s:
        key = s.add_patient("P-conc")
        scan = s.add_scan(key, "d" * 64, kind="hip")
        ids = [s.add_segmentation(scan, {"head_radius_px": 9.0}, {"priority": k / N_ITEMS}).id
               for k in range(N_ITEMS)]
    ctx = mp.get_context("spawn")
    start, out = ctx.Barrier(2), ctx.Queue()
    # the two walk the items in opposite orders, so that they meet on the same item mid-way
    procs = [ctx.Process(target=_reviewer, args=(db, "dr.a", ids, start, out)),
             ctx.Process(target=_reviewer, args=(db, "dr.b", ids[::-1], start, out))]
    for p in procs:
        p.start()
    results = {name: (saves, conflicts) for name, saves, conflicts in (out.get(timeout=300) for _ in procs)}
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert results["dr.a"] == results["dr.b"] == (N_ITEMS, 0)  # the other reader's save refuses nothing
    with Store(db) as s:
        log = [a for a in s.audit_log() if a.what.startswith("review saved")]
        assert len(log) == 2 * N_ITEMS
        assert sorted(a.who for a in log).count("dr.a") == N_ITEMS
        # every item went through exactly two saves: version 1 -> 3, nothing overwritten silently
        items = s.queue(status=None)
        assert sorted(i.version for i in items) == [3] * N_ITEMS
        per_item = {}
        for a in log:
            per_item.setdefault(a.review_item_id, set()).add(a.who)
        assert all(v == {"dr.a", "dr.b"} for v in per_item.values()) and len(per_item) == N_ITEMS
        # both readers accepted: the item's decision is the agreed one, each reader's own value kept as theirs
        assert all(i.status == "accepted" for i in items)
        for i in items:
            assert {d["reviewer"]: d["value"]["by"] for d in s.reader_decisions(i.id)} == {"dr.a": "dr.a",
                                                                                            "dr.b": "dr.b"}
        assert s.verify_audit() == []
