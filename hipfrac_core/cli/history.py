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
key (``--key-file``; the ID is not stored).
"""
from __future__ import annotations

import argparse

from hipfrac_core.cli.common import add_key_file_option, emit_json

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("history", help="a patient's stored assessments by visit date",
                       description="List a patient's assessments in the case store by visit date.")
    p.add_argument("patient_key", nargs="?", default=None, metavar="PATIENT_KEY")
    p.add_argument("--patient-id", default=None, help="derive the key from this DICOM Patient ID instead")
    p.add_argument("--db", default="./hipfrac.sqlite", metavar="PATH|URL",
                   help="case store: a SQLite file (default ./hipfrac.sqlite) or a postgresql:// URL")
    add_key_file_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hipfrac_core.errors import InputError
    from hipfrac_core.store import Store  # SQLAlchemy: only when the command runs
    from hipfrac_core.store.visits import visit_rows

    if (args.patient_key is None) == (args.patient_id is None):
        raise InputError("give either PATIENT_KEY or --patient-id (one of the two)")
    with Store(args.db, key_file=args.key_file) as store:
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
