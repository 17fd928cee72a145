"""``--key-file`` on the commands with ``--db`` (issue 21); a missing or unusable key is one line, exit 2."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.store import SCHEMA_VERSION, Store
from hipfrac_core.store import keys as kf

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "demo"
ROOT = Path(__file__).resolve().parents[2]
ASSESS = ["assess", "--hip", str(ASSETS / "hip.dcm"), "--sex", "female", "--height", "1.6", "--weight", "62",
          "--neck-abmd", "0.76"]


def _one_line_refusal(code: int, err: str) -> str:
    assert code == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hipfrac: error: ")
    return lines[0]


def test_assess_history_and_qa_use_the_key_file_they_are_given(tmp_path, capsys):
    db, key = tmp_path / "store.sqlite", tmp_path / "team" / "store.key"
    assert hipfrac([*ASSESS, "--out", str(tmp_path / "r"), "--db", str(db), "--key-file", str(key), "--json"]) == 0
    filed = json.loads(capsys.readouterr().out)["store"]
    assert stat.S_IMODE(key.stat().st_mode) == 0o600  # the new store's key, where --key-file said
    assert hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db), "--key-file", str(key), "--json"]) == 0
    hist = json.loads(capsys.readouterr().out)
    assert hist["patient_key"] == filed["patient_key"] and len(hist["assessments"]) == 1
    assert hipfrac(["qa", "add", str(ASSETS / "hip.dcm"), "--db", str(db), "--key-file", str(key), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["patient_key"] == filed["patient_key"]  # one patient, one pseudonym
    # what needs no key works without it
    assert hipfrac(["qa", "queue", "--db", str(db), "--json"]) == 0
    assert [i["patient"] for i in json.loads(capsys.readouterr().out)["items"]] == [filed["patient_key"]]
    assert hipfrac(["qa", "status", "--db", str(db), "--json"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert (status["schema_version"], status["key_found"]) == (SCHEMA_VERSION, False)  # the key is in --key-file, not the folder
    assert status["key_file"] == str(kf.key_folder() / f"{status['store_id']}.key")
    assert key.read_text().strip() not in json.dumps(status)
    assert hipfrac(["history", filed["patient_key"], "--db", str(db), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["assessments"]) == 1


def test_a_missing_key_is_one_line_exit_2_and_assess_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    db, key = tmp_path / "store.sqlite", tmp_path / "store.key"
    with Store(db, key_file=key) as s:
        s.add_patient(patient_id="DEMO-0001")
        store_id = s.store_id
    expected = kf.missing_key_message(kf.key_folder() / f"{store_id}.key", f"the key folder {str(kf.key_folder())!r}",
                                      store_id)
    code = hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db)])
    assert _one_line_refusal(code, capsys.readouterr().err) == f"hipfrac: error: {expected}"
    code = hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db), "--json"])
    out, err = capsys.readouterr()
    assert json.loads(out) == {"ok": False, "error": expected} and _one_line_refusal(code, err)
    out_dir = tmp_path / "r"
    code = hipfrac([*ASSESS, "--out", str(out_dir), "--db", str(db)])
    assert "key is not available" in _one_line_refusal(code, capsys.readouterr().err)
    assert not (out_dir / "report.json").exists()  # refused before the assessment, not after it
    monkeypatch.setenv(kf.KEY_FILE_ENV, str(key))  # a team's HIPFRAC_KEY_FILE does what --key-file does
    assert hipfrac(["history", "--patient-id", "DEMO-0001", "--db", str(db), "--json"]) == 0
    capsys.readouterr()


def test_a_key_file_readable_by_others_is_refused_on_the_command_line(tmp_path, capsys):
    key = tmp_path / "store.key"
    key.write_text("ab" * 32)
    os.chmod(key, 0o644)
    code = hipfrac(["qa", "status", "--db", str(tmp_path / "s.sqlite"), "--key-file", str(key)])
    line = _one_line_refusal(code, capsys.readouterr().err)
    assert "has mode 0644" in line and "expected mode 0600" in line and "ab" * 32 not in line
    assert not (tmp_path / "s.sqlite").exists()


def test_a_cli_subprocess_writes_its_key_into_the_tests_key_folder_not_home(tmp_path, private_key_folder):
    home = tmp_path / "home"
    home.mkdir()
    env = {**os.environ, "HOME": str(home), "PYTHONPATH": str(ROOT)}
    env.pop("XDG_CONFIG_HOME", None)
    db = tmp_path / "s.sqlite"
    done = subprocess.run([sys.executable, "-m", "hipfrac_core.cli", "qa", "status", "--db", str(db), "--json"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    with Store(db) as s:
        assert s.has_key and s.key_path == private_key_folder / f"{s.store_id}.key"
    assert not any(home.iterdir())  # nothing under ~/.config
