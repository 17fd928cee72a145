"""``--out`` that is a symbolic link -- dangling or not -- is refused before anything is written (issue 21).

For ``assess``, ``demo`` and ``cohort``: exit 2, one ``hipfrac: error:`` line
naming the link, the link itself unchanged (still a link, same target) and
its target unchanged (a folder's entries as they were; a dangling link's
target still absent).
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from hipfrac_core.cli import main as hipfrac

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "demo"
PERSON = ["--sex", "female", "--height", "1.6", "--weight", "62", "--neck-abmd", "0.76"]


def _argv(command: str, out: Path, d: Path) -> list[str]:
    if command == "assess":
        return ["assess", "--hip", str(ASSETS / "hip.dcm"), *PERSON, "--out", str(out)]
    if command == "demo":
        return ["demo", "--out", str(out)]
    manifest = d / "m.csv"
    manifest.write_text(f"patient_id,hip,sex,height_m,mass_kg\nP1,{ASSETS / 'hip.dcm'},female,1.6,62\n")
    return ["cohort", str(manifest), "--out", str(out), "--workers", "0", "--no-progress", "--no-stats"]


@pytest.mark.parametrize("dangling", [False, True], ids=["to a folder", "dangling"])
@pytest.mark.parametrize("command", ["assess", "demo", "cohort"])
def test_a_linked_out_is_refused_untouched(command, dangling, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    target = tmp_path / "target"
    if not dangling:
        target.mkdir()
        (target / "notes.txt").write_text("mine\n")
    link = tmp_path / "out"
    link.symlink_to(target)
    rc = hipfrac(_argv(command, link, tmp_path))
    got = capsys.readouterr()
    lines = [ln for ln in got.err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in got.err, got.err
    assert lines[0].startswith("hipfrac: error: ") and "symbolic link" in lines[0] and "'" + str(link) in lines[0]
    assert link.is_symlink() and os.readlink(link) == str(target)
    if dangling:
        assert not os.path.lexists(target)
    else:
        assert sorted(p.name for p in target.iterdir()) == ["notes.txt"]
        assert (target / "notes.txt").read_text() == "mine\n"
    expected = {"out"} | ({"m.csv"} if command == "cohort" else set()) | (set() if dangling else {"target"})
    assert {p.name for p in tmp_path.iterdir()} == expected  # nothing written beside the link either
