"""A small synthetic cohort through the real pipeline: killed halfway, resumed on a two-worker Dask LocalCluster.

The resumed run uses thread workers (``--threads``): two worker processes would spend ~15 s starting and
importing the stack, which the benchmark (benchmarks/bench_cohort.py) measures instead; the process path is
exercised there.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from hipfrac_core.cli import main
from hipfrac_core.cohort.manifest import read_manifest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_phantom_cohort_killed_and_resumed(tmp_path, capsys):
    src = tmp_path / "cohort"
    assert main(["phantom", "cohort", "--n", "4", "--out", str(src), "--seed", "3", "--json"]) == 0
    capsys.readouterr()
    manifest = src / "manifest.csv"
    rows = read_manifest(manifest)
    # one unreadable patient: recorded, never stops the run
    text = manifest.read_text().splitlines()
    text.append("BROKEN,images/nothing.dcm,,female,1.6,60,70,30,,1,,")
    manifest.write_text("\n".join(text) + "\n")
    out = tmp_path / "run"

    # 1. a sequential run, killed (SIGKILL) after two patients
    code = (f"import sys; from hipfrac_core.cli import main; "
            f"sys.exit(main(['cohort', {str(manifest)!r}, '--out', {str(out)!r}, '--workers', '0', "
            f"'--no-progress', '--no-stats']))")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pdir, t0 = out / "patients", time.time()
    while time.time() - t0 < 120 and len(list(pdir.glob("*.json")) if pdir.exists() else []) < 3:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = {p.stem for p in pdir.glob("*.json")}
    # the missing image is found by the client's resume check, before any patient is dispatched
    assert "BROKEN" in done and 2 <= len(done - {"BROKEN"}) < len(rows)
    assert all(json.loads((pdir / f"{d}.json").read_text())["status"] == "ok" for d in done - {"BROKEN"})

    # 2. resume on a two-worker LocalCluster: only the rest runs
    rc = main(["cohort", str(manifest), "--out", str(out), "--workers", "2", "--threads", "--no-progress", "--json"])
    res = json.loads(capsys.readouterr().out)
    # the run finished with a failed patient: exit 3, "ok": false, the failure counted
    assert rc == 3 and res["ok"] is False and res["engine"] == "dask LocalCluster(2 threads)"
    assert res["n_skipped"] == len(done) and res["n_run"] == len(rows) + 1 - len(done)
    assert (res["n_ok"], res["n_failed"]) == (len(rows), 1)
    df = pd.read_csv(out / "results.csv")
    assert list(df.patient_id) == [r.patient_id for r in rows] + ["BROKEN"]
    broken = df.set_index("patient_id").loc["BROKEN"]
    assert "hip image" in broken.error and "does not exist" in broken.error and broken.error_kind == "refused"
    # no image path in the table or the error text (a file name can hold a patient's name; issue 21)
    assert broken.hip == "<hip image>" and "'<hip image>'" in broken.error
    assert (df.hip == "<hip image>").all()
    assert df[df.status == "ok"].case_hash.str.fullmatch("[0-9a-f]{64}").all()
    ok = df[df.status == "ok"]
    assert (ok.fri_subject_specific_neck > 0).all() and (ok.force_yoshikawa_N > 0).all()
    rec = json.loads((pdir / f"{rows[0].patient_id}.json").read_text())
    assert rec["record"]["schema"] == "hipfrac.assessment/2"
    for name in ("table_6_4_female_body_parameters.csv", "statistics.txt", "fig_6_10_fri_vs_bmi.png"):
        assert (out / "statistics" / name).exists()
    # a correlation needs 3 patients of one sex with a result: written, or left out saying why
    most = int(ok.sex.value_counts().max())
    assert (out / "statistics" / "table_6_7_fri_correlations.csv").exists() == (most >= 3)
    if most < 3:
        assert res["statistics_not_computed"]["table_6_7_fri_correlations"].startswith("needs at least 3 patients")

    # 3. and again: nothing left to do
    rc = main(["cohort", str(manifest), "--out", str(out), "--workers", "0", "--no-progress", "--json", "--no-stats"])
    again = json.loads(capsys.readouterr().out)
    assert rc == 3 and again["n_failed"] == 1  # the recorded failure still counts
    assert again["n_run"] == 0 and again["n_skipped"] == len(rows) + 1
