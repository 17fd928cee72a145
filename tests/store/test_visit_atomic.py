"""A visit and its report: neither or both (issue 21).

``hipfrac assess --db`` is SIGKILLed (a subprocess, stopped by the
``HIPFRAC_TEST_VISIT_PAUSE`` hook of :mod:`hipfrac_core.use_case`) at three
points: the visit filed pending, the report rendered (its hash recorded),
the report published but the visit not yet marked.  After each kill
``hipfrac history`` shows no visit whose report is not there; the next run
of the same case completes it -- one visit, with its report.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.store import Store
from hipfrac_core.store.visits import pending_visits

REPO = Path(__file__).resolve().parents[2]
ASSETS = REPO / "assets" / "demo"
ASSESS = ["assess", "--hip", str(ASSETS / "hip.dcm"), "--sex", "female", "--height", "1.6", "--weight", "62",
          "--neck-abmd", "0.76", "--patient", "P-1"]


def _killed_at(point: str, db: Path, out: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO), "HIPFRAC_TEST_VISIT_PAUSE": point, "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, "-m", "hipfrac_core.cli", *ASSESS, "--db", str(db), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True)
    seen = []
    try:
        for line in proc.stderr:  # the child says where it stopped, then waits to be killed
            seen.append(line)
            if line.strip() == f"hipfrac-test-paused {point}":
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        proc.wait(timeout=600)
    assert proc.returncode == -signal.SIGKILL, "".join(seen)[-2000:]


def _history(db: Path, capsys) -> list[dict]:
    assert hipfrac(["history", "P-1", "--db", str(db), "--json"]) == 0
    return json.loads(capsys.readouterr().out)["assessments"]


@pytest.mark.parametrize("point, published", [("filed", False), ("rendered", False), ("published", True)])
def test_a_kill_never_leaves_a_visit_without_its_report(point, published, tmp_path, capsys):
    db, out = tmp_path / "h.sqlite", tmp_path / "report"
    _killed_at(point, db, out)
    assert (out / "report.json").is_file() == published  # where the kill landed
    assert _history(db, capsys) == []  # a pending visit is no visit, with or without its report
    with Store(db) as s:
        assert len(pending_visits(s)) == 1 and len(s.history("P-1")) == 1
    # the next run of the same case completes it: one visit, with its report
    assert hipfrac([*ASSESS, "--db", str(db), "--out", str(out), "--json", "--replace"]) == 0
    run = json.loads(capsys.readouterr().out)
    visits = _history(db, capsys)
    assert len(visits) == 1 and visits[0]["case_hash"] == run["case_hash"]
    assert json.loads((out / "report.json").read_text())["case_hash"] == run["case_hash"]
    with Store(db) as s:
        assert pending_visits(s) == {} and len(s.history("P-1")) == 1
