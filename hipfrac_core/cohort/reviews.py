"""A cohort row's segmentation review (issue 14): the decision in the case store, as corrections or a rejection.

``hipfrac cohort MANIFEST --db DB`` looks up, in the client and before
dispatch, the newest review of each row's hip scan
(:meth:`hipfrac_core.store.Store.latest_review`: the patient is the
store's keyed hash of the manifest's ``patient_id``, the scan the SHA-256
of the hip file's bytes) and turns it into a :class:`ReviewDecision`:

``corrected``
    the review's value (``{"head_circle": [x_px, y_px, r_px], ...}``,
    pixels of the hip image) becomes the :class:`~hipfrac_core.femur.geometry.Correction`
    objects passed to :func:`hipfrac_core.assessment.assess`;
``accepted``, ``open`` or no review
    the automatic segmentation;
``rejected``
    the patient is not assessed; :meth:`ReviewDecision.rejection_reason`
    says who rejected it, when, and why;
``disputed``
    two readers disagree (:mod:`hipfrac_core.store.decisions`): the patient
    is not assessed until an adjudicator decides (``hipfrac qa review ITEM
    --adjudicate``), and the reason names the readers and their decisions.

The decision is part of the row's identity (:class:`RowCase`): the
corrections through the row's :class:`~hipfrac_core.case.CaseInputs`
(:func:`reviewed_case`: the case ``assess`` computes and hashes), and the
status (accepted, corrected or rejected) through a ``qa_review`` part beside
the case's inputs.  So a re-run after new reviews re-runs exactly the
patients whose decision changed, and :func:`explain_row_difference` says why
("head-circle correction changed").  "Open" and "no review" are the same
case -- the automatic segmentation, not yet reviewed -- so queuing a
cohort's scans re-runs nobody, and an unreviewed row's hash is its case's
own hash.
"""
from __future__ import annotations

import datetime as _dt
import math
import numbers
import os
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, Mapping

from hipfrac_core.case import case_hash, explain_difference
from hipfrac_core.errors import StoreError
from hipfrac_core.femur.geometry import Correction

if TYPE_CHECKING:
    from hipfrac_core.case import CaseInputs

__all__ = ["ReviewDecision", "RowCase", "open_store", "row_decision", "reviewed_case", "explain_row_difference",
           "record_in_history", "REVIEW_PART"]

#: Key of the row's case inputs that holds the review status (absent: automatic segmentation, not reviewed).
REVIEW_PART = "qa_review"
#: Statuses that enter the case inputs ("open" is the automatic segmentation, as no review).
_DECIDED = ("accepted", "corrected", "rejected", "disputed")


def _kinds() -> tuple[str, ...]:
    from hipfrac_core.assessment import CORRECTION_KINDS  # the one list of kinds assess understands

    return CORRECTION_KINDS


def _check_head_circle(value: Any, where: str) -> list[float]:
    """``[x_px, y_px, r_px]`` as floats (three finite numbers, r > 0), else a refusal naming the item."""
    ok = (isinstance(value, (list, tuple)) and len(value) == 3
          and all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in value))
    if not ok or value[2] <= 0:
        raise StoreError(f"{where}: head_circle must be [x_px, y_px, r_px] (three finite numbers, radius > 0), "
                         f"got {value!r}")
    return [float(v) for v in value]


@dataclass(frozen=True)
class ReviewDecision:
    """The review in force on a row's hip scan (:class:`hipfrac_core.store.ReviewItem`, the parts a run uses).

    ``value`` is the review's value (plain JSON): for ``corrected``, a dict
    mapping correction kinds to pixel values.  ``updated_utc`` is the time
    of the save (ISO 8601, UTC).
    """

    item: int
    status: str
    version: int
    reviewer: str | None = None
    updated_utc: str | None = None
    comment: str | None = None
    value: Any = None

    @classmethod
    def from_item(cls, item) -> "ReviewDecision":
        return cls(item=int(item.id), status=item.status, version=int(item.version), reviewer=item.reviewer,
                   updated_utc=item.updated_utc, comment=item.comment, value=item.value)

    @property
    def rejected(self) -> bool:
        """Whether the row is not assessed: rejected, or disputed until an adjudicator decides."""
        return self.status in ("rejected", "disputed")

    @property
    def disputed(self) -> bool:
        return self.status == "disputed"

    def corrections(self) -> tuple[Correction, ...]:
        """The corrections to assess with: the value of a ``corrected`` review, in :data:`CORRECTION_KINDS` order.

        Raises
        ------
        StoreError
            A ``corrected`` review whose value is not a non-empty dict of
            known correction kinds (the message names the item).
        """
        if self.status != "corrected":
            return ()
        where = f"review item {self.item} (corrected by {self.reviewer})"
        kinds = _kinds()
        if not isinstance(self.value, Mapping) or not self.value:
            raise StoreError(f"{where} holds no correction; expected a dict mapping correction kinds "
                             f"({', '.join(kinds)}) to pixel values, got {self.value!r}")
        unknown = sorted(k for k in self.value if k not in kinds)
        if unknown:
            raise StoreError(f"{where}: unknown correction kind {unknown[0]!r}; expected one of {', '.join(kinds)}")
        out = []
        for kind in kinds:
            if kind in self.value:
                v = self.value[kind]
                out.append(Correction(kind, _check_head_circle(v, where) if kind == "head_circle" else v))
        return tuple(out)

    def rejection_reason(self) -> str:
        """"segmentation rejected by <reviewer> at <time> UTC: <comment>" (for the patient's result).

        A disputed item: "segmentation disputed (<readers' decisions>): not
        assessed until an adjudicator decides ..." instead.
        """
        when = _utc_text(self.updated_utc)
        if self.disputed:
            return (f"segmentation disputed ({self.comment or 'readers disagree'}, last at {when} UTC): not "
                    f"assessed until an adjudicator decides (`hipfrac qa review {self.item} --adjudicate`)")
        text = f"segmentation rejected by {self.reviewer or 'an unnamed reviewer'} at {when} UTC"
        return f"{text}: {self.comment}" if self.comment else f"{text} (no comment)"

    def case_part(self) -> dict | None:
        """What of the decision enters the row's case inputs besides its corrections (None: not reviewed)."""
        return {"status": self.status} if self.status in _DECIDED else None

    def to_dict(self) -> dict:
        """The ``qa_review`` block of the patient's result: item, status, reviewer, version."""
        return {"item": self.item, "status": self.status, "reviewer": self.reviewer, "version": self.version}


def _utc_text(iso: str | None) -> str:
    """``YYYY-MM-DD HH:MM:SS`` of a stored ISO time (the text as stored when it does not parse)."""
    if not iso:
        return "an unknown time"
    try:
        t = _dt.datetime.fromisoformat(iso)
    except ValueError:
        return iso
    if t.tzinfo is not None:
        t = t.astimezone(_dt.timezone.utc)
    return t.strftime("%Y-%m-%d %H:%M:%S")


def open_store(db: str | os.PathLike, *, key_file: str | os.PathLike | None = None):
    """The case store at ``db`` (its key: ``key_file``, :class:`~hipfrac_core.store.Store`); a store hipfrac
    cannot open is a one-line :class:`StoreError`.

    A store written by a newer hipfrac is refused by :class:`~hipfrac_core.store.Store`
    itself; a file that is not a database, or a server that cannot be
    reached, is refused here (the driver's message would be several lines).
    """
    from sqlalchemy.exc import DBAPIError

    from hipfrac_core.store import Store
    from hipfrac_core.store.engine import open_error

    try:
        return Store(db, key_file=key_file)
    except DBAPIError as e:  # named without its password (open_error), as every store error is
        raise StoreError(open_error(db, e) + "; expected a hipfrac store (a SQLite file or a postgresql:// URL)"
                         ) from None


def row_decision(store, patient_id: str, hip_sha256: str) -> ReviewDecision | None:
    """The newest review of a patient's hip scan in ``store`` (None: the scan was never queued)."""
    item = store.latest_review(store.patient_key(patient_id), hip_sha256)
    return None if item is None else ReviewDecision.from_item(item)


def reviewed_case(case: "CaseInputs", decision: ReviewDecision | None) -> "CaseInputs":
    """The case a row is assessed as: ``case`` (the automatic segmentation) with the decision's corrections.

    A rejected, accepted or open review keeps ``case`` as it is (a rejected
    scan is not assessed).

    Raises
    ------
    StoreError
        A ``corrected`` review whose value cannot be used (:meth:`ReviewDecision.corrections`).
    """
    corrections = decision.corrections() if decision is not None else ()
    # only a corrected review makes a new case: its image files are hashed again, the others' are not
    return case.replace(corrections=corrections) if corrections != case.corrections else case


@dataclass(frozen=True)
class RowCase:
    """What names a cohort row: its case's inputs and hash, and the review decision in force on its hip scan.

    ``case_inputs`` and ``case_hash`` are a case's own
    (:attr:`CaseInputs.inputs <hipfrac_core.case.CaseInputs.inputs>` and
    :attr:`~hipfrac_core.case.CaseInputs.hash`: what ``assess`` records), or
    those an assessment record carries when it computed another case than
    planned (an image replaced while it ran).  :attr:`inputs` adds the
    review status (:data:`REVIEW_PART`) and :attr:`hash` names the whole;
    without a decided review both are the case's own.

    >>> row = RowCase({"patient": {"mass_kg": 60.0}}, "ab" * 32)
    >>> row.hash == row.case_hash, row.inputs == row.case_inputs
    (True, True)
    >>> rejected = RowCase(row.case_inputs, row.case_hash, ReviewDecision(item=1, status="rejected", version=2))
    >>> rejected.inputs[REVIEW_PART], rejected.hash != row.hash
    ({'status': 'rejected'}, True)
    """

    case_inputs: Mapping[str, Any]
    case_hash: str
    decision: ReviewDecision | None = None

    @classmethod
    def of(cls, case: "CaseInputs", decision: ReviewDecision | None = None) -> "RowCase":
        """The row of ``case`` (already :func:`reviewed_case`) under ``decision``."""
        return cls(case.inputs, case.hash, decision)

    @cached_property
    def inputs(self) -> dict:
        """The row's inputs: the case's, plus the review status when a review decided the scan."""
        part = self.decision.case_part() if self.decision is not None else None
        return dict(self.case_inputs) if part is None else {**self.case_inputs, REVIEW_PART: part}

    @cached_property
    def hash(self) -> str:
        """The row's hash: the case's own unless a review status is part of the row."""
        return self.case_hash if REVIEW_PART not in self.inputs else case_hash(self.inputs)


def _status_word(part: Any) -> str:
    return part.get("status", "?") if isinstance(part, Mapping) else "not reviewed"


def _corrections_by_kind(part: Any) -> dict:
    return {c.get("kind"): c.get("value") for c in part if isinstance(c, Mapping)} if isinstance(part, list) else {}


def explain_row_difference(old: Mapping[str, Any] | None, new: Mapping[str, Any]) -> str:
    """Plain words for why a row runs again, e.g. "head-circle correction changed".

    The corrections are named per kind and the review status is named
    with its old and new value; the other parts are
    :func:`hipfrac_core.case.explain_difference`'s words.

    >>> explain_row_difference({"corrections": []}, {"corrections": [{"kind": "head_circle", "value": [1, 2, 3]}],
    ...                                              "qa_review": {"status": "corrected"}})
    'head-circle correction changed; QA review changed (not reviewed -> corrected)'
    """
    if not old:
        return explain_difference(old, new)
    why = []
    a, b = _corrections_by_kind(old.get("corrections")), _corrections_by_kind(new.get("corrections"))
    why += [f"{k.replace('_', '-')} correction changed" for k in sorted(set(a) | set(b), key=str)
            if a.get(k) != b.get(k)]
    if old.get(REVIEW_PART) != new.get(REVIEW_PART):
        why.append(f"QA review changed ({_status_word(old.get(REVIEW_PART))} -> {_status_word(new.get(REVIEW_PART))})")
    rest_old = {k: v for k, v in old.items() if k not in ("corrections", REVIEW_PART)}
    rest_new = {k: v for k, v in new.items() if k not in ("corrections", REVIEW_PART)}
    if rest_old != rest_new:
        why.insert(0, explain_difference(rest_old, rest_new))
    return "; ".join(why) or explain_difference(old, new)


def record_in_history(store, patient_id: str, record: Mapping[str, Any]) -> int | None:
    """Add a successful assessment to the patient's history in ``store``, once per case hash; its id or None.

    The patient is the store's keyed hash of ``patient_id`` (the ID itself
    is not stored); the scan is registered by its SHA-256 without a path (a
    file name can hold the ID).  The visit date is the scan's acquisition
    date when the store knows it (``hipfrac qa queue`` records it).  The
    report is stored de-identified (:meth:`~hipfrac_core.store.Store.add_assessment`
    drops the patient ID, paths and dates).  None when the history already
    holds an assessment with the record's case hash.
    """
    key = store.add_patient(patient_id=patient_id)
    chash = record.get("case_hash")
    for h in store.history(key):
        if h["case_hash"] == chash:
            from hipfrac_core.store.visits import mark_published, pending_visits

            if int(h["id"]) in pending_visits(store):  # a killed run's pending visit: this record completes it
                mark_published(store, int(h["id"]))
            return None
    hip = (record.get("inputs") or {}).get("hip") or {}
    sha = hip.get("sha256")
    scan = store.find_scan(key, sha) if sha else None
    if scan is None and sha:
        scan = store.add_scan(key, sha, kind="hip", side=hip.get("side"), spacing_mm=hip.get("spacing_mm"))
    visit = store.scan(scan)["acquisition_date"] if scan is not None else None
    return store.add_assessment(dict(record), patient_key=key, scan_id=scan, visit_date=visit)
