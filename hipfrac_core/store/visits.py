"""A patient's visits in the case store: filing an assessment, reading the visits back, the key's source.

Shared by ``hipfrac assess --db``, ``hipfrac history`` and the GUI's patient
history (:mod:`hipapp.history`), so all three file and read a visit the same
way.  Units: neck aBMD g/cm^2, T-score SD, forces N; dates YYYY-MM-DD.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["dicom_patient_id", "visit_rows", "record_assessment", "file_visit", "FiledVisit"]


def dicom_patient_id(source) -> str | None:
    """The DICOM Patient ID of an image file (a path, or its bytes), or None (not DICOM, or no ID).

    Read for the store's keyed hash only: the ID is never kept.
    """
    import io

    import pydicom
    from pydicom.errors import InvalidDicomError

    src = io.BytesIO(source) if isinstance(source, (bytes, bytearray)) else source
    try:
        ds = pydicom.dcmread(src, stop_before_pixels=True, specific_tags=["PatientID"])
    except (InvalidDicomError, OSError, ValueError, TypeError, EOFError):
        return None  # not a DICOM file: no Patient ID to derive a key from
    pid = str(ds.get("PatientID", "") or "").strip()
    return pid or None


def _stored_t_scores(store, patient_key: str) -> dict[int, float | None]:
    """assessment id -> femoral-neck T-score (SD) of the stored report (``bmd.t_score.value``).

    ``Store.history`` rows do not carry the T-score; the stored
    (de-identified) report does.  Read here, not recomputed: the reference
    population is an option of the case.
    """
    from sqlalchemy import select

    from hipfrac_core.store.guard import store_errors
    from hipfrac_core.store.records import loads

    t = store.tables["assessments"]

    def read():
        with store.engine.connect() as conn:
            return conn.execute(select(t.c.id, t.c.report_json).where(t.c.patient_key == patient_key)).all()

    got = store_errors(store._db, read)  # a database error here is one line too (as in Store's own methods)
    out: dict[int, float | None] = {}
    for aid, text in got:
        ts = (((loads(text) if text else None) or {}).get("bmd") or {}).get("t_score") or {}
        out[int(aid)] = ts.get("value")
    return out


def visit_rows(store, patient_key: str) -> list[dict]:
    """A patient's assessments by visit date: :meth:`Store.history` rows plus ``t_score`` and ``impact_force_N``.

    ``t_score`` (SD) comes from the stored report; ``impact_force_N`` (N) is
    the subject-specific load case's peak impact force (``loads``).  Visit
    dates are YYYY-MM-DD (the store's).
    """
    rows = store.history(patient_key)
    ts = _stored_t_scores(store, patient_key) if any("t_score" not in r for r in rows) else {}
    out = []
    for r in rows:
        force = ((r.get("loads") or {}).get("subject_specific") or {}).get("impact_force_N")
        out.append({**r, "t_score": r["t_score"] if "t_score" in r else ts.get(int(r["id"])),
                    "impact_force_N": force})
    return out


@dataclass(frozen=True)
class FiledVisit:
    """A visit in the case store: the patient's key, the stored assessment's id, whether this call added it."""

    patient_key: str
    assessment_id: int
    new: bool
    visits: int

    def to_dict(self) -> dict[str, Any]:
        return {"patient_key": self.patient_key, "assessment_id": self.assessment_id, "new": self.new,
                "visits": self.visits}


def file_visit(store, a, *, patient_key: str | None = None, patient_id: str | None = None) -> FiledVisit:
    """File assessment ``a`` in its patient's record once per case hash (the same inputs are one visit).

    The patient is ``patient_key``, else the keyed hash of ``patient_id``
    (the DICOM Patient ID; not stored, :meth:`Store.add_patient`).  The visit
    date is the hip scan's acquisition date (None when it has none).  When the
    patient's record already holds an assessment with ``a.case_hash`` that one
    is returned with ``new=False`` and nothing is written.
    """
    key = store.add_patient(patient_key) if patient_key is not None else store.add_patient(patient_id=patient_id)
    rows = store.history(key)
    for r in rows:
        if r["case_hash"] == a.case_hash:
            return FiledVisit(key, int(r["id"]), False, len(rows))
    scan = store.add_scan(key, a.hip_image)
    date = (a.hip_image.provenance.details or {}).get("acquisition_date")
    aid = store.add_assessment(a, patient_key=key, scan_id=scan, visit_date=date)
    return FiledVisit(key, aid, True, len(rows) + 1)


def record_assessment(store, a, *, patient_key: str | None = None, patient_id: str | None = None) -> tuple[str, int]:
    """``(key, assessment id)`` of :func:`file_visit` (kept for callers that need no more)."""
    v = file_visit(store, a, patient_key=patient_key, patient_id=patient_id)
    return v.patient_key, v.assessment_id
