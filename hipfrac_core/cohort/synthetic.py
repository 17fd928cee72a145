"""Synthetic cohorts whose body parameters follow thesis Tables 6.4/6.5.

The thesis's 130 subjects (80 women, 50 men) are described by mean (SD) of
age, body height BH, body weight BW, BMI, trochanteric soft-tissue
thickness STT and BMD per WHO BMI group.  :func:`generate_subjects` draws
subjects with those group sizes (scaled to any ``n`` by largest remainder)
and, per group:

* BMI from a normal distribution *truncated to the group's WHO interval*
  whose location is shifted so that the truncated mean equals the table
  mean (the SD parameter is the table SD, so the realised SD is a little
  smaller in narrow groups);
* BH ~ N(table mean, table SD), clipped to 140-200 cm; BW = BMI * BH^2;
* STT correlated with BMI within the group (rho = 0.5; Section 6.3.3 reports
  r = 0.72 between STT and BMI in women across groups), truncated to 8-150 mm;
* BMD (femoral neck, g/cm^2) ~ N(table mean, SD), clipped to 0.35-1.6;
* age ~ N(table mean, SD), clipped to 18-90 years.

Fracture labels (for ROC demonstrations only; the 130 thesis subjects had
none).  :class:`LabelModel` draws ``fracture ~ Bernoulli(p)`` with

    logit p = b0 + b_bmd * z(-BMD) + b_stt * z(-STT) + b_age * z(age)

z = standardised within the cohort.  Defaults: b_bmd = ln 2.56 (the OR per
SD of aBMD in Table 6.8), b_stt = 0.4, b_age = 0.3, and b0 solved so the
expected prevalence is 99/294 (the case fraction of Section 6.4).  AUCs on
a synthetic cohort therefore measure this label model, not the clinical
validity of hipfrac.

>>> subs = generate_subjects(130, seed=1)
>>> len(subs), sum(s.sex == "female" for s in subs)
(130, 80)
>>> sorted({s.bmi_group for s in subs})
['normal', 'obese', 'overweight', 'underweight']
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TypedDict

import numpy as np
from scipy import optimize, stats

from hipfrac_core.errors import InputError
from hipfrac_core.units import bmi

__all__ = [
    "TABLE_6_4",
    "TABLE_6_5",
    "GROUP_BOUNDS",
    "SyntheticSubject",
    "LabelModel",
    "group_counts",
    "generate_subjects",
    "subjects_frame",
]

# group -> (n, age, sd, BH cm, sd, BW kg, sd, BMI, sd, STT mm, sd, BMD g/cm^2, sd)
TABLE_6_4 = {
    "underweight": (5, 51.2, 21.1, 156.8, 8.4, 40.8, 5.1, 16.6, 1.2, 24.3, 10.2, 0.739, 0.123),
    "normal": (34, 50.4, 23.1, 157.9, 10.2, 56.2, 8.0, 22.5, 1.9, 44.7, 16.6, 0.769, 0.126),
    "overweight": (17, 63.7, 16.0, 156.6, 7.5, 66.3, 8.3, 26.9, 1.5, 55.5, 11.9, 0.847, 0.181),
    "obese": (24, 51.8, 15.6, 158.3, 4.7, 90.7, 20.1, 35.9, 5.7, 73.4, 25.3, 0.935, 0.194),
}
TABLE_6_5 = {
    "underweight": (6, 23.9, 8.8, 172.6, 8.6, 52.5, 5.5, 17.6, 0.4, 20.3, 5.3, 0.837, 0.146),
    "normal": (18, 30.1, 19.4, 169.3, 11.0, 60.7, 7.2, 21.0, 1.8, 36.3, 18.6, 0.990, 0.212),
    "overweight": (20, 50.3, 21.9, 169.2, 10.2, 78.5, 12.2, 27.3, 1.6, 64.5, 13.2, 0.874, 0.180),
    "obese": (6, 49.6, 20.1, 168.5, 8.8, 88.3, 6.3, 31.4, 1.1, 71.8, 14.9, 0.952, 0.192),
}
#: WHO BMI intervals (kg/m^2) used for truncation; the obese upper bound is a plausibility cap.
GROUP_BOUNDS = {"underweight": (14.0, 18.5), "normal": (18.5, 25.0), "overweight": (25.0, 30.0),
                "obese": (30.0, 60.0)}
_TABLES = {"female": TABLE_6_4, "male": TABLE_6_5}


class _SampledRow(TypedDict):
    """A subject's sampled fields before its ID, label and seed (:class:`SyntheticSubject`'s names)."""

    sex: str
    bmi_group: str
    age_years: float
    height_m: float
    mass_kg: float
    stt_m: float
    neck_abmd_g_cm2: float


@dataclass(frozen=True)
class SyntheticSubject:
    """One synthetic subject (SI units; BMD in g/cm^2 as scanners report it)."""

    patient_id: str
    sex: str
    bmi_group: str
    age_years: float
    height_m: float
    mass_kg: float
    stt_m: float
    neck_abmd_g_cm2: float
    fracture: int
    seed: int

    @property
    def bmi_kg_m2(self) -> float:
        return bmi(mass_kg=self.mass_kg, height_m=self.height_m)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class LabelModel:
    """Logistic fracture-label model (see module docstring); coefficients per SD."""

    b_bmd: float = math.log(2.56)
    b_stt: float = 0.4
    b_age: float = 0.3
    prevalence: float = 99 / 294

    def probabilities(self, *, bmd, stt, age) -> np.ndarray:
        z = lambda v: (np.asarray(v, float) - np.mean(v)) / (np.std(v, ddof=1) or 1.0)  # noqa: E731
        lin = -self.b_bmd * z(bmd) - self.b_stt * z(stt) + self.b_age * z(age)
        # b0 so that the mean probability equals the target prevalence (monotone in b0)
        f = lambda b0: float(np.mean(1 / (1 + np.exp(-(b0 + lin))))) - self.prevalence  # noqa: E731
        b0 = optimize.brentq(f, -30, 30)
        return 1 / (1 + np.exp(-(b0 + lin)))


def group_counts(n: int, sex_table: dict | None = None) -> dict[tuple[str, str], int]:
    """(sex, BMI group) -> count for a cohort of ``n``, proportional to Tables 6.4/6.5.

    >>> group_counts(130)[("female", "normal")], group_counts(13)[("male", "overweight")]
    (34, 2)
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"cohort size must be a positive integer, got {n!r}")
    cells = [(sex, g, tab[g][0]) for sex, tab in _TABLES.items() for g in tab]
    total = sum(c for *_, c in cells)
    exact = [n * c / total for *_, c in cells]
    base = [int(math.floor(e)) for e in exact]
    order = sorted(range(len(cells)), key=lambda i: -(exact[i] - base[i]))
    for i in order[: n - sum(base)]:
        base[i] += 1
    return {(s, g): k for (s, g, _), k in zip(cells, base)}


def _truncnorm_mean_matched(mean: float, sd: float, lo: float, hi: float):
    """A truncnorm on [lo, hi] with scale ``sd`` whose mean is ``mean``."""
    def dist(loc):
        return stats.truncnorm((lo - loc) / sd, (hi - loc) / sd, loc=loc, scale=sd)

    target = min(max(mean, lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
    loc = optimize.brentq(lambda m: dist(m).mean() - target, lo - 10 * sd, hi + 10 * sd)
    return dist(loc)


def generate_subjects(n: int = 130, *, seed: int = 0, label_model: LabelModel | None = LabelModel(),
                      id_prefix: str = "S") -> list[SyntheticSubject]:
    """Draw ``n`` subjects following Tables 6.4/6.5 (deterministic for a given seed)."""
    rng = np.random.default_rng(seed)
    rows: list[_SampledRow] = []
    for (sex, g), k in group_counts(n).items():
        if k == 0:
            continue
        _, age, age_sd, bh, bh_sd, _bw, _bw_sd, bmi, bmi_sd, stt, stt_sd, bmd, bmd_sd = _TABLES[sex][g]
        lo, hi = GROUP_BOUNDS[g]
        bmi_d = _truncnorm_mean_matched(bmi, bmi_sd, lo, hi)
        u = bmi_d.cdf(bmi_d.rvs(size=k, random_state=rng))
        bmis = bmi_d.ppf(np.clip(u, 1e-9, 1 - 1e-9))
        z_bmi = stats.norm.ppf(np.clip(u, 1e-9, 1 - 1e-9))
        rho = 0.5
        z_stt = rho * z_bmi + math.sqrt(1 - rho**2) * rng.standard_normal(k)
        stt_d = _truncnorm_mean_matched(stt, stt_sd, 8.0, 150.0)
        stts = stt_d.ppf(stats.norm.cdf(z_stt))
        heights = np.clip(rng.normal(bh, bh_sd, k), 140.0, 200.0) / 100.0
        bmds = np.clip(rng.normal(bmd, bmd_sd, k), 0.35, 1.6)
        ages = np.clip(rng.normal(age, age_sd, k), 18.0, 90.0)
        for i in range(k):
            rows.append(_SampledRow(sex=sex, bmi_group=g, age_years=float(ages[i]), height_m=float(heights[i]),
                                    mass_kg=float(bmis[i] * heights[i] ** 2), stt_m=float(stts[i]) / 1e3,
                                    neck_abmd_g_cm2=float(bmds[i])))
    order = rng.permutation(len(rows))  # interleave sexes and groups
    rows = [rows[i] for i in order]
    if label_model is not None and len(rows) >= 3:
        p = label_model.probabilities(bmd=[r["neck_abmd_g_cm2"] for r in rows],
                                      stt=[r["stt_m"] for r in rows], age=[r["age_years"] for r in rows])
        labels = (rng.random(len(rows)) < p).astype(int)
    else:
        labels = np.full(len(rows), -1)
    width = max(3, len(str(len(rows))))
    seeds = rng.integers(0, 2**31 - 1, size=len(rows))
    out = []
    for i, (r, lab, sd) in enumerate(zip(rows, labels, seeds)):
        out.append(SyntheticSubject(patient_id=f"{id_prefix}{i + 1:0{width}d}", fracture=int(lab),
                                    seed=int(sd), **r))
    return out


def subjects_frame(subjects):
    """The subjects as a pandas DataFrame (one row each, SI units)."""
    import pandas as pd

    return pd.DataFrame([s.to_dict() | {"bmi_kg_m2": s.bmi_kg_m2} for s in subjects])
