"""Issue 21's catalogue of store errors: every one is ONE line, exit 2, on every command and both engines.

In the style of ``tests/reliability/test_bad_input_catalogue.py``: each case
builds its bad store in its own folder and runs a command -- in-process
(``main([...])``, fast) for most, as a real subprocess for a few -- and
asserts

* exit 2, no ``Traceback``;
* exactly one stderr line ``hipfrac: error: ...`` matching the case's regex;
* for a file case, the store file (bytes and mode) and its folder's names as
  they were: a refusal writes nothing.

The network cases (wrong password, port, host, database) and the cases where
the engines differ (over-long text, out-of-range ids) run on a real
PostgreSQL server too (``pg_server``/``pg_secret``; skipped without one).
"""
from __future__ import annotations

import os
import re
import sqlite3
import stat
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import pytest
from sqlalchemy import make_url

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.store import Store

REPO = Path(__file__).resolve().parents[2]
ERROR = re.compile(r"^hipfrac: error: .+")
LONG_NAME = "R" * 200
HUGE = str(2**70)


# --------------------------------------------------------------------------- building stores
def _seeded(db: str) -> int:
    """A store at ``db`` with one patient, scan, assessment and open review item; the item's id."""
    with Store(db) as s:
        s.add_patient("P-1")
        scan = s.add_scan("P-1", "ab" * 32, kind="hip")
        s.add_assessment({"case_hash": "cd" * 32, "fe": {}, "loads": {}}, patient_key="P-1", scan_id=scan)
        return s.add_segmentation(scan, {"neck_width_mm": 30.0}, {"priority": 0.5, "raised": []}).id


def _sql(path: Path, *statements: str) -> None:
    """Change a SQLite store behind hipfrac's back (as another program, or a damaged disk, would).

    The audit log's triggers are left alone: these cases damage data rows, and the audit chain
    (tests/store/test_audit_chain.py) would rightly warn about a dropped trigger first.
    """
    con = sqlite3.connect(path)
    try:
        for st in statements:
            con.execute(st)
        con.commit()
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        con.close()


def _garbage(d: Path) -> list[str]:
    (d / "h.sqlite").write_bytes(bytes(range(256)) * 64)
    return ["qa", "status", "--db", "h.sqlite"]


def _text(d: Path) -> list[str]:
    (d / "h.sqlite").write_text("patient_id,hip\nP-1,hip.dcm\n" * 50)
    return ["history", "P-1", "--db", "h.sqlite"]


def _truncated(d: Path) -> list[str]:
    with Store(d / "h.sqlite") as s:
        for i in range(300):  # several pages, so that a cut leaves the header but loses tables' pages
            s.add_patient(f"P-{i:04d}-" + "x" * 100)
    _sql(d / "h.sqlite")
    data = (d / "h.sqlite").read_bytes()
    (d / "h.sqlite").write_bytes(data[: len(data) // 3])
    return ["qa", "queue", "--status", "all", "--db", "h.sqlite"]


def _missing_key(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    return ["history", "--patient-id", "PAT-1", "--db", "h.sqlite", "--key-file", "no-such.key"]


def _empty_version(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    _sql(d / "h.sqlite", "DELETE FROM schema_version")
    return ["qa", "status", "--db", "h.sqlite"]


def _bad_version(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    _sql(d / "h.sqlite", "ALTER TABLE schema_version RENAME TO sv_old",  # SQLite keeps any text in such a column
         "CREATE TABLE schema_version (version TEXT, applied_utc TEXT, software_version TEXT)",
         "INSERT INTO schema_version VALUES ('three', 'x', 'y')")
    return ["qa", "status", "--db", "h.sqlite"]


def _bad_json_history(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    _sql(d / "h.sqlite", "UPDATE assessments SET fri_json = '{not json'")
    return ["history", "P-1", "--db", "h.sqlite"]


def _bad_json_queue(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    _sql(d / "h.sqlite", "UPDATE segmentations SET qa_flags_json = '[1, 2'")
    return ["qa", "queue", "--db", "h.sqlite"]


def _fifo(d: Path) -> list[str]:
    os.mkfifo(d / "h.sqlite")
    return ["qa", "status", "--db", "h.sqlite"]


def _measure_unknown(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    return ["qa", "measure", "9999", "--reviewer", "ann", "--quantity", "neck_width_mm", "--value", "31",
            "--db", "h.sqlite"]


def _review_huge(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    return ["qa", "review", HUGE, "--reviewer", "ann", "--accept", "--db", "h.sqlite"]


def _queue_limit(d: Path) -> list[str]:
    _seeded(str(d / "h.sqlite"))
    return ["qa", "queue", "--limit", "-1", "--db", "h.sqlite"]


def _long_reviewer(d: Path) -> list[str]:
    item = _seeded(str(d / "h.sqlite"))
    return ["qa", "review", str(item), "--reviewer", LONG_NAME, "--reject", "blurred", "--db", "h.sqlite"]


def _long_measurer(d: Path) -> list[str]:
    item = _seeded(str(d / "h.sqlite"))
    with Store(d / "h.sqlite") as s:
        seg = s.open_review(item).segmentation_id
    return ["qa", "measure", str(seg), "--reviewer", LONG_NAME, "--quantity", "neck_width_mm", "--value", "31",
            "--db", "h.sqlite"]


def _bad_url(d: Path) -> list[str]:
    return ["qa", "status", "--db", "postgresql://ann:Pw-Secret-3@db.local:port/hf"]  # port: not a number


@dataclass(frozen=True)
class Case:
    name: str
    build: Callable[[Path], list[str]]
    pattern: str


SQLITE_CASES = [
    Case("garbage file", _garbage, r"not a database \(no SQLite header\)"),
    Case("text file", _text, r"not a database \(no SQLite header\)"),
    Case("truncated SQLite file", _truncated, r"store .*h\.sqlite.*(malformed|not a database)"),
    Case("missing key file", _missing_key, r"key file .*no-such\.key"),
    Case("empty schema_version", _empty_version, r"schema_version table is empty"),
    Case("bad schema_version", _bad_version, r"schema_version table holds 'three'"),
    Case("bad JSON in a report row", _bad_json_history, r"not valid JSON"),
    Case("bad JSON in a QA row", _bad_json_queue, r"not valid JSON"),
    Case("FIFO", _fifo, r"not a regular file"),
    Case("unparsable URL", _bad_url, r"'postgresql://\.\.\.' is not a database address"),
    Case("qa measure 9999", _measure_unknown, r"no segmentation 9999 in the store"),
    Case("qa review 2**70", _review_huge, rf"from -2147483648 to 2147483647 .*got {HUGE}"),
    Case("qa queue --limit -1", _queue_limit, r"--limit must be a whole number >= 1"),
    Case("200-character reviewer (review)", _long_reviewer, r"reviewer must be at most 128 characters"),
    Case("200-character reviewer (measure)", _long_measurer, r"reviewer must be at most 128 characters"),
]


def _state(d: Path) -> dict:
    """Names in the case folder and, for each file, its bytes and mode (a FIFO: its mode only)."""
    out = {}
    for p in sorted(d.iterdir()):
        st = os.lstat(p)
        out[p.name] = (stat.S_IMODE(st.st_mode), p.read_bytes() if stat.S_ISREG(st.st_mode) else None)
    return out


def one_error_line(capsys, argv: list[str]) -> str:
    """Run ``hipfrac argv`` in-process; assert exit 2 and one ``hipfrac: error:`` line; return it."""
    rc = hipfrac(argv)
    got = capsys.readouterr()
    assert "Traceback" not in got.err, got.err
    lines = [ln for ln in got.err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and ERROR.match(lines[0]), (rc, got.err)
    return lines[0]


@pytest.mark.parametrize("case", SQLITE_CASES, ids=lambda c: c.name)
def test_sqlite_store_errors_are_one_line(case, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = case.build(tmp_path)
    before = _state(tmp_path)
    line = one_error_line(capsys, argv)
    assert re.search(case.pattern, line), line
    assert _state(tmp_path) == before, "a refusal changed the store's folder"


# --------------------------------------------------------------------------- a few as real subprocesses
def _child(argv, cwd, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONWARNINGS": "ignore", **kw.pop("env", {})}
    return subprocess.run([sys.executable, "-m", "hipfrac_core.cli", *argv], cwd=cwd, env=env, text=True,
                          capture_output=True, timeout=300, **kw)


def _one_child_line(run: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert run.returncode == 2 and len(lines) == 1 and ERROR.match(lines[0]), (run.returncode, run.stderr)
    assert "Traceback" not in run.stderr
    return lines[0]


@pytest.mark.parametrize("case", [c for c in SQLITE_CASES if c.name in ("truncated SQLite file", "bad JSON in "
                                                                         "a QA row", "qa review 2**70")],
                         ids=lambda c: c.name)
def test_a_few_as_real_subprocesses(case, tmp_path):
    argv = case.build(tmp_path)
    before = _state(tmp_path)
    line = _one_child_line(_child(argv, tmp_path))
    assert re.search(case.pattern, line), line
    assert _state(tmp_path) == before


def test_a_store_in_a_read_only_folder(tmp_path, capsys, monkeypatch):
    """The store's folder cannot be written (SQLite's WAL needs its -wal/-shm files there): one line.

    Root writes into any folder of mode 0555, so under root the folder is made immutable (``chattr +i``).
    """
    folder = tmp_path / "ro"
    folder.mkdir()
    _seeded(str(folder / "h.sqlite"))
    _sql(folder / "h.sqlite")
    for extra in ("h.sqlite-wal", "h.sqlite-shm"):
        (folder / extra).unlink(missing_ok=True)
    monkeypatch.chdir(tmp_path)
    root = os.geteuid() == 0
    if root and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("running as root, and this file system cannot make a folder immutable")
    folder.chmod(0o555) if not root else None
    try:
        before = _state(folder)
        line = one_error_line(capsys, ["qa", "status", "--db", "ro/h.sqlite", "--key-file", "none.key"])
        assert re.search(r"store .*h\.sqlite.*(readonly|read-only|unable to open|ermission|not permitted)",
                         line), line
        assert _state(folder) == before
    finally:
        if root:
            subprocess.run(["chattr", "-i", str(folder)], check=True)
        folder.chmod(0o755)


# --------------------------------------------------------------------------- PostgreSQL
def _pg_seeded(url: str) -> int:
    return _seeded(url)


@pytest.mark.parametrize("what", ["password", "port", "host", "database"])
@pytest.mark.parametrize("command", [["qa", "status"], ["qa", "queue"], ["history", "P-1"],
                                     ["qa", "review", "1", "--reviewer", "ann", "--accept"]], ids=" ".join)
def test_postgres_network_errors_are_one_line(what, command, pg_secret, capsys):
    url = make_url(pg_secret)
    bad = {"password": url.set(password="wrong-" + str(url.password)), "port": url.set(port=1),
           "host": url.set(host="no-such-host.invalid"), "database": url.set(database="no_such_hipfrac_db")}[what]
    text = bad.render_as_string(hide_password=False)
    line = one_error_line(capsys, [*command, "--db", text])
    assert "cannot open the case store" in line and "***" in line, line
    assert str(bad.password) not in line


def test_postgres_refuses_as_sqlite_does(pg_url, capsys):
    """Over-long text, an id beyond INTEGER and an unknown segmentation: the same lines as on SQLite."""
    item = _pg_seeded(pg_url)
    with Store(pg_url) as s:
        seg = s.open_review(item).segmentation_id
    cases = [
        (["qa", "review", str(item), "--reviewer", LONG_NAME, "--reject", "blurred"],
         r"reviewer must be at most 128 characters"),
        (["qa", "measure", str(seg), "--reviewer", LONG_NAME, "--quantity", "neck_width_mm", "--value", "31"],
         r"reviewer must be at most 128 characters"),
        (["qa", "review", HUGE, "--reviewer", "ann", "--accept"], rf"from -2147483648 to 2147483647 .*got {HUGE}"),
        (["qa", "measure", "9999", "--reviewer", "ann", "--quantity", "q", "--value", "1"],
         r"no segmentation 9999 in the store"),
        (["qa", "queue", "--limit", "-1"], r"--limit must be a whole number >= 1"),
    ]
    for argv, pattern in cases:
        line = one_error_line(capsys, [*argv, "--db", pg_url])
        assert re.search(pattern, line), (argv, line)
    with Store(pg_url) as s:  # nothing of the refused commands was written
        assert s.open_review(item).version == 1 and s.quantities() == []


def test_assess_with_a_wrong_password_is_refused_before_computing(pg_secret, tmp_path, capsys, monkeypatch):
    """Before issue 21 ``assess --db`` computed for seconds, then crashed on the store."""
    import hipfrac_core.assessment as assessment
    from hipfrac_core.phantoms.hip import make_hip_phantom
    from hipfrac_core.phantoms.io import write_dicom

    def computed(*a, **k):
        raise AssertionError("the assessment was computed before the store was checked")

    monkeypatch.setattr(assessment, "assess", computed)
    hip = write_dicom(make_hip_phantom(seed=2, side="left").image, tmp_path / "hip.dcm")
    bad = make_url(pg_secret).set(password="not-the-password").render_as_string(hide_password=False)
    line = one_error_line(capsys, ["assess", "--hip", str(hip), "--sex", "female", "--height", "1.6", "--weight",
                                   "62", "--neck-abmd", "0.8", "--db", bad, "--patient", "P-1",
                                   "--out", str(tmp_path / "report")])
    assert "cannot open the case store" in line and "not-the-password" not in line, line
    assert not any((tmp_path / "report").glob("report.*"))
