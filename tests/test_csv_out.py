"""The one CSV writer (issue 21): hostile text never becomes a formula or a new row; numbers stay numbers."""
from __future__ import annotations

import csv
import io

import numpy as np
import pandas as pd
import pytest

from hipfrac_core.cohort.manifest import ManifestRow, read_manifest, write_manifest
from hipfrac_core.csv_out import FORMULA_STARTS, csv_bytes, frame_csv_bytes

HOSTILE = ["x\r=2+2", " =1+2", "\uff1d1+2", "a\nb", "@SUM(A1)", "\t=1", "-1+2", "+1", "\r\n@x", "\u3000\uff0b1",
           '=HYPERLINK("http://x","click")']


def _starts_like_a_formula(cell: str) -> bool:
    return cell[:1] in FORMULA_STARTS or cell.lstrip()[:1] in FORMULA_STARTS


def test_hostile_text_round_trips_as_inert_text_one_row_each():
    rows = [[text, -0.5 - k, k] for k, text in enumerate(HOSTILE)]
    data = csv_bytes(["comment", "score", "n"], rows).decode()
    back = list(csv.reader(io.StringIO(data, newline="")))
    assert len(back) == 1 + len(HOSTILE)  # a CR or LF inside a cell did not start a row
    assert all("\r" not in c and "\n" not in c for r in back for c in r)
    # every text cell (QUOTE_NONNUMERIC: the quoted ones come back as str) is inert; the numbers are numbers
    typed = list(csv.reader(io.StringIO(data, newline=""), quoting=csv.QUOTE_NONNUMERIC))
    texts = [c for r in typed for c in r if isinstance(c, str)]
    assert len(texts) == 3 + len(HOSTILE)
    assert not [c for c in texts if _starts_like_a_formula(c)]
    # the text is still there (after the writer's quote mark, with line breaks as spaces)
    assert [r[0] for r in back[1:]] == ["x =2+2", "' =1+2", "'\uff1d1+2", "a b", "'@SUM(A1)", "'\t=1", "'-1+2",
                                        "'+1", "' @x", "'\u3000\uff0b1", '\'=HYPERLINK("http://x","click")']
    # numbers are numbers: unquoted, negatives untouched (QUOTE_NONNUMERIC reads unquoted cells as floats)
    assert [r[1] for r in typed[1:]] == [-0.5 - k for k in range(len(HOSTILE))]
    assert all(isinstance(r[0], str) for r in typed[1:])


def test_a_dataframe_keeps_numbers_and_missing_values_and_its_index():
    df = pd.DataFrame({"patient_id": ["-P1", "P2"], "fri": [-0.25, np.nan], "n": [np.int64(3), np.int64(-4)],
                       "ok": [True, False]}, index=pd.Index(["a", "=b"], name="group"))
    plain = pd.read_csv(io.BytesIO(frame_csv_bytes(df)))
    assert list(plain.columns) == ["patient_id", "fri", "n", "ok"]
    assert plain.fri.iloc[0] == -0.25 and np.isnan(plain.fri.iloc[1]) and list(plain.n) == [3, -4]
    assert list(plain.patient_id) == ["'-P1", "P2"] and list(plain.ok) == [True, False]
    indexed = pd.read_csv(io.BytesIO(frame_csv_bytes(df, index=True)), index_col=0)
    assert indexed.index.name == "group" and list(indexed.index) == ["a", "'=b"]


def test_a_manifest_hipfrac_wrote_reads_back_the_same_ids(tmp_path):
    (tmp_path / "h.dcm").write_bytes(b"x")
    rows = [ManifestRow(patient_id="-17", hip=str(tmp_path / "h.dcm"), sex="female", height_m=1.6, mass_kg=60.0)]
    path = write_manifest(rows, tmp_path / "m.csv", relative_to=tmp_path)
    assert "\"'-17\"" in path.read_text()  # neutralised on disk ...
    assert read_manifest(path)[0].patient_id == "-17"  # ... and the same ID to hipfrac


@pytest.mark.parametrize("value", [float("inf"), 1e300, -0.0])
def test_extreme_numbers_are_written_as_numbers(value):
    back = list(csv.reader(io.StringIO(csv_bytes(["v"], [[value]]).decode()), quoting=csv.QUOTE_NONNUMERIC))
    assert back[1] == [value]
