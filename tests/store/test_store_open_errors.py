"""A store that cannot be opened is one line, never a traceback, and never shows the password (issue 21).

Wrong host/port (no server), a database or role that does not exist on a
real PostgreSQL server, and a SQLite path that holds something else: each
command that opens the store (``qa status``, ``history``) exits 2 with one
line naming the store with its password replaced by ``***``.
"""
from __future__ import annotations

import pytest
from sqlalchemy import make_url

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.errors import StoreError
from hipfrac_core.store import Store
from hipfrac_core.store.engine import safe_name

SECRET = "S3cretPW-4711"
COMMANDS = (["qa", "status"], ["history", "P-1"])


def _one_line_without_secret(capsys, argv) -> str:
    rc = hipfrac(argv)
    out = capsys.readouterr()
    assert rc == 2, (rc, out.err)
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.err, out.err
    assert SECRET not in out.err and SECRET not in out.out
    return lines[0]


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_no_server_is_one_line_without_the_password(command, capsys):
    url = f"postgresql://hip:{SECRET}@127.0.0.1:1/hipfrac"  # port 1: nothing listens
    line = _one_line_without_secret(capsys, [*command, "--db", url])
    assert "cannot open the case store" in line and "hip:***@127.0.0.1:1/hipfrac" in line


@pytest.mark.parametrize("what", ["database", "role"])
def test_a_real_server_refusing_is_one_line_without_the_password(what, pg_server, capsys):
    url = make_url(pg_server).set(password=SECRET)
    url = url.set(database="no_such_hipfrac_db") if what == "database" else url.set(username="no_such_role")
    text = url.render_as_string(hide_password=False)
    assert SECRET in text
    for command in COMMANDS:
        line = _one_line_without_secret(capsys, [*command, "--db", text])
        assert "cannot open the case store" in line and "***" in line and "does not exist" in line, line
    with pytest.raises(StoreError) as e:
        Store(text)
    assert SECRET not in str(e.value)


def test_a_file_that_is_not_a_database(tmp_path, capsys):
    path = tmp_path / "notes.sqlite"
    path.write_bytes(b"these are my notes, not a database " * 40)
    for command in COMMANDS:
        line = _one_line_without_secret(capsys, [*command, "--db", str(path)])
        assert "is not a database" in line and "expected a hipfrac case store" in line, line
    assert path.read_bytes().startswith(b"these are my notes")  # nothing written into it


def test_safe_name_never_shows_a_password():
    assert SECRET not in safe_name(f"postgresql://u:{SECRET}@h/db")
    assert SECRET not in safe_name(f"postgresql+psycopg://u:{SECRET}@h:5/db?sslmode=require")
    assert safe_name("store.sqlite") == "store.sqlite"
