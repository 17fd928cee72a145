"""The body level in a forked child (``assess(fork_body=True)``, the CLI's path) gives the serial results (issue 25).

The fork path must be invisible in the results: the same record, the same
FE arrays bit for bit, the same failure when a step fails, and the same
answer when the child dies.  That the child really did the body level is
seen in a fresh interpreter: the parent never imports scipy.integrate, which
only the fall uses.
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
    assert json.dumps(a.reproducible_dict(), sort_keys=True, default=str) == \
        json.dumps(b.reproducible_dict(), sort_keys=True, default=str)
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
    p = subprocess.run([sys.executable, "-c", _PROGRAM], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.splitlines()[-1])
    assert d == {"integrate_in_parent": False, "same": True, "ok": True}
