"""Store fixtures: a SQLite file and a real PostgreSQL server.

``pg_server`` (session): ``HIPFRAC_TEST_PG_URL`` when set (a role that may
CREATE DATABASE); else a throwaway cluster from the Debian server binaries
(``initdb`` / ``pg_ctl`` run as the ``postgres`` user when we are root, on a
free loopback port, data in a temporary folder), stopped and removed at the
end; else the PostgreSQL tests skip with "PostgreSQL server binaries not
found".

``db`` (parametrised over both engines): the ``--db`` value of a fresh,
empty store -- a new SQLite path, or a new database on the server (dropped
afterwards).
"""
from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

import pytest
from sqlalchemy import create_engine, make_url, text
from sqlalchemy.exc import DBAPIError

PG_SKIP = "PostgreSQL server binaries not found"


def _pg_bindir() -> Path | None:
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if Path(d, "initdb").exists() and Path(d, "pg_ctl").exists():
            return Path(d)
    found = shutil.which("initdb")
    if found and shutil.which("pg_ctl"):
        return Path(found).parent
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def pg_server():
    """URL (``postgresql+psycopg://``) of a PostgreSQL server's maintenance database."""
    env = os.environ.get("HIPFRAC_TEST_PG_URL")
    if env:
        yield env
        return
    bindir = _pg_bindir()
    if bindir is None:
        pytest.skip(PG_SKIP)
    as_user: list[str] = []
    owner = None
    if os.geteuid() == 0:  # initdb refuses root: run the server as the postgres user
        try:
            owner = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip(f"{PG_SKIP} (no non-root 'postgres' user to run them as)")
        as_user = ["runuser", "-u", "postgres", "--"]
    tmp = Path(tempfile.mkdtemp(prefix="hipfrac-pg-"))
    if owner is not None:
        os.chown(tmp, owner.pw_uid, owner.pw_gid)
    data, log, port = tmp / "data", tmp / "server.log", _free_port()
    subprocess.run([*as_user, str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "-A", "trust",
                    "--no-sync", "-E", "UTF8"], check=True, capture_output=True)
    opts = f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=50"
    subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-o", opts, "-w",
                    "-t", "60", "start"], check=True, capture_output=True)
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"],
                       capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture
def pg_url(pg_server):
    """A fresh, empty database on the server (dropped after the test)."""
    name = f"hipfrac_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(pg_server, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = make_url(pg_server).set(database=name)
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            for _ in range(20):  # a test's engines may still be closing their connections
                try:
                    c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
                    break
                except DBAPIError:  # the database is still in use by a closing connection: retried
                    time.sleep(0.2)
        admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request, tmp_path):
    """``--db`` of a fresh store on each engine."""
    if request.param == "sqlite":
        return str(tmp_path / "store.sqlite")
    return request.getfixturevalue("pg_url")


#: The password of :func:`pg_secret`'s role: distinctive, so a test can scan every output for it.
PG_SECRET = "Zq7-hipfrac-PW-91x"


@pytest.fixture(scope="session")
def pg_secret(pg_server):
    """URL of a database owned by a role that must log in with :data:`PG_SECRET` (scram-sha-256).

    The throwaway cluster trusts every local login; a line put first in its
    ``pg_hba.conf`` (and a reload) makes this one role's password count, so a
    wrong password is refused as on a real server.  Skipped when the server's
    configuration file cannot be written (``HIPFRAC_TEST_PG_URL`` elsewhere).
    """
    # one role per pytest worker: under xdist every worker runs this session fixture on the one server
    role = name = f"hipfrac_pw_{uuid.uuid4().hex[:8]}"
    admin = create_engine(pg_server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as c:
            hba = Path(c.execute(text("SHOW hba_file")).scalar_one())
            try:
                old = hba.read_text()
                hba.write_text(f"host all {role} 127.0.0.1/32 scram-sha-256\n" + old)
            except OSError as e:
                pytest.skip(f"cannot write the server's pg_hba.conf ({e.strerror})")
            c.execute(text("SET password_encryption = 'scram-sha-256'"))
            c.execute(text(f"CREATE ROLE {role} LOGIN PASSWORD '{PG_SECRET}'"))
            c.execute(text(f'CREATE DATABASE "{name}" OWNER {role}'))
            c.execute(text("SELECT pg_reload_conf()"))
        url = make_url(pg_server).set(username=role, password=PG_SECRET, database=name)
        yield url.render_as_string(hide_password=False)
    finally:
        admin.dispose()
