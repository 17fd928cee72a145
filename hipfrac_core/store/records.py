"""The rows a case store hands out (review items, audit entries) and how values are kept in its columns.

JSON columns hold sorted, NaN-free JSON (:func:`dumps`); dates are
``YYYY-MM-DD`` (:func:`iso_date`); a stored report carries no visit date
(:func:`without_dates`).  Split from :mod:`.store`, which uses them.
"""
from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass
from typing import Any, Mapping

from sqlalchemy import CursorResult

from hipfrac_core.errors import InputError, StoreError
from hipfrac_core.io_utils import to_jsonable

__all__ = ["ReviewItem", "AuditEntry", "DATE_KEYS", "new_id", "dumps", "loads", "iso_date", "without_dates",
           "automatic_of"]


def new_id(res: CursorResult) -> int:
    """The autoincrement id of the row an INSERT just wrote."""
    pk = res.inserted_primary_key
    if pk is None:
        raise StoreError("the database returned no id for the row just inserted")
    return int(pk[0])


def dumps(value: Any) -> str | None:
    """``value`` as the JSON text of a column (None stays NULL)."""
    return None if value is None else json.dumps(to_jsonable(value), sort_keys=True, allow_nan=False)


def loads(text: str | None) -> Any:
    """A JSON column's value (NULL is None); text that is not JSON is a damaged store (:class:`StoreError`)."""
    if text is None:
        return None
    try:
        return json.loads(text)
    except (json.JSONDecodeError, TypeError) as e:  # hipfrac writes only dumps(): the row was changed outside it
        raise StoreError(f"a value in the case store is not valid JSON ({type(e).__name__}: "
                         f"{str(e).splitlines()[0]}); expected a store as hipfrac wrote it") from None


@dataclass(frozen=True)
class ReviewItem:
    """A segmentation under review as it was when opened (``version`` is what a save checks)."""

    id: int
    segmentation_id: int
    scan_id: int
    status: str
    version: int
    priority: float
    qa_flags: Mapping[str, Any]
    case_hash: str | None
    reviewer: str | None = None
    updated_utc: str | None = None
    value: Any = None
    comment: str | None = None
    patient_key: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "segmentation_id": self.segmentation_id, "scan_id": self.scan_id,
                "status": self.status, "version": self.version, "priority": self.priority,
                "qa_flags": dict(self.qa_flags), "case_hash": self.case_hash, "reviewer": self.reviewer,
                "updated_utc": self.updated_utc, "value": self.value, "comment": self.comment,
                "patient_key": self.patient_key}


@dataclass(frozen=True)
class AuditEntry:
    """One row of the append-only audit log."""

    id: int
    who: str
    at_utc: str
    what: str
    review_item_id: int | None
    automatic_value: Any
    new_value: Any
    software_version: str
    case_hash: str | None
    #: the OS user and host of the process that wrote the row (schema 4; None in older rows)
    os_user: str | None = None
    host: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "who": self.who, "at_utc": self.at_utc, "what": self.what,
                "review_item_id": self.review_item_id, "automatic_value": self.automatic_value,
                "new_value": self.new_value, "software_version": self.software_version,
                "case_hash": self.case_hash, "os_user": self.os_user, "host": self.host}


def iso_date(value: Any, name: str) -> str | None:
    """``YYYY-MM-DD`` from a date, datetime, ISO text or DICOM ``YYYYMMDD`` (None passes)."""
    if value is None or value == "":
        return None
    if isinstance(value, _dt.datetime):
        return value.date().isoformat()
    if isinstance(value, _dt.date):
        return value.isoformat()
    text = str(value).strip()
    for fmt in ("%Y-%m-%d", "%Y%m%d"):
        try:
            return _dt.datetime.strptime(text[:10] if fmt == "%Y-%m-%d" else text[:8], fmt).date().isoformat()
        except ValueError:
            continue
    raise InputError(f"{name} must be a date (YYYY-MM-DD or DICOM YYYYMMDD), got {value!r}")


#: Keys removed from a stored report wherever they occur (the visit date has its own column).
DATE_KEYS = ("acquisition_date", "study_date")


def without_dates(obj: Any) -> Any:
    """``obj`` (plain JSON) without :data:`DATE_KEYS` at any depth.

    >>> without_dates({"inputs": {"hip": {"details": {"acquisition_date": "2026-01-02", "modality": "OT"}}}})
    {'inputs': {'hip': {'details': {'modality': 'OT'}}}}
    """
    if isinstance(obj, dict):
        return {k: without_dates(v) for k, v in obj.items() if k not in DATE_KEYS}
    if isinstance(obj, list):
        return [without_dates(v) for v in obj]
    return obj


def automatic_of(g: Mapping[str, Any] | None) -> dict:
    """The reviewable quantities of a stored geometry (what a review correction replaces)."""
    g = g or {}
    return {k: g.get(k) for k in ("head_center_px", "head_radius_px", "neck_width_mm", "neck_shaft_angle_deg",
                                  "sections_px")}
