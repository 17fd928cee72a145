"""Schema versions of the case store and the migrations between them.

A store records every schema version applied to it in ``schema_version``;
its version is the largest.  A newer hipfrac opening an older store applies
the missing migrations in order, each in one transaction with its
``schema_version`` row (so a failed migration leaves the store as it was).
A store newer than this hipfrac is refused: an older program must not write
into tables it does not know.

Migrations
----------
1 -> 2
    ``review_items.comment`` (the reviewer's free-text note) and the
    ``measurements`` table (reviewer measurements for inter-reader
    agreement).
"""
from __future__ import annotations

import datetime as _dt
import secrets
from typing import Callable

from sqlalchemy import DDL, Connection, insert, inspect, select
from sqlalchemy import func as sa_func

from hipfrac_core._version import __version__
from hipfrac_core.store.schema import SCHEMA_VERSION, metadata_for

__all__ = ["MIGRATIONS", "SALT_KEY", "create_schema", "current_version", "upgrade", "utc_now"]

#: settings key of the patient-key HMAC salt.
SALT_KEY = "patient_key_salt"


def utc_now() -> str:
    """The current UTC time as ISO 8601 text (microseconds, ``+00:00``)."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="microseconds")


def current_version(conn: Connection) -> int | None:
    """Schema version of the store behind ``conn`` (None: an empty database, no store yet)."""
    if not inspect(conn).has_table("schema_version"):
        return None
    t = metadata_for(1).tables["schema_version"]
    return conn.execute(select(sa_func.max(t.c.version))).scalar_one_or_none()


def _mark(conn: Connection, version: int) -> None:
    t = metadata_for(1).tables["schema_version"]
    conn.execute(insert(t).values(version=version, applied_utc=utc_now(), software_version=__version__))


def create_schema(conn: Connection, version: int = SCHEMA_VERSION) -> None:
    """Create an empty store of schema ``version`` (tables, triggers, salt, version row) in ``conn``.

    ``version`` below :data:`SCHEMA_VERSION` makes an older store (tests of
    the migrations do this).
    """
    md = metadata_for(version)
    md.create_all(conn)
    conn.execute(insert(md.tables["settings"]).values(key=SALT_KEY, value=secrets.token_hex(32)))
    for v in range(1, version + 1):
        _mark(conn, v)


def _v1_to_v2(conn: Connection) -> None:
    conn.execute(DDL("ALTER TABLE review_items ADD COLUMN comment TEXT"))
    metadata_for(2).tables["measurements"].create(conn)


#: target version -> the function that brings a store of the version before to it.
MIGRATIONS: dict[int, Callable[[Connection], None]] = {2: _v1_to_v2}


def upgrade(conn: Connection, target: int = SCHEMA_VERSION) -> list[int]:
    """Apply the migrations from the store's version up to ``target``; return the versions applied.

    Raises ``ValueError`` when the store is newer than ``target`` or is not a store.
    """
    have = current_version(conn)
    if have is None:
        raise ValueError("the database holds no hipfrac store (no schema_version table)")
    if have > target:
        raise ValueError(f"the store is schema version {have}, newer than this hipfrac's {target}")
    done = []
    for v in range(have + 1, target + 1):
        MIGRATIONS[v](conn)
        _mark(conn, v)
        done.append(v)
    return done
