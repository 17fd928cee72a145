"""Level 1 end to end: fall -> effective mass -> K, C -> impact force -> joint force.

``run_body_level(body, BodyLevelOptions(...))`` chains
:func:`~hipfrac_core.body.fall.simulate_fall`,
:func:`~hipfrac_core.body.impact.effective_mass` at the impact posture,
:func:`~hipfrac_core.body.impact.stiffness_damping` (or given K, C),
:func:`~hipfrac_core.body.impact.impact_response` with the hip joint
centre's downward vertical speed at impact (the thesis's "hip vertical
velocity"; the effective mass sits at the hip joint, Section 4.3.1), and
the empirical baselines of Section 6.3.2 (``empirical`` holds only numbers,
in N: ``kroonenberg_N``, ``yoshikawa_N``, ``regression_N`` and
``robinovitch_N`` = ``yoshikawa_N`` - 71 N/mm x (STT - 8 mm)).  ``BodyLevelResult.to_dict()`` is
the ``hipfrac fall --json`` object.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from hipfrac_core.body import empirical as emp
from hipfrac_core.body.fall import FallOptions, FallResult, simulate_fall
from hipfrac_core.body.impact import (
    KC_SOURCES,
    EffectiveMass,
    ImpactResult,
    effective_mass,
    impact_response,
    stiffness_damping,
)
from hipfrac_core.body.segments import BodyParameterError, BodySegments

__all__ = ["BodyLevelOptions", "BodyLevelResult", "run_body_level", "K_PLAUSIBLE_N_PER_M", "C_PLAUSIBLE_N_S_PER_M"]

#: Given hip stiffness and damping: the range the thesis's correlations give (Tables 4.1/4.2 over
#: STT 8-45 mm, BW, BH and BMI of adults: K 31-96 kN/m, C 160-740 N s/m), widened so a real
#: measurement is never flagged; outside it a given value gets a warning ...
K_PLAUSIBLE_N_PER_M = (5e3, 3e5)
C_PLAUSIBLE_N_S_PER_M = (50.0, 5e3)
#: ... and beyond these hard bounds it is refused (a unit slip: kN/m given as N/m, or 1e12).
K_HARD_RANGE_N_PER_M = (1e2, 1e8)
C_HARD_RANGE_N_S_PER_M = (0.0, 1e6)


@dataclass(frozen=True)
class BodyLevelOptions:
    """Options of the body level.

    ``fall`` -- :class:`FallOptions`; ``kc_source`` -- "stt" (default),
    "bw", "bh", "bmi" (Tables 4.1/4.2); ``stiffness_n_per_m`` /
    ``damping_n_s_per_m`` override the correlations (both or neither);
    ``dt_s`` the impact time step (Eq. 4.15, 1e-4 s).
    """

    fall: FallOptions = field(default_factory=FallOptions)
    kc_source: str = "stt"
    stiffness_n_per_m: float | None = None
    damping_n_s_per_m: float | None = None
    dt_s: float = 1e-4

    def __post_init__(self):
        if self.kc_source not in KC_SOURCES:
            raise BodyParameterError(f"kc_source = {self.kc_source!r} is not one of {', '.join(KC_SOURCES)}")
        if (self.stiffness_n_per_m is None) != (self.damping_n_s_per_m is None):
            raise BodyParameterError("give both stiffness_n_per_m and damping_n_s_per_m, or neither")
        for name, (lo, hi), unit in (("stiffness_n_per_m", K_HARD_RANGE_N_PER_M, "N/m"),
                                     ("damping_n_s_per_m", C_HARD_RANGE_N_S_PER_M, "N s/m")):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise BodyParameterError(f"{name} = {v!r} is outside the valid range [{lo:g}, {hi:g}] {unit}")


@dataclass(frozen=True)
class BodyLevelResult:
    """Everything the body level produced (SI units)."""

    body: BodySegments
    fall: FallResult
    effective_mass: EffectiveMass
    stiffness_n_per_m: float
    damping_n_s_per_m: float
    kc_source: str
    impact: ImpactResult
    impact_velocity_m_s: float
    peak_impact_force_n: float
    joint_force_at_peak_n: float
    empirical: dict
    timing_s: dict
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return bool(self.fall.impacted)

    def to_dict(self) -> dict:
        """The ``hipfrac fall --json`` object (units in the key names)."""
        f = self.fall
        return {
            "ok": bool(self),
            "subject": self.body.source,
            "sex": self.body.sex,
            "height_m": self.body.height_m,
            "mass_kg": self.body.mass_kg,
            "stt_m": self.body.stt_m,
            "hip_width_m": self.body.hip_width_m,
            "impact_velocity_m_s": self.impact_velocity_m_s,
            "contact_point_velocity_m_s": float(-f.contact_velocity_m_s[f.impact_index, 2]),
            "effective_mass_kg": self.effective_mass.to_dict(),
            "stiffness_N_per_m": self.stiffness_n_per_m,
            "damping_N_s_per_m": self.damping_n_s_per_m,
            "kc_source": self.kc_source,
            "peak_impact_force_N": self.peak_impact_force_n,
            "joint_force_at_peak_N": self.joint_force_at_peak_n,
            "time_to_impact_s": f.impact_time_s,
            "time_to_peak_s": self.impact.time_to_peak_s,
            "impact_posture_deg": {k: math.degrees(v) for k, v in zip(("alpha", "beta", "gamma"), f.q_impact_rad)},
            "kappa_deg": math.degrees(f.kappa_rad),
            "torques": f.torque_model,
            "contact": f.contact,
            "termination": f.termination,
            "energy_drift_rel": f.summary()["energy_drift_rel"],
            "empirical": dict(self.empirical),
            "timing_s": dict(self.timing_s),
            "notes": list(self.body.notes),
            "warnings": list(self.warnings),
        }


def run_body_level(body: BodySegments, options: BodyLevelOptions = BodyLevelOptions()) -> BodyLevelResult:
    """Fall, impact and joint force for one body.

    >>> from hipfrac_core.body.segments import thesis_subject
    >>> r = run_body_level(thesis_subject("thesis-1"))
    >>> d = r.to_dict()
    >>> 1000 < d["peak_impact_force_N"] < 10000, d["joint_force_at_peak_N"] < d["peak_impact_force_N"]
    (True, True)
    """
    t0 = time.perf_counter()
    fall = simulate_fall(body, options.fall)
    t1 = time.perf_counter()
    warns = list(body_notes_warnings(body)) + list(fall.warnings)
    q_imp = fall.q_impact_rad
    em = effective_mass(body, q_imp, kappa_rad=fall.kappa_rad)
    if options.stiffness_n_per_m is not None and options.damping_n_s_per_m is not None:  # both or neither
        K, C, src = float(options.stiffness_n_per_m), float(options.damping_n_s_per_m), "given"
        for what, v, (lo, hi), unit in (("K", K, K_PLAUSIBLE_N_PER_M, "N/m"), ("C", C, C_PLAUSIBLE_N_S_PER_M, "N s/m")):
            if not lo <= v <= hi:
                warns.append(f"the given {what} = {v:g} {unit} is outside {lo:g}-{hi:g} {unit}, the range the "
                             "thesis's correlations give (Tables 4.1/4.2); check its unit")
    else:
        K, C, kw = stiffness_damping(body, source=options.kc_source)
        src = options.kc_source
        warns.extend(kw)
    v = max(fall.impact_velocity_m_s, 0.0)
    if fall.impact_velocity_m_s < 0:
        warns.append("the hip was moving upward at the end of the fall; impact velocity set to 0")
    imp = impact_response(effective_mass_kg=em.total_kg, lower_mass_kg=em.lower_kg, velocity_m_s=v,
                          stiffness_n_per_m=K, damping_n_s_per_m=C, dt_s=options.dt_s)
    warns.extend(imp.warnings)
    t2 = time.perf_counter()
    yosh = emp.yoshikawa_force_n(mass_kg=body.mass_kg, height_m=body.height_m)
    rob = emp.robinovitch_attenuation(stt_m=body.stt_m, baseline_force_n=yosh)
    warns.extend(rob.warnings)
    empirical = {
        "kroonenberg_N": emp.kroonenberg_force_n(mass_kg=body.mass_kg, height_m=body.height_m),
        "yoshikawa_N": yosh,
        "regression_N": emp.regression_force_n(sex=body.sex, height_m=body.height_m, mass_kg=body.mass_kg,
                                               stt_m=body.stt_m),
        # Yoshikawa's force attenuated by 71 N per mm of STT above 8 mm (see empirical.py)
        "robinovitch_N": rob.force_n,
    }
    if not fall.impacted:
        warns.append("no impact was reached: the impact force uses the state at the end of the simulation")
    return BodyLevelResult(
        body=body, fall=fall, effective_mass=em, stiffness_n_per_m=K, damping_n_s_per_m=C, kc_source=src,
        impact=imp, impact_velocity_m_s=v, peak_impact_force_n=imp.peak_force_n,
        joint_force_at_peak_n=imp.joint_force_at_peak_n, empirical=empirical,
        timing_s={"fall": t1 - t0, "integration": fall.integration_time_s, "impact": t2 - t1,
                  "total": time.perf_counter() - t0},
        warnings=tuple(dict.fromkeys(warns)),
    )


def body_notes_warnings(body: BodySegments):
    """Assumptions in the body that deserve a warning in the result."""
    for n in body.notes:
        if "assumed" in n:
            yield n
