"""Image pairs and a manifest for a synthetic cohort (``hipfrac phantom cohort``).

Each subject of :func:`hipfrac_core.cohort.synthetic.generate_subjects` gets

* a hip DICOM from :func:`hipfrac_core.phantoms.hip.make_hip_phantom` with
  anatomy drawn by ``sample_hip_params`` (seeded per subject) and the bone
  densities scaled so that the phantom's true femoral-neck aBMD equals the
  subject's BMD (the phantom's bone aBMD is linear in its cortical and
  trabecular densities, so one rescaling is exact);
* a whole-body DICOM from
  :func:`hipfrac_core.phantoms.whole_body.make_whole_body_phantom` with the
  subject's sex, height and mass, and the body fat of
  ``default_body_fat(sex, BMI, age)``.

The manifest gives sex, height, weight, age, the subject's STT (as a
"measured" value, like the thesis's cohort) and the synthetic fracture
label; it gives no reported aBMD, so the neck aBMD is measured on the
calibrated hip image.  ``subjects.csv`` keeps the generating values (truth).
"""
from __future__ import annotations

import dataclasses
import numbers
import sys
from pathlib import Path

import numpy as np

from hipfrac_core.cohort.manifest import ManifestRow, write_manifest
from hipfrac_core.cohort.synthetic import LabelModel, SyntheticSubject, generate_subjects, group_counts, subjects_frame
from hipfrac_core.csv_out import frame_csv_bytes
from hipfrac_core.errors import InputError
from hipfrac_core.io_utils import atomic_write_bytes, safe_join

__all__ = ["make_subject_images", "make_synthetic_cohort"]

_TRUTH_COLUMNS = ("true_neck_abmd_g_cm2", "phantom_stt_m", "body_fat", "neck_shaft_angle_deg", "neck_width_mm",
                  "hip_spacing_mm")
#: What must match for an earlier run's images of a subject to be reused (else they are made again).
_SAME_SUBJECT = ("seed", "sex", "height_m", "mass_kg", "neck_abmd_g_cm2", "hip_spacing_mm")
#: Allowed trabecular density of the hip phantom after rescaling (g/cm^3): the
#: phantom's own parameter check accepts about [-0.02, 0.40].
_TRAB_LIMITS = (0.03, 0.38)


def _hip_phantom(subject: SyntheticSubject, spacing_mm: float):
    from hipfrac_core.phantoms.hip import make_hip_phantom, sample_hip_params

    params = sample_hip_params(np.random.default_rng(subject.seed))
    first = make_hip_phantom(params, side="left", seed=subject.seed, spacing_mm=spacing_mm)
    k = subject.neck_abmd_g_cm2 / first.truth["neck_abmd_g_cm2"]
    k = float(np.clip(k, _TRAB_LIMITS[0] / params.trabecular_density_g_cm3,
                      _TRAB_LIMITS[1] / params.trabecular_density_g_cm3))
    scaled = dataclasses.replace(params, cortical_density_g_cm3=params.cortical_density_g_cm3 * k,
                                 trabecular_density_g_cm3=params.trabecular_density_g_cm3 * k)
    return make_hip_phantom(scaled, side="left", seed=subject.seed, spacing_mm=spacing_mm)


def make_subject_images(subject: SyntheticSubject, image_dir, *, hip_spacing_mm: float = 0.5,
                        whole_body_spacing_mm: float = 2.4) -> dict:
    """Write ``<id>_hip.dcm`` and ``<id>_whole_body.dcm``; returns paths and truth values."""
    from hipfrac_core.phantoms.io import write_dicom
    from hipfrac_core.phantoms.whole_body import default_body_fat, make_whole_body_phantom

    d = Path(image_dir)
    hip = _hip_phantom(subject, hip_spacing_mm)
    bf = default_body_fat(sex=subject.sex, bmi=subject.bmi_kg_m2, age_years=subject.age_years)
    wb = make_whole_body_phantom(sex=subject.sex, height_m=subject.height_m, mass_kg=subject.mass_kg, body_fat=bf,
                                 seed=subject.seed, spacing_mm=whole_body_spacing_mm)
    ids = dict(patient_name=f"SYNTHETIC^{subject.patient_id}", patient_id=subject.patient_id)
    hip_path = write_dicom(hip.image, safe_join(d, f"{subject.patient_id}_hip.dcm"), **ids)
    wb_path = write_dicom(wb.image, safe_join(d, f"{subject.patient_id}_whole_body.dcm"), **ids)
    return {"hip": str(hip_path), "whole_body": str(wb_path), "hip_spacing_mm": float(hip_spacing_mm),
            "true_neck_abmd_g_cm2": float(hip.truth["neck_abmd_g_cm2"]), "phantom_stt_m": float(wb.truth["stt_m"]),
            "body_fat": float(bf), "neck_shaft_angle_deg": float(hip.truth["neck_shaft_angle_deg"]),
            "neck_width_mm": float(hip.truth["neck_width_mm"])}


def _earlier_truth(path: Path, subjects, hip_spacing_mm: float) -> dict:
    """Truth of the images an earlier run made for these very subjects (patient_id -> values); {} if none."""
    import math

    import pandas as pd

    try:
        old = pd.read_csv(path)
    except (FileNotFoundError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
        return {}
    if not {"patient_id", *_TRUTH_COLUMNS, *_SAME_SUBJECT} <= set(old.columns):
        return {}  # written by an older hipfrac, or not by hipfrac: make the images again
    now = {s.patient_id: {**s.to_dict(), "hip_spacing_mm": float(hip_spacing_mm)} for s in subjects}
    out = {}
    for r in old.to_dict("records"):
        new = now.get(r["patient_id"])
        if new is None:
            continue
        same = all(r[k] == new[k] if isinstance(new[k], str) else
                   (isinstance(r[k], (int, float)) and math.isclose(float(r[k]), float(new[k]), rel_tol=1e-9))
                   for k in _SAME_SUBJECT)
        if same:
            out[r["patient_id"]] = {c: r[c] for c in _TRUTH_COLUMNS}
    return out


def make_synthetic_cohort(n: int, out_dir, *, seed: int = 0, hip_spacing_mm: float = 0.5,
                          labels: bool = True, progress: bool = True) -> Path:
    """Generate ``n`` subjects (Tables 6.4/6.5), their image pairs and ``manifest.csv``; returns its path.

    Re-running with the same arguments reuses images that already exist; an
    image made for another subject (another seed, size or spacing, per
    ``subjects.csv``) is made again.

    Raises
    ------
    InputError
        ``n`` is not a positive integer, ``seed`` is negative or ``hip_spacing_mm`` is outside the
        phantom's 0.05-5 mm (all checked before anything is created).
    """
    from tqdm import tqdm

    # Checked before any file is written, so a bad argument leaves no half-made cohort folder.
    if isinstance(hip_spacing_mm, bool) or not isinstance(hip_spacing_mm, numbers.Real) \
            or not 0.05 <= hip_spacing_mm <= 5.0:
        raise InputError(f"hip pixel spacing must be 0.05-5 mm, got {hip_spacing_mm!r}")
    group_counts(n)  # refuses a cohort size that is not a positive integer
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise InputError(f"seed must be an integer >= 0, got {seed!r}")

    out = Path(out_dir)
    img_dir = out / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    subjects = generate_subjects(n, seed=seed, label_model=LabelModel() if labels else None)
    earlier = _earlier_truth(out / "subjects.csv", subjects, hip_spacing_mm)
    rows, truth = [], []
    for s in tqdm(subjects, desc="phantom cohort", unit="subject", file=sys.stderr, disable=not progress):
        hip_p, wb_p = img_dir / f"{s.patient_id}_hip.dcm", img_dir / f"{s.patient_id}_whole_body.dcm"
        if hip_p.exists() and wb_p.exists() and s.patient_id in earlier:
            info = {"hip": str(hip_p), "whole_body": str(wb_p), **earlier[s.patient_id]}
        else:
            info = make_subject_images(s, img_dir, hip_spacing_mm=hip_spacing_mm)
        rows.append(ManifestRow(patient_id=s.patient_id, hip=info["hip"], whole_body=info["whole_body"], sex=s.sex,
                                height_m=round(s.height_m, 4), mass_kg=round(s.mass_kg, 2),
                                age_years=round(s.age_years, 1), stt_m=round(s.stt_m, 5),
                                fracture=s.fracture if s.fracture in (0, 1) else None))
        truth.append({k: v for k, v in info.items() if k not in ("hip", "whole_body")})
    df = subjects_frame(subjects)
    for k in sorted({k for t in truth for k in t}):
        df[k] = [t.get(k) for t in truth]
    atomic_write_bytes(out / "subjects.csv", frame_csv_bytes(df))
    return write_manifest(rows, out / "manifest.csv", relative_to=out)
