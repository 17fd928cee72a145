"""The store's pseudonymisation key lives outside the database (issue 21), on SQLite and PostgreSQL.

The attack the issue describes -- hash every ID of a small ID space under
whatever the database holds and compare with the pseudonyms -- is run
here for real: against an old-layout store it finds the patients (so the
attack works), against a new or migrated store it finds nothing without
the key file, and with the key file it finds them again.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import re
import stat
from pathlib import Path

import pytest
from sqlalchemy import insert, inspect, select

from hipfrac_core.errors import StoreError
from hipfrac_core.store import SCHEMA_VERSION, Store
from hipfrac_core.store import keys as kf
from hipfrac_core.store import migrations as mg
from hipfrac_core.store.audit import HEAD_KEY
from hipfrac_core.store.engine import make_engine
from hipfrac_core.store.schema import metadata_for

#: The attacker's ID space: every 4-digit Patient ID (10^4 guesses stand for the issue's 10^7).
ID_SPACE = [f"{i:04d}" for i in range(10_000)]
PATIENTS = ("0042", "7311")


@pytest.fixture
def key_dir(tmp_path, monkeypatch) -> Path:
    """This test's own key folder (the session's is shared by every test)."""
    d = tmp_path / "keys"
    monkeypatch.setenv(kf.KEY_DIR_ENV, str(d))
    return d


def _rows(engine) -> list[tuple]:
    """Every row of every table of the store behind ``engine``."""
    out = []
    with engine.connect() as c:
        for name in inspect(c).get_table_names():
            out += [tuple(r) for r in c.execute(select(metadata_for(SCHEMA_VERSION).tables[name]))]
    return out


def _raw_bytes(db: str) -> bytes:
    """A SQLite store's file and its WAL, as on disk (empty for PostgreSQL)."""
    if "://" in db:
        return b""
    return b"".join(Path(p).read_bytes() for p in (db, db + "-wal") if os.path.exists(p))


def _old_pseudonym(salt_hex: str, pid: str) -> str:
    """The patient key as hipfrac wrote it before schema 3 (issue 14's formula, spelled out)."""
    return "hmac-" + hmac.new(bytes.fromhex(salt_hex), pid.encode("utf-8"), hashlib.sha256).hexdigest()


def _brute_force(rows: list[tuple], extra_keys: list[bytes] = ()) -> set[str]:
    """The Patient IDs found by trying every hex value the database holds (and ``extra_keys``) as the HMAC key."""
    text = repr(rows)
    pseudonyms = set(re.findall(r"hmac-[0-9a-f]{64}", text))
    candidates = {bytes.fromhex(h) for h in re.findall(r"(?<![0-9a-f])([0-9a-f]{32,})(?![0-9a-f])", text)
                  if len(h) % 2 == 0} | set(extra_keys)
    found = set()
    for key in candidates:
        for pid in ID_SPACE:
            if kf.pseudonym(key, pid) in pseudonyms:
                found.add(pid)
    return found


def _old_store(db: str, with_patients: bool = True) -> str:
    """A store as hipfrac wrote it before schema 3 (the salt in ``settings``), with two patients; its salt."""
    eng = make_engine(db)
    v2 = metadata_for(2).tables
    with eng.begin() as c:
        mg.create_schema(c, version=2)  # the old creation path: it writes the salt into the table
        salt = c.execute(select(v2["settings"].c.value).where(v2["settings"].c.key == mg.SALT_KEY)).scalar_one()
        if with_patients:
            for pid in PATIENTS:
                key = _old_pseudonym(salt, pid)
                c.execute(insert(v2["patients"]).values(patient_key=key, created_utc=mg.utc_now()))
                c.execute(insert(v2["assessments"]).values(
                    patient_key=key, case_hash="c" * 64, report_json="{}", fri_json="{}", loads_json="{}",
                    software_version="0.0.9", visit_date="2024-02-01", created_utc=mg.utc_now()))
    eng.dispose()
    return salt


# ------------------------------------------------------------------ the key is not in the database
def test_a_new_store_keeps_its_key_in_a_0600_file_and_no_byte_of_it_in_the_database(db, key_dir):
    with Store(db) as s:
        for pid in PATIENTS:
            s.add_patient(patient_id=pid)
        path = key_dir / f"{s.store_id}.key"
        assert s.key_path == path and s.has_key
        assert stat.S_IMODE(path.stat().st_mode) == 0o600 and stat.S_IMODE(key_dir.stat().st_mode) == 0o700
        key_hex = path.read_text().strip()
        assert len(key_hex) == 64 and s.patient_key(PATIENTS[0]) == kf.pseudonym(bytes.fromhex(key_hex), PATIENTS[0])
        rows = _rows(s.engine)
        with s.engine.connect() as c:
            assert set(mg.read_settings(c)) == {mg.STORE_ID_KEY, mg.KEY_CHECK_KEY, HEAD_KEY}  # no salt row
    assert key_hex not in repr(rows).lower()
    raw = _raw_bytes(db)
    assert bytes.fromhex(key_hex) not in raw and key_hex.encode() not in raw.lower()
    if "://" not in db:
        assert raw  # the scan above read the file


def test_the_database_alone_cannot_reverse_a_pseudonym_but_with_the_key_file_it_can(db, key_dir):
    with Store(db) as s:
        for pid in PATIENTS:
            s.add_patient(patient_id=pid)
        rows, key = _rows(s.engine), bytes.fromhex(s.key_path.read_text())
    assert _brute_force(rows) == set()  # everything in the database, tried as the key: nothing
    assert _brute_force(rows, [key]) == set(PATIENTS)  # the same attack with the key file finds both


def test_the_old_layout_was_reversible_from_the_database_alone(tmp_path):
    """The defect itself, kept as the control of the attack above: the salt in ``settings`` reverses all."""
    db = str(tmp_path / "old.sqlite")
    _old_store(db)
    eng = make_engine(db)
    assert _brute_force(_rows_v2(eng)) == set(PATIENTS)
    eng.dispose()


def _rows_v2(engine) -> list[tuple]:
    out = []
    with engine.connect() as c:
        for t in metadata_for(2).tables.values():
            out += [tuple(r) for r in c.execute(select(t))]
    return out


# ------------------------------------------------------------------ where the key folder is
def test_the_key_folder_follows_hipfrac_key_dir_then_xdg_then_home(tmp_path):
    assert kf.key_folder({kf.KEY_DIR_ENV: str(tmp_path / "k"), "XDG_CONFIG_HOME": "/x"}) == tmp_path / "k"
    assert kf.key_folder({"XDG_CONFIG_HOME": str(tmp_path / "cfg")}) == tmp_path / "cfg" / "hipfrac" / "keys"
    assert kf.key_folder({"HOME": str(tmp_path / "h")}) == tmp_path / "h" / ".config" / "hipfrac" / "keys"


def test_the_tests_never_write_keys_into_the_home_folder(private_key_folder):
    assert os.environ[kf.KEY_DIR_ENV] == str(private_key_folder) and kf.KEY_FILE_ENV not in os.environ
    assert kf.key_folder() == private_key_folder


# ------------------------------------------------------------------ refused key files
def _write(path: Path, text: str, mode: int = 0o600) -> Path:
    path.write_text(text)
    os.chmod(path, mode)
    return path


GOOD = "ab" * 32


@pytest.mark.parametrize("case, expected", [
    ("mode 0644", r"has mode 0644 \(group or others may use it\); expected mode 0600"),
    ("mode 0640", r"has mode 0640 .*expected mode 0600"),
    ("symlink", r"is a symbolic link; expected a regular file of mode 0600 .*got a link to"),
    ("folder", r"is a folder; expected a regular file of mode 0600"),
    ("short", r"holds no usable key; expected at least 64 hexadecimal characters \(32 bytes\), got 20 characters"),
    ("not hex", r"holds no usable key; expected at least 64 .*got 64 characters that are not all hexadecimal"),
    ("odd", r"holds no usable key; .*got 65 characters \(an odd number\)"),
])
def test_a_key_file_that_cannot_be_used_is_one_line_and_nothing_changes(tmp_path, case, expected):
    target = tmp_path / "team.key"
    if case.startswith("mode"):
        _write(target, GOOD, int(case.split()[1], 8))
    elif case == "symlink":
        (tmp_path / "real.key").write_text(GOOD)
        os.chmod(tmp_path / "real.key", 0o600)
        target.symlink_to(tmp_path / "real.key")
    elif case == "folder":
        target.mkdir()
    else:
        _write(target, {"short": "ab" * 10, "not hex": "zz" * 32, "odd": "a" * 65}[case])
    before = None if case == "folder" else (os.lstat(target).st_mode, target.read_bytes())
    db = tmp_path / "new.sqlite"
    with pytest.raises(StoreError, match=expected) as e:
        Store(db, key_file=target)
    msg = str(e.value)
    assert "\n" not in msg and str(target) in msg and GOOD not in msg  # one line, names the file, not the key
    assert not db.exists()  # refused before the store was touched
    if before is not None:
        assert (os.lstat(target).st_mode, target.read_bytes()) == before


def test_a_loosened_key_file_of_an_existing_store_is_refused_and_the_store_unchanged(db, key_dir):
    with Store(db) as s:
        s.add_patient(patient_id=PATIENTS[0])
        path, rows = s.key_path, _rows(s.engine)
    os.chmod(path, 0o644)
    with pytest.raises(StoreError, match="has mode 0644"):
        Store(db)
    os.chmod(path, 0o600)
    with Store(db) as s:
        assert _rows(s.engine) == rows and s.has_key


def test_another_stores_key_is_refused(tmp_path, key_dir):
    with Store(tmp_path / "a.sqlite") as a, Store(tmp_path / "b.sqlite") as b:
        a_key = a.key_path
        assert a.patient_key(PATIENTS[0]) != b.patient_key(PATIENTS[0])  # a key per store
    with pytest.raises(StoreError, match=r"holds another store's key, not the key of this store \(store id "):
        Store(tmp_path / "b.sqlite", key_file=a_key)


# ------------------------------------------------------------------ a store without its key
def test_a_store_without_its_key_works_but_derives_no_key_and_makes_none(db, key_dir):
    with Store(db) as s:
        key = s.add_patient(patient_id=PATIENTS[0])
        scan = s.add_scan(key, "d" * 64, kind="hip")
        s.add_segmentation(scan, {"ok": True}, {"priority": 0.4})
        s.add_assessment({"case_hash": "c" * 64}, patient_key=key, scan_id=scan, visit_date="2024-01-02")
        path, store_id = s.key_path, s.store_id
        rows = _rows(s.engine)
    backup = path.read_bytes()
    path.unlink()
    with Store(db) as s:
        assert not s.has_key
        # what needs no key still works: the queue, a patient's history by key, the audit log
        assert [i.priority for i in s.queue()] == [0.4] and len(s.history(key)) == 1
        s.audit_log()
        with pytest.raises(StoreError) as e:
            s.patient_key(PATIENTS[0])
        assert str(e.value) == kf.missing_key_message(path, f"the key folder {str(key_dir)!r}", store_id)
        assert str(e.value).startswith("the case store's pseudonymisation key is not available: expected the key "
                                       f"file {str(path)!r} (the key folder ")
        assert "--key-file" in str(e.value) and "HIPFRAC_KEY_FILE" in str(e.value) and "\n" not in str(e.value)
        with pytest.raises(StoreError, match="key is not available"):
            s.add_patient(patient_id=PATIENTS[1])
        with pytest.raises(StoreError, match="key is not available"):
            s.require_key()
        assert _rows(s.engine) == rows  # nothing was written
    assert not path.exists() and not any(key_dir.iterdir())  # and no new key was made
    path.write_bytes(backup)
    os.chmod(path, 0o600)
    with Store(db) as s:  # the key back: the same patient, the same pseudonym
        assert s.patient_key(PATIENTS[0]) == key


def test_a_named_key_file_serves_a_team_and_its_absence_is_the_same_refusal(db, tmp_path, key_dir, monkeypatch):
    team = tmp_path / "team" / "store.key"
    monkeypatch.setenv(kf.KEY_FILE_ENV, str(team))
    with Store(db) as s:  # a new store writes its key where HIPFRAC_KEY_FILE says
        key = s.add_patient(patient_id=PATIENTS[0])
        assert s.key_path == team and stat.S_IMODE(team.stat().st_mode) == 0o600
    assert not key_dir.exists()  # not also into the key folder
    monkeypatch.delenv(kf.KEY_FILE_ENV)
    with Store(db) as s:  # without the variable: looked for in the key folder, not found
        assert not s.has_key
        with pytest.raises(StoreError, match=re.escape(f"expected the key file {str(key_dir / s.store_id)!r}"[:-1])):
            s.patient_key(PATIENTS[0])
    with Store(db, key_file=team) as s:  # --key-file names it
        assert s.patient_key(PATIENTS[0]) == key


def test_a_new_store_whose_key_cannot_be_written_is_refused_and_leaves_no_key(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the key folder should be")
    monkeypatch.setenv(kf.KEY_DIR_ENV, str(blocker / "keys"))
    with pytest.raises(StoreError, match=r"cannot write the store's key file .*expected a new file in a folder"):
        Store(tmp_path / "s.sqlite")
    eng = make_engine(tmp_path / "s.sqlite")
    with eng.connect() as c:
        assert mg.current_version(c) is None  # no store was created
    eng.dispose()


def test_a_failed_creation_removes_the_key_it_wrote(tmp_path, key_dir, monkeypatch):
    def broken(conn, version):
        raise RuntimeError("disk full while recording the schema version")

    monkeypatch.setattr(mg, "_mark", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        Store(tmp_path / "s.sqlite")
    assert not key_dir.exists() or not any(key_dir.iterdir())


# ------------------------------------------------------------------ migration of an older store
def test_an_old_store_moves_its_salt_to_a_key_file_and_keeps_every_pseudonym(db, key_dir):
    salt = _old_store(db)
    old_keys = {pid: _old_pseudonym(salt, pid) for pid in PATIENTS}
    with Store(db) as s:
        assert s.schema_version == SCHEMA_VERSION >= 3 and s.has_key
        assert stat.S_IMODE(s.key_path.stat().st_mode) == 0o600 and s.key_path.parent == key_dir
        assert s.key_path.read_text().strip() == salt  # the same key, moved
        for pid, key in old_keys.items():
            assert s.patient_key(pid) == key and len(s.history(key)) == 1
        with s.engine.connect() as c:
            settings = mg.read_settings(c)
        assert mg.SALT_KEY not in settings and set(settings) == {mg.STORE_ID_KEY, mg.KEY_CHECK_KEY, HEAD_KEY}
        upgraded = [a for a in s.audit_log() if a.what == "schema upgraded"]
        assert [(a.automatic_value, a.new_value) for a in upgraded] == [({"schema_version": 2}, {"schema_version": SCHEMA_VERSION})]
        rows = _rows(s.engine)
        raw = _raw_bytes(db)  # while the store is open: the old page must not wait in the file for a checkpoint
    assert salt not in repr(rows) and _brute_force(rows) == set()
    assert salt.encode() not in raw and bytes.fromhex(salt) not in raw
    raw = _raw_bytes(db)
    assert salt.encode() not in raw and bytes.fromhex(salt) not in raw
    with Store(db) as s:  # a second open migrates nothing and finds the key
        assert [a.what for a in s.audit_log()].count("schema upgraded") == 1
        assert s.patient_key(PATIENTS[1]) == old_keys[PATIENTS[1]]


def test_a_v1_store_is_migrated_through_v2_to_v3(tmp_path, key_dir):
    db = tmp_path / "v1.sqlite"
    eng = make_engine(db)
    with eng.begin() as c:
        mg.create_schema(c, version=1)
        salt = mg.read_settings(c)[mg.SALT_KEY]
    eng.dispose()
    with Store(db) as s:
        assert s.schema_version == SCHEMA_VERSION and s.patient_key("0042") == _old_pseudonym(salt, "0042")


def test_a_migration_whose_key_cannot_be_written_changes_nothing(tmp_path, monkeypatch):
    db = str(tmp_path / "old.sqlite")
    salt = _old_store(db)
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    monkeypatch.setenv(kf.KEY_DIR_ENV, str(blocker / "keys"))
    with pytest.raises(StoreError, match="cannot write the store's key file") as e:
        Store(db)
    assert salt not in str(e.value)
    eng = make_engine(db)
    with eng.connect() as c:
        assert mg.current_version(c) == 2 and mg.read_settings(c)[mg.SALT_KEY] == salt
    eng.dispose()


def test_a_migration_into_a_named_file_holding_another_key_is_refused(tmp_path):
    db = str(tmp_path / "old.sqlite")
    salt = _old_store(db)
    other = _write(tmp_path / "other.key", "cd" * 32)
    with pytest.raises(StoreError, match="holds another key than the one this store's pseudonyms were made with"):
        Store(db, key_file=other)
    assert other.read_text() == "cd" * 32
    same = _write(tmp_path / "same.key", salt + "\n")  # a copy of the right key is accepted as it is
    with Store(db, key_file=same) as s:
        assert s.patient_key(PATIENTS[0]) == _old_pseudonym(salt, PATIENTS[0])


def test_a_migration_interrupted_after_writing_the_key_is_retried_into_the_same_file(tmp_path, key_dir, monkeypatch):
    db = str(tmp_path / "old.sqlite")
    salt = _old_store(db)
    real_mark = mg._mark

    def crash_at_3(conn, version):
        if version == 3:
            raise RuntimeError("power cut before the commit")
        real_mark(conn, version)

    monkeypatch.setattr(mg, "_mark", crash_at_3)
    with pytest.raises(RuntimeError, match="power cut"):
        Store(db)
    written = list(key_dir.iterdir())
    assert len(written) == 1 and written[0].read_text().strip() == salt  # kept: it may be the key's only copy
    eng = make_engine(db)
    with eng.connect() as c:
        assert mg.current_version(c) == 2 and mg.read_settings(c)[mg.SALT_KEY] == salt  # rolled back
    eng.dispose()
    monkeypatch.undo()
    monkeypatch.setenv(kf.KEY_DIR_ENV, str(key_dir))
    with Store(db) as s:
        assert s.key_path == written[0] and s.patient_key(PATIENTS[0]) == _old_pseudonym(salt, PATIENTS[0])
    assert list(key_dir.iterdir()) == written  # no second copy of the key

