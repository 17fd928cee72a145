"""The valid range of every patient and image input: one table, used by every front end.

The core (:class:`~hipfrac_core.patient.Patient`, the body segments, the
whole-body estimate), the manifest reader, the command line and the GUI all
take their bounds from :data:`RANGES`, so a value that one of them accepts is
accepted by all.  Ranges are closed intervals in SI units (or the unit the
key names).

Why these bounds: height and mass span children to the heaviest adults
(a DXA table takes up to ~200 kg, a scale ~400 kg); the STT range is
:data:`hipfrac_core.body.route.STT_RANGE_M`'s reasoning (below 2 mm the value
was given in the wrong unit); aBMD 0.05-3 g/cm^2 covers every published
femoral-neck value with a margin; pixel spacings 0.05-5 mm cover hip
(~0.25 mm) and whole-body (~2.4 mm) scans.

>>> RANGES["height_m"].check(1.6)
1.6
>>> RANGES["age_years"].check(131)
Traceback (most recent call last):
...
hipfrac_core.errors.InputError: age_years must be a number in [0, 130] (years), got 131
>>> RANGES["mass_kg"].bounds
(10.0, 400.0)
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

from hipfrac_core.errors import HipfracError, InputError

__all__ = ["Range", "RANGES", "check"]


@dataclass(frozen=True)
class Range:
    """A closed interval ``[lo, hi]`` of one input, with its unit and its name in words."""

    key: str
    lo: float
    hi: float
    unit: str
    what: str

    @property
    def bounds(self) -> tuple[float, float]:
        """``(lo, hi)``, for a GUI widget's bounds."""
        return (float(self.lo), float(self.hi))

    def contains(self, value: Any) -> bool:
        """Whether ``value`` is a finite real number within the range (bools are not numbers here)."""
        # numbers.Real: numpy scalars from a pandas manifest are numbers too
        return (not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value)
                and self.lo <= float(value) <= self.hi)

    def check(self, value: Any, *, name: str | None = None, error: type[HipfracError] = InputError) -> float:
        """``float(value)`` if it is in range, else ``error`` naming the key (or ``name``), range and unit."""
        if not self.contains(value):
            raise error(f"{name or self.key} must be a number in [{self.lo:g}, {self.hi:g}] ({self.unit}), "
                        f"got {value!r}")
        return float(value)


#: Every bounded input, by its key (the key is also the Patient field or option name).
RANGES: dict[str, Range] = {r.key: r for r in (
    Range("height_m", 0.5, 2.5, "m", "body height"),
    Range("mass_kg", 10.0, 400.0, "kg", "body mass"),
    Range("age_years", 0.0, 130.0, "years", "age"),
    Range("stt_m", 0.002, 0.150, "m", "measured STT"),
    Range("neck_abmd_g_cm2", 0.05, 3.0, "g/cm^2", "neck aBMD"),
    Range("spacing_mm", 0.05, 5.0, "mm", "pixel spacing"),
)}


def check(key: str, value: Any, *, name: str | None = None, error: type[HipfracError] = InputError) -> float:
    """:meth:`Range.check` of ``RANGES[key]``."""
    return RANGES[key].check(value, name=name, error=error)
