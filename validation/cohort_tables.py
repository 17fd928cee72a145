"""Reproduce the layout of thesis Tables 6.4-6.8 (and Fig. 6.10) on the synthetic 130-subject cohort.

    .venv/bin/python validation/cohort_tables.py [--out DIR] [--n 130] [--workers 2] [--seed 0]

Generates the synthetic cohort (hipfrac_core.cohort.synthetic: group sizes
and mean (SD) of Tables 6.4/6.5; documented fracture-label model), runs every
subject through the two-level model on a Dask LocalCluster (resumable: rerun
to continue), and writes/prints the tables.  The numbers are those of
phantoms, not of the thesis's patients: compare layouts and trends (e.g. the
sign of FRI vs BMI per method), not values.

:func:`cohort_tables` is the run (docs/model.md section 5 calls it on a
smaller cohort, in-process); :func:`main` prints it.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from hipfrac_core.cohort.manifest import read_manifest
from hipfrac_core.cohort.runner import CohortRun, run_cohort
from hipfrac_core.cohort.stats import Correlation, pearson
from hipfrac_core.cohort.summary import StatisticsWritten, write_statistics
from hipfrac_core.cohort.synthetic_images import make_synthetic_cohort


@dataclass(frozen=True)
class CohortTables:
    """A synthetic cohort's run, its statistics files and the aBMD ground-truth check.

    ``abmd_r``: Pearson r of the neck aBMD measured on each hip image (g/cm^2)
    against the value its phantom was generated with; ``abmd_bias`` /
    ``abmd_sd``: mean and SD of measured - generating (g/cm^2) over the
    ``abmd_n`` patients with a result.
    """

    run: CohortRun
    statistics: StatisticsWritten | None
    abmd_r: Correlation
    abmd_bias: float
    abmd_sd: float
    abmd_n: int

    def to_dict(self) -> dict:
        return {"run": self.run.to_dict(), "statistics": {k: str(v) for k, v in (self.statistics or {}).items()},
                "abmd_r": self.abmd_r.r, "abmd_bias_g_cm2": self.abmd_bias, "abmd_sd_g_cm2": self.abmd_sd,
                "abmd_n": self.abmd_n}


def cohort_tables(n: int = 130, out="validation/out/cohort130", *, workers: int = 2, seed: int = 0,
                  progress: bool = True, statistics: bool = True) -> CohortTables:
    """Make ``n`` synthetic subjects under ``out``, assess them (``workers`` 0: in-process) and write the tables.

    ``statistics=False`` skips the tables' files and plots (``write_statistics``);
    the results table ``run.table`` is what they are computed from.
    """
    out = Path(out)
    manifest = make_synthetic_cohort(n, out / "cohort", seed=seed, progress=progress)
    rows = read_manifest(manifest)
    res = run_cohort(rows, out / "run", workers=workers, progress=progress)
    paths = write_statistics(res.table, out / "statistics", seed=seed) if statistics else None
    # Ground truth check: the aBMD measured on each hip image vs the value the phantom was generated with.
    import pandas as pd

    truth = pd.read_csv(out / "cohort" / "subjects.csv")[["patient_id", "neck_abmd_g_cm2"]]
    truth = truth.rename(columns={"neck_abmd_g_cm2": "true_neck_abmd_g_cm2"})
    m = res.table.merge(truth, on="patient_id")
    m = m[m.status == "ok"]
    err = m.neck_abmd_g_cm2 - m.true_neck_abmd_g_cm2
    return CohortTables(res, paths, pearson(m.neck_abmd_g_cm2, m.true_neck_abmd_g_cm2), float(err.mean()),
                        float(err.std()), len(m))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="validation/out/cohort130")
    ap.add_argument("--n", type=int, default=130)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    c = cohort_tables(args.n, args.out, workers=args.workers, seed=args.seed)
    res, paths = c.run, c.statistics
    print(f"{res.n_ok} ok, {res.n_failed} failed, {res.n_skipped} resumed (same inputs), {len(res.reruns)} re-run "
          f"for changed inputs; {res.patients_per_minute:.1f} patients/min")
    print(f"measured vs generating neck aBMD (g/cm^2): r = {c.abmd_r}, "
          f"bias {c.abmd_bias:+.3f}, SD {c.abmd_sd:.3f}, n = {c.abmd_n}")
    if res.n_failed:
        print("failures:", res.table[res.table.status == "error"].error.value_counts().to_dict())
    assert paths is not None  # written unless asked not to
    print(paths["statistics"].read_text())
    print("files:", *sorted(str(p) for p in paths.values()), sep="\n  ")


if __name__ == "__main__":
    main()
