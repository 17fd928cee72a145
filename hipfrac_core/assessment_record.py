"""The JSON record of an assessment: provenance, summaries of each stage, reload helpers.

Kept apart from :mod:`hipfrac_core.assessment` so that module reads as the
pipeline.  The record holds only plain JSON (SI units; names carry units);
large arrays (masks, meshes, stress fields) stay in the live objects.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import platform
import sys
import typing
from typing import Any, Mapping

from hipfrac_core._version import __version__
from hipfrac_core.body.level import BodyLevelOptions
from hipfrac_core.io_utils import to_jsonable

__all__ = ["SCHEMA_ID", "si_suffixes", "software_versions", "image_input", "build_record", "options_from_dict",
           "dataclass_from_dict", "reproducible", "NON_REPRODUCIBLE_KEYS"]

#: Version 2: one unit-suffix spelling (``_N``, ``_N_per_m``, ``_N_s_per_m``), the case hash,
#: and the body route as an enum value with its label.
SCHEMA_ID = "hipfrac.assessment/2"
#: Keys that legitimately differ between two runs on the same inputs.
NON_REPRODUCIBLE_KEYS = ("created_utc", "timing_s")


def software_versions() -> dict[str, str]:
    """Versions of hipfrac, Python and the numerical libraries that shape the numbers."""
    from importlib import metadata

    out = {"hipfrac": __version__, "python": platform.python_version(), "platform": sys.platform}
    for dist in ("numpy", "scipy", "scikit-fem", "scikit-image", "opencv-python-headless", "triangle", "pydicom",
                 "matplotlib", "reportlab"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return out


def image_input(img, source) -> dict | None:
    """Provenance of an input image (hash, format, spacing; path kept for rerun, dropped from reports)."""
    if img is None:
        return None
    prov = img.provenance
    d = {"sha256": prov.sha256, "format": prov.format, "spacing_mm": img.spacing_mm,
         "spacing_source": prov.spacing_source, "intensity": img.intensity, "scan_type": img.scan_type,
         "side": img.side, "shape_px": list(img.shape)}
    if prov.identifiers:
        d["identifiers"] = dict(prov.identifiers)
    if source is not None and not hasattr(source, "pixels"):
        d["path"] = str(source)
    return d


def build_record(*, patient, options, corrections, hip, wb, body, femur, warnings, case_hash: str,
                 case_inputs: Mapping[str, Any]) -> dict:
    """Assemble the JSON record (see :mod:`hipfrac_core.assessment`)."""
    ident = None
    for img in (hip, wb):
        if img is not None and img.provenance.identifiers:
            ident = dict(img.provenance.identifiers)
            break
    lvl = body.level
    rec: dict[str, Any] = {
        "schema": SCHEMA_ID,
        "case_hash": case_hash,
        "case_inputs": dict(case_inputs),
        "status": {"ok": bool(body.ok and femur.ok), "failed_step": body.failed_step or femur.failed_step,
                   "reason": body.reason or femur.reason},
        "software": software_versions(),
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "method": "two-level subject-specific model (Nasiri Sarvi 2015): 3-link sideways-fall dynamics + "
                  "spring-damper impact (Ch. 4) -> 2-D plane-stress DXA finite elements, FRI = von Mises / "
                  "yield stress (Ch. 5)",
        "patient": {"sex": patient.sex, "height_m": patient.height_m, "mass_kg": patient.mass_kg,
                    "bmi_kg_m2": patient.bmi_kg_m2, "age_years": patient.age_years,
                    "stt_m_input": patient.stt_m, "neck_abmd_g_cm2_reported": patient.neck_abmd_g_cm2,
                    "fracture": patient.fracture, "patient_id": patient.patient_id,
                    **({"identifiers": ident} if ident else {})},
        "options": options.to_dict(),
        "corrections": [c.to_dict() for c in corrections],
        "body": body.to_dict(),
        "body_level": None if lvl is None else {
            "impact_velocity_m_s": lvl.impact_velocity_m_s,
            "peak_impact_force_N": lvl.peak_impact_force_n,
            "joint_force_at_peak_N": lvl.joint_force_at_peak_n,
            "effective_mass_kg": lvl.effective_mass.total_kg,
            "effective_mass_upper_kg": lvl.effective_mass.upper_kg,
            "effective_mass_lower_kg": lvl.effective_mass.lower_kg,
            "stiffness_N_per_m": lvl.stiffness_n_per_m,
            "damping_N_s_per_m": lvl.damping_n_s_per_m,
            "impact_time_s": lvl.fall.impact_time_s,
            "impacted": bool(lvl.fall.impacted),
            "time_to_peak_s": lvl.impact.time_to_peak_s,
        },
        "force_history": body.force_history(),
        "empirical_forces_N": dict(body.empirical),
        **femur.to_dict(),
        "warnings": list(dict.fromkeys(warnings)),
    }
    return to_jsonable(rec)


def dataclass_from_dict(cls, d: Mapping[str, Any]):
    """Rebuild a (possibly nested) frozen dataclass from ``dataclasses.asdict`` output."""
    hints = typing.get_type_hints(cls)
    kw = {}
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"{cls.__name__} has no field(s) {sorted(unknown)}")
    for f in dataclasses.fields(cls):
        if f.name not in d or not f.init:
            continue
        v, tp = d[f.name], hints.get(f.name)
        cands = [tp, *typing.get_args(tp)] if tp is not None else []
        dc = next((c for c in cands if isinstance(c, type) and dataclasses.is_dataclass(c)), None)
        if dc is not None and isinstance(v, Mapping):
            v = dataclass_from_dict(dc, v)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        kw[f.name] = v
    return cls(**kw)


def options_from_dict(cls, d: Mapping[str, Any]):
    """AssessOptions from its ``to_dict`` (the body-level options rebuilt as A's dataclass)."""
    d = dict(d)
    bl = d.pop("body_level", None)
    if bl is not None:
        d["body_level"] = dataclass_from_dict(BodyLevelOptions, si_suffixes(bl["value"], reverse=True))
    return cls(**d)


#: JSON spelling of the unit suffixes of Python field names (one spelling across all JSON: SI symbols).
_SI_SUFFIXES = (("_n_s_per_m", "_N_s_per_m"), ("_n_per_m", "_N_per_m"), ("_n", "_N"))


def si_suffixes(d: Any, *, reverse: bool = False) -> Any:
    """Rename keys' unit suffixes to the JSON spelling (``stiffness_n_per_m`` -> ``stiffness_N_per_m``), recursively.

    >>> si_suffixes({"stiffness_n_per_m": 1, "fall": {"t_max_s": 2}, "peak_force_n": 3})
    {'stiffness_N_per_m': 1, 'fall': {'t_max_s': 2}, 'peak_force_N': 3}
    >>> si_suffixes({"damping_N_s_per_m": 1}, reverse=True)
    {'damping_n_s_per_m': 1}
    """
    if isinstance(d, Mapping):
        out = {}
        for k, v in d.items():
            for py, js in _SI_SUFFIXES:
                a, b = (js, py) if reverse else (py, js)
                if isinstance(k, str) and k.endswith(a):
                    k = k[: -len(a)] + b
                    break
            out[k] = si_suffixes(v, reverse=reverse)
        return out
    return d


def reproducible(d: Mapping[str, Any]) -> dict:
    """Copy of a record without :data:`NON_REPRODUCIBLE_KEYS` (recursively).

    >>> reproducible({"a": 1, "timing_s": {"x": 1.0}, "b": [{"created_utc": "t", "c": 2}]})
    {'a': 1, 'b': [{'c': 2}]}
    """
    if isinstance(d, Mapping):
        return {k: reproducible(v) for k, v in d.items() if k not in NON_REPRODUCIBLE_KEYS}
    if isinstance(d, list):
        return [reproducible(v) for v in d]
    if isinstance(d, float) and not math.isfinite(d):
        return None
    return d
