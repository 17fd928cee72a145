"""A database password is never printed, logged, stored or exported, by any ``--db`` command (issue 21).

Every ``--db`` command (assess, cohort, history, qa status/queue/export/
review) runs against a PostgreSQL URL whose role logs in with a distinctive
password (``pg_secret``), once with the right password and once with a wrong
one; stdout, stderr, the log records, every file the commands wrote and every
text cell of the store's tables are scanned for the password.
"""
from __future__ import annotations

import logging
from pathlib import Path

from sqlalchemy import MetaData, Table, create_engine, inspect, make_url, select

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.store import Store

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "demo"
PERSON = ["--sex", "female", "--height", "1.6", "--weight", "62", "--neck-abmd", "0.76"]


def _commands(url: str, d: Path, item: int, tag: str) -> list[list[str]]:
    manifest = d / f"manifest-{tag}.csv"
    manifest.write_text(f"patient_id,hip,sex,height_m,mass_kg,neck_abmd_g_cm2\nDEMO-0001,{ASSETS / 'hip.dcm'},female,"
                        "1.6,62,0.76\n")
    return [
        ["assess", "--hip", str(ASSETS / "hip.dcm"), *PERSON, "--db", url, "--patient", "P-1",
         "--out", str(d / f"report-{tag}"), "--json"],
        ["cohort", str(manifest), "--out", str(d / f"cohort-{tag}"), "--db", url, "--workers", "0", "--no-progress",
         "--json"],
        ["history", "P-1", "--db", url, "--json"],
        ["history", "P-1", "--db", url],
        ["qa", "status", "--db", url],
        ["qa", "status", "--db", url, "--json"],
        ["qa", "queue", "--db", url, "--status", "all"],
        ["qa", "export", "--out", str(d / f"export-{tag}"), "--db", url],
        ["qa", "review", str(item), "--reviewer", "ann", "--accept", "--db", url, "--json"],
    ]


def _table_text(url: str) -> str:
    engine = create_engine(make_url(url).set(drivername="postgresql+psycopg"))
    try:
        md = MetaData()
        out = []
        with engine.connect() as conn:
            for name in inspect(conn).get_table_names():
                t = Table(name, md, autoload_with=conn)
                out += [repr(tuple(r)) for r in conn.execute(select(t))]
        return "\n".join(out)
    finally:
        engine.dispose()


def test_no_command_shows_the_password(pg_secret, tmp_path, capsys, caplog, monkeypatch):
    monkeypatch.chdir(tmp_path)
    secret = str(make_url(pg_secret).password)
    wrong = make_url(pg_secret).set(password="Wr0ng-" + secret[::-1])
    wrong_text, wrong_secret = wrong.render_as_string(hide_password=False), str(wrong.password)
    with Store(pg_secret) as s:
        s.add_patient("P-1")
        scan = s.add_scan("P-1", "ab" * 32, kind="hip")
        item = s.add_segmentation(scan, {"neck_width_mm": 30.0}, {"priority": 0.5, "raised": []}).id
    caplog.set_level(logging.DEBUG)
    codes = {}
    for tag, url, password in (("right", pg_secret, secret), ("wrong", wrong_text, wrong_secret)):
        for argv in _commands(url, tmp_path, item, tag):
            rc = hipfrac(argv)
            got = capsys.readouterr()
            codes[(tag, argv[0], argv[1])] = rc
            for where, text in (("stdout", got.out), ("stderr", got.err), ("log", caplog.text)):
                assert password not in text, (tag, argv[:2], where, text[-2000:])
            if tag == "wrong":
                assert rc == 2 and len(got.err.strip().splitlines()) == 1 and "***" in got.err, (argv[:2], got.err)
    assert codes[("right", "assess", "--hip")] == 0 and codes[("right", "qa", "review")] == 0, codes
    for p in tmp_path.rglob("*"):
        if p.is_file() and not p.name.startswith("manifest-"):
            data = p.read_bytes()
            assert secret.encode() not in data and wrong_secret.encode() not in data, p
    stored = _table_text(pg_secret)
    assert "P-1" in stored  # the scan is real: the store's rows were read
    assert secret not in stored and wrong_secret not in stored


def test_the_gui_names_a_store_without_its_password():
    """``hipapp --qa URL --db OTHER`` is refused naming both stores, each with its password masked."""
    import pytest

    from hipapp.app import open_review_store
    from hipapp.qa_state import store_label
    from hipfrac_core.errors import InputError

    a, b = "postgresql://ann:Pw-One-7@db.local:5432/hf", "postgresql://bob:Pw-Two-8@db.local:5432/other"
    with pytest.raises(InputError) as e:
        open_review_store(a, db=b)
    assert "Pw-One-7" not in str(e.value) and "Pw-Two-8" not in str(e.value) and "ann:***" in str(e.value)
    assert store_label("postgresql://ann:Pw-One-7@db.local:port/hf") == "postgresql://..."
