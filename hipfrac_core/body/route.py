"""Where the body model comes from: one rule for every front end.

The GUI, the CLI and :func:`hipfrac_core.assessment.assess` all build the
body of the fall model through :func:`body_setup`, so that the same inputs
give the same body, the same route label and the same notes everywhere:

* **Route.**  A usable whole-body DXA estimate (Section 4.1, Eqs. 4.1-4.3)
  gives a subject-specific body; no whole-body image gives de Leva (1996)
  proportions of height and mass; a whole-body image whose estimate failed
  falls back to de Leva, *with a note saying why* (never silently, never a
  crash).  Thesis volunteers (Table 6.1) and a segments file are routes of
  their own.  The route is a :class:`BodyRoute`, not a string to parse.
* **Measured STT.**  A measured trochanteric soft-tissue thickness replaces
  the image or anthropometric estimate, is checked against
  :data:`STT_RANGE_M`, and is recorded in the body's notes.

>>> s = body_setup(sex="female", height_m=1.60, mass_kg=62.0, stt_m=0.030)
>>> s.route.value, s.stt_source, round(s.body.stt_m * 1e3, 1)
('de_leva', 'measured', 30.0)
>>> s.route.subject_specific
False
"""
from __future__ import annotations

import enum
import math
import numbers
from dataclasses import dataclass
from typing import Any

from hipfrac_core.body.segments import BodySegments, from_de_leva
from hipfrac_core.errors import BodyParameterError
from hipfrac_core.limits import RANGES

__all__ = ["BodyRoute", "BodySetup", "body_setup", "with_measurements", "fixed_setup", "check_stt_m", "STT_RANGE_M"]

#: Accepted measured STT, m.  Trochanteric soft tissue is some 8-45 mm in
#: Robinovitch's data and up to ~100 mm in obesity; below 2 mm the value
#: was almost certainly given in metres or cm, above 150 mm in the wrong unit.
STT_RANGE_M = RANGES["stt_m"].bounds


class BodyRoute(str, enum.Enum):
    """How the body segments of the fall model were obtained."""

    WHOLE_BODY_DXA = "whole_body_dxa"
    DE_LEVA = "de_leva"
    DE_LEVA_FALLBACK = "de_leva_fallback"
    THESIS_SUBJECT = "thesis_subject"
    SEGMENTS_FILE = "segments_file"

    @property
    def label(self) -> str:
        """Plain-words description for reports and the GUI."""
        return _LABELS[self]

    @property
    def subject_specific(self) -> bool:
        """True when the segments are the patient's own (measured), not generic proportions."""
        return self in (BodyRoute.WHOLE_BODY_DXA, BodyRoute.THESIS_SUBJECT, BodyRoute.SEGMENTS_FILE)

    @property
    def fall_case_label(self) -> str:
        """Column label of the model's own load case in the FRI table."""
        return "Subject-specific" if self.subject_specific else "Fall model (de Leva body)"


_LABELS = {
    BodyRoute.WHOLE_BODY_DXA: "subject-specific segments from the whole-body DXA (Section 4.1)",
    BodyRoute.DE_LEVA: "de Leva (1996) proportions of height and mass (no whole-body image)",
    BodyRoute.DE_LEVA_FALLBACK: "de Leva (1996) proportions of height and mass (the whole-body image could not be used)",
    BodyRoute.THESIS_SUBJECT: "a volunteer of thesis Table 6.1",
    BodyRoute.SEGMENTS_FILE: "body segments file",
}


def check_stt_m(stt_m: Any, *, what: str = "measured STT") -> float | None:
    """A measured STT in m, or None; refuses values outside :data:`STT_RANGE_M`.

    >>> check_stt_m(0.03)
    0.03
    >>> check_stt_m(30)
    Traceback (most recent call last):
    ...
    hipfrac_core.errors.BodyParameterError: measured STT must be 2-150 mm (typically 8-45 mm), got 30000 mm
    """
    if stt_m is None:
        return None
    lo, hi = STT_RANGE_M
    if isinstance(stt_m, bool) or not isinstance(stt_m, numbers.Real) or not math.isfinite(stt_m):
        raise BodyParameterError(f"{what} must be a number of mm, got {stt_m!r}")
    if not lo <= float(stt_m) <= hi:
        raise BodyParameterError(f"{what} must be {lo * 1e3:g}-{hi * 1e3:g} mm (typically 8-45 mm), "
                                 f"got {stt_m * 1e3:g} mm")
    return float(stt_m)


def measured_stt_note(stt_m: float) -> str:
    return f"STT: measured value given by the user ({stt_m * 1e3:.1f} mm)"


@dataclass(frozen=True)
class BodySetup:
    """The body of the fall model and how it was obtained.

    ``body`` (SI units, its ``notes`` include every assumption and fallback),
    ``route`` (:class:`BodyRoute`), ``stt_source`` ("measured", "whole-body
    DXA", "estimated from BMI", "thesis Table 6.1 / assumed" or "segments
    file"), ``estimate`` (the whole-body estimate, or None) and ``warnings``
    (what a user should know, e.g. a fallback).
    """

    body: BodySegments
    route: BodyRoute
    stt_source: str
    estimate: Any = None
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        est = None
        if self.estimate is not None:
            est = {"ok": bool(self.estimate.ok),
                   "landmarks_px": {k: [float(v[0]), float(v[1])] for k, v in self.estimate.landmarks_px.items()},
                   "warnings": list(self.estimate.warnings)}
        return {"route": self.route.value, "route_label": self.route.label, "source": self.body.source,
                "segments": self.body.to_dict(), "stt_m": self.body.stt_m, "stt_source": self.stt_source,
                "hip_width_m": self.body.hip_width_m, "notes": list(self.body.notes), "whole_body_estimate": est}


def body_setup(*, sex: str, height_m: float, mass_kg: float, stt_m: float | None = None,
               whole_body_estimate: Any = None, hip_width_m: float | None = None) -> BodySetup:
    """The body of the fall model from the patient's data (the one rule; see module doc).

    Parameters
    ----------
    sex : {"female", "male"}
    height_m, mass_kg : float
        Body height (m) and mass (kg).
    stt_m : float, optional
        Measured trochanteric soft-tissue thickness (m), within :data:`STT_RANGE_M`.
    whole_body_estimate : WholeBodyEstimate, optional
        Result of :func:`hipfrac_core.body.from_dxa.body_from_whole_body`;
        None when there is no whole-body image.
    hip_width_m : float, optional
        Measured hip width (m), replacing the estimate.

    Returns
    -------
    BodySetup
    """
    stt_m = check_stt_m(stt_m)
    warnings: list[str] = []
    est = whole_body_estimate
    if est is not None and est.ok and est.body is not None:
        body, route, stt_source = est.body, BodyRoute.WHOLE_BODY_DXA, "whole-body DXA"
    else:
        route = BodyRoute.DE_LEVA
        if est is not None:
            route = BodyRoute.DE_LEVA_FALLBACK
            warnings.append(f"the whole-body image could not be used ({est.reason or 'no reason given'}); "
                            "the fall model uses de Leva (1996) proportions of height and mass instead")
        body = from_de_leva(sex=sex, height_m=height_m, mass_kg=mass_kg)
        stt_source = "estimated from BMI"
        if route is BodyRoute.DE_LEVA_FALLBACK:
            body = body.replace(notes=(*body.notes, f"fallback: {warnings[-1]}"))
    return _with_measurements(BodySetup(body=body, route=route, stt_source=stt_source, estimate=est,
                                        warnings=tuple(warnings)), stt_m=stt_m, hip_width_m=hip_width_m)


def with_measurements(setup: BodySetup, *, stt_m: float | None = None,
                      hip_width_m: float | None = None) -> BodySetup:
    """``setup`` with a measured STT (m) and hip width (m) applied, each recorded in the notes."""
    return _with_measurements(setup, stt_m=check_stt_m(stt_m), hip_width_m=hip_width_m)


def _with_measurements(setup: BodySetup, *, stt_m, hip_width_m) -> BodySetup:
    body, notes, src = setup.body, list(setup.body.notes), setup.stt_source
    changes: dict[str, Any] = {}
    if stt_m is not None:
        # the estimate's "STT assumed ..." note no longer applies
        notes = [n for n in notes if not n.startswith("STT assumed")]
        notes.append(measured_stt_note(stt_m))
        changes["stt_m"], src = stt_m, "measured"
    if hip_width_m is not None and abs(body.hip_width_m - hip_width_m) > 1e-12:
        notes = [n for n in notes if not n.startswith("hip width assumed")]
        notes.append(f"hip width: measured value given by the user ({hip_width_m * 1e3:.0f} mm)")
        changes["hip_width_m"] = hip_width_m
    if not changes:
        return setup
    return BodySetup(body=body.replace(**changes, notes=tuple(dict.fromkeys(notes))), route=setup.route,
                     stt_source=src, estimate=setup.estimate, warnings=setup.warnings)


def fixed_setup(body: BodySegments, route: BodyRoute, *, stt_m: float | None = None,
                hip_width_m: float | None = None) -> BodySetup:
    """A :class:`BodySetup` for a body given whole (a thesis volunteer or a segments file)."""
    assumed = any(n.startswith("STT assumed") for n in body.notes)
    src = "assumed from BMI" if assumed else ("thesis Table 6.1" if route is BodyRoute.THESIS_SUBJECT
                                              else "segments file")
    return with_measurements(BodySetup(body=body, route=route, stt_source=src), stt_m=stt_m,
                             hip_width_m=hip_width_m)
