"""Issue 12's explicit acceptance: the worst inputs are refused cleanly, fast and without the memory they ask for.

Each runs ``python -m hipfrac_core.cli ...`` in a child process whose address
space is capped at 4 GB (``RLIMIT_AS`` set in ``preexec_fn``) and asserts:
exit 2, no traceback, one ``hipfrac: error:`` line naming the limit, under
10 s of the child's CPU time (user + system, from ``os.wait4``'s rusage), and
the child's own peak RSS (the same rusage, i.e. what ``RUSAGE_CHILDREN``
reports for that one child) below 4 GB.

The bound is CPU time, not wall-clock: "refused fast" is the behaviour (a
runaway input must be stopped before it costs minutes of work), and CPU time
measures the work the child did whatever else the machine is running.  A
wall-clock bound failed in a fresh clone on a loaded machine (10.83 s wall for
3.60 s CPU).  How fast on an idle machine is for ``benchmarks/``.  The wall
time is still in every message (and ``record_property``) for the log.

The inputs are built without holding their pixels in this process (see
``conftest.py``): a 20000 x 20000 PNG of 389 kB, 15000 x 15000 deflated
DICOMs of 219-438 kB.
"""
from __future__ import annotations

import re

import pytest

import tests.reliability.catalogue_tools as _h

GB, PERSON, copy_input, run_hipfrac = _h.GB, _h.PERSON, _h.copy_input, _h.run_hipfrac

AS_LIMIT = 4 * GB
# issue 12's "refused within 10 s", as CPU seconds of the child (see the module docstring)
CPU_LIMIT_S = 10.0
# only stops a hung child (it is killed and the test fails on its exit code); not a speed assertion
HUNG_TIMEOUT_S = 600.0
RSS_LIMIT = 4 * GB

WORST = {
    "segment 20000x20000 PNG (389 kB)": (
        lambda d, i: ["segment", copy_input(i, "big_png", d), "--spacing-mm", "0.5"],
        r"big\.png.*(24 million pixels|6000 pixels a side)"),
    "assess --hip 20000x20000 PNG": (
        lambda d, i: ["assess", "--hip", copy_input(i, "big_png", d), "--hip-spacing-mm", "0.5", *PERSON,
                      "--out", "report"], r"hip image.*big\.png.*(24 million|6000)"),
    "segment 15000x15000 deflated DICOM, 16-bit (inflates to 450 MB)": (
        lambda d, i: ["segment", copy_input(i, "deflated16", d)], r"deflated16\.dcm.*(256\.0 MiB|15000 x 15000)"),
    "body 15000x15000 deflated DICOM, 8-bit (225 MB, under the inflate cap)": (
        lambda d, i: ["body", copy_input(i, "deflated8", d), *PERSON], r"deflated8\.dcm is 15000 x 15000 pixels"),
    "fe --max-area 0.001": (
        lambda d, i: ["fe", copy_input(i, "hip", d), "--impact-force", "3000", "--case", "fixed-head",
                      "--max-area", "0.001"], r"element area.*0\.001 mm\^2"),
    "assess --max-area 0.001 --element p2": (
        lambda d, i: ["assess", "--hip", copy_input(i, "hip", d), *PERSON, "--max-area", "0.001", "--element", "p2",
                      "--out", "report"], r"element area.*0\.001 mm\^2"),
    "fe --max-area 0.02 --element p2 (in range; the memory estimate refuses it)": (
        lambda d, i: ["fe", copy_input(i, "hip", d), "--impact-force", "3000", "--case", "fixed-head",
                      "--max-area", "0.02", "--element", "p2"], r"P2 elements.*the limit is 2 GB"),
}


@pytest.mark.parametrize("name", list(WORST))
def test_worst_input_refused_fast_and_small(name, cat_inputs, tmp_path, record_property):
    build, pattern = WORST[name]
    d = tmp_path / "case"
    d.mkdir()
    argv = build(d, cat_inputs)
    run = run_hipfrac(argv, cwd=d, rlimit_as_bytes=AS_LIMIT, timeout=HUNG_TIMEOUT_S)
    record_property("seconds", round(run.seconds, 2))
    record_property("peak_rss_MB", round(run.maxrss_bytes / 2**20))
    record_property("cpu_seconds", round(run.cpu_seconds, 2))
    facts = (f"{name}: exit {run.code}, {run.seconds:.2f} s wall ({run.cpu_seconds:.2f} s CPU), "
             f"peak RSS {run.maxrss_bytes / 2**20:.0f} MB\n")
    assert "Traceback" not in run.stderr, facts + run.describe()
    assert run.code == 2, facts + run.describe()
    lines = run.stderr_lines
    assert len(lines) == 1 and lines[0].startswith("hipfrac: error: "), facts + run.describe()
    assert re.search(pattern, lines[0]), facts + lines[0]
    assert run.cpu_seconds < CPU_LIMIT_S, facts + "(over the 10 s CPU acceptance bound)"
    assert run.maxrss_bytes < RSS_LIMIT, facts
    assert not (d / "report").exists(), "a refused assess created its output folder"
