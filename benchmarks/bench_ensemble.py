"""Timing of the fall ensemble (issue 15): n members, both load cases, all four ROIs, vs one assessment.

Measured in the same run on the demo patient: the best of ``--repeat``
full single-fall assessments (:func:`hipfrac_core.assessment.assess`: images,
body level, segmentation, three FE load cases), and the best of
``--repeat`` ensembles (:func:`hipfrac_core.ensemble.run_ensemble`, default
prior, Sobol', including building the FE unit solutions).  Prints both times,
the split of the ensemble (setup / members) and the ratio ensemble /
assessment.  Target: ratio <= 10 for n = 1000.  ``--load-model normal``
assesses the case with the normal-pressure load (``FEOptions``), which the
ensemble then uses too: each member's pressure is rebuilt for its force
direction (:mod:`hipfrac_core.ensemble.superposition`), so its cost per member
is higher than the uniform path's.

    .venv/bin/python benchmarks/bench_ensemble.py [--n 1000] [--repeat 3] [--load-model normal]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hipfrac_core.assessment import assess  # noqa: E402
from hipfrac_core.demo import demo_patient  # noqa: E402
from hipfrac_core.ensemble import run_ensemble  # noqa: E402
from hipfrac_core.options import AssessOptions, FEOptions  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--method", default="sobol", choices=("sobol", "mc"))
    ap.add_argument("--load-model", default="uniform", choices=("uniform", "normal"))
    args = ap.parse_args(argv)
    patient = demo_patient()
    options = AssessOptions(fe=FEOptions(load_model=args.load_model))
    assess(patient, options=options)  # warm-up: imports, caches
    t_single, a = float("inf"), None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        a = assess(patient, options=options)
        t_single = min(t_single, time.perf_counter() - t0)
    t_ens, r = float("inf"), None
    for i in range(args.repeat):
        t0 = time.perf_counter()
        r = run_ensemble(a, n=args.n, seed=i, method=args.method)
        t_ens = min(t_ens, time.perf_counter() - t0)
    d = r.to_dict()
    rois = sorted({roi for c in d["load_cases"].values() for roi in c})
    print(f"load model: {d['fe']['load_model']} ({d['fe']['element']}, {d['fe']['n_elements']} elements)")
    print(f"members: {r.n} ({args.method}), load cases: {', '.join(d['load_cases'])}, ROIs: {', '.join(rois)}")
    print(f"single-fall assessment (best of {args.repeat}): {t_single:.3f} s")
    print(f"ensemble (best of {args.repeat}):               {t_ens:.3f} s  "
          f"(setup {r.timing_s['setup']:.3f} s, members {r.timing_s['members']:.3f} s)")
    print(f"ratio ensemble / assessment: {t_ens / t_single:.2f}  (target <= 10)")
    neck = d["load_cases"]["subject_specific"]["neck"]
    print(f"subject-specific neck: median FRI {neck['fri_quantiles']['50']:.3f}, "
          f"P(FRI > 1) = {neck['p_fri_gt_1']:.3f} +- {neck['p_fri_gt_1_se']:.3f}, "
          f"single fall at percentile {neck['single_fall_percentile']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
