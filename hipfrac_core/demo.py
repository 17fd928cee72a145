"""The bundled demo patient: a hip DICOM and a whole-body DICOM made from the project's phantoms.

:func:`demo_dir` returns ``assets/demo`` of a source checkout when it is
complete, otherwise a cache folder (``$HIPFRAC_CACHE`` or
``~/.cache/hipfrac``) ``/demo-<version>`` that :func:`make_demo_files`
fills deterministically on first use -- so a non-editable install works
too.  The images are synthetic (hip phantom of
:mod:`hipfrac_core.phantoms.hip`, whole-body phantom of
:mod:`hipfrac_core.phantoms.whole_body`); their DICOM identifiers are
obviously fake (``DEMO^PATIENT``) and the UIDs and dates are fixed, so the
files are byte-identical on every machine.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import TypedDict

from hipfrac_core._version import __version__

__all__ = ["DEMO_SUBJECT", "DEMO_FILES", "demo_dir", "demo_patient", "make_demo_files", "repo_demo_dir"]

#: The demo subject: a 68-year-old woman, 1.60 m, 62 kg (BMI 24.2), with 25 % body fat so that her
#: trochanteric soft tissue (about 38 mm) lies inside the 8-45 mm range the K/C correlations of Tables
#: 4.1/4.2 are trusted on: the showcase case opens without warnings to act on.
class DemoSubject(TypedDict):
    """The demo subject's parameters (SI units; ``seed`` of the phantoms, ``body_fat`` a fraction)."""

    sex: str
    height_m: float
    mass_kg: float
    age_years: float
    seed: int
    body_fat: float


DEMO_SUBJECT: DemoSubject = {"sex": "female", "height_m": 1.60, "mass_kg": 62.0, "age_years": 68.0, "seed": 20,
                             "body_fat": 0.25}
DEMO_FILES = ("patient.json", "hip.dcm", "whole_body.dcm")
_FIXED_DATE = "20240101"


def repo_demo_dir() -> Path:
    """``assets/demo`` of the source tree (may not exist in an installed package)."""
    return Path(__file__).resolve().parents[1] / "assets" / "demo"


def _complete(d: Path) -> bool:
    return all((d / f).is_file() for f in DEMO_FILES)


def _fixed_dicom(image, *, seed: int, name: str) -> bytes:
    """DICOM bytes of a phantom with UIDs and dates fixed (deterministic files)."""
    import io

    import pydicom
    from pydicom.uid import generate_uid

    from hipfrac_core.phantoms.io import dicom_bytes

    raw = dicom_bytes(image, patient_name="DEMO^PATIENT", patient_id="DEMO-0001", patient_birth_date="19560101")
    ds = pydicom.dcmread(io.BytesIO(raw))
    ent = [f"hipfrac-demo-{seed}-{name}"]
    sop = generate_uid(entropy_srcs=ent + ["sop"])
    ds.file_meta.MediaStorageSOPInstanceUID = sop
    ds.SOPInstanceUID = sop
    ds.StudyInstanceUID = generate_uid(entropy_srcs=[f"hipfrac-demo-{seed}-study"])
    ds.SeriesInstanceUID = generate_uid(entropy_srcs=ent + ["series"])
    for tag in ("StudyDate", "ContentDate", "SeriesDate", "AcquisitionDate", "InstanceCreationDate"):
        if tag in ds:
            setattr(ds, tag, _FIXED_DATE)
    for tag in ("StudyTime", "ContentTime", "SeriesTime", "AcquisitionTime", "InstanceCreationTime"):
        if tag in ds:
            setattr(ds, tag, "120000")
    buf = io.BytesIO()
    ds.save_as(buf, enforce_file_format=True)
    return buf.getvalue()


def make_demo_files(out_dir) -> Path:
    """Write patient.json, hip.dcm and whole_body.dcm of the demo patient into ``out_dir``.

    Deterministic: the same files (byte for byte) on every call.
    """
    from hipfrac_core.io_utils import atomic_write_bytes, atomic_write_text
    from hipfrac_core.phantoms.hip import HipPhantomParams, make_hip_phantom
    from hipfrac_core.phantoms.whole_body import make_whole_body_phantom

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = DEMO_SUBJECT
    # A 68-year-old woman: slightly thin trabecular bone (neck aBMD about 0.7 g/cm^2, errata).
    hip = make_hip_phantom(HipPhantomParams(trabecular_density_g_cm3=0.16, cortical_thickness_mm=1.6),
                           side="left", seed=s["seed"], spacing_mm=0.5)
    wb = make_whole_body_phantom(sex=s["sex"], height_m=s["height_m"], mass_kg=s["mass_kg"], seed=s["seed"],
                                 body_fat=s["body_fat"])
    atomic_write_bytes(out / "hip.dcm", _fixed_dicom(hip.image, seed=s["seed"], name="hip"))
    atomic_write_bytes(out / "whole_body.dcm", _fixed_dicom(wb.image, seed=s["seed"], name="whole_body"))
    patient = {"sex": s["sex"], "height_m": s["height_m"], "mass_kg": s["mass_kg"], "age_years": s["age_years"],
               "neck_abmd_g_cm2": round(float(hip.truth["neck_abmd_g_cm2"]), 3),
               "hip": "hip.dcm", "whole_body": "whole_body.dcm",
               "note": "synthetic demo patient (hipfrac phantoms); neck_abmd_g_cm2 plays the scanner-reported value",
               "generator": {"hipfrac": __version__, "seed": s["seed"], "hip_spacing_mm": 0.5,
                             "whole_body_stt_m": float(wb.truth.get("stt_m", float("nan")))}}
    atomic_write_text(out / "patient.json", json.dumps(patient, indent=2) + "\n")
    return out


def demo_dir() -> Path:
    """Folder holding the demo files (assets/demo, else a cache filled on first use)."""
    repo = repo_demo_dir()
    if _complete(repo):
        return repo
    base = Path(os.environ.get("HIPFRAC_CACHE") or Path.home() / ".cache" / "hipfrac")
    cache = base / f"demo-{__version__}"
    if not _complete(cache):
        base.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".demo-", dir=base))
        try:
            make_demo_files(tmp)
            try:
                tmp.rename(cache)  # atomic publish; a concurrent generator may have won
            except OSError:
                if not _complete(cache):
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return cache


def demo_patient():
    """The demo :class:`~hipfrac_core.assessment.Patient` (paths into :func:`demo_dir`)."""
    from hipfrac_core.assessment import Patient

    d = demo_dir()
    p = json.loads((d / "patient.json").read_text())
    return Patient(hip=str(d / p["hip"]), whole_body=str(d / p["whole_body"]), sex=p["sex"],
                   height_m=float(p["height_m"]), mass_kg=float(p["mass_kg"]), age_years=float(p["age_years"]),
                   neck_abmd_g_cm2=float(p["neck_abmd_g_cm2"]))
