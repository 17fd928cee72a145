"""Issue 12, cohort classes, through ``hipfrac_core.cli.main`` in-process: exit code, ONE stderr line, no
traceback, and a refusal leaves the folder byte for byte as it was.

The subprocess versions are in tests/reliability/test_bad_input_catalogue.py; these are the fast ones
(no real assessment except in the ``slow`` test at the end).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hipfrac_core.cli import main
from hipfrac_core.cohort.summary import write_statistics

HEADER = "patient_id,hip,sex,height_m,mass_kg"


def _tree(d: Path) -> dict:
    """Every path under ``d`` with its kind and content hash."""
    out = {}
    for p in sorted(d.rglob("*")):
        out[str(p.relative_to(d))] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _run(argv, capsys):
    rc = main(argv)
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    return rc, cap.out, lines


def _refused(argv, capsys, d: Path, pattern: str):
    """Run a case that must be refused: exit 2, one line, the same message in one JSON object, folder as it was."""
    before = _tree(d)
    rc, out, lines = _run([*argv, "--json"], capsys)
    assert rc == 2, (rc, lines)
    assert len(lines) == 1 and lines[0].startswith("hipfrac: error: "), lines
    assert not any("Traceback" in ln for ln in lines)
    obj = json.loads(out)
    assert obj == {"ok": False, "error": lines[0][len("hipfrac: error: "):]}
    import re

    assert re.search(pattern, obj["error"]), obj["error"]
    assert _tree(d) == before, "a refusal changed the folder"
    return obj["error"]


def _manifest(d: Path, rows, header=HEADER, name="m.csv", encoding="utf-8") -> str:
    (d / name).write_bytes((header + "\n" + "\n".join(rows) + "\n").encode(encoding))
    return str(d / name)


def _cohort(manifest, out, *extra):
    return ["cohort", manifest, "--out", str(out), "--workers", "0", "--no-progress", *extra]


# ---------------------------------------------------------------- 1. every patient fails, statistics on
def test_every_patient_fails_with_statistics_on(tmp_path, capsys):
    (tmp_path / "junk1.dcm").write_bytes(b"junk" * 50)
    (tmp_path / "junk2.dcm").write_bytes(b"junk" * 50)
    m = _manifest(tmp_path, ["P1,junk1.dcm,female,1.6,62", "P2,junk2.dcm,male,1.8,80"])
    out = tmp_path / "res"
    rc, stdout, lines = _run([*_cohort(m, out), "--json"], capsys)
    obj = json.loads(stdout)
    assert rc == 3 and obj["ok"] is False and obj["n_failed"] == 2 and obj["n_ok"] == 0
    assert not any("Traceback" in ln for ln in lines)
    no_stats = [ln for ln in lines if "no statistics could be computed" in ln]
    assert no_stats == ["hipfrac: no statistics could be computed: no patient has a result (2 of 2 failed)"]
    assert obj["no_statistics"] == no_stats[0][len("hipfrac: "):]
    assert [ln for ln in lines if ln.startswith("patient ")] == [
        f"patient P{i}: failed: <hip image> is not an image hipfrac can read: expected DICOM, PNG, "
        "TIFF, JPEG or .npy" for i in (1, 2)]
    assert len(pd.read_csv(out / "results.csv")) == 2
    assert sorted(p.name for p in (out / "statistics").iterdir()) == ["statistics.txt"]
    assert "No statistics could be computed: no patient has a result" in (out / "statistics" / "statistics.txt").read_text()


def _fake_results(n_f: int, n_m: int, fracture) -> pd.DataFrame:
    rng = np.random.default_rng(1)
    n = n_f + n_m
    df = pd.DataFrame({"patient_id": [f"P{i}" for i in range(n)], "status": "ok",
                       "sex": ["female"] * n_f + ["male"] * n_m, "height_m": rng.uniform(1.5, 1.8, n),
                       "mass_kg": rng.uniform(50, 90, n), "stt_m": rng.uniform(0.02, 0.05, n),
                       "neck_abmd_g_cm2": rng.uniform(0.6, 1.0, n), "effective_mass_kg": rng.uniform(20, 40, n),
                       "stiffness_N_per_m": rng.uniform(4e4, 9e4, n), "damping_N_s_per_m": rng.uniform(500, 900, n),
                       "fracture": fracture})
    df["bmi_kg_m2"] = df.mass_kg / df.height_m**2
    for m in ("subject_specific", "kroonenberg", "yoshikawa"):
        df[f"force_{m}_N"] = rng.uniform(2000, 5000, n)
        for roi in ("neck", "intertrochanter", "subtrochanter", "whole"):
            df[f"fri_{m}_{roi}"] = rng.uniform(0.3, 1.5, n)
    return df


def test_too_few_successes_for_a_statistic_says_which_and_why(tmp_path):
    out = tmp_path / "stats"
    full = write_statistics(_fake_results(6, 6, [1, 0] * 6), out)
    assert {"table_6_8_discrimination", "roc", "eq_6_3_6_4_regression_refit"} <= set(full)
    assert full.not_computed == {} and full.messages() == []
    # the same folder, later: 2 women, 1 man, one fracture -- no correlation, no AUC, no refit, no men's tables
    few = _fake_results(2, 1, [1, 0, 0])
    few.loc[len(few)] = {**few.iloc[0].to_dict(), "patient_id": "X", "status": "error"}  # failures do not count
    res = write_statistics(few, out)
    assert res.no_statistics is None
    assert res.not_computed["table_6_8_discrimination"] == (
        "needs at least 2 patients with fracture = 1 and 2 with fracture = 0 among those with a result, got 1 and 2")
    assert res.not_computed["table_6_6_force_correlations"] == (
        "needs at least 3 patients of one sex with a result (Pearson r), got 2 women and 1 men")
    assert "eq_6_3_6_4_regression_refit" in res.not_computed and "roc" in res.not_computed
    assert "table_6_5_male_body_parameters" in res and "table_6_4_female_body_parameters" in res
    # an earlier run's file of a statistic not computed now is gone (it would describe other patients)
    assert not (out / "table_6_8_discrimination.csv").exists() and not (out / "roc.png").exists()
    assert (out / "table_6_4_female_body_parameters.csv").exists()
    assert res.messages()[0].startswith("statistics: table_6_6_force_correlations not computed: needs at least 3")
    assert "Not computed:" in (out / "statistics.txt").read_text()
    # no woman at all: her tables are not computed
    men = write_statistics(_fake_results(0, 4, [0, 0, 0, 1]), tmp_path / "men")
    assert men.not_computed["table_6_4_female_body_parameters"] == "no woman has a result"


# ---------------------------------------------------------------- 2. unreachable scheduler
@pytest.mark.parametrize("earlier", [False, True])
def test_unreachable_scheduler_is_refused_before_anything_is_created(tmp_path, capsys, earlier):
    (tmp_path / "h.dcm").write_bytes(b"junk" * 50)
    m = _manifest(tmp_path, ["P1,h.dcm,female,1.6,62"])
    out = tmp_path / "res"
    if earlier:  # a finished run's folder stays byte for byte as it was
        assert _run([*_cohort(m, out), "--no-stats"], capsys)[0] == 3
        assert (out / "results.csv").is_file()
    argv = ["cohort", m, "--out", str(out), "--scheduler", "tcp://127.0.0.1:1", "--no-progress"]
    msg = _refused(argv, capsys, tmp_path, r"^cannot reach the Dask scheduler at tcp://127\.0\.0\.1:1 \(")
    assert "refused" in msg.lower()
    assert out.exists() == earlier


@pytest.mark.parametrize("address", ["127.0.0.1:8786", "tcp://127.0.0.1", "tcp://:99"])
def test_malformed_scheduler_address_is_refused(tmp_path, capsys, address):
    (tmp_path / "h.dcm").write_bytes(b"x")
    m = _manifest(tmp_path, ["P1,h.dcm,female,1.6,62"])
    _refused(["cohort", m, "--out", str(tmp_path / "res"), "--scheduler", address], capsys, tmp_path,
             r"--scheduler must be an address like tcp://HOST:PORT")


# ---------------------------------------------------------------- 3. phantom cohort: validate first
@pytest.mark.parametrize("extra,pattern", [
    (["--n", "0"], r"cohort size must be a positive integer, got 0"),
    (["--n", "-3"], r"cohort size must be a positive integer, got -3"),
    (["--n", "2", "--seed", "-1"], r"seed must be an integer >= 0, got -1"),
    (["--n", "2", "--hip-spacing", "0"], r"hip pixel spacing must be 0\.05-5 mm, got 0"),
])
@pytest.mark.parametrize("existing", [False, True])
def test_phantom_cohort_refusals_create_nothing(tmp_path, capsys, extra, pattern, existing):
    out = tmp_path / "cohort"
    if existing:
        out.mkdir()
        (out / "keep.txt").write_text("mine\n")
    _refused(["phantom", "cohort", *extra, "--out", str(out)], capsys, tmp_path, pattern)
    assert out.exists() == existing


# ---------------------------------------------------------------- 4. manifests
@pytest.mark.parametrize("rows,header,encoding,pattern", [
    (["P1,h.dcm,female,1.6,62,99"], HEADER, "utf-8", r"^row 2: 6 values but the header has 5 columns"),
    (["P1,h.dcm,female,1.6,62,70"], HEADER + ",mass_kg", "utf-8", r"column 'mass_kg' appears twice"),
    (["P1,h.dcm,female,1.6,62", "p1,h.dcm,female,1.6,62"], HEADER, "utf-8",
     r"^row 3, column 'patient_id': 'p1' differs from 'P1' \(row 2\) only in case"),
    (["P1,h.dcm,female,1.6,62,M\xfcller"], HEADER + ",note", "latin-1", r"m\.csv' is not UTF-8 text"),
    (["P1,h.dcm,female,1.6,62,200"], HEADER + ",stt_mm", "utf-8",
     r"^row 2, column 'stt_mm': measured STT = 200 mm is outside 2-150 mm"),
    (["P1,h.dcm,female,1.6,62,9"], HEADER + ",neck_abmd_g_cm2", "utf-8",
     r"^row 2, column 'neck_abmd_g_cm2': neck aBMD = 9 g/cm\^2 is outside 0\.05-3 g/cm\^2"),
    (["P1,h.dcm,female,1.6,62,,70"], HEADER + ",age,age_years", "utf-8", r"'age_years' and 'age' give the same"),
])
def test_bad_manifests_are_refused_naming_row_and_column(tmp_path, capsys, rows, header, encoding, pattern):
    (tmp_path / "h.dcm").write_bytes(b"x")
    m = _manifest(tmp_path, rows, header=header, encoding=encoding)
    _refused(_cohort(m, tmp_path / "res"), capsys, tmp_path, pattern)
    assert not (tmp_path / "res").exists()


# ---------------------------------------------------------------- 5./6. exit codes and paths (real assessments)
@pytest.mark.slow
def test_exit_codes_and_no_paths_unless_asked(tmp_path, capsys):
    from hipfrac_core.cohort.synthetic_images import make_synthetic_cohort

    study = tmp_path / "Doe_Jane_1950" / "study"  # folders above the manifest can hold a patient's name
    manifest = make_synthetic_cohort(1, study, seed=2, progress=False)
    pid = pd.read_csv(manifest).patient_id[0]
    rc, stdout, lines = _run([*_cohort(str(manifest), study / "ok"), "--no-stats", "--no-nonsubject-specific",
                              "--json"], capsys)
    obj = json.loads(stdout)
    assert rc == 0 and obj["ok"] is True and obj["n_failed"] == 0, lines
    # add a patient whose image is missing: the run finishes, exit 3, ok false, the failure counted
    text = manifest.read_text().rstrip("\n") + "\nGONE,images/Doe_Jane_hip.dcm,,female,1.6,60,,,,,,\n"
    manifest.write_text(text)
    for extra, absolute in (((), False), (("--include-paths",), True)):
        out = study / ("abs" if absolute else "rel")
        rc, stdout, lines = _run([*_cohort(str(manifest), out), "--no-stats", "--no-nonsubject-specific", "--json",
                                  *extra], capsys)
        obj = json.loads(stdout)
        assert rc == 3 and obj["ok"] is False and obj["n_failed"] == 1 and obj["n_ok"] == 1
        failure = [ln for ln in lines if ln.startswith("patient GONE")]
        assert failure == ["patient GONE: failed: hip image '<hip image>' (manifest column "
                           "'hip') does not exist or is not a file; expected a DXA image file"]
        df = pd.read_csv(out / "results.csv").set_index("patient_id")
        stored = [(out / "results.csv").read_text()] + [p.read_text() for p in (out / "patients").glob("*.json")]
        rec = json.loads((out / "patients" / f"{pid}.json").read_text())
        if absolute:
            assert df.loc[pid, "hip"] == str(study / "images" / f"{pid}_hip.dcm")
            assert rec["record"]["inputs"]["hip"]["path"] == str(study / "images" / f"{pid}_hip.dcm")
        else:  # no form of a path (issue 21): a file or folder name can hold a patient's name
            assert df.loc[pid, "hip"] == "<hip image>" and rec["manifest"]["hip"] == "<hip image>"
            assert df.loc["GONE", "hip"] == "<hip image>"
            assert not any(w in t for t in stored for w in (str(tmp_path), "Doe_Jane", "images/")), "a path was stored"
            assert "path" not in rec["record"]["inputs"]["hip"]
        assert not any(w in ln for ln in lines for w in (str(tmp_path), "Doe_Jane"))
