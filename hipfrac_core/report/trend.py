"""The report's "Trend over visits" section: a patient's earlier visits next to this one.

The section is data handed to :func:`hipfrac_core.report.write_report`
(``trend=``), a :class:`Trend` built by the caller from the case store's
rows (:meth:`hipfrac_core.store.Store.history`, enriched by
:func:`hipfrac_core.store.visits.visit_rows`); the report code never opens
the store.  A trend of fewer than two visits is no trend: no section.

Dates.  A report carries no dates of the patient otherwise; the trend shows
the *visit dates* (``YYYY-MM-DD``, as the store keeps them) because the
clinician asked for the history of this patient (``--db`` / a GUI with a
store), and a trend without its time axis cannot be read.  No patient key,
ID or name is part of the trend.

Units: neck aBMD in g/cm^2, the T-score in standard deviations, the FRI is
dimensionless (subject-specific load case, femoral neck), the impact force
in N (the fall model's peak force on the greater trochanter).

>>> rows = [{"id": 1, "visit_date": "2025-01-10", "case_hash": "a" * 64, "neck_abmd_g_cm2": 0.80,
...          "t_score": -0.5, "fri": {"subject_specific": {"neck": 0.6}},
...          "loads": {"subject_specific": {"impact_force_N": 2600.0}}},
...         {"id": 2, "visit_date": "2026-02-11", "case_hash": "b" * 64, "neck_abmd_g_cm2": 0.76,
...          "t_score": -0.8, "fri": {"subject_specific": {"neck": 0.7}},
...          "loads": {"subject_specific": {"impact_force_N": 2700.0}}}]
>>> t = Trend.from_history(rows, current_case_hash="b" * 64)
>>> [(v.visit_date, v.current) for v in t.visits], t.shown
([('2025-01-10', False), ('2026-02-11', True)], True)
>>> Trend.from_history(rows[:1]).shown
False
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

__all__ = ["Visit", "Trend", "TREND_TITLE", "TREND_NOTE", "TREND_FIGURE_CAPTION", "TREND_LOAD_CASE",
           "trend_rows"]

#: Section title (PDF and HTML).
TREND_TITLE = "Trend over visits"
#: The load case whose neck FRI the trend follows (the fall model's own impact and joint force).
TREND_LOAD_CASE = "subject_specific"
TREND_NOTE = (
    "Earlier assessments of this patient from the case store, by visit date, with this one marked. The FRI is "
    "that of the femoral neck in the subject-specific load case (the fall model's impact and joint force). "
    "A change between visits can come from the bone, from the patient's body data (weight, soft tissue) or "
    "from the positioning in the scanner; compare scans taken the same way."
)
TREND_FIGURE_CAPTION = (
    "Femoral-neck aBMD (g/cm^2, left axis, circles) and femoral-neck FRI (-, right axis, squares; "
    "subject-specific load case) over the visits; this visit is drawn filled. Dotted line: FRI = 1."
)


def _num(v: Any) -> float | None:
    """A finite float, or None (missing, or not a number)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


@dataclass(frozen=True)
class Visit:
    """One assessment of the patient.

    Attributes
    ----------
    visit_date : str or None
        ``YYYY-MM-DD`` (None when the scan carried no date).
    neck_abmd_g_cm2 : float or None
        Femoral-neck areal BMD, g/cm^2.
    t_score : float or None
        Femoral-neck T-score, SD.
    neck_fri : float or None
        Femoral-neck Fracture Risk Index (-), subject-specific load case.
    impact_force_N : float or None
        Peak impact force on the greater trochanter, N.
    current : bool
        Whether this is the visit the report is about.
    """

    visit_date: str | None
    neck_abmd_g_cm2: float | None
    t_score: float | None
    neck_fri: float | None
    impact_force_N: float | None
    current: bool = False

    @classmethod
    def from_row(cls, row: Mapping[str, Any], *, current: bool = False) -> "Visit":
        """A visit from one row of ``Store.history`` (``t_score`` when the row has it)."""
        fri = ((row.get("fri") or {}).get(TREND_LOAD_CASE) or {}).get("neck")
        force = ((row.get("loads") or {}).get(TREND_LOAD_CASE) or {}).get("impact_force_N")
        date = row.get("visit_date")
        return cls(visit_date=None if not date else str(date)[:10], neck_abmd_g_cm2=_num(row.get("neck_abmd_g_cm2")),
                   t_score=_num(row.get("t_score")), neck_fri=_num(fri), impact_force_N=_num(force),
                   current=bool(current))

    def to_dict(self) -> dict[str, Any]:
        return {"visit_date": self.visit_date, "neck_abmd_g_cm2": self.neck_abmd_g_cm2, "t_score": self.t_score,
                "neck_fri": self.neck_fri, "impact_force_N": self.impact_force_N, "current": self.current}


@dataclass(frozen=True)
class Trend:
    """A patient's visits in visit-date order (the store's), for the report's trend section."""

    visits: tuple[Visit, ...]

    @classmethod
    def from_history(cls, rows: Iterable[Mapping[str, Any]], *, current_case_hash: str | None = None) -> "Trend":
        """The trend of ``Store.history`` rows (this visit included), in their order.

        ``current_case_hash`` marks this report's visit; an earlier row of the
        same case hash is the same inputs assessed again, not another visit,
        and is left out (the newest row is kept).
        """
        rows = list(rows)
        if current_case_hash is not None:
            same = [i for i, r in enumerate(rows) if r.get("case_hash") == current_case_hash]
            rows = [r for i, r in enumerate(rows) if i not in same[:-1]]
        return cls(tuple(Visit.from_row(r, current=current_case_hash is not None
                                        and r.get("case_hash") == current_case_hash) for r in rows))

    @property
    def shown(self) -> bool:
        """Whether the report has the section: more than one visit."""
        return len(self.visits) > 1

    def to_dict(self) -> dict[str, Any]:
        """report.json's ``trend`` object (units in the keys and in ``units``)."""
        return {"load_case": TREND_LOAD_CASE, "roi": "neck",
                "units": {"neck_abmd_g_cm2": "g/cm^2", "t_score": "SD", "neck_fri": "1 (dimensionless)",
                          "impact_force_N": "N", "visit_date": "YYYY-MM-DD"},
                "visits": [v.to_dict() for v in self.visits]}


def _fmt(v: float | None, digits: int) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def trend_rows(rep: Mapping[str, Any]) -> list[list[str]]:
    """Header + one row per visit of report.json's ``trend`` (empty without one)."""
    t = rep.get("trend") or {}
    visits = t.get("visits") or []
    if not visits:
        return []
    rows = [["Visit date", "Neck aBMD (g/cm^2)", "T-score (SD)", "Neck FRI (-)", "Impact force (N)", "Note"]]
    for v in visits:
        rows.append([v.get("visit_date") or "no date", _fmt(_num(v.get("neck_abmd_g_cm2")), 3),
                     _fmt(_num(v.get("t_score")), 1), _fmt(_num(v.get("neck_fri")), 3),
                     _fmt(_num(v.get("impact_force_N")), 0), "this visit" if v.get("current") else ""])
    return rows
