"""The cohort on the one executor (hipfrac_core.parallel) with worker processes: behaviour, never timings.

* the same results serial (``workers=0``) and on a two-process LocalCluster (the real ``assess``);
* a patient whose worker process dies is that patient's failure (``error_kind = "worker"``), the others go on;
* Ctrl+C cancels the run: the finished patients are kept (their JSON and the table), the cluster's processes
  are gone, and a resumed run does only the rest.

The worker processes cannot import this test module, so the runs with a toy per-patient function are scripts
(with the ``if __name__ == "__main__":`` guard a LocalCluster of processes needs; Dask ships a function of a
script's ``__main__`` by value).  benchmarks/bench_cohort.py measures the speed.
"""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from hipfrac_core.cohort.manifest import ManifestRow, read_manifest
from hipfrac_core.cohort.runner import load_results, run_cohort
from hipfrac_core.cohort.synthetic_images import make_synthetic_cohort

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}

#: What two runs of the same case may differ in: when and how fast they ran.
_RUN_KEYS = ("elapsed_s", "run_token")
_RECORD_RUN_KEYS = ("created_utc", "timing_s")


def _without_run_details(res: dict) -> dict:
    out = {k: v for k, v in res.items() if k not in _RUN_KEYS}
    out["row"] = {k: v for k, v in res["row"].items() if not k.startswith("time_")}
    out["record"] = {k: v for k, v in res["record"].items() if k not in _RECORD_RUN_KEYS}
    return out


@pytest.mark.slow
def test_two_worker_processes_give_the_serial_results(tmp_path):
    manifest = make_synthetic_cohort(3, tmp_path / "cohort", seed=7, progress=False)
    rows = read_manifest(manifest)
    serial = run_cohort(rows, tmp_path / "serial", workers=0, progress=False)
    parallel = run_cohort(rows, tmp_path / "parallel", workers=2, progress=False)
    assert (serial.engine, parallel.engine) == ("in-process", "dask LocalCluster(2 processes)")
    assert serial.n_ok == parallel.n_ok == 3

    def table(run):
        return run.table.drop(columns=[c for c in run.table if c.startswith("time_") or c == "elapsed_s"])

    pd.testing.assert_frame_equal(table(serial), table(parallel), check_exact=True)  # manifest order, every column
    for r in rows:
        one, two = (json.loads((tmp_path / d / "patients" / f"{r.patient_id}.json").read_text())
                    for d in ("serial", "parallel"))
        assert _without_run_details(one) == _without_run_details(two)  # the whole record, number for number


def _script(tmp_path: Path, body: str) -> Path:
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent("""
        import json, os, sys, time
        from hipfrac_core.cohort.manifest import ManifestRow
        from hipfrac_core.cohort.runner import run_cohort

        def rows(n):
            return [ManifestRow(patient_id=f"P{i:03d}", hip="h", sex="female", height_m=1.6, mass_kg=60.0 + i)
                    for i in range(n)]
    """) + textwrap.dedent(body))
    return script


def _run_alone(script: Path, out: Path):
    """The script started in a session (process group) of its own; its output goes to files.

    Files, not pipes: a worker process left behind would hold a pipe open and hang the reader.
    """
    stdout, stderr = out.parent / "stdout.txt", out.parent / "stderr.txt"
    with open(stdout, "w") as o, open(stderr, "w") as e:
        proc = subprocess.Popen([sys.executable, str(script), str(out)], cwd=REPO, env=ENV, start_new_session=True,
                                stdout=o, stderr=e)
    return proc, stdout, stderr


def _assert_group_ends(proc, within_s: float = 30.0) -> None:
    """The executor closed its cluster: no process of the run (worker, nanny) is left once the client ended."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < within_s:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    pytest.fail("processes of the run (its Dask workers) are still running after the client ended")


def _kill_group(proc) -> None:
    """Kill what is left of the processes this test started (its own process group only)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def test_a_worker_that_dies_is_that_patients_failure(tmp_path):
    script = _script(tmp_path, """
        def func(row):
            if row.patient_id == "P002":
                os._exit(3)  # the worker process dies (a segfault in a native library, the OOM killer ...)
            return {"row": {"x": row.mass_kg}, "record": None}

        if __name__ == "__main__":
            res = run_cohort(rows(6), sys.argv[1], func=func, workers=2, progress=False)
            print(json.dumps({"engine": res.engine, "n_ok": res.n_ok, "n_failed": res.n_failed}))
    """)
    out = tmp_path / "out"
    proc, stdout, stderr = _run_alone(script, out)
    try:
        assert proc.wait(timeout=300) == 0, stderr.read_text()[-3000:]
        _assert_group_ends(proc)
    finally:
        _kill_group(proc)
    summary = json.loads(stdout.read_text().strip().splitlines()[-1])
    assert summary == {"engine": "dask LocalCluster(2 processes)", "n_ok": 5, "n_failed": 1}
    df = pd.read_csv(out / "results.csv").set_index("patient_id")
    bad = df.loc["P002"]
    assert bad.status == "error" and bad.error_kind == "worker" and "KilledWorker" in bad.error
    ok = df.drop(index="P002")
    assert (ok.status == "ok").all() and list(ok.x) == [60.0 + i for i in (0, 1, 3, 4, 5)]


def test_ctrl_c_cancels_the_run_and_a_resumed_run_does_only_the_rest(tmp_path):
    n = 40
    script = _script(tmp_path, f"""
        def func(row):
            time.sleep(0.3)
            return {{"row": {{"x": row.mass_kg}}, "record": None}}

        if __name__ == "__main__":
            run_cohort(rows({n}), sys.argv[1], func=func, workers=2, progress=False)
    """)
    out = tmp_path / "out"
    proc, _, stderr = _run_alone(script, out)
    pdir = out / "patients"
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 240 and len(list(pdir.glob("*.json")) if pdir.exists() else []) < 4:
            assert proc.poll() is None, stderr.read_text()[-3000:]
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl+C in a terminal reaches the client and its workers (the group)
        assert proc.wait(timeout=120) != 0 and "KeyboardInterrupt" in stderr.read_text()
        _assert_group_ends(proc)
    finally:
        _kill_group(proc)
    first = {p.stem: json.loads(p.read_text()) for p in pdir.glob("*.json")}
    assert 4 <= len(first) < n
    assert all(r["status"] == "ok" for r in first.values())  # an interrupted patient is not recorded as failed
    table = pd.read_csv(out / "results.csv")  # written on the way out
    assert sorted(table.patient_id) == sorted(first)

    seen = []
    rows = [ManifestRow(patient_id=f"P{i:03d}", hip="h", sex="female", height_m=1.6, mass_kg=60.0 + i)
            for i in range(n)]
    res = run_cohort(rows, out, func=lambda r: (seen.append(r.patient_id), {"row": {"x": -1.0}, "record": None})[1],
                     workers=0, progress=False)
    assert (res.n_skipped, res.n_run) == (len(first), n - len(first))
    assert set(seen) == {r.patient_id for r in rows} - set(first)
    df = load_results(out, rows)
    assert list(df.patient_id) == [r.patient_id for r in rows] and (df.status == "ok").all()
