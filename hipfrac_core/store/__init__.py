"""The case store (issue 14): patients, scans, assessments, segmentations under review, an append-only audit log.

SQLite file (default ``./hipfrac.sqlite``) or PostgreSQL (``postgresql://``);
see :mod:`.store` for what it promises, :mod:`.schema` for the tables,
:mod:`.migrations` for upgrading an older store and :mod:`.keys` for the
pseudonymisation key, which is kept outside the database (issue 21).
"""
from hipfrac_core.store.engine import DEFAULT_DB, database_url, make_engine
from hipfrac_core.store.schema import ITEM_STATUSES, REVIEW_STATUSES, SCHEMA_VERSION
from hipfrac_core.store.store import SYSTEM_USER, AuditEntry, ConflictError, ReviewItem, Store, StoreError

__all__ = ["Store", "StoreError", "ConflictError", "ReviewItem", "AuditEntry", "SCHEMA_VERSION",
           "REVIEW_STATUSES", "ITEM_STATUSES", "DEFAULT_DB", "SYSTEM_USER", "database_url", "make_engine"]
