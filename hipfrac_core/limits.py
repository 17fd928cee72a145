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

The fall prior's numbers have their table beside this one,
:data:`PRIOR_RANGES`, keyed by the prior file's own keys, each with why.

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

__all__ = ["Range", "RANGES", "check", "PRIOR_RANGES", "prior_range"]


@dataclass(frozen=True)
class Range:
    """An interval of one input, with its unit and its name in words: closed ``[lo, hi]`` unless ``open``.

    ``open=True`` excludes both ends, ``(lo, hi)`` (an angle of +-90 deg is
    past horizontal, so only the values between are angles of a fall).
    """

    key: str
    lo: float
    hi: float
    unit: str
    what: str
    open: bool = False

    @property
    def bounds(self) -> tuple[float, float]:
        """``(lo, hi)``, for a GUI widget's bounds."""
        return (float(self.lo), float(self.hi))

    @property
    def interval(self) -> str:
        """The range as written in messages: ``[0, 1]`` or ``(-90, 90)``."""
        a, b = ("(", ")") if self.open else ("[", "]")
        return f"{a}{self.lo:g}, {self.hi:g}{b}"

    def contains(self, value: Any) -> bool:
        """Whether ``value`` is a finite real number within the range (bools are not numbers here)."""
        # numbers.Real: numpy scalars from a pandas manifest are numbers too
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            return False
        v = float(value)
        return self.lo < v < self.hi if self.open else self.lo <= v <= self.hi

    def check(self, value: Any, *, name: str | None = None, error: type[HipfracError] = InputError) -> float:
        """``float(value)`` if it is in range, else ``error`` naming the key (or ``name``), range and unit."""
        if not self.contains(value):
            raise error(f"{name or self.key} must be a number in {self.interval} ({self.unit}), got {value!r}")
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


#: Every number of a fall prior (:mod:`hipfrac_core.body.fall_prior`) by the prior's own key: a key names
#: the component's entry, and covers every number beneath it (``kc_scatter.sd_ln`` covers
#: ``kc_scatter.sd_ln.female.K``).  ``scale`` is the top-level multiplier of every spread.  Checked by
#: :func:`hipfrac_core.ensemble.case.load_fall_prior` before any computing; why each bound:
PRIOR_RANGES: dict[str, Range] = {r.key: r for r in (
    # the spreads are documented at scale 1; a sensitivity sweep goes to 2; 3 leaves room, and the spreads'
    # own bounds below hold for the scaled spreads too
    Range("scale", 0.0, 3.0, "multiplier of every spread", "spread scale"),
    # SD = cv |centre|: at cv 1 a 3-SD draw already turns the angle the other way (volunteers: 0.16-0.27)
    Range("initial_angles.cv", 0.0, 1.0, "fraction of the centre angle", "initial-angle coefficient of variation"),
    # below 1 SD the 'normal' is a narrow uniform; beyond 6 SD the tails hold < 1e-9 of the draws
    Range("initial_angles.truncate_sd", 1.0, 6.0, "SD", "initial-angle truncation"),
    # volunteers' SDs 5-16 deg/s, centre rates 23-47 deg/s (Section 4.2); 3 SD of 200 deg/s stays inside the
    # +-1000 deg/s a fall's initial rate may have (hipfrac_core.body.fall.FALL_INPUT_RANGES)
    Range("initial_rates.sd_deg_s", 0.0, 200.0, "deg/s", "initial-rate SD"),
    Range("initial_rates.truncate_sd", 1.0, 6.0, "SD", "initial-rate truncation"),
    # kappa is a fall's trunk angle, |kappa| < 90 deg as `hipfrac fall --kappa` (FALL_INPUT_RANGES)
    Range("kappa.low_deg", -90.0, 90.0, "deg", "trunk-lean offset", open=True),
    Range("kappa.high_deg", -90.0, 90.0, "deg", "trunk-lean offset", open=True),
    # the FE force direction: |angle| < 90 deg, as run_femur_fe's direction_angle_deg
    Range("impact_angle.low_deg", -90.0, 90.0, "deg", "impact-angle offset", open=True),
    Range("impact_angle.high_deg", -90.0, 90.0, "deg", "impact-angle offset", open=True),
    Range("torque_model.p_stiffness", 0.0, 1.0, "share", "share of the joint spring-damper"),
    # k = scale |dG/dq|: 1 balances gravity at the initial posture; 5 times that and the joints are rigid
    Range("torque_model.stiffness_scale_low", 0.0, 5.0, "multiplier of |dG/dq|", "joint-stiffness scale"),
    Range("torque_model.stiffness_scale_high", 0.0, 5.0, "multiplier of |dG/dq|", "joint-stiffness scale"),
    # zeta > 1 is already overdamped; 2 is beyond any joint model
    Range("torque_model.damping_ratio", 0.0, 2.0, "damping ratio", "joint damping ratio"),
    # 50 mm: 3.7 times the 13.5 mm standard error of estimated STT (Leslie et al. 2013)
    Range("stt_error.sd_m", 0.0, 0.05, "m", "STT error SD"),
    Range("stt_error.min_stt_m", *RANGES["stt_m"].bounds, "m", "smallest STT drawn"),
    Range("stt_error.truncate_sd", 1.0, 6.0, "SD", "STT-error truncation"),
    # a ln-SD of 1 makes a 3-SD factor e^3 = 20 on K or C, beyond any published scatter (derived: 0.19-0.36)
    Range("kc_scatter.sd_ln", 0.0, 1.0, "SD of ln K, ln C", "K/C scatter"),
    # below 0.05 the fit explains nothing (printed r^2: 0.10-0.84, Tables 4.1/4.2)
    Range("kc_scatter.r2", 0.05, 1.0, "coefficient of determination", "K/C fit r^2"),
    # SD of ln STT of a log-uniform STT over the whole 2-150 mm range is 1.25
    Range("kc_scatter.sd_ln_stt_fit", 0.0, 2.0, "SD of ln STT", "STT spread of the K/C fit"),
    Range("kc_scatter.truncate_sd", 1.0, 6.0, "SD", "K/C truncation"),
    Range("protected_fall.share", 0.0, 1.0, "share", "share of protected falls"),
    # Section 4.4's hip drops are 5-40 cm; a standing adult's greater trochanter is ~0.9 m up
    Range("protected_fall.drop_height_low_m", 0.0, 1.0, "m", "hip-drop height"),
    Range("protected_fall.drop_height_high_m", 0.0, 1.0, "m", "hip-drop height"),
)}


def prior_range(key: str) -> Range | None:
    """The :data:`PRIOR_RANGES` entry of a prior number's dotted key (its longest listed prefix), or None.

    >>> prior_range("kc_scatter.sd_ln.female.K").interval, prior_range("kappa.high_deg").interval
    ('[0, 1]', '(-90, 90)')
    """
    parts = key.split(".")
    for n in range(len(parts), 0, -1):
        found = PRIOR_RANGES.get(".".join(parts[:n]))
        if found is not None:
            return found
    return None
