"""One patient's inputs (:class:`Patient`): images, body data and the scanner's neck aBMD, in SI units.

The bounds of every number come from :data:`hipfrac_core.limits.RANGES` (the
one range table the manifest reader, the CLI and the GUI use too).

>>> p = Patient(hip="hip.dcm", sex="female", height_m=1.6, mass_kg=60.0)
>>> round(p.bmi_kg_m2, 2)
23.44
>>> Patient(hip="hip.dcm", sex="female", height_m=1.6, mass_kg=600.0)
Traceback (most recent call last):
...
hipfrac_core.errors.InputError: mass_kg must be a number in [10, 400] (kg), got 600.0
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

from hipfrac_core.errors import InputError
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.limits import RANGES
from hipfrac_core.units import bmi

__all__ = ["Patient", "ImageLike"]

ImageLike = str | os.PathLike | DXAImage


@dataclass(frozen=True)
class Patient:
    """One patient's inputs (SI units).

    Parameters
    ----------
    hip : path or DXAImage
        Hip DXA scan.  ``None`` only in an assessment reloaded from JSON
        without paths (then :meth:`Assessment.rerun` needs ``hip=``).
    whole_body : path or DXAImage or None
        Whole-body DXA scan; None selects the de Leva / regression route.
    sex : {"female", "male"}
    height_m, mass_kg : float
        Body height (m) and mass (kg).
    age_years : float, optional
    stt_m : float, optional
        Measured trochanteric soft-tissue thickness (m); overrides the
        image / anthropometric estimate.
    neck_abmd_g_cm2 : float, optional
        Scanner-reported femoral-neck aBMD (g/cm^2): calibrates an
        uncalibrated hip image and gives the T-score.
    fracture : 0/1, optional
        Known outcome (cohort studies only).
    patient_id : str, optional
        Pseudonymous ID; reports omit it unless identifiers are requested.
    """

    hip: ImageLike | None
    sex: str
    height_m: float
    mass_kg: float
    whole_body: ImageLike | None = None
    age_years: float | None = None
    stt_m: float | None = None
    neck_abmd_g_cm2: float | None = None
    fracture: int | None = None
    patient_id: str | None = None

    def __post_init__(self) -> None:
        from hipfrac_core.body.route import check_stt_m  # the one STT rule, with its own message

        if self.sex not in ("female", "male"):
            raise InputError(f"sex must be 'female' or 'male', got {self.sex!r}")
        for name in ("height_m", "mass_kg", "age_years", "neck_abmd_g_cm2"):
            v = getattr(self, name)
            if v is None and name not in ("height_m", "mass_kg"):
                continue
            RANGES[name].check(v)
        check_stt_m(self.stt_m)
        if self.fracture not in (None, 0, 1):
            raise InputError(f"fracture must be 0, 1 or None, got {self.fracture!r}")

    @property
    def bmi_kg_m2(self) -> float:
        return bmi(mass_kg=self.mass_kg, height_m=self.height_m)

    def replace(self, **changes: Any) -> "Patient":
        return dataclasses.replace(self, **changes)

    def parameters(self) -> dict[str, Any]:
        """The patient parameters that enter the model and the case hash (no identifiers, no paths)."""
        def opt(v: float | None) -> float | None:
            return None if v is None else float(v)

        return {"sex": self.sex, "height_m": float(self.height_m), "mass_kg": float(self.mass_kg),
                "age_years": opt(self.age_years), "stt_m": opt(self.stt_m),
                "neck_abmd_g_cm2": opt(self.neck_abmd_g_cm2), "fracture": self.fracture}
