"""Cohort tables in the layouts of thesis Tables 6.4-6.8 and the refit of Eqs. (6.3)/(6.4).

Every function takes the cohort results table (one row per patient, the
columns of :data:`COLUMNS`, SI units) and returns a ``pandas.DataFrame``
whose cells are the thesis's "mean (SD)" / "r (p)" strings; the numeric
values are available from :mod:`hipfrac_core.cohort.stats`.

>>> import pandas as pd
>>> df = pd.DataFrame({"sex": ["female"] * 3, "bmi_kg_m2": [17.0, 22.0, 23.0],
...                    "height_m": [1.5, 1.6, 1.7], "mass_kg": [40.0, 56.0, 66.0]})
>>> t = body_parameter_table(df, sex="female")
>>> int(t.loc["Normal", "Number of subjects"]), t.loc["Normal", "BH (cm)"]
(2, '165.0 (7.1)')
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from hipfrac_core.cohort.stats import (
    BMI_GROUPS,
    _r2,
    bmi_group,
    fit_power_law,
    odds_ratio_per_sd,
    pearson,
    roc_auc,
)
from hipfrac_core.errors import InputError

__all__ = [
    "METHODS",
    "METHOD_LABELS",
    "COLUMNS",
    "add_bmi_group",
    "body_parameter_table",
    "force_correlation_table",
    "fri_correlation_table",
    "discrimination_table",
    "regression_refit_table",
    "fri_by_bmi_group_table",
]

#: Loading methods of Section 6.3.2: the model and the two empirical forces.
METHODS = ("subject_specific", "kroonenberg", "yoshikawa")
METHOD_LABELS = {
    "subject_specific": "Subject-specific",
    "kroonenberg": "Non-subject-specific 1 (Kroonenberg, Eq. 6.1)",
    "yoshikawa": "Non-subject-specific 2 (Yoshikawa, Eq. 6.2)",
}
ROI_LABELS = {"neck": "Femoral neck", "intertrochanter": "Intertrochanter",
              "subtrochanter": "Subtrochanter", "whole": "Overall"}

#: Columns of the cohort results table (units in the names).  ``reason``: why a rejected scan has no numbers;
#: ``qa_review_status`` / ``qa_review_item``: the segmentation review a ``--db`` run used (absent without one).
COLUMNS = (
    "patient_id", "hip", "whole_body", "status", "error", "error_kind", "reason", "case_hash", "qa_review_status",
    "qa_review_item", "sex", "age_years", "height_m", "mass_kg",
    "bmi_kg_m2", "stt_m", "body_route", "neck_abmd_g_cm2", "neck_abmd_source", "t_score", "stiffness_N_per_m",
    "damping_N_s_per_m", "effective_mass_kg", "impact_velocity_m_s", "joint_force_N",
    "regression_force_N", "fracture",
    *[f"force_{m}_N" for m in METHODS],
    *[f"fri_{m}_{r}" for m in METHODS for r in ROI_LABELS],
)


def add_bmi_group(df: pd.DataFrame) -> pd.DataFrame:
    """Copy of ``df`` with a ``bmi_group`` column (WHO cut-offs, Section 6.3.2)."""
    out = df.copy()
    out["bmi_group"] = [bmi_group(b) if np.isfinite(b) else None for b in out["bmi_kg_m2"].astype(float)]
    return out


def _mean_sd(x, scale: float = 1.0, digits: int = 1) -> str:
    v = np.asarray(x, dtype=float) * scale
    v = v[np.isfinite(v)]
    if v.size == 0:
        return "n/a"
    sd = np.std(v, ddof=1) if v.size > 1 else float("nan")
    return f"{v.mean():.{digits}f} ({sd:.{digits}f})" if np.isfinite(sd) else f"{v.mean():.{digits}f} (n/a)"


# column label -> (source column, scale to the table's unit, decimals)
_BODY_COLS = {
    "Age (years)": ("age_years", 1.0, 1),
    "BH (cm)": ("height_m", 100.0, 1),
    "BW (kg)": ("mass_kg", 1.0, 1),
    "BMI (kg/m^2)": ("bmi_kg_m2", 1.0, 1),
    "STT (mm)": ("stt_m", 1000.0, 1),
    "BMD (g/cm^2)": ("neck_abmd_g_cm2", 1.0, 3),
    "K (kN/m)": ("stiffness_N_per_m", 1e-3, 1),
    "C (N.s/m)": ("damping_N_s_per_m", 1.0, 1),
}


def body_parameter_table(df: pd.DataFrame, *, sex: str) -> pd.DataFrame:
    """Table 6.4 (female) / 6.5 (male): mean (SD) body parameters per BMI group."""
    d = add_bmi_group(df[df["sex"] == sex])
    rows = {}
    for name, sub in [*((g, d[d["bmi_group"] == g]) for g in BMI_GROUPS), ("total", d)]:
        row: dict[str, int | str] = {"Number of subjects": int(len(sub))}
        for label, (col, scale, digits) in _BODY_COLS.items():
            row[label] = _mean_sd(sub[col], scale, digits) if col in sub else "n/a"
        rows[name.capitalize()] = row
    return pd.DataFrame.from_dict(rows, orient="index")


def force_correlation_table(df: pd.DataFrame) -> pd.DataFrame:
    """Table 6.6: r (p) between each impact force and BW, BH, BMI, STT, effective mass."""
    factors = {"BW": "mass_kg", "BH": "height_m", "BMI": "bmi_kg_m2", "STT": "stt_m",
               "Effective mass": "effective_mass_kg"}
    rows = {}
    for sex in ("female", "male"):
        d = df[df["sex"] == sex]
        for m in METHODS:
            col = f"force_{m}_N"
            rows[(sex, f"{METHOD_LABELS[m]} impact force")] = {
                k: str(pearson(d[col], d[v])) if col in d and v in d else "n/a" for k, v in factors.items()
            }
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.names = ["sex", "force"]
    return out


def fri_correlation_table(df: pd.DataFrame, *, method: str = "subject_specific") -> pd.DataFrame:
    """Table 6.7: r (p) between the FRIs per ROI and BW, BH, STT, BMD, impact force."""
    factors = {"Body Weight": "mass_kg", "Body Height": "height_m", "STT": "stt_m",
               "BMD": "neck_abmd_g_cm2", "Impact Force": f"force_{method}_N"}
    rows = {}
    for sex in ("female", "male"):
        d = df[df["sex"] == sex]
        for roi, label in ROI_LABELS.items():
            col = f"fri_{method}_{roi}"
            rows[(sex, label)] = {k: str(pearson(d[col], d[v])) if col in d and v in d else "n/a"
                                  for k, v in factors.items()}
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.names = ["sex", "FRI at"]
    return out


#: Table 6.8 row of the fall ensemble's share (``ens_p_fri_gt_1_subject_specific_<roi>``).
ENSEMBLE_LABEL = "Fall ensemble + FE (share of falls with FRI > 1)"


def discrimination_table(df: pd.DataFrame, *, roi: str = "neck", sex: str | None = None) -> pd.DataFrame:
    """Table 6.8: AUC (DeLong 95 % CI) and OR per SD for aBMD alone and FE with each force.

    With the fall ensemble's columns (``cohort --ensemble N``) a last row
    gives the AUC and OR per SD of the share of the patient's simulated falls
    with FRI > 1 at ``roi`` (subject-specific load case), beside the
    single-fall FRI and aBMD, on the same patients.

    Needs a 0/1 ``fracture`` column; rows without a label are dropped.
    aBMD is scored "lower = riskier" (OR per SD decrease); FRIs "higher = riskier".
    """
    d = df if sex is None else df[df["sex"] == sex]
    d = d[pd.to_numeric(d.get("fracture"), errors="coerce").isin([0, 1])] if "fracture" in d else d.iloc[0:0]
    y = d["fracture"].astype(int).to_numpy() if len(d) else np.zeros(0, int)
    candidates = [("DXA-based femoral-neck aBMD (gold standard)", "neck_abmd_g_cm2", False)]
    for m, label in (("yoshikawa", "Yoshikawa's formula + FE (FRI)"),
                     ("kroonenberg", "Kroonenberg's formula + FE (FRI)"),
                     ("subject_specific", "Two-level subject-specific model + FE (FRI)")):
        candidates.append((label, f"fri_{m}_{roi}", True))
    # the fall ensemble (cohort --ensemble N): the share of the patient's simulated falls past yield at the ROI
    ens = f"ens_p_fri_gt_1_subject_specific_{roi}"
    if ens in d:
        candidates.append((ENSEMBLE_LABEL, ens, True))
    rows = {}
    for label, col, higher in candidates:
        if col not in d or y.sum() < 2 or (1 - y).sum() < 2:
            rows[label] = {"AUC (95% CI), p": "n/a", "OR per SD (95% CI), p": "n/a", "n": int(len(d))}
            continue
        x = d[col].astype(float).to_numpy()
        try:
            auc = roc_auc(x if higher else -x, y)
        except InputError as e:  # too few labelled patients with a value of this predictor
            rows[label] = {"AUC (95% CI), p": f"n/a ({e})", "OR per SD (95% CI), p": "n/a", "n": int(len(d))}
            continue
        try:
            orr = odds_ratio_per_sd(x, y, higher_is_riskier=higher)
            or_text = (str(orr) + (" (per SD decrease)" if not higher else "")) if orr else "did not converge"
        except InputError as e:  # e.g. a share of falls that is 0 for every patient (SD 0)
            or_text = f"n/a ({e})"
        rows[label] = {"AUC (95% CI), p": str(auc), "OR per SD (95% CI), p": or_text, "n": auc.n_pos + auc.n_neg}
    return pd.DataFrame.from_dict(rows, orient="index")


def regression_refit_table(df: pd.DataFrame, *, force_col: str = "force_subject_specific_N",
                           seed: int = 0) -> pd.DataFrame:
    """Refit Eqs. (6.3)/(6.4) per sex as in Section 6.4: half the subjects fit, half test.

    Also reports the fit on all subjects and the printed coefficients.
    """
    from hipfrac_core.body.empirical import REGRESSION_COEFFICIENTS as printed  # one source for Eqs. 6.3/6.4

    rows = {}
    rng = np.random.default_rng(seed)
    for sex in ("female", "male"):
        d = df[(df["sex"] == sex) & np.isfinite(df[force_col].astype(float))] if force_col in df else df.iloc[0:0]
        kw = lambda s: dict(force_n=s[force_col].to_numpy(float), height_m=s["height_m"].to_numpy(float),  # noqa: E731
                            mass_kg=s["mass_kg"].to_numpy(float), stt_mm=1e3 * s["stt_m"].to_numpy(float))
        idx = rng.permutation(len(d))
        train, test = d.iloc[idx[: len(d) // 2]], d.iloc[idx[len(d) // 2:]]
        fit_all, fit_tr = fit_power_law(**kw(d)), fit_power_law(**kw(train))
        r2_test = float("nan")
        if fit_tr and len(test) > 2:
            f = kw(test)
            pred = fit_tr.predict_kn(height_m=f["height_m"], mass_kg=f["mass_kg"], stt_mm=f["stt_mm"])
            r2_test = _r2(f["force_n"] / 1e3, pred)
        a, b, c, e = printed[sex]
        rows[(sex, "printed (Eq. 6.3)" if sex == "female" else "printed (Eq. 6.4)")] = {
            "a": a, "b (BH)": b, "c (BW)": c, "d (STT)": e, "R2": float("nan"), "R2 test half": float("nan"), "n": 0}
        for name, fit, r2t in (("refit, all", fit_all, float("nan")), ("refit, half (train)", fit_tr, r2_test)):
            rows[(sex, name)] = {"a": fit.a, "b (BH)": fit.b_height, "c (BW)": fit.c_weight,
                                 "d (STT)": fit.d_stt, "R2": fit.r2, "R2 test half": r2t, "n": fit.n}
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.names = ["sex", "fit"]
    return out


def fri_by_bmi_group_table(df: pd.DataFrame, *, sex: str) -> pd.DataFrame:
    """Figures 6.8 (women) / 6.9 (men) as a table: mean (SD) FRI per ROI, BMI group and loading method."""
    d = add_bmi_group(df[df["sex"] == sex])
    rows = {}
    for m in METHODS:
        for roi, label in ROI_LABELS.items():
            col = f"fri_{m}_{roi}"
            if col not in d:
                continue
            rows[(METHOD_LABELS[m], label)] = {g.capitalize(): _mean_sd(d.loc[d["bmi_group"] == g, col], 1.0, 3)
                                               for g in BMI_GROUPS}
    out = pd.DataFrame.from_dict(rows, orient="index")
    if len(out):
        out.index.names = ["method", "FRI at"]
    return out
