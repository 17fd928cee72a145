"""The cohort runner: per-patient JSON, failures recorded, resume after a kill, Dask LocalCluster.

These tests use a cheap per-patient function so they test the runner's
bookkeeping; the end-to-end cohort with the real ``assess`` is in
test_cohort_end_to_end.py.
"""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hipfrac_core.cohort.manifest import ManifestRow
from hipfrac_core.cohort.runner import load_results, run_cohort

REPO = Path(__file__).resolve().parents[2]


def _rows(n):
    return [ManifestRow(patient_id=f"P{i:03d}", hip=f"/nowhere/{i}.dcm", sex="female" if i % 2 else "male",
                        height_m=1.5 + 0.01 * i, mass_kg=50.0 + i) for i in range(n)]


def bmi_func(row):
    if row.patient_id == "P003":
        raise RuntimeError("segmentation failed: no femur found")
    return {"row": {"bmi_kg_m2": row.mass_kg / row.height_m**2}, "record": {"ok": True}}


def test_in_process_run_records_failures_and_writes_table(tmp_path):
    res = run_cohort(_rows(6), tmp_path, func=bmi_func, workers=0, progress=False)
    assert (res.n_total, res.n_ok, res.n_failed, res.n_run) == (6, 5, 1, 6)
    df = res.table
    assert list(df.patient_id) == [f"P{i:03d}" for i in range(6)]
    bad = df.set_index("patient_id").loc["P003"]
    assert bad.status == "error" and "no femur found" in bad.error
    rec = json.loads((tmp_path / "patients" / "P003.json").read_text())
    assert "RuntimeError" in rec["traceback"]
    ok = df.set_index("patient_id").loc["P002"]
    assert ok.bmi_kg_m2 == pytest.approx(52.0 / 1.52**2)
    assert res.table_path.name == "results.csv" and res.table_path.exists()
    # rerun: nothing to do; with retry_failed only the failure re-runs
    again = run_cohort(_rows(6), tmp_path, func=bmi_func, workers=0, progress=False)
    assert again.n_run == 0 and again.n_skipped == 6
    retry = run_cohort(_rows(6), tmp_path, func=bmi_func, workers=0, progress=False, retry_failed=True)
    assert retry.n_run == 1


def test_two_worker_local_cluster(tmp_path):
    # threads (processes=False): the toy function lives in this test module, which
    # worker processes could not import; the real cohort test uses processes.
    res = run_cohort(_rows(8), tmp_path, func=bmi_func, workers=2, processes=False, progress=False)
    assert res.engine == "dask LocalCluster(2 threads)"
    assert (res.n_ok, res.n_failed) == (7, 1)
    assert len(list((tmp_path / "patients").glob("*.json"))) == 8


def test_parquet_table_round_trips(tmp_path):
    import pandas as pd

    res = run_cohort(_rows(4), tmp_path, func=bmi_func, workers=0, fmt="parquet", progress=False)
    assert res.table_path.name == "results.parquet"
    back = pd.read_parquet(res.table_path)
    assert list(back.patient_id) == [f"P{i:03d}" for i in range(4)]
    assert back.set_index("patient_id").loc["P003"].status == "error"
    assert back.set_index("patient_id").loc["P001"].bmi_kg_m2 == pytest.approx(51.0 / 1.51**2)


SCRIPT = textwrap.dedent("""
    import sys, time
    from hipfrac_core.cohort.manifest import ManifestRow
    from hipfrac_core.cohort.runner import run_cohort

    def slow(row):
        time.sleep(0.15)
        return {"row": {"x": 1.0}, "record": None}

    if __name__ == "__main__":
        rows = [ManifestRow(patient_id=f"P{i:03d}", hip="h", sex="female", height_m=1.6, mass_kg=60.0)
                for i in range(int(sys.argv[2]))]
        run_cohort(rows, sys.argv[1], func=slow, workers=0, progress=False)
""")


def test_resume_after_kill(tmp_path):
    out = tmp_path / "run"
    script = tmp_path / "run_cohort.py"
    script.write_text(SCRIPT)
    n = 20
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(n)], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    pdir = out / "patients"
    t0 = time.time()
    while time.time() - t0 < 60:
        if pdir.exists() and len(list(pdir.glob("*.json"))) >= 5:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = {p.name: json.loads(p.read_text()) for p in pdir.glob("*.json")}  # every file parses
    assert 5 <= len(first) < n
    assert not (out / "results.csv").exists()  # killed before the end-of-run table

    seen = []
    res = run_cohort([__import__("hipfrac_core.cohort.manifest", fromlist=["ManifestRow"]).ManifestRow(
        patient_id=f"P{i:03d}", hip="h", sex="female", height_m=1.6, mass_kg=60.0) for i in range(n)],
        out, func=lambda r: (seen.append(r.patient_id), {"row": {"x": 2.0}, "record": None})[1],
        workers=0, progress=False)
    assert res.n_skipped == len(first) and res.n_run == n - len(first)
    assert set(seen).isdisjoint({k[:-5] for k in first})  # done patients were not recomputed
    df = load_results(out)
    assert len(df) == n and (df.status == "ok").all()
    tokens = {json.loads(p.read_text())["run_token"] for p in pdir.glob("*.json")}
    assert len(tokens) == 2


def test_existing_scheduler_address(tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster:
        res = run_cohort(_rows(4), tmp_path, func=bmi_func, scheduler=cluster.scheduler_address, progress=False)
    assert res.engine.startswith("dask scheduler tcp://") or res.engine.startswith("dask scheduler inproc://")
    assert (res.n_ok, res.n_failed) == (3, 1)


def test_custom_func_resumes_by_its_manifest_row(tmp_path, capsys):
    rows = _rows(4)
    run_cohort(rows, tmp_path, func=bmi_func, workers=0, progress=False)
    before = {p.name: p.read_bytes() for p in (tmp_path / "patients").glob("*.json")}
    capsys.readouterr()
    rows[1] = rows[1].__class__(**{**rows[1].to_dict(), "mass_kg": 90.0})
    res = run_cohort(rows, tmp_path, func=bmi_func, workers=0, progress=False)
    assert (res.n_run, res.reruns) == (1, {"P001": "patient parameters changed (mass_kg)"})
    assert "P001: re-run: patient parameters changed (mass_kg)" in capsys.readouterr().err
    assert res.table.set_index("patient_id").loc["P001"].bmi_kg_m2 == pytest.approx(90.0 / 1.51**2)
    after = {p.name: p.read_bytes() for p in (tmp_path / "patients").glob("*.json")}
    assert {k for k in after if after[k] != before[k]} == {"P001.json"}


def test_result_without_a_case_hash_is_rerun_and_says_why(tmp_path):
    run_cohort(_rows(2), tmp_path, func=bmi_func, workers=0, progress=False)
    p = tmp_path / "patients" / "P000.json"
    old = json.loads(p.read_text())
    del old["case_hash"], old["case_inputs"]  # as an older hipfrac wrote it
    p.write_text(json.dumps(old))
    res = run_cohort(_rows(2), tmp_path, func=bmi_func, workers=0, progress=False)
    assert res.n_run == 1 and "no case hash" in res.reruns["P000"]


def test_failures_are_labelled_refused_or_bug(tmp_path):
    from hipfrac_core.errors import ImageError

    def func(row):
        if row.patient_id == "P000":
            raise ImageError("hip image has no pixel spacing; expected --hip-spacing")
        if row.patient_id == "P001":
            return {"row": {"x": 1 / 0}}
        return {"row": {"x": 1.0}}

    df = run_cohort(_rows(3), tmp_path, func=func, workers=0, progress=False).table.set_index("patient_id")
    assert list(df.status) == ["error", "error", "ok"]
    assert (df.loc["P000"].error_kind, df.loc["P001"].error_kind) == ("refused", "bug")
    assert "ZeroDivisionError" in df.loc["P001"].error


@pytest.mark.parametrize("kw,msg", [(dict(fmt="xlsx"), "format must be one of"),
                                    (dict(workers=-1), "workers must be an integer >= 0"),
                                    (dict(workers=1.5), "workers must be an integer >= 0")])
def test_bad_run_arguments_are_refused_before_any_work(tmp_path, kw, msg):
    from hipfrac_core.errors import HipfracError

    with pytest.raises(HipfracError, match=msg):
        run_cohort(_rows(2), tmp_path / "out", func=bmi_func, progress=False, **kw)
    assert not (tmp_path / "out").exists()


def test_options_belong_to_the_default_function(tmp_path):
    from hipfrac_core.assessment import AssessOptions

    with pytest.raises(TypeError, match="custom func carries its own"):
        run_cohort(_rows(1), tmp_path, func=bmi_func, options=AssessOptions(), progress=False)


def _refuse_or_break(row):
    from hipfrac_core.errors import AssessmentFailed

    if row.patient_id == "P001":
        raise AssessmentFailed("segmentation failed: the femoral head was not found")
    raise KeyError("stage")  # a coding bug


def test_a_refusal_reads_as_words_and_only_a_bug_names_its_exception(tmp_path):
    """results.csv holds the core's sentence for a refused patient, not "AssessmentFailed: ..." (issue 20)."""
    res = run_cohort(_rows(3), tmp_path, func=_refuse_or_break, workers=0, progress=False)
    df = res.table.set_index("patient_id")
    assert df.loc["P001", "error"] == "segmentation failed: the femoral head was not found"
    assert df.loc["P001", "error_kind"] == "refused"
    assert df.loc["P002", "error"].startswith("internal error (a bug in hipfrac): KeyError")
    assert "AssessmentFailed" not in (tmp_path / "results.csv").read_text()
