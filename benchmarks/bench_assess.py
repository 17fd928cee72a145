"""Per-patient time of one full assessment, broken down by step (demo patient, after warm-up).

    .venv/bin/python benchmarks/bench_assess.py [--repeat 5] [--element p1|p2]

Target (issue 6): one full assessment under 1 s on a 2-core machine after warm-up.
Prints a table: step, mean and min seconds over the repeats; then the time to
write the three report files.
"""
import argparse
import os
import tempfile
import time

import numpy as np

from hipfrac_core.assessment import AssessOptions, FEOptions, assess
from hipfrac_core.demo import demo_patient
from hipfrac_core.report import write_report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--element", choices=("p1", "p2"), default="p1")
    args = ap.parse_args()
    patient = demo_patient()
    opts = AssessOptions(fe=FEOptions(element=args.element))
    t = time.perf_counter()
    a = assess(patient, options=opts)  # warm-up: imports, caches
    print(f"warm-up (first call, includes imports): {time.perf_counter() - t:.2f} s; ok={bool(a)}")
    runs = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        a = assess(patient, options=opts)
        wall = time.perf_counter() - t
        runs.append({**a.timing_s, "wall": wall})
    steps = list(runs[0])
    print(f"\nassessment of the demo patient, element {args.element}, {args.repeat} repeats")
    print(f"{'step':24s} {'mean s':>8s} {'min s':>8s}")
    for s in steps:
        v = np.array([r.get(s, np.nan) for r in runs])
        print(f"{s:24s} {np.nanmean(v):8.3f} {np.nanmin(v):8.3f}")
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        write_report(a, d)
        print(f"{'write_report (3 files)':24s} {time.perf_counter() - t:8.3f}")
    mean_wall = np.mean([r["wall"] for r in runs])
    print(f"1-min load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (other jobs inflate the times)")
    print(f"\ntarget < 1 s per assessment: {'MET' if mean_wall < 1.0 else 'NOT MET'} ({mean_wall:.2f} s)")


if __name__ == "__main__":
    main()
