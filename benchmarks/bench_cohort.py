"""Cohort throughput (patients per minute): in-process vs a 2-worker Dask LocalCluster, in one invocation.

    .venv/bin/python benchmarks/bench_cohort.py [--n 60] [--repeat 5] [--one-worker] [--keep DIR] [--ensemble N]
                                                [--report FILE.html]

Generates a synthetic cohort of N subjects (Tables 6.4/6.5 phantoms; not
timed), then runs it from scratch in-process (``workers=0``) and on a
LocalCluster of 2 worker processes, and prints for each

* the wall-clock rate (N / wall time, start-up included),
* the steady-state rate: the first result of every worker carries cluster
  start, imports and warm-up, so the rate is taken between it and the last
  result,
* the parallel efficiency = (2-worker rate) / (2 x in-process rate), for
  both rates, and the extrapolation to 1,000 patients (target: under 15
  minutes on 2 cores).

Fair baseline: every process of the run computes on one thread.  The
in-process engine runs in this process, so the benchmark pins it before
numpy is imported (``OMP/OPENBLAS/MKL_NUM_THREADS=1``,
``OPENCV_FOR_THREADS_NUM=1``), as each LocalCluster worker is pinned
(:func:`hipfrac_core.parallel.cluster_settings`); and one untimed
in-process assessment first loads the modules and caches, so every
in-process run is a warm process (the 2-worker run's start-up is its
cluster's: processes, imports, first assessment).

Load-robust figures: on a machine shared with other jobs the wall-clock
efficiency mostly measures the kernel's CPU share.  With
``kernel.sched_autogroup_enabled = 1`` (printed) the CPU is shared per
session, so while other sessions are busy the two workers and the
in-process run get the same share and the 2-worker run cannot be much
faster.  The benchmark therefore also prints, per run, the CPU cores it
received (CPU seconds of all its processes / wall seconds), and in the
summary the *work efficiency* (in-process CPU seconds / all processes'
CPU seconds of the 2-worker run, steady state and start-up included:
what the parallel run adds in CPU) and the workers' *busy fraction*
(time in the per-patient function / (workers x span): what they wait
for the client and the scheduler).  Their product estimates what an idle
machine would show.

It also times the client-side resume check alone (each row's case inputs:
SHA-256 of the image files, no decoding) as a share of a patient's
in-process time.  The machine is noisy: compare the numbers of one run with
each other (``--repeat R`` alternates the engines R times, default 5; the
summary prints the median and the spread, min-max, of the in-process
time, the 2-worker time and both efficiencies, each efficiency taken
within one repeat), and read the 1-minute load average printed beside
each run.  ``--report FILE.html`` adds one more 2-worker run inside
``distributed.performance_report`` (task stream, worker profiles,
transfers, scheduler overhead) on the same cluster settings as the
runner's; that run is not in the table.  The CPU seconds per patient
(of the client and of the ended worker processes) separate the work the
parallel run adds (start-up, imports, transfer) from time spent waiting
for a CPU that other jobs hold.

With ``--ensemble N`` it also runs the cohort in-process with each
patient's fall ensemble of N falls (``hipfrac cohort --ensemble N``) and
prints what the ensemble adds per patient (its ``time_ensemble_s`` column)
and the resulting rate.
"""
import os

# Before numpy/OpenCV are imported (here and in the in-process engine): one thread each, as in every worker.
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

# hipfrac imports are inside the functions: a LocalCluster's worker processes import this module
# (multiprocessing's spawn runs it as __mp_main__), and each would pay for them at start-up.


def _cpu_now() -> float:
    """CPU seconds of this process and of its live child processes (a LocalCluster's workers)."""
    import psutil

    me = psutil.Process()
    total = sum(me.cpu_times()[:2])
    for p in me.children(recursive=True):
        try:
            total += sum(p.cpu_times()[:2])
        except psutil.Error:  # a child that ended just now
            pass
    return total


def _timed_run(rows, out: Path, workers: int, options=None) -> dict:
    """One run from scratch; rates in patients per minute, CPU seconds of all processes."""
    from hipfrac_core.cohort.runner import run_cohort

    shutil.rmtree(out, ignore_errors=True)
    k = max(1, workers)  # results that carry a worker's start-up
    stamps: list[float] = []
    busy: list[float] = []
    cpu_at: dict[int, float] = {}

    def on_result(r: dict) -> None:
        stamps.append(time.perf_counter())
        if len(stamps) > k:
            busy.append(r.get("elapsed_s") or 0.0)
        if len(stamps) in (k, len(rows)):  # steady state: between the k-th and the last result
            cpu_at[len(stamps)] = _cpu_now()

    cpu0 = _cpu_s()
    t = time.perf_counter()
    res = run_cohort(rows, out, workers=workers, progress=False, options=options, on_result=on_result)
    wall = time.perf_counter() - t
    cpu = _cpu_s() - cpu0  # the worker processes have ended (the cluster is closed): their CPU is counted
    steady = 60 * (len(stamps) - k) / (stamps[-1] - stamps[k - 1]) if len(stamps) > k else float("nan")
    span = stamps[-1] - stamps[k - 1] if len(stamps) > k else float("nan")
    n_steady = len(stamps) - k
    steady_cpu = (cpu_at[len(rows)] - cpu_at[k]) / n_steady if n_steady and len(rows) in cpu_at else float("nan")
    return {"n": res.n_run, "ok": res.n_ok, "wall_s": wall, "start_s": stamps[k - 1] - t,
            "wall_rate": 60 * res.n_run / wall, "steady_rate": steady, "load": os.getloadavg()[0],
            "engine": res.engine, "table": res.table, "cpu_per_patient_s": cpu / max(1, res.n_run),
            "cpu_s": cpu, "cores": cpu / wall, "steady_cpu_per_patient_s": steady_cpu,
            "busy": sum(busy) / (k * span) if n_steady else float("nan")}


def _report_run(rows, out: Path, report: Path) -> None:
    """One more 2-worker run inside a Dask performance report, on a cluster started as the runner starts it.

    The workers' profiler is on for this run only (the runner's clusters keep it off).
    """
    from dask.distributed import Client, performance_report

    from hipfrac_core.cohort.runner import run_cohort
    from hipfrac_core.parallel import Engine, start_local_cluster

    shutil.rmtree(out, ignore_errors=True)
    with start_local_cluster(Engine(workers=2, profile=True)) as cluster, Client(cluster) as client:
        with performance_report(filename=str(report)):
            t = time.perf_counter()
            res = run_cohort(rows, out, scheduler=cluster.scheduler_address, progress=False)
            wall = time.perf_counter() - t
        del client
    print(f"performance report of one 2-worker run (cluster already started, profiler on): {report} "
          f"({res.n_ok} of {res.n_run} ok, {wall:.1f} s, load {os.getloadavg()[0]:.1f})")


def _cpu_s() -> float:
    """CPU seconds of this process and of its ended child processes (a LocalCluster's workers and nanny)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _autogroup() -> str:
    """The kernel's per-session CPU sharing setting, in words."""
    try:
        on = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return "unknown (no /proc/sys/kernel/sched_autogroup_enabled)"
    return "on (the CPU is shared per session)" if on else "off (the CPU is shared per process)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=60, help="patients per run (default 60)")
    ap.add_argument("--repeat", type=int, default=5, help="alternate the engines this many times (default 5)")
    ap.add_argument("--one-worker", action="store_true", help="also run a 1-worker LocalCluster")
    ap.add_argument("--keep", default=None, help="folder for the cohort images (default: a temp folder)")
    ap.add_argument("--ensemble", type=int, default=None, metavar="N",
                    help="also time an in-process run with a fall ensemble of N falls per patient")
    ap.add_argument("--report", default=None, metavar="FILE.html",
                    help="write a Dask performance report of one extra 2-worker run to this file")
    args = ap.parse_args()
    from hipfrac_core.cohort.manifest import read_manifest
    from hipfrac_core.cohort.synthetic_images import make_synthetic_cohort
    from hipfrac_core.cohort.worker import assess_manifest_row, row_case_inputs

    base = Path(args.keep or tempfile.mkdtemp(prefix="bench-cohort-"))
    t = time.perf_counter()
    manifest = make_synthetic_cohort(args.n, base / "cohort", seed=11, progress=False)
    print(f"generated {args.n} synthetic subjects in {time.perf_counter() - t:.1f} s (not part of the timings)")
    rows = read_manifest(manifest)

    # The resume check alone, as the runner does it in the client before dispatch (warm file cache).
    row_case_inputs(rows[0])
    t = time.perf_counter()
    for r in rows:
        row_case_inputs(r)
    hash_s = (time.perf_counter() - t) / len(rows)
    # The in-process engine runs in a warm process: its imports and first-call caches before any timing.
    t = time.perf_counter()
    assess_manifest_row(rows[0])
    print(f"warm-up of this process (imports + one assessment, not timed): {time.perf_counter() - t:.1f} s; "
          f"threads per process: OMP/OPENBLAS/MKL/OPENCV = {os.environ['OMP_NUM_THREADS']}/"
          f"{os.environ['OPENBLAS_NUM_THREADS']}/{os.environ['MKL_NUM_THREADS']}/{os.environ['OPENCV_FOR_THREADS_NUM']}"
          f"; kernel autogroup: {_autogroup()}")

    engines = [("in-process (workers=0)", 0), ("LocalCluster 2 worker processes", 2)]
    if args.one_worker:
        engines.insert(1, ("LocalCluster 1 worker process", 1))
    results: dict[int, list[dict]] = {w: [] for _, w in engines}
    print(f"\n{'engine':32s} {'n':>3s} {'ok':>3s} {'wall s':>6s} {'start s':>7s} {'wall/min':>8s} "
          f"{'steady/min':>10s} {'1000 (min)':>10s} {'CPU s/pat':>9s} {'steady':>6s} {'cores':>5s} "
          f"{'busy':>5s} {'load':>5s}")
    for rep in range(args.repeat):
        for label, w in engines:
            r = _timed_run(rows, base / f"run-{w}", w)
            results[w].append(r)
            print(f"{label:32s} {r['n']:3d} {r['ok']:3d} {r['wall_s']:6.1f} {r['start_s']:7.1f} {r['wall_rate']:8.1f} "
                  f"{r['steady_rate']:10.1f} {(r['start_s'] + 1000 * 60 / r['steady_rate']) / 60:10.1f} "
                  f"{r['cpu_per_patient_s']:9.2f} {r['steady_cpu_per_patient_s']:6.2f} {r['cores']:5.2f} "
                  f"{r['busy']:5.2f} {r['load']:5.1f}")
    print("(per patient: 'CPU s/pat' all processes, start-up included; 'steady' between the workers' first "
          "results and the last; 'cores' = CPU s / wall s the run received; 'busy' = the workers' share of the "
          "steady span inside the per-patient function; 'load' = 1-min load average after the run)")

    def med(w, key):
        return statistics.median(r[key] for r in results[w])

    pairs = list(zip(results[0], results[2]))
    eff = {"steady state": [b["steady_rate"] / (2 * a["steady_rate"]) for a, b in pairs],
           "start-up included": [b["wall_rate"] / (2 * a["wall_rate"]) for a, b in pairs]}
    work = {"steady state": [a["steady_cpu_per_patient_s"] / b["steady_cpu_per_patient_s"] for a, b in pairs],
            "start-up included": [a["cpu_s"] / b["cpu_s"] for a, b in pairs]}
    rows_out = [("in-process wall time (s)", [r["wall_s"] for r in results[0]], None),
                ("2-worker wall time (s)", [r["wall_s"] for r in results[2]], None),
                ("2-worker start-up to 1st result (s)", [r["start_s"] for r in results[2]], None),
                ("efficiency, steady state", eff["steady state"], 0.85),
                ("efficiency, start-up included", eff["start-up included"], 0.7),
                ("cores received, in-process", [r["cores"] for r in results[0]], None),
                ("cores received, 2 workers", [r["cores"] for r in results[2]], None),
                ("work efficiency (CPU), steady state", work["steady state"], None),
                ("work efficiency (CPU), with start-up", work["start-up included"], None),
                ("2-worker busy fraction, steady state", [r["busy"] for r in results[2]], None),
                ("idle-machine estimate, steady state",
                 [w * b["busy"] for w, (_, b) in zip(work["steady state"], pairs)], 0.85),
                ("1-min load average after the run", [r["load"] for r in results[0] + results[2]], None)]
    print(f"\n{args.repeat} repeats of {args.n} patients, in-process and 2 workers alternated")
    print(f"{'figure':38s} {'median':>8s} {'min':>8s} {'max':>8s} {'spread':>8s} {'target':>8s}")
    for what, xs, target in rows_out:
        tgt = f">= {target:.2f}" if target is not None else ""
        print(f"{what:38s} {statistics.median(xs):8.2f} {min(xs):8.2f} {max(xs):8.2f} {max(xs) - min(xs):8.2f} "
              f"{tgt:>8s}")
    print("efficiency = 2-worker rate / (2 x in-process rate) within one repeat; work efficiency = in-process CPU s / "
          "2-worker CPU s (all processes); idle-machine estimate = work efficiency x busy fraction")
    if med(2, "cores") < 1.8:
        print(f"NOTE: the 2-worker runs received {med(2, 'cores'):.2f} cores of 2 (the in-process ones "
              f"{med(0, 'cores'):.2f} of 1): other jobs held the CPU, kernel autogroup {_autogroup()}; the wall "
              "efficiencies above measure that share, not the runner. Read the work efficiency and busy fraction.")
    per_patient_s = 60 / med(0, "steady_rate")
    print(f"client-side resume check (case inputs of a row, file hashing only): {1e3 * hash_s:.2f} ms per patient "
          f"= {100 * hash_s / per_patient_s:.2f} % of an in-process patient ({per_patient_s:.2f} s)")
    if args.ensemble:
        from hipfrac_core.assessment import AssessOptions

        r = _timed_run(rows, base / "run-ensemble", 0, AssessOptions(ensemble_n=args.ensemble))
        ens = r["table"]["time_ensemble_s"].astype(float)
        print(f"fall ensemble of {args.ensemble} falls (in-process): {ens.median():.2f} s per patient (median) = "
              f"{100 * ens.median() / per_patient_s:.0f} % of an assessment; {r['steady_rate']:.1f} patients/min "
              f"steady ({r['ok']} of {r['n']} ok)")
    if args.report:
        _report_run(rows, base / "run-report", Path(args.report))
    print(f"\n{os.cpu_count()} CPUs; medians over --repeat")
    print("targets: parallel efficiency >= 0.85 steady state, >= 0.7 start-up included (60 patients); "
          "1,000 patients in under 15 minutes on 2 cores")
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
