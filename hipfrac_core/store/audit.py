"""The tamper-evident audit log (schema 4): a hash chain over ``audit_log``, its head, and its check.

Every audit row holds ``prev_hash`` (the previous row's ``row_hash``; the
first row's is :data:`GENESIS`) and its own ``row_hash``::

    row_hash = sha256(prev_hash || canonical_json(row fields))

where the fields are those of :data:`CHAIN_FIELDS` exactly as stored (text
columns as text, so both engines hash the same bytes) in sorted-key,
compact JSON.  The ``id`` is not hashed: PostgreSQL hands out ids before the
row is written, and the chain itself fixes each row's place.  The chain's
head (rows, last id, last hash) is kept in ``settings`` and moved in the
transaction that appends, so deleting rows at the end of the log -- which
leaves the rest of the chain whole -- is found too.

What the chain finds: a row whose content was edited ("content changed"),
a row deleted from the middle or the end ("row missing"), a row written
outside hipfrac (no hash: "content changed") and a missing or disabled
append-only trigger ("trigger missing").  What it cannot find: someone
with write access who rewrites every hash from the edited row to the head
(the chain is not keyed; README).  The append-only triggers are the first
line of defence, the chain shows when they were bypassed.

Appending takes the head row ``FOR UPDATE`` (PostgreSQL; SQLite
transactions already take the write lock up front, :mod:`.engine`), so two
processes appending at once cannot both link to the same previous row.

>>> h = row_hash(GENESIS, {"who": "dr.a", "what": "review saved: accepted"})
>>> len(h), h == row_hash(GENESIS, {"what": "review saved: accepted", "who": "dr.a"})
(64, True)
"""
from __future__ import annotations

import functools
import getpass
import hashlib
import json
import socket
from dataclasses import dataclass
from typing import Any, Mapping

from sqlalchemy import Connection, insert, select, update
from sqlalchemy import func as sa_func
from sqlalchemy import text as sa_text

from hipfrac_core.errors import StoreError
from hipfrac_core.store.records import new_id
from hipfrac_core.store.schema import AUDIT_TRIGGERS, audit_trigger_ddl, metadata_for

__all__ = ["GENESIS", "HEAD_KEY", "CHAIN_FIELDS", "Problem", "os_identity", "canonical", "row_hash", "append",
           "initial_head", "rechain", "missing_triggers", "verify", "quick_check"]

#: ``prev_hash`` of the first row.
GENESIS = "0" * 64
#: ``settings`` key of the chain's head.
HEAD_KEY = "audit_head"
#: The columns a row's hash covers (all but ``id``, ``prev_hash`` -- hashed as the prefix -- and ``row_hash``).
CHAIN_FIELDS = ("who", "at_utc", "what", "review_item_id", "automatic_value_json", "new_value_json",
                "software_version", "case_hash", "os_user", "host")


@dataclass(frozen=True)
class Problem:
    """What is wrong with the audit log: the row (None: not one row), the kind, and plain words."""

    row_id: int | None
    kind: str
    detail: str

    def words(self) -> str:
        return f"row {self.row_id}: {self.kind}: {self.detail}" if self.row_id is not None \
            else f"{self.kind}: {self.detail}"

    def to_dict(self) -> dict[str, Any]:
        return {"row": self.row_id, "problem": self.kind, "detail": self.detail}


@functools.lru_cache(maxsize=1)
def os_identity() -> tuple[str | None, str | None]:
    """(OS user, host name) of this process, recorded beside the typed reviewer name (None: not known)."""
    try:
        user: str | None = getpass.getuser()
    except (KeyError, OSError):  # no login name in the environment and no passwd entry (some containers)
        user = None
    try:
        host: str | None = socket.gethostname() or None
    except OSError:
        host = None
    return user, host


def canonical(fields: Any) -> bytes:
    """The bytes a row's hash covers: :data:`CHAIN_FIELDS` of ``fields`` as sorted, compact UTF-8 JSON."""
    return json.dumps({k: fields.get(k) for k in CHAIN_FIELDS}, sort_keys=True, separators=(",", ":"),
                      ensure_ascii=False).encode("utf-8")


def row_hash(prev_hash: str, fields: Any) -> str:
    """``sha256(prev_hash || canonical(fields))`` as hex."""
    return hashlib.sha256(prev_hash.encode("ascii") + canonical(fields)).hexdigest()


@functools.lru_cache(maxsize=1)
def _tables():
    # built once: a fresh MetaData per append would cost more than the append (and defeat the statement cache)
    t = metadata_for(4).tables
    return t["audit_log"], t["settings"]


def initial_head() -> str:
    """The ``settings`` value of an empty chain's head."""
    return json.dumps({"rows": 0, "last_id": None, "hash": GENESIS})


def _head(conn: Connection, *, lock: bool = False) -> dict | None:
    _, st = _tables()
    q = select(st.c.value).where(st.c.key == HEAD_KEY)
    text = conn.execute(q.with_for_update() if lock else q).scalar_one_or_none()
    return None if text is None else json.loads(text)


def append(conn: Connection, fields: Mapping[str, Any]) -> int:
    """Append one audit row (``fields``: the columns of :data:`CHAIN_FIELDS` but ``os_user``/``host``); its id.

    The OS user and host are this process's (:func:`os_identity`).  Raises
    :class:`StoreError` when the chain has no head (the settings row was
    deleted): a row appended then could not be checked.
    """
    audit, st = _tables()
    head = _head(conn, lock=True)  # the lock: appenders queue here, each linking to the one before
    if head is None:
        raise StoreError("the store's audit log has no chain head in its settings table (it was deleted); nothing "
                         "was saved -- run `hipfrac qa verify` and restore the store from a backup")
    user, host = os_identity()
    row = {**{k: fields.get(k) for k in CHAIN_FIELDS}, "os_user": user, "host": host}
    # linked to the head, not to the table's last row: rows deleted at the end stay a visible gap
    h = row_hash(head["hash"], row)
    rid = new_id(conn.execute(insert(audit).values(**row, prev_hash=head["hash"], row_hash=h)))
    conn.execute(update(st).where(st.c.key == HEAD_KEY).values(
        value=json.dumps({"rows": int(head["rows"]) + 1, "last_id": rid, "hash": h})))
    return rid


def _drop_triggers(conn: Connection) -> None:
    dialect = conn.dialect.name
    for name in AUDIT_TRIGGERS.get(dialect, ()):
        conn.exec_driver_sql(f"DROP TRIGGER IF EXISTS {name}" + (" ON audit_log" if dialect == "postgresql" else ""))


def rechain(conn: Connection) -> None:
    """Migration 3 -> 4: hash the existing rows in id order, write the head, keep the rows' content as it is.

    The append-only triggers are dropped for the rewrite of the two hash
    columns and created again in the same transaction (a failed migration
    leaves the store as it was).  Old rows have no OS user or host (NULL,
    hashed as such): they were not recorded.
    """
    audit, st = _tables()
    _drop_triggers(conn)
    prev, last, n = GENESIS, None, 0
    for r in conn.execute(select(audit).order_by(audit.c.id)).mappings().all():
        h = row_hash(prev, r)
        conn.execute(update(audit).where(audit.c.id == r["id"]).values(prev_hash=prev, row_hash=h))
        prev, last, n = h, int(r["id"]), n + 1
    for stmt in audit_trigger_ddl(conn.dialect.name):
        conn.exec_driver_sql(stmt)
    conn.execute(insert(st).values(key=HEAD_KEY, value=json.dumps({"rows": n, "last_id": last, "hash": prev})))


def missing_triggers(conn: Connection) -> list[Problem]:
    """The append-only triggers that are missing (or, on PostgreSQL, disabled)."""
    dialect = conn.dialect.name
    expected = AUDIT_TRIGGERS.get(dialect, ())
    if dialect == "sqlite":
        have = {r[0]: True for r in conn.execute(sa_text(
            "SELECT name FROM sqlite_master WHERE type = 'trigger' AND tbl_name = 'audit_log'"))}
    elif dialect == "postgresql":  # 'D': ALTER TABLE ... DISABLE TRIGGER, as good as dropped
        have = {r[0]: r[1] != "D" for r in conn.execute(sa_text(
            "SELECT tgname, tgenabled FROM pg_trigger WHERE tgrelid = 'audit_log'::regclass AND NOT tgisinternal"))}
    else:
        return []
    return [Problem(None, "trigger missing", f"the append-only trigger {name} on audit_log is "
                    + ("disabled" if name in have else "missing") + " (rows could be changed or deleted)")
            for name in expected if not have.get(name)]


def _head_problem(head: dict | None, last: Any) -> Problem | None:
    """Whether the table ends where the chain's head says (rows deleted in the middle break a link instead)."""
    if head is None:
        return Problem(None, "head missing", "the settings table holds no audit chain head (it was deleted)")
    last_id = None if last is None else int(last["id"])
    if last_id == head.get("last_id") and (last is None or last["row_hash"] == head["hash"]):
        return None
    if last_id is None or (head.get("last_id") is not None and last_id < int(head["last_id"])):
        return Problem(head.get("last_id"), "row missing",
                       f"the chain's head is row {head.get('last_id')} but the table ends at "
                       f"{'no row' if last_id is None else f'row {last_id}'}: rows at the end were deleted")
    return Problem(last_id, "content changed", f"the table ends at row {last_id}, not at the chain's head "
                                               f"(row {head.get('last_id')}): a row was written outside hipfrac")


def verify(conn: Connection) -> list[Problem]:
    """Every problem of the audit log: rows in id order (content, links), then the head, then the triggers.

    An empty list: the chain is whole, ends at its head, and the triggers are in place.
    """
    audit, _ = _tables()
    problems: list[Problem] = []
    prev, prev_id, last = GENESIS, None, None
    for r in conn.execute(select(audit).order_by(audit.c.id)).mappings():
        rid = int(r["id"])
        if r["row_hash"] is None or r["prev_hash"] is None:
            problems.append(Problem(rid, "content changed", "the row has no hash (written outside hipfrac)"))
        elif row_hash(r["prev_hash"], r) != r["row_hash"]:
            problems.append(Problem(rid, "content changed", "the row's content does not match its hash "
                                                            "(a field was edited after it was written)"))
        elif r["prev_hash"] != prev:
            where = f"between row {prev_id} and row {rid}" if prev_id is not None else f"before row {rid}"
            problems.append(Problem(rid, "row missing", f"a row {where} was deleted (row {rid} does not follow "
                                                        "from the row before it)"))
        prev, prev_id, last = r["row_hash"] or "", rid, r
    end = _head_problem(_head(conn), last)
    return problems + ([end] if end is not None else []) + missing_triggers(conn)


def quick_check(conn: Connection) -> Problem | None:
    """The check made on every open, in a few queries whatever the log's length; the first problem or None.

    The triggers are there, the row count and the last row match the
    head, and the last row's content matches its hash.  An edit in the
    middle of the chain made with the triggers put back afterwards is found
    only by :func:`verify` (``hipfrac qa verify``).
    """
    trig = missing_triggers(conn)
    if trig:
        return trig[0]
    audit, _ = _tables()
    rows = conn.execute(select(sa_func.count()).select_from(audit)).scalar_one()
    last = conn.execute(select(audit).order_by(audit.c.id.desc()).limit(1)).mappings().first()
    if last is not None and (last["row_hash"] is None or last["prev_hash"] is None
                             or row_hash(last["prev_hash"], last) != last["row_hash"]):
        return Problem(int(last["id"]), "content changed", "the row's content does not match its hash")
    head = _head(conn)
    if head is not None and int(rows) != int(head["rows"]):
        return Problem(None, "row missing" if rows < head["rows"] else "content changed",
                       f"the table holds {rows} rows, the chain's head counts {head['rows']}")
    return _head_problem(head, last)
