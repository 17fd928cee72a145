"""``hipfrac assess`` of one patient loads only what it uses (issue 25, one-patient wall time).

A behaviour test, not a timing (``benchmarks/bench_assess.py`` times it):
the CLI's own ``main()`` assesses the demo patient and writes its three
report files in one fresh interpreter, which must not have imported
scipy.stats (skimage.feature.corner used to pull it in for the Harris
corners), matplotlib (the point-in-polygon of the ROIs and the heat map's
colour table) nor jsonschema's optional format-checker libraries (the
report's schema is validated without format checks), nor requests and tqdm
(pydicom's test-file downloader), nor unittest (numpy.testing, which
scipy's array-API layer touches and the CLI loads lazily).  Those libraries
still import afterwards for whoever needs them.

On Linux the body level and the report's rendering run in a forked child
(:mod:`hipfrac_core.two_levels`): the process itself then loads neither
the fall's scipy.integrate/scipy.optimize nor reportlab and jsonschema.
The child runs the same code as the serial path, so the serial path's
modules (checked with the fork switched off) are the most it can load.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hipfrac_core.two_levels import can_fork

ROOT = Path(__file__).resolve().parents[1]

#: Imported by nothing ``hipfrac assess`` (without --ensemble) runs.
UNUSED = (
    "scipy.stats",
    "matplotlib",
    "skimage.feature.corner",
    "isoduration",
    "fqdn",
    "webcolors",
    "rfc3339_validator",
    "uri_template",
    "rfc3987_syntax",
    "requests",
    "tqdm",
    "unittest",
)

_PROGRAM = r"""
import json, sys
if sys.argv[2] == "serial":
    import hipfrac_core.two_levels
    hipfrac_core.two_levels.can_fork = lambda: False
from hipfrac_core.cli import main
out = sys.argv[1]
code = main(["assess", "--hip", "assets/demo/hip.dcm", "--whole-body", "assets/demo/whole_body.dcm",
             "--sex", "female", "--height", "1.6", "--weight", "62", "--age", "68", "--neck-abmd", "0.76",
             "--out", out, "--json"])
loaded = sorted(sys.modules)
import fqdn, isoduration, requests, tqdm  # the blocked plugins and downloaders import normally afterwards
import numpy.testing
numpy.testing.assert_equal(1, 1)  # and the lazy numpy.testing works
print(json.dumps({"code": code, "loaded": loaded}))
"""

#: Loaded only by the child of the fork path (the body level; the report's rendering).
CHILDS = ("scipy.integrate", "scipy.optimize", "reportlab", "jsonschema")


def _assess(tmp_path, mode: str) -> list[str]:
    """The modules loaded by ``hipfrac assess`` in a fresh interpreter (``mode`` "fork" or "serial")."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    out = tmp_path / mode
    p = subprocess.run(
        [sys.executable, "-c", _PROGRAM, str(out), mode], capture_output=True, text=True, env=env, cwd=ROOT, timeout=600
    )
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.splitlines()[-1])
    assert d["code"] == 0
    assert all((out / f).is_file() for f in ("report.json", "report.pdf", "report.html"))
    return d["loaded"]


def _among(loaded: list[str], names) -> list[str]:
    return sorted(m for m in loaded if any(m == u or m.startswith(u + ".") for u in names))


def test_assess_with_its_reports_imports_none_of_the_unused_stacks(tmp_path):
    loaded = _assess(tmp_path, "serial")
    assert _among(loaded, UNUSED) == []
    assert "jsonschema" in loaded and "reportlab" in loaded  # the report was validated and drawn here


@pytest.mark.skipif(not can_fork(), reason="the body level and the report fork on Linux only")
def test_the_forked_child_loads_the_body_level_and_the_report_stacks(tmp_path):
    loaded = _assess(tmp_path, "fork")
    assert _among(loaded, UNUSED) == []
    assert _among(loaded, CHILDS) == []
