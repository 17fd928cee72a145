"""Double reading (schema 5): each reader's decision is their own; the item's effective decision is the agreed one.

A save writes the reviewer's row of ``review_decisions`` (one per item,
reviewer and role) and then recomputes the item's effective decision into
``review_items`` (:func:`effective`):

* no reader has decided: ``open``;
* one reader, or readers who agree: that decision (the first reader's value);
* readers who disagree: ``disputed`` -- the cohort skips the scan, with the
  reason, until an adjudicator decides (role ``adjudicator``: their decision
  is then the item's, whatever the readers say).

Two decisions agree when both reject, or both keep the segmentation
(accepted or corrected) with the same head circle and neck region within
:data:`TOLERANCE_PX` (an accept keeps the automatic head circle).  Why 2 px:
two readers placing the same head circle by hand differ by a pixel or so
(the circle is dragged on a screen scaled to fit the scan), while at
0.3-0.5 mm/px a 2 px shift of the centre or the radius is 0.6-1 mm, about
2-4 % of a femoral-head radius -- beyond that the readers saw a different
head edge, which is a disagreement a third reader should settle.

A reviewer never replaces another reviewer's decision: the version a save
names is checked against the reviewer's *own* last save (a stale window of
the same reviewer is refused), not against other readers' saves.  Saves of
one item queue on its row (``SELECT ... FOR UPDATE`` on PostgreSQL; SQLite
transactions take the write lock up front), so two readers saving at once
both keep theirs and the effective decision is computed from both.

>>> auto = {"head_center_px": [50.0, 40.0], "head_radius_px": 20.0}
>>> agree(("accepted", None), ("corrected", {"head_circle": [51.0, 41.0, 21.5]}), auto)
True
>>> agree(("accepted", None), ("corrected", {"head_circle": [53.0, 40.0, 20.0]}), auto)
False
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from sqlalchemy import insert, select, update

from hipfrac_core.errors import ConflictError, InputError, StoreError
from hipfrac_core.store.records import automatic_of, dumps, loads

__all__ = ["TOLERANCE_PX", "READER", "ADJUDICATOR", "ADJUDICATED_WHAT", "agree", "effective", "save"]

#: Largest difference (pixels) of head-circle centre distance, radius, or a neck-region end that still agrees.
TOLERANCE_PX = 2.0
READER, ADJUDICATOR = "reader", "adjudicator"
#: ``what`` of an adjudication's audit row (before ": <status>").
ADJUDICATED_WHAT = "adjudicated"

_KEEPS = ("accepted", "corrected")


def _circle(status: str, value: Any, auto: Mapping[str, Any]) -> list[float] | None:
    if status == "corrected" and isinstance(value, Mapping) and value.get("head_circle") is not None:
        return [float(v) for v in value["head_circle"]]
    c, r = auto.get("head_center_px"), auto.get("head_radius_px")
    return None if c is None or r is None else [float(c[0]), float(c[1]), float(r)]


def _region(status: str, value: Any) -> list | None:
    return value.get("neck_region") if status == "corrected" and isinstance(value, Mapping) else None


def agree(a: tuple[str, Any], b: tuple[str, Any], auto: Mapping[str, Any]) -> bool:
    """Whether decisions ``(status, value)`` ``a`` and ``b`` agree (module doc); ``auto``: the automatic values."""
    if (a[0] in _KEEPS) != (b[0] in _KEEPS) or a[0] not in (*_KEEPS, "rejected"):
        return False
    if a[0] == "rejected":
        return b[0] == "rejected"
    ca, cb = _circle(*a, auto), _circle(*b, auto)
    if (ca is None) != (cb is None):
        return False
    if ca is not None and cb is not None and (math.dist(ca[:2], cb[:2]) > TOLERANCE_PX
                                              or abs(ca[2] - cb[2]) > TOLERANCE_PX):
        return False
    ra, rb = _region(*a), _region(*b)
    if (ra is None) != (rb is None):
        return False
    return ra is None or rb is None or all(math.dist(p, q) <= TOLERANCE_PX for p, q in zip(ra, rb))


def _words(d: Mapping[str, Any]) -> str:
    return f"{d['reviewer']} {d['status']}" + (" (with corrections)" if d["status"] == "corrected" else "")


def _names(readers: Sequence[Mapping[str, Any]]) -> str:
    """The readers as ``review_items.reviewer`` holds them (128 characters at most: many readers are counted)."""
    text = ", ".join(r["reviewer"] for r in readers)
    return text if len(text) <= 128 else f"{readers[0]['reviewer'][:80]} and {len(readers) - 1} other readers"


def effective(rows: Sequence[Mapping[str, Any]], auto: Mapping[str, Any]) -> dict[str, Any]:
    """The item's decision from its decision rows (oldest first): status, value, reviewer, comment, time."""
    adj = [r for r in rows if r["role"] == ADJUDICATOR and r["status"] != "open"]
    if adj:
        a = adj[-1]
        return {"status": a["status"], "value_json": a["value_json"], "reviewer": a["reviewer"],
                "comment": a["comment"], "updated_utc": a["updated_utc"]}
    readers = [r for r in rows if r["role"] == READER and r["status"] != "open"]
    if not readers:
        return {"status": "open", "value_json": None, "reviewer": None, "comment": None, "updated_utc": None}
    first, last = readers[0], max(readers, key=lambda r: r["updated_utc"])
    if all(agree((first["status"], loads(first["value_json"])), (r["status"], loads(r["value_json"])), auto)
           for r in readers[1:]):
        # the first reader's own value, not an average: every correction saved was checked on its scan, a mean
        # of two never was
        return {"status": first["status"], "value_json": first["value_json"],
                "reviewer": _names(readers), "comment": first["comment"],
                "updated_utc": last["updated_utc"]}
    return {"status": "disputed", "value_json": None, "reviewer": _names(readers),
            "comment": "readers disagree: " + "; ".join(_words(r) for r in readers), "updated_utc": last["updated_utc"]}


def _refusal(item, reviewer: str, own: Mapping[str, Any], basis: str) -> ConflictError:
    """The refusal of a save older than the reviewer's own last one, worded for how the version was named."""
    when = f"{own['updated_utc']} UTC"
    if basis == "given":
        text = (f"review item {item.id} was saved by {reviewer} at {when} as version {own['item_version']}, after "
                f"version {item.version} named with --version; nothing was saved -- see the item with "
                "`hipfrac qa queue --status all` and name the version it shows")
    elif basis == "read":
        text = (f"review item {item.id} was saved by {reviewer} (in another process) at {when} while this command "
                f"was saving it; nothing was saved -- run the command again to replace that decision")
    else:
        text = (f"review item {item.id} was saved by {reviewer} at {when} after you opened it (your version "
                f"{item.version}, now {own['item_version']}); nothing was saved -- reopen the item to see that "
                "decision")
    return ConflictError(text, item_id=item.id, other_reviewer=reviewer, other_time_utc=own["updated_utc"],
                         current_version=int(own["item_version"]))


def save(store, item, *, reviewer: str, status: str, value: Any, comment: str | None, what: str, now: str,
         adjudicate: bool = False, basis: str = "opened") -> None:
    """Save ``reviewer``'s decision on ``item`` (as opened) and the item's effective decision; one audit row.

    ``basis`` words a refusal: "opened" (an item the caller opened),
    "given" (a version named on the command line), "read" (a version the
    command read itself a moment before).
    """
    ri, seg, rd = store.tables["review_items"], store.tables["segmentations"], store.tables["review_decisions"]
    role = ADJUDICATOR if adjudicate else READER
    with store.engine.begin() as conn:
        cur = conn.execute(select(ri.c.version, ri.c.status).where(ri.c.id == item.id).with_for_update()).first()
        if cur is None:
            raise StoreError(f"no review item {item.id} in the store")
        rows = [dict(r) for r in conn.execute(select(rd).where(rd.c.review_item_id == item.id).order_by(rd.c.id))
                .mappings()]
        own = next((r for r in rows if r["reviewer"] == reviewer and r["role"] == role), None)
        if own is not None and int(own["item_version"]) > item.version:
            raise _refusal(item, reviewer, own, basis)
        if adjudicate and cur.status != "disputed" and not any(r["role"] == ADJUDICATOR for r in rows):
            raise InputError(f"review item {item.id} is not disputed (it is {cur.status}); --adjudicate decides "
                             "only between readers who disagree")
        version = int(cur.version) + 1
        mine = {"status": status, "value_json": dumps(value), "comment": comment, "item_version": version,
                "updated_utc": now}
        if own is None:
            conn.execute(insert(rd).values(review_item_id=item.id, reviewer=reviewer, role=role, **mine))
            rows.append({"reviewer": reviewer, "role": role, **mine})
        else:
            conn.execute(update(rd).where(rd.c.id == own["id"]).values(**mine))
            own.update(mine)
        g = loads(conn.execute(select(seg.c.geometry_json).where(seg.c.id == item.segmentation_id)).scalar_one())
        auto = automatic_of(g)
        conn.execute(update(ri).where(ri.c.id == item.id).values(version=version, **effective(rows, auto)))
        store._audit(conn, who=reviewer, what=f"{ADJUDICATED_WHAT if adjudicate else what}: {status}",
                     review_item_id=item.id, automatic=auto, new=value, case_hash=item.case_hash, at=now)
