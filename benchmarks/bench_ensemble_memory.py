"""Memory per fall of the fall ensemble (issue 21): peak RSS of ``run_ensemble`` at two sizes, in child processes.

Each size runs in its own child process (a fresh interpreter: the peak is
that run's alone): the demo patient is assessed, then
:func:`hipfrac_core.ensemble.run_ensemble` runs with ``n`` members (default
prior, Sobol').  The child reports its peak RSS (``ru_maxrss``) before and
after the ensemble; the memory per fall is the slope between the two sizes,
(peak(n2) - peak(n1)) / (n2 - n1), so the fixed cost (interpreter, FE unit
solutions) cancels.  Issue 21 measured ``hipfrac assess --ensemble 65536
--sensitivity`` at a 2.0 GB peak, about 30 kB per fall; the target is
<= 2 kB per fall.

    .venv/bin/python benchmarks/bench_ensemble_memory.py [--sizes 1024 8192]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = """
import json, resource, sys
from hipfrac_core.assessment import assess
from hipfrac_core.demo import demo_patient
from hipfrac_core.ensemble import run_ensemble
a = assess(demo_patient())
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
r = run_ensemble(a, n=int(sys.argv[1]), seed=0)
r.to_dict()
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"n": r.n, "before": before, "after": after}))
"""


def peak(n: int) -> dict:
    """Peak RSS (bytes) of a child process before and after an ensemble of ``n`` falls."""
    out = subprocess.run([sys.executable, "-c", _CHILD, str(n)], cwd=ROOT, capture_output=True, text=True,
                         check=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs=2, default=(1024, 8192), metavar=("N1", "N2"))
    args = ap.parse_args(argv)
    lo, hi = (peak(n) for n in args.sizes)
    for r in (lo, hi):
        print(f"n = {r['n']:6d}: peak RSS {r['after'] / 2**20:7.1f} MiB "
              f"(after the assessment {r['before'] / 2**20:.1f} MiB)")
    per_fall = (hi["after"] - lo["after"]) / (hi["n"] - lo["n"])
    print(f"memory per fall: {per_fall / 1024:.1f} kB (slope between n = {lo['n']} and {hi['n']}; target <= 2 kB)")
    print(f"extrapolated peak at n = 65536: {(lo['after'] + per_fall * (65536 - lo['n'])) / 2**30:.2f} GiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
