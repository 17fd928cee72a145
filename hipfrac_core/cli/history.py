"""``hipfrac history PATIENT_KEY``: a patient's stored assessments by visit date (case store).

Prints one line per assessment (visit date, neck aBMD, T-score, FRI per ROI
of the subject-specific case, impact force, case hash), or with ``--json``
one object: ``{"ok", "patient_key", "assessments": [...]}``, each assessment
a :meth:`Store.history` row (``visit_date`` YYYY-MM-DD, ``neck_abmd_g_cm2``
g/cm^2, ``fri`` per load case and ROI, ``loads`` per load case in N) plus
``t_score`` (SD) and ``impact_force_N`` (N, the subject-specific case's
peak impact force) -- see :func:`visit_rows`, which the report's trend and
the GUI read too.  The
patient is the pseudonymous key the store uses (``hipfrac qa add`` prints
it); ``--patient-id`` derives it from a DICOM Patient ID with the store's
salt (the ID is not stored).

The lead registers this module in :mod:`hipfrac_core.cli` (``SUBCOMMANDS``).
"""
from __future__ import annotations

import argparse
import json

from hipfrac_core.cli.common import emit_json

__all__ = ["register", "run", "visit_rows", "record_assessment", "dicom_patient_id"]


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

    t = store.tables["assessments"]
    with store.engine.connect() as conn:
        got = conn.execute(select(t.c.id, t.c.report_json).where(t.c.patient_key == patient_key)).all()
    out: dict[int, float | None] = {}
    for aid, text in got:
        ts = ((json.loads(text) if text else {}).get("bmd") or {}).get("t_score") or {}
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


def record_assessment(store, a, *, patient_key: str | None = None, patient_id: str | None = None) -> tuple[str, int]:
    """Add assessment ``a`` (its hip scan, its visit date) to a patient's record; return ``(key, assessment id)``.

    The patient is ``patient_key``, else the keyed hash of ``patient_id``
    (the DICOM Patient ID; not stored, :meth:`Store.add_patient`).  The visit
    date is the hip scan's acquisition date (None when it has none).  Shared
    by ``hipfrac assess --db`` and the GUI's export.
    """
    key = store.add_patient(patient_key) if patient_key is not None else store.add_patient(patient_id=patient_id)
    scan = store.add_scan(key, a.hip_image)
    date = (a.hip_image.provenance.details or {}).get("acquisition_date")
    return key, store.add_assessment(a, patient_key=key, scan_id=scan, visit_date=date)


def register(sub) -> None:
    p = sub.add_parser("history", help="a patient's stored assessments by visit date",
                       description="List a patient's assessments in the case store by visit date.")
    p.add_argument("patient_key", nargs="?", default=None, metavar="PATIENT_KEY")
    p.add_argument("--patient-id", default=None, help="derive the key from this DICOM Patient ID instead")
    p.add_argument("--db", default="./hipfrac.sqlite", metavar="PATH|URL",
                   help="case store: a SQLite file (default ./hipfrac.sqlite) or a postgresql:// URL")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hipfrac_core.errors import InputError
    from hipfrac_core.store import Store

    if (args.patient_key is None) == (args.patient_id is None):
        raise InputError("give either PATIENT_KEY or --patient-id (one of the two)")
    with Store(args.db) as store:
        key = args.patient_key or store.patient_key(args.patient_id)
        rows = visit_rows(store, key)
    if args.json:
        emit_json({"ok": True, "patient_key": key, "assessments": rows})
        return 0
    if not rows:
        print(f"no assessments stored for patient {key}")
        return 0
    for r in rows:
        fri = (r["fri"] or {}).get("subject_specific") or {}
        fri_txt = ", ".join(f"{k} {v:.2f}" for k, v in sorted(fri.items())) or "no FRI"
        abmd = "-" if r["neck_abmd_g_cm2"] is None else f"{r['neck_abmd_g_cm2']:.3f} g/cm^2"
        tsc = "-" if r["t_score"] is None else f"{r['t_score']:.1f} SD"
        force = "-" if r["impact_force_N"] is None else f"{r['impact_force_N']:.0f} N"
        print(f"{r['visit_date'] or 'no date':10s}  neck aBMD {abmd:14s}  T-score {tsc:8s}  FRI {fri_txt}  "
              f"impact force {force}  case {r['case_hash'][:12]}")
    return 0
