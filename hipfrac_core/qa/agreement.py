"""Agreement between readers (or between a reader and the automatic segmentation).

* :func:`bland_altman` -- bias and limits of agreement of paired
  measurements (Bland & Altman, Lancet 1986;327:307-310), with 95 %
  confidence intervals of the bias (t) and of each limit (the approximate
  standard error ``s * sqrt(1/n + z^2 / (2 (n - 1)))`` of Bland & Altman,
  Stat Methods Med Res 1999;8:135-160).
* :func:`icc_2_1` -- ICC(2,1) of Shrout & Fleiss (Psychol Bull
  1979;86:420-428): two-way random effects, absolute agreement, single
  rater (McGraw & Wong 1996's ICC(A,1)), from the two-way ANOVA mean
  squares, with the 95 % confidence interval of McGraw & Wong (Psychol
  Methods 1996;1:30-46, Table 7, case 2A; Satterthwaite degrees of freedom).
* :func:`quantity_agreement` -- both for one quantity of a table
  ``target -> {reviewer: value}`` (``hipfrac qa agreement``: the targets are
  the review items two or more reviewers decided, the values what their
  decisions measure, :mod:`hipfrac_core.qa.measure`): ICC(2,1) over the
  targets every reviewer measured, Bland-Altman for each pair of reviewers
  over the targets both measured.
* :func:`reviewer_tables` -- those tables from a case store
  (:class:`hipfrac_core.store.Store`): the decisions in force on each review
  item (its audit log) and the measurements recorded for them.

Shrout & Fleiss's worked example (6 targets, 4 judges; their Table 2):

>>> sf = [[9, 2, 5, 8], [6, 1, 3, 2], [8, 4, 6, 8], [7, 1, 2, 6], [10, 5, 6, 9], [6, 2, 4, 7]]
>>> r = icc_2_1(sf)
>>> round(r.icc, 2), round(r.lower, 3), round(r.upper, 2)
(0.29, 0.019, 0.76)
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from itertools import combinations
from typing import TYPE_CHECKING, Mapping, TypeVar

import numpy as np
from scipy import stats

from hipfrac_core.errors import InputError

if TYPE_CHECKING:
    from _typeshed import SupportsRichComparison

__all__ = ["BlandAltman", "ICC", "QuantityAgreement", "bland_altman", "icc_2_1", "quantity_agreement",
           "reviewer_tables", "MIN_TARGETS", "MEASURED_STATUSES"]

#: Decisions that measure the segmentation (a rejection says it cannot be measured).
MEASURED_STATUSES = ("accepted", "corrected")

#: Fewest targets (rated by every reviewer, or by both of a pair) an agreement is computed on.
MIN_TARGETS = 3

#: A target (review item id): sorted, so any keys that compare with each other.
_Target = TypeVar("_Target", bound="SupportsRichComparison")


@dataclass(frozen=True)
class BlandAltman:
    """Bias (mean of ``a - b``), SD of the differences, limits of agreement and their 95 % CIs."""

    n: int
    bias: float
    sd: float
    lower_loa: float
    upper_loa: float
    bias_ci: tuple[float, float]
    lower_loa_ci: tuple[float, float]
    upper_loa_ci: tuple[float, float]
    z: float

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ICC:
    """ICC(2,1) with its 95 % CI, the F test of ICC = 0 and the ANOVA mean squares.

    ``ms_rows``: between targets (Shrout & Fleiss's BMS); ``ms_columns``:
    between raters (JMS); ``ms_error``: residual (EMS).
    """

    icc: float
    lower: float
    upper: float
    f: float
    df1: int
    df2: int
    p: float
    n_targets: int
    n_raters: int
    ms_rows: float
    ms_columns: float
    ms_error: float

    def to_dict(self) -> dict:
        return asdict(self)


def _paired(a, b) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    if a.shape != b.shape:
        raise InputError(f"paired measurements need equal lengths, got {a.size} and {b.size}")
    if a.size < 3 or not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise InputError(f"Bland-Altman needs at least 3 finite pairs, got {a.size}")
    return a, b


def bland_altman(a, b, *, z: float = 1.96, confidence: float = 0.95) -> BlandAltman:
    """Bland-Altman agreement of paired measurements ``a`` and ``b`` (differences ``a - b``).

    ``z`` sets the limits (bias +- z SD): 1.96 for 95 % limits (Bland &
    Altman's 1986 worked example used 2).
    """
    a, b = _paired(a, b)
    d = a - b
    n = d.size
    bias, sd = float(d.mean()), float(d.std(ddof=1))
    t = float(stats.t.ppf(0.5 + confidence / 2, n - 1))
    se_bias = sd / math.sqrt(n)
    se_loa = sd * math.sqrt(1.0 / n + z * z / (2.0 * (n - 1)))
    lo, hi = bias - z * sd, bias + z * sd
    return BlandAltman(n=n, bias=bias, sd=sd, lower_loa=lo, upper_loa=hi,
                       bias_ci=(bias - t * se_bias, bias + t * se_bias),
                       lower_loa_ci=(lo - t * se_loa, lo + t * se_loa),
                       upper_loa_ci=(hi - t * se_loa, hi + t * se_loa), z=float(z))


def icc_2_1(ratings, *, confidence: float = 0.95) -> ICC:
    """ICC(2,1) of an (n targets, k raters) table without missing values (see module doc).

    Raises
    ------
    InputError
        Fewer than 2 targets or raters, missing values, or a table with no
        residual variance.
    """
    x = np.asarray(ratings, float)
    if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] < 2:
        raise InputError(f"ICC needs an (n >= 2 targets, k >= 2 raters) table, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise InputError("ICC needs every target rated by every rater (the table has missing values)")
    n, k = x.shape
    grand = x.mean()
    ss_rows = k * ((x.mean(axis=1) - grand) ** 2).sum()
    ss_cols = n * ((x.mean(axis=0) - grand) ** 2).sum()
    ss_err = ((x - grand) ** 2).sum() - ss_rows - ss_cols
    bms, jms = ss_rows / (n - 1), ss_cols / (k - 1)
    ems = ss_err / ((n - 1) * (k - 1))
    if ems <= 0:
        raise InputError("the ratings have no residual variance (identical up to rater offsets); ICC is undefined")
    icc = (bms - ems) / (bms + (k - 1) * ems + k * (jms - ems) / n)
    df1, df2 = n - 1, (n - 1) * (k - 1)
    f = bms / ems
    p = float(stats.f.sf(f, df1, df2))
    # McGraw & Wong (1996) Table 7, case 2A: Satterthwaite's df for the denominator
    a = k * icc / (n * (1 - icc))
    b = 1 + k * icc * (n - 1) / (n * (1 - icc))
    v = (a * jms + b * ems) ** 2 / ((a * jms) ** 2 / (k - 1) + (b * ems) ** 2 / df2)
    q = 0.5 + confidence / 2
    f_lo, f_hi = stats.f.ppf(q, df1, v), stats.f.ppf(q, v, df1)
    c = k * jms + (k * n - k - n) * ems
    lower = n * (bms - f_lo * ems) / (f_lo * c + n * bms)
    upper = n * (f_hi * bms - ems) / (c + n * f_hi * bms)
    return ICC(icc=float(icc), lower=float(lower), upper=float(upper), f=float(f), df1=df1, df2=df2, p=p,
               n_targets=n, n_raters=k, ms_rows=float(bms), ms_columns=float(jms), ms_error=float(ems))


@dataclass(frozen=True)
class QuantityAgreement:
    """Agreement of reviewers on one quantity.

    ``n`` and ``targets``: the targets every reviewer measured (the ICC's
    table, rows in ``targets`` order, columns in ``reviewers`` order);
    ``bland_altman``: ``"a - b"`` -> :class:`BlandAltman` of each pair of
    reviewers over the targets both measured (its own ``n``).
    """

    quantity: str
    reviewers: tuple[str, ...]
    n: int
    targets: tuple
    icc_2_1: ICC
    bland_altman: Mapping[str, BlandAltman]

    def to_dict(self) -> dict:
        return {"quantity": self.quantity, "reviewers": list(self.reviewers), "n": self.n,
                "targets": list(self.targets), "icc_2_1": self.icc_2_1.to_dict(),
                "bland_altman": {k: v.to_dict() for k, v in self.bland_altman.items()}}


def quantity_agreement(quantity: str, table: Mapping[_Target, Mapping[str, float]]) -> QuantityAgreement:
    """ICC(2,1) and pairwise Bland-Altman of one quantity from ``target -> {reviewer: value}``.

    Reviewers are sorted by name; a pair's differences are ``first - second``.

    >>> t = {1: {"a": 30.0, "b": 30.6}, 2: {"a": 34.0, "b": 34.2}, 3: {"a": 28.0, "b": 28.9}}
    >>> r = quantity_agreement("neck_width_mm", t)
    >>> r.reviewers, r.n, round(r.bland_altman["a - b"].bias, 3)
    (('a', 'b'), 3, -0.567)

    Raises
    ------
    InputError
        Fewer than 2 reviewers, or fewer than :data:`MIN_TARGETS` targets
        that every reviewer measured (the message gives the counts).
    """
    reviewers = tuple(sorted({r for v in table.values() for r in v}))
    complete = sorted(t for t, v in table.items() if all(r in v for r in reviewers))
    if len(reviewers) < 2 or len(complete) < MIN_TARGETS:
        raise InputError(f"agreement on {quantity!r} needs >= 2 reviewers who each measured the same "
                         f">= {MIN_TARGETS} items; got {len(reviewers)} reviewer(s) and {len(complete)} such item(s)")
    x = np.array([[table[t][r] for r in reviewers] for t in complete], float)
    pairs = {}
    for a, b in combinations(reviewers, 2):
        both = sorted(t for t, v in table.items() if a in v and b in v)
        pairs[f"{a} - {b}"] = bland_altman([table[t][a] for t in both], [table[t][b] for t in both])
    return QuantityAgreement(quantity=quantity, reviewers=reviewers, n=len(complete), targets=tuple(complete),
                             icc_2_1=icc_2_1(x), bland_altman=pairs)


def reviewer_tables(store, quantities) -> tuple[dict, dict]:
    """quantity -> {review item id: {reviewer: value}} over the items two or more reviewers decided.

    ``store`` is a :class:`hipfrac_core.store.Store`.  A reviewer's decision
    on an item is their newest one in force (:meth:`Store.decisions`: an
    undone decision is gone; "open" is no decision); accepted and corrected
    decisions count, with the value the store holds for that reviewer on
    the item's segmentation (:meth:`Store.measurements`, recorded when the
    decision was saved).  Also returns a summary:
    ``items_decided_by_two_or_more`` and ``items_rejected_by_some_only``
    (one reviewer rejected what another accepted or corrected).
    """
    measured = {q: store.measurements(q) for q in quantities}
    tables: dict = {q: {} for q in quantities}
    multi = split = 0
    for item in store.queue(status=None):
        latest: dict[str, str] = {}
        for status, _value, reviewer in store.decisions(item.id):
            latest[reviewer] = status  # oldest first: a reviewer's newest decision wins
        latest = {r: st for r, st in latest.items() if st != "open"}
        if len(latest) < 2:
            continue
        multi += 1
        split += len({st == "rejected" for st in latest.values()}) > 1
        usable = [r for r, st in latest.items() if st in MEASURED_STATUSES]
        for q in quantities:
            have = measured[q].get(item.segmentation_id, {})
            row = {r: have[r] for r in usable if r in have}
            if len(row) >= 2:
                tables[q][item.id] = row
    return tables, {"items_decided_by_two_or_more": multi, "items_rejected_by_some_only": split}
