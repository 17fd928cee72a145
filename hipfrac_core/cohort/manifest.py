"""Cohort manifests: one CSV row per patient, validated at the boundary.

Columns (header names; units in the names, as everywhere in hipfrac):

============================  =========================================================
``patient_id``                required; letters, digits, ``.``, ``_``, ``-`` (it names the
                              per-patient JSON file, so it cannot contain a path)
``hip``                       required; hip DXA image path (relative to the manifest)
``whole_body``                optional; whole-body DXA image path (empty: regression
                              route of Eqs. 6.3/6.4 and a de Leva body)
``sex``                       required; ``female``/``male`` (``f``/``m`` accepted)
``height_m`` | ``height_cm``  required (one of them)
``mass_kg`` | ``weight_kg``   required (one of them)
``age_years``                 optional
``stt_mm`` | ``stt_m``        optional measured trochanteric soft-tissue thickness
``neck_abmd_g_cm2``           optional scanner-reported femoral-neck aBMD
``fracture``                  optional 0/1 label (empty or -1: unknown)
``hip_spacing_mm``            optional pixel spacing for images without one (PNG ...)
``whole_body_spacing_mm``     optional, likewise
============================  =========================================================

>>> import io
>>> text = "patient_id,hip,sex,height_cm,weight_kg,stt_mm\\nP1,h.dcm,F,160,60,35\\n"
>>> rows = parse_manifest(io.StringIO(text), base_dir="/data")
>>> rows[0].sex, rows[0].height_m, rows[0].stt_m, rows[0].hip
('female', 1.6, 0.035, '/data/h.dcm')
"""
from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from hipfrac_core.csv_out import text_of_cell
from hipfrac_core.errors import ManifestError

__all__ = ["ManifestError", "ManifestRow", "parse_manifest", "read_manifest", "write_manifest",
           "MANIFEST_COLUMNS", "patient_from_row"]

MANIFEST_COLUMNS = ("patient_id", "hip", "whole_body", "sex", "height_m", "mass_kg", "age_years",
                    "stt_mm", "neck_abmd_g_cm2", "fracture", "hip_spacing_mm", "whole_body_spacing_mm")
_ID_RE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$")
#: Columns that give the same quantity (at most one of each group may be in a manifest).
_ALTERNATIVES = (("height_m", "height_cm"), ("mass_kg", "weight_kg"), ("age_years", "age"), ("stt_mm", "stt_m"))
_UNIT_OF_COLUMN = {"height_m": "m", "height_cm": "cm", "mass_kg": "kg", "weight_kg": "kg", "age_years": "years",
                   "age": "years", "stt_mm": "mm", "stt_m": "m", "neck_abmd_g_cm2": "g/cm^2",
                   "hip_spacing_mm": "mm", "whole_body_spacing_mm": "mm"}


@dataclass(frozen=True)
class ManifestRow:
    """One validated patient row (SI units; image paths absolute)."""

    patient_id: str
    hip: str
    sex: str
    height_m: float
    mass_kg: float
    whole_body: str | None = None
    age_years: float | None = None
    stt_m: float | None = None
    neck_abmd_g_cm2: float | None = None
    fracture: int | None = None
    hip_spacing_mm: float | None = None
    whole_body_spacing_mm: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ManifestRow":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _num(raw: dict, keys_scales, *, row: int, required: bool, lo: float, hi: float, what: str,
         unit: str):
    """The value of the first non-empty column of ``keys_scales`` in SI; ``lo``/``hi`` in SI too.

    A value out of range is refused in the unit of the column it came from
    (``stt_mm = 200`` -> "outside 2-150 mm").
    """
    for key, scale in keys_scales:
        v = (raw.get(key) or "").strip()
        if v == "":
            continue
        try:
            x = float(v) * scale
        except ValueError:
            raise ManifestError(f"row {row}, column {key!r}: {what} must be a number, got {v!r}") from None
        if not (math.isfinite(x) and lo <= x <= hi):
            col_unit = _UNIT_OF_COLUMN.get(key, unit)
            k = 1.0 / scale
            raise ManifestError(f"row {row}, column {key!r}: {what} = {v} {col_unit} is outside "
                                f"{lo * k:g}-{hi * k:g} {col_unit}")
        return x
    if required:
        names = " or ".join(repr(k) for k, _ in keys_scales)
        raise ManifestError(f"row {row}: missing {what}; expected a value in column {names}")
    return None


def _path(v: str, base: Path) -> str:
    p = Path(os.path.expanduser(v))
    return str(p if p.is_absolute() else (base / p))


def _check_header(header: list[str]) -> None:
    if not any(header):
        raise ManifestError("the manifest is empty; expected a CSV header with at least patient_id, hip, sex, "
                            "height_m (or height_cm), mass_kg (or weight_kg)")
    seen: dict[str, int] = {}
    for j, name in enumerate(header, start=1):
        if name == "":
            raise ManifestError(f"row 1 (the header): column {j} has no name; every column needs one")
        if name in seen:
            raise ManifestError(f"row 1 (the header): column {name!r} appears twice (columns {seen[name]} and {j}); "
                                "each column may appear only once")
        seen[name] = j
    for col in ("patient_id", "hip", "sex"):
        if col not in seen:
            raise ManifestError(f"the manifest has no {col!r} column; its columns are {header}")
    for group in _ALTERNATIVES:
        both = [c for c in group if c in seen]
        if len(both) > 1:
            raise ManifestError(f"row 1 (the header): columns {both[0]!r} and {both[1]!r} give the same quantity; "
                                "keep one of them")


def _check_patient(row: ManifestRow, line: int) -> None:
    """The row through the one rule of a patient (:class:`~hipfrac_core.assessment.Patient`)."""
    from hipfrac_core.errors import HipfracError

    try:
        patient_from_row(row)
    except HipfracError as e:
        raise ManifestError(f"row {line}: {e}") from None


def parse_manifest(fh, *, base_dir: str | os.PathLike = ".") -> list[ManifestRow]:
    """Parse and validate a manifest from a text stream; relative paths are taken from ``base_dir``.

    Refused (:class:`ManifestError`, naming the row -- the line of the file,
    the header being row 1 -- and the column): a header with a column twice,
    a nameless column or two columns for one quantity (``height_m`` and
    ``height_cm``); a row with more values than the header has columns;
    patient IDs that repeat, also when they differ only in case (they name
    files, which collide on case-insensitive file systems); values that are
    not numbers or are outside the range of a patient (the same ranges as
    :class:`~hipfrac_core.assessment.Patient`).
    """
    from hipfrac_core.body.route import STT_RANGE_M

    base = Path(base_dir)
    reader = csv.reader(fh)
    try:
        first = next(reader)
    except StopIteration:
        first = []
    header = [h.strip() for h in first]
    _check_header(header)
    rows: list[ManifestRow] = []
    seen: dict[str, tuple[str, int]] = {}  # casefolded patient_id -> (patient_id, row)
    for values in reader:
        i = reader.line_num
        if not any(v.strip() for v in values):
            continue
        if len(values) > len(header):
            extra = values[len(header):]
            raise ManifestError(f"row {i}: {len(values)} values but the header has {len(header)} columns "
                                f"(surplus value(s) {', '.join(repr(v) for v in extra[:3])}"
                                f"{' ...' if len(extra) > 3 else ''}); a value with a comma must be quoted")
        raw = dict(zip(header, (text_of_cell(v) for v in values)))  # a cell hipfrac's writer neutralised
        pid = (raw.get("patient_id") or "").strip()
        if not _ID_RE.match(pid):
            raise ManifestError(f"row {i}, column 'patient_id': {pid!r} is not allowed; expected 1-128 letters, "
                                "digits, '.', '_' or '-' (it names an output file)")
        key = pid.casefold()
        if key in seen:
            first_id, first_row = seen[key]
            if first_id == pid:
                raise ManifestError(f"row {i}, column 'patient_id': {pid!r} repeats row {first_row}")
            raise ManifestError(f"row {i}, column 'patient_id': {pid!r} differs from {first_id!r} (row {first_row}) "
                                "only in case; IDs name output files, which collide on case-insensitive file "
                                "systems")
        seen[key] = (pid, i)
        sex_raw = (raw.get("sex") or "").strip()
        sex = {"f": "female", "m": "male", "woman": "female", "man": "male"}.get(sex_raw.lower(), sex_raw.lower())
        if sex not in ("female", "male"):
            raise ManifestError(f"row {i}, column 'sex': sex must be 'female' or 'male', got {sex_raw!r}")
        hip = (raw.get("hip") or "").strip()
        if not hip:
            raise ManifestError(f"row {i}, column 'hip': empty; expected the hip DXA image path")
        wb = (raw.get("whole_body") or "").strip()
        frac_raw = (raw.get("fracture") or "").strip().lower()
        if frac_raw in ("", "-1", "na", "nan", "none"):
            frac = None
        elif frac_raw in ("0", "1", "true", "false", "yes", "no"):
            frac = int(frac_raw in ("1", "true", "yes"))
        else:
            raise ManifestError(f"row {i}, column 'fracture': fracture must be 0, 1 or empty, "
                                f"got {raw.get('fracture')!r}")
        row = ManifestRow(
            patient_id=pid, hip=_path(hip, base), sex=sex,
            height_m=_num(raw, [("height_m", 1.0), ("height_cm", 0.01)], row=i, required=True,
                          lo=0.5, hi=2.5, what="height", unit="m"),
            mass_kg=_num(raw, [("mass_kg", 1.0), ("weight_kg", 1.0)], row=i, required=True,
                         lo=10.0, hi=400.0, what="body mass", unit="kg"),
            whole_body=_path(wb, base) if wb else None,
            age_years=_num(raw, [("age_years", 1.0), ("age", 1.0)], row=i, required=False,
                           lo=0.0, hi=130.0, what="age", unit="years"),
            stt_m=_num(raw, [("stt_mm", 1e-3), ("stt_m", 1.0)], row=i, required=False,
                       lo=STT_RANGE_M[0], hi=STT_RANGE_M[1], what="measured STT", unit="m"),
            neck_abmd_g_cm2=_num(raw, [("neck_abmd_g_cm2", 1.0)], row=i, required=False,
                                 lo=0.05, hi=3.0, what="neck aBMD", unit="g/cm^2"),
            fracture=frac,
            hip_spacing_mm=_num(raw, [("hip_spacing_mm", 1.0)], row=i, required=False, lo=0.05, hi=5.0,
                                what="hip pixel spacing", unit="mm"),
            whole_body_spacing_mm=_num(raw, [("whole_body_spacing_mm", 1.0)], row=i, required=False,
                                       lo=0.05, hi=5.0, what="whole-body pixel spacing", unit="mm"),
        )
        _check_patient(row, i)
        rows.append(row)
    if not rows:
        raise ManifestError("the manifest has a header but no patient rows")
    return rows


def read_manifest(path: str | os.PathLike) -> list[ManifestRow]:
    """Read a manifest CSV file; image paths are relative to its folder."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ManifestError(f"manifest {str(p)!r} does not exist") from None
    except UnicodeDecodeError as e:
        raise ManifestError(f"manifest {str(p)!r} is not UTF-8 text (byte {e.start}); expected a CSV file") from None
    if "\x00" in text:  # a binary file (or UTF-16) renamed .csv; csv would only say "line contains NUL"
        line = text[: text.index("\x00")].count("\n") + 1
        raise ManifestError(f"manifest {str(p)!r}: row {line} contains a NUL byte; expected a UTF-8 CSV text file")
    try:
        return parse_manifest(io.StringIO(text), base_dir=p.resolve().parent)
    except csv.Error as e:
        raise ManifestError(f"manifest {str(p)!r} is not a readable CSV file: {e}") from None


def write_manifest(rows, path: str | os.PathLike, *, relative_to: str | os.PathLike | None = None) -> Path:
    """Write rows (ManifestRow or dicts with the same keys) as a manifest CSV (atomic)."""
    from hipfrac_core.csv_out import csv_bytes
    from hipfrac_core.io_utils import atomic_write_bytes

    base = Path(relative_to).resolve() if relative_to is not None else None
    table = []
    for r in rows:
        d = r.to_dict() if isinstance(r, ManifestRow) else dict(r)
        out = {k: d.get(k) for k in MANIFEST_COLUMNS}
        out["stt_mm"] = None if d.get("stt_m") is None else round(1e3 * d["stt_m"], 6)
        for k in ("hip", "whole_body"):
            given = out[k]
            if given and base is not None:
                try:
                    out[k] = os.path.relpath(Path(given).resolve(), base)
                except ValueError:
                    pass
        table.append(out)
    return atomic_write_bytes(path, csv_bytes(MANIFEST_COLUMNS, table))


def patient_from_row(row: ManifestRow):
    """The :class:`~hipfrac_core.assessment.Patient` of a manifest row (image paths as given)."""
    from hipfrac_core.assessment import Patient

    return Patient(hip=row.hip, whole_body=row.whole_body, sex=row.sex, height_m=row.height_m, mass_kg=row.mass_kg,
                   age_years=row.age_years, stt_m=row.stt_m, neck_abmd_g_cm2=row.neck_abmd_g_cm2,
                   fracture=row.fracture, patient_id=row.patient_id)
