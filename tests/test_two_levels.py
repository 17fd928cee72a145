"""The body level in a forked child (``assess(fork_body=True)``, the CLI's path) gives the serial results (issue 25).

The fork path must be invisible in the results: the same record, the same
FE arrays bit for bit, the same failure when a step fails, and the same
answer when the child dies.  That the child really did the body level is
seen in a fresh interpreter: the parent never imports scipy.integrate, which
only the fall uses.  With ``report=True`` (``hipfrac assess``) the child also
renders the report: the same bytes as rendered here, and a child that dies
first leaves the rendering to this process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hipfrac_core.assessment import assess
from hipfrac_core.case import CaseInputs
from hipfrac_core.demo import demo_patient
from hipfrac_core.options import AssessOptions
from hipfrac_core.stages import StageGraph
from hipfrac_core.two_levels import ForkedBody, can_fork

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not can_fork(), reason="the body level forks on Linux only")

ARRAYS = ("von_mises_pa", "von_mises_qp_pa", "youngs_modulus_pa", "yield_stress_pa", "abmd_g_cm2")


def _same(a, b) -> None:
    assert json.dumps(a.reproducible_dict(), sort_keys=True, default=str) == json.dumps(
        b.reproducible_dict(), sort_keys=True, default=str
    )
    assert a.fe.keys() == b.fe.keys()
    for name in a.fe:
        for k in ARRAYS:
            assert np.array_equal(getattr(a.fe[name], k), getattr(b.fe[name], k)), (name, k)
    ia, ib = a.body_level.impact, b.body_level.impact
    assert np.array_equal(ia.force_n, ib.force_n) and np.array_equal(ia.t_s, ib.t_s)


@pytest.fixture(scope="module")
def case():
    return CaseInputs(demo_patient(), AssessOptions(), ())


@pytest.fixture(scope="module")
def serial(case):
    return assess(case)


def test_forked_body_level_gives_the_serial_assessment(case, serial):
    g = StageGraph()
    forked = assess(case, graph=g, fork_body=True)
    assert forked
    _same(forked, serial)
    assert {"whole_body", "body"} <= set(g.computed())  # adopted from the child, kept for a re-run
    again = assess(case, graph=g)
    assert again.body is forked.body


def test_a_failed_whole_body_estimate_is_redone_here_alike(case):
    """A whole-body estimate that fails (the hip image given as the whole body) is not kept, so not handed back:
    computed again here, with the same fallback body, warnings and results."""
    p = case.patient
    bad = CaseInputs(p.replace(whole_body=p.hip), case.options, ())
    a, b = assess(bad), assess(bad, fork_body=True)
    assert a.body_estimate is not None and not a.body_estimate  # the estimate failed (with its reason)
    assert not b.body_estimate and b.body_estimate.reason == a.body_estimate.reason
    assert a.warnings == b.warnings
    _same(a, b)


class _DyingChild(StageGraph):
    """A graph whose body level kills the process computing it, unless it is the test's own process."""

    def __init__(self) -> None:
        super().__init__()
        self.parent = os.getpid()

    def body(self, case):
        if os.getpid() != self.parent:
            os.kill(os.getpid(), signal.SIGKILL)
        return super().body(case)


def test_a_killed_child_leaves_the_body_level_to_this_process(case, serial):
    g = _DyingChild()
    g.image(case, "hip")
    g.image(case, "whole_body")
    child = ForkedBody(g, case)
    child.join()
    assert g.entries(("body",)) == []  # the child sent nothing
    _same(assess(case, graph=g), serial)


_PROGRAM = r"""
import json, sys
from hipfrac_core.assessment import assess
from hipfrac_core.case import CaseInputs
from hipfrac_core.demo import demo_patient
from hipfrac_core.options import AssessOptions
case = CaseInputs(demo_patient(), AssessOptions(), ())
forked = assess(case, fork_body=True)
in_parent = "scipy.integrate" in sys.modules
serial = assess(case)
same = json.dumps(forked.reproducible_dict(), sort_keys=True, default=str) == json.dumps(
    serial.reproducible_dict(), sort_keys=True, default=str)
print(json.dumps({"integrate_in_parent": in_parent, "same": same, "ok": bool(forked)}))
"""


def test_the_child_computes_the_body_level():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    p = subprocess.run([sys.executable, "-c", _PROGRAM], capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.splitlines()[-1])
    assert d == {"integrate_in_parent": False, "same": True, "ok": True}


_KW = {"include_identifiers": False, "formats": ("json", "pdf", "html"), "ensemble": None, "trend": None}


def test_the_report_rendered_by_the_child_is_the_one_rendered_here(case, serial):
    """``report=True``: the child renders the finished assessment's files, byte for byte the serial ones."""
    from hipfrac_core.report import render_report

    g = StageGraph()
    g.image(case, "hip")
    g.image(case, "whole_body")
    with ForkedBody(g, case, report=True) as child:
        child.join()
        assert g.entries(("body",))  # the body level came back first
        got = child.render(serial, **_KW)
        assert child.render(serial, **_KW) is None  # one rendering per child: then the caller renders
    assert got == render_report(serial, **_KW)


class _DyingRenderer(StageGraph):
    """A graph whose child dies once the body level is sent (while it loads the report modules)."""

    def __init__(self) -> None:
        super().__init__()
        self.parent = os.getpid()

    def entries(self, stages):
        out = super().entries(stages)
        if os.getpid() != self.parent:
            import threading

            threading.Timer(0.0, lambda: os.kill(os.getpid(), signal.SIGKILL)).start()
        return out


def test_a_child_killed_before_rendering_leaves_the_report_to_this_process(case, serial, tmp_path):
    from hipfrac_core.report import read_report_set, render_report, write_report

    g = _DyingRenderer()
    g.image(case, "hip")
    g.image(case, "whole_body")
    child = ForkedBody(g, case, report=True)
    try:
        child.join()
        assert child.render(serial, **_KW) is None  # nothing came back
    finally:
        child.close()
    files = write_report(serial, tmp_path / "r", render=lambda a, **kw: None)  # a renderer with nothing
    assert read_report_set(tmp_path / "r")["case_hash"] == serial.case_hash
    assert files["pdf"].read_bytes() == render_report(serial, **_KW)["pdf"]


def test_run_case_forks_and_publishes_the_report_rendered_by_the_child(case, tmp_path):
    """``run_case(fork_body=True)``: the files of the same assessment rendered by the child and here agree."""
    from hipfrac_core.report import read_report_set, render_report
    from hipfrac_core.use_case import run_case

    run = run_case(case, out=tmp_path / "r", fork_body=True)
    assert run
    rep = read_report_set(tmp_path / "r")
    here = render_report(run.assessment, **_KW)
    assert (tmp_path / "r" / "report.pdf").read_bytes() == here["pdf"]
    assert (tmp_path / "r" / "report.html").read_bytes() == here["html"]
    assert json.loads(here["json"]) == rep
