"""Write the cohort statistics: Tables 6.4-6.8 (CSV + a text summary) and plots (Fig. 6.10, ROC).

All files go through :func:`hipfrac_core.io_utils.atomic_write_bytes` under
``out_dir`` (names joined with :func:`safe_join`).
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from hipfrac_core.cohort import tables as T
from hipfrac_core.cohort.stats import roc_curve
from hipfrac_core.csv_out import frame_csv_bytes
from hipfrac_core.io_utils import atomic_write_bytes, atomic_write_text, safe_join

__all__ = ["write_statistics", "StatisticsWritten", "fri_vs_bmi_png", "roc_png", "force_by_bmi_png"]

_COLORS = {"subject_specific": "tab:red", "kroonenberg": "tab:blue", "yoshikawa": "tab:green"}


def _fig_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def fri_vs_bmi_png(df: pd.DataFrame, *, roi: str = "neck") -> bytes:
    """Figure 6.10: FRI at ``roi`` versus BMI (kg/m^2), women and men, three loading methods."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, sex, title in zip(axes, ("female", "male"), ("(a) women", "(b) men")):
        d = df[df["sex"] == sex]
        for m in T.METHODS:
            col = f"fri_{m}_{roi}"
            if col not in d:
                continue
            x, y = d["bmi_kg_m2"].to_numpy(float), d[col].to_numpy(float)
            ok = np.isfinite(x) & np.isfinite(y)
            ax.scatter(x[ok], y[ok], s=10, alpha=0.6, color=_COLORS[m], label=T.METHOD_LABELS[m])
            if ok.sum() >= 3 and np.ptp(x[ok]) > 0:
                k, c = np.polyfit(x[ok], y[ok], 1)
                xx = np.linspace(x[ok].min(), x[ok].max(), 2)
                ax.plot(xx, k * xx + c, color=_COLORS[m], lw=1.2)
        ax.set_title(title)
        ax.set_xlabel("BMI (kg/m$^2$)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"FRI at {T.ROI_LABELS[roi].lower()} (-)")
    axes[0].legend(fontsize=7, loc="upper right")
    return _fig_png(fig)


def force_by_bmi_png(df: pd.DataFrame) -> bytes:
    """Figure 6.5 layout: mean impact force (kN) per BMI group and method, women and men."""
    plt = _plt()
    d = T.add_bmi_group(df)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    width = 0.27
    for ax, sex, title in zip(axes, ("female", "male"), ("(a) women", "(b) men")):
        s = d[d["sex"] == sex]
        for i, m in enumerate(T.METHODS):
            col = f"force_{m}_N"
            means = [s.loc[s["bmi_group"] == g, col].astype(float).mean() / 1e3 if col in s else np.nan
                     for g in T.BMI_GROUPS]
            ax.bar(np.arange(4) + (i - 1) * width, means, width, color=_COLORS[m], label=T.METHOD_LABELS[m])
        ax.set_xticks(range(4), [g.capitalize() for g in T.BMI_GROUPS], fontsize=8)
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
    axes[0].set_ylabel("Peak impact force (kN)")
    axes[0].legend(fontsize=7)
    return _fig_png(fig)


def roc_png(df: pd.DataFrame, *, roi: str = "neck") -> bytes | None:
    """ROC curves of aBMD (lower = riskier) and the FRI of each method (None without labels)."""
    if "fracture" not in df:
        return None
    d = df[pd.to_numeric(df["fracture"], errors="coerce").isin([0, 1])]
    y = d["fracture"].astype(int).to_numpy()
    if y.sum() < 2 or (1 - y).sum() < 2:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.2, 4.0))
    series = [("aBMD", -d["neck_abmd_g_cm2"].to_numpy(float), "black")]
    series += [(T.METHOD_LABELS[m], d[f"fri_{m}_{roi}"].to_numpy(float), _COLORS[m])
               for m in T.METHODS if f"fri_{m}_{roi}" in d]
    if f"ens_p_fri_gt_1_subject_specific_{roi}" in d:  # cohort --ensemble N: the share of falls past yield
        series.append(("Fall ensemble share", d[f"ens_p_fri_gt_1_subject_specific_{roi}"].to_numpy(float), "tab:purple"))
    for label, s, color in series:
        ok = np.isfinite(s)
        fpr, tpr = roc_curve(s[ok], y[ok])
        ax.plot(fpr, tpr, color=color, label=label, lw=1.3)
    ax.plot([0, 1], [0, 1], ls=":", color="grey")
    ax.set_xlabel("1 - specificity")
    ax.set_ylabel("sensitivity")
    ax.legend(fontsize=6, loc="lower right")
    return _fig_png(fig)


def _fmt_table(title: str, t: pd.DataFrame) -> str:
    with pd.option_context("display.width", 250, "display.max_columns", 50, "display.max_colwidth", 40):
        return f"{title}\n{'=' * len(title)}\n{t.to_string()}\n"


class StatisticsWritten(dict):
    """``name -> path`` of every file :func:`write_statistics` wrote, plus what it could not compute and why.

    ``not_computed`` maps a statistic's name to the reason (too few patients
    with a result for it, no fracture labels ...); ``no_statistics`` is the
    reason when nothing could be computed at all (None otherwise).
    """

    def __init__(self, paths=(), not_computed=None, no_statistics: str | None = None):
        super().__init__(paths)
        self.not_computed: dict[str, str] = dict(not_computed or {})
        self.no_statistics = no_statistics

    def messages(self) -> list[str]:
        """One line per statistic not computed (or the one line that none could be)."""
        if self.no_statistics:
            return [f"no statistics could be computed: {self.no_statistics}"]
        return [f"statistics: {name} not computed: {why}" for name, why in self.not_computed.items()]


#: Minimum patients with a result for a correlation (Pearson r needs 3 pairs) and for the Eq. 6.3/6.4 refit
#: (4 coefficients and one degree of freedom), in at least one sex.
MIN_CORRELATION, MIN_REFIT = 3, 5
#: Minimum cases and controls (fracture 1 and 0) for an AUC with a DeLong CI and an odds ratio.
MIN_CASES = 2


def _missing(df: pd.DataFrame, cols) -> str | None:
    miss = [c for c in cols if c not in df]
    return f"the results have no column {miss[0]!r}" if miss else None


def _labels(df: pd.DataFrame) -> tuple[int, int]:
    if "fracture" not in df:
        return 0, 0
    y = pd.to_numeric(df["fracture"], errors="coerce")
    return int((y == 1).sum()), int((y == 0).sum())


def _why_not(name: str, df: pd.DataFrame, *, roi: str) -> str | None:
    """Why statistic ``name`` cannot be computed from ``df`` (the patients with a result), or None."""
    n_sex = {sx: int((df["sex"] == sx).sum()) for sx in ("female", "male")} if "sex" in df else {}
    counts = f"{n_sex.get('female', 0)} women and {n_sex.get('male', 0)} men"
    for sx, stem in (("female", "female"), ("male", "male")):
        if name.endswith(f"{stem}_body_parameters") or name.startswith(f"fig_6_{8 if sx == 'female' else 9}_"):
            return _missing(df, ("sex", "bmi_kg_m2")) or (
                None if n_sex.get(sx) else f"no {'woman' if sx == 'female' else 'man'} has a result")
    if name in ("table_6_6_force_correlations", "table_6_7_fri_correlations"):
        return _missing(df, ("sex",)) or (None if max(n_sex.values(), default=0) >= MIN_CORRELATION else
                                          f"needs at least {MIN_CORRELATION} patients of one sex with a result "
                                          f"(Pearson r), got {counts}")
    if name in ("table_6_8_discrimination", "roc"):
        cases, controls = _labels(df)
        if cases < MIN_CASES or controls < MIN_CASES:
            return (f"needs at least {MIN_CASES} patients with fracture = 1 and {MIN_CASES} with fracture = 0 "
                    f"among those with a result, got {cases} and {controls}")
        return _missing(df, ("neck_abmd_g_cm2",))
    if name == "eq_6_3_6_4_regression_refit":
        col = "force_subject_specific_N"
        miss = _missing(df, ("sex", col, "height_m", "mass_kg", "stt_m"))
        if miss:
            return miss
        ok = np.isfinite(pd.to_numeric(df[col], errors="coerce")) & np.isfinite(pd.to_numeric(df["stt_m"],
                                                                                               errors="coerce"))
        per = {sx: int((ok & (df["sex"] == sx)).sum()) for sx in ("female", "male")}
        return None if max(per.values()) >= MIN_REFIT else (
            f"needs at least {MIN_REFIT} patients of one sex with a subject-specific force and an STT, "
            f"got {per['female']} women and {per['male']} men")
    if name in ("fig_6_10_fri_vs_bmi", "fig_6_5_force_by_bmi"):
        return _missing(df, ("sex", "bmi_kg_m2"))
    return None


_TABLES = {
    "table_6_4_female_body_parameters": lambda df, roi, seed: T.body_parameter_table(df, sex="female"),
    "table_6_5_male_body_parameters": lambda df, roi, seed: T.body_parameter_table(df, sex="male"),
    "table_6_6_force_correlations": lambda df, roi, seed: T.force_correlation_table(df),
    "table_6_7_fri_correlations": lambda df, roi, seed: T.fri_correlation_table(df),
    "fig_6_8_female_fri_by_bmi_group": lambda df, roi, seed: T.fri_by_bmi_group_table(df, sex="female"),
    "fig_6_9_male_fri_by_bmi_group": lambda df, roi, seed: T.fri_by_bmi_group_table(df, sex="male"),
    "table_6_8_discrimination": lambda df, roi, seed: T.discrimination_table(df, roi=roi),
    "eq_6_3_6_4_regression_refit": lambda df, roi, seed: T.regression_refit_table(df, seed=seed),
}
_PLOTS = {
    "fig_6_10_fri_vs_bmi": lambda df, roi: fri_vs_bmi_png(df, roi=roi),
    "fig_6_5_force_by_bmi": lambda df, roi: force_by_bmi_png(df),
    "roc": lambda df, roi: roc_png(df, roi=roi),
}


def _drop_stale(out: Path, name: str, ext: str) -> None:
    """Remove an earlier run's file of a statistic not computed now (it would describe other patients)."""
    try:
        safe_join(out, f"{name}.{ext}").unlink()
    except FileNotFoundError:
        pass


def write_statistics(df: pd.DataFrame, out_dir, *, roi: str = "neck", seed: int = 0) -> StatisticsWritten:
    """Write every table (CSV) and plot (PNG) that can be computed, plus ``statistics.txt``.

    Only rows with ``status == "ok"`` (when the column exists) enter the
    statistics.  A statistic without enough patients with a result for it
    (see :func:`_why_not`: 3 of one sex for a correlation, 2 cases and 2
    controls for an AUC ...) is not written, and an earlier run's file of it
    is removed; the reasons are in the result's ``not_computed`` and in
    ``statistics.txt``.  With no patient with a result nothing but
    ``statistics.txt`` (saying why) is written.
    """
    out = Path(out_dir)
    n_all = len(df)
    if "status" in df:
        df = df[df["status"] == "ok"]
    paths: dict[str, Path] = {}
    not_computed: dict[str, str] = {}
    none = None
    if len(df) == 0:
        none = (f"no patient has a result ({n_all - len(df)} of {n_all} failed)" if n_all
                else "the results table is empty")
        not_computed = {name: none for name in (*_TABLES, *_PLOTS)}
    text = [f"Cohort statistics ({len(df)} patients with a result)\n"]
    for name, make in _TABLES.items():
        why = not_computed.get(name) or _why_not(name, df, roi=roi)
        if why:
            not_computed[name] = why
            _drop_stale(out, name, "csv")
            continue
        t = make(df, roi, seed)
        paths[name] = atomic_write_bytes(safe_join(out, f"{name}.csv"), frame_csv_bytes(t, index=True))
        text.append(_fmt_table(name.replace("_", " "), t))
    for name, plot in _PLOTS.items():
        why = not_computed.get(name) or _why_not(name, df, roi=roi)
        png = None if why else plot(df, roi)
        if png is None:
            not_computed[name] = why or "nothing to plot"
            _drop_stale(out, name, "png")
            continue
        paths[name] = atomic_write_bytes(safe_join(out, f"{name}.png"), png)
    if none:
        text.append(f"No statistics could be computed: {none}.\n")
    elif not_computed:
        text.append("Not computed:\n" + "".join(f"  {k}: {v}\n" for k, v in not_computed.items()))
    paths["statistics"] = atomic_write_text(safe_join(out, "statistics.txt"), "\n".join(text))
    return StatisticsWritten(paths, {} if none else not_computed, none)
