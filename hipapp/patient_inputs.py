"""The patient's inputs of a case: the two scans, the patient's data, and how the scans were read.

:class:`PatientInputs` is a :class:`param.Parameterized` model (no panel).
Its bounds are the core's one range table (:data:`hipfrac_core.limits.RANGES`),
so a value the GUI accepts is one the core and the CLI accept.  Loading a
scan for a new patient starts a new case: every case input (the names in
``_CASE_INPUTS`` of the class that uses this model) goes back to its default
unless ``same_patient`` is ticked.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import param

from hipfrac_core.demo import demo_patient
from hipfrac_core.errors import HipfracError, InputError
from hipfrac_core.imaging.loader import load_image
from hipfrac_core.limits import RANGES
from hipfrac_core.patient import Patient
from hipfrac_core.store.visits import dicom_patient_id

from .words import IMAGE_KINDS, MAX_UPLOAD_BYTES, checked_upload

__all__ = ["PatientInputs", "PATIENT_DATA", "STT_RANGE_MM"]

#: The measured-STT range of the core (RANGES["stt_m"]), in mm.
STT_RANGE_MM = tuple(round(v * 1e3, 6) for v in RANGES["stt_m"].bounds)
#: The patient's data (a new case resets them).
PATIENT_DATA = ("sex", "height_m", "mass_kg", "age_years", "stt_mm", "neck_abmd_g_cm2", "patient_id")


@dataclasses.dataclass(frozen=True)
class _Origin:
    """Where a loaded image came from: the demo files or a user's upload (kept in memory only).

    Re-reading it (identifiers asked for, a spacing typed) gives the same
    image content; ``spacing_mm`` is the override it was read with (None:
    the file's own).
    """

    source: str  # "demo" or "upload"
    name: str  # the user's file name ("" for the demo)
    data: bytes | None = None
    path: Path | None = None
    spacing_mm: float | None = None

    def read(self, kind: str, *, include_identifiers: bool, spacing_mm: float | None = None):
        if self.path is not None:
            return load_image(self.path, scan_type=kind, include_identifiers=include_identifiers)
        # The file's own scan type is kept (a mismatch is listed as a problem);
        # identifiers are read only when the user asked for them in the report.
        kw = {"filename": self.name, "max_bytes": MAX_UPLOAD_BYTES, "include_identifiers": include_identifiers}
        if spacing_mm is not None:
            kw["spacing_mm"] = spacing_mm
        try:
            return load_image(self.data, **kw)
        except HipfracError as exc:  # ImageError: the core's line, in the GUI's words
            msg = str(exc).replace("pass spacing_mm=", "type its pixel spacing (mm) and press 'Use this spacing'")
            raise InputError(f"could not read {self.name!r} as a {IMAGE_KINDS[kind]} scan: {msg}") from None


def _bounds(key: str, scale: float = 1.0) -> tuple[float, float]:
    lo, hi = RANGES[key].bounds
    return (round(lo * scale, 6), round(hi * scale, 6))


class PatientInputs(param.Parameterized):
    """Scans and patient data of one case (see the module docstring)."""

    sex = param.Selector(default="female", objects=["female", "male"], doc="Sex (selects the correlations of Tables 4.1/4.2).")
    height_m = param.Number(default=1.60, bounds=_bounds("height_m"), doc="Body height, m.")
    mass_kg = param.Number(default=62.0, bounds=_bounds("mass_kg"), doc="Body mass (weight), kg.")
    age_years = param.Number(default=70.0, bounds=_bounds("age_years"), doc="Age, years.")
    stt_mm = param.Number(default=None, allow_None=True, bounds=STT_RANGE_MM,
                          doc="Measured trochanteric soft-tissue thickness, mm (optional; replaces the estimate).")
    neck_abmd_g_cm2 = param.Number(default=None, allow_None=True, bounds=_bounds("neck_abmd_g_cm2"),
                                   doc="Femoral-neck aBMD from the scanner's report, g/cm^2 (needed when the hip "
                                       "image is not calibrated).")
    spacing_mm = param.Number(default=None, allow_None=True, bounds=_bounds("spacing_mm"),
                              doc="Pixel spacing for an uploaded file without one, mm (read with it by 'Use this spacing').")
    hip_image = param.Parameter(default=None, doc="hipfrac_core DXAImage of the hip, or None.")
    whole_body_image = param.Parameter(default=None, doc="hipfrac_core DXAImage of the whole body, or None.")
    patient_source = param.String(default="", doc="'demo', 'upload', 'demo + upload' or '' (nothing loaded).")
    patient_id = param.String(default="", doc="Identifier for the report (kept out of it unless identifiers are included).")
    same_patient = param.Boolean(default=False, doc="Loading an image keeps the other image and the patient's data (off: a new case).")
    inputs_reset = param.Integer(default=0, doc="Counts the loads and resets that set many inputs at once (a "
                                 "form shows the values in use again, a refused typed value included).")
    include_identifiers = param.Boolean(default=False, doc="Put DICOM patient identifiers in the report (off: de-identified).")

    #: Every input of a case (set by the class that composes the models): a new patient resets them all.
    _CASE_INPUTS: tuple[str, ...] = ("hip_image", "whole_body_image", *PATIENT_DATA, "spacing_mm")
    #: Corrections made on each image (removed with it).
    _IMAGE_CORRECTIONS: dict[str, tuple[str, ...]] = {"hip": (), "whole_body": ()}

    def __init__(self, **params):
        super().__init__(**params)
        #: kind -> _Origin of each loaded image (the bytes, for a re-read)
        self._origins: dict[str, _Origin] = {}
        #: the last upload that could not be read (kind, _Origin), for apply_spacing
        self._pending: tuple[str, _Origin] | None = None

    @property
    def has_patient(self) -> bool:
        return self.hip_image is not None

    def core_patient(self) -> Patient:
        """The :class:`hipfrac_core.patient.Patient` of these inputs (the core checks the ranges)."""
        return Patient(hip=self.hip_image, whole_body=self.whole_body_image, sex=self.sex, height_m=self.height_m,
                       mass_kg=self.mass_kg, age_years=self.age_years, stt_m=self.stt_m(),
                       neck_abmd_g_cm2=self.neck_abmd_g_cm2, patient_id=self.patient_id or None)

    def stt_m(self) -> float | None:
        return None if self.stt_mm is None else self.stt_mm / 1e3

    # ------------------------------------------------------------- loading
    def load_demo(self) -> None:
        """Load the bundled demo patient (``hipfrac_core.demo.demo_patient``).

        The demo is a whole patient (both scans and the patient's data), so
        it always starts a new case, whatever ``same_patient`` says.
        """
        p = demo_patient()
        origins = {"hip": _Origin("demo", "", path=Path(p.hip))}
        if p.whole_body is not None:
            origins["whole_body"] = _Origin("demo", "", path=Path(p.whole_body))
        images = {k: o.read(k, include_identifiers=False) for k, o in origins.items()}
        values = self._case_defaults()
        values["include_identifiers"] = False  # a new case: de-identified until the user asks again
        values.update(
            hip_image=images["hip"], whole_body_image=images.get("whole_body"), sex=p.sex,
            height_m=float(p.height_m), mass_kg=float(p.mass_kg),
            stt_mm=None if p.stt_m is None else float(p.stt_m) * 1e3, neck_abmd_g_cm2=p.neck_abmd_g_cm2,
            patient_id=p.patient_id or "",
        )
        if p.age_years is not None:
            values["age_years"] = float(p.age_years)
        self._origins = origins
        self._pending = None
        self._publish_inputs(values, same_patient=False)

    def load_upload(self, kind: str, data: bytes, filename: str) -> None:
        """Read an uploaded file (``kind`` "hip" or "whole_body").

        Without ``same_patient`` the image starts a new case (every other
        input back to its default); with it, the other image and the
        patient's data are kept.  A new file is read with its own pixel
        spacing; one without is refused, kept aside, and read by
        :meth:`apply_spacing` once the user has typed ``spacing_mm``.

        Raises
        ------
        InputError
            Empty or too large a file, or one the core cannot read (the
            loader's message is kept, e.g. a missing pixel spacing).  The
            case is then unchanged.
        """
        label = self._kind_label(kind)
        name = str(filename or "upload")
        origin = _Origin("upload", name, data=checked_upload(data, name, label, MAX_UPLOAD_BYTES))
        # identifiers are chosen per patient: another patient's scan is read de-identified (the choice resets)
        ids = bool(self.include_identifiers and self.same_patient)
        try:
            image = origin.read(kind, include_identifiers=ids)
        except HipfracError:
            self._pending = (kind, origin)
            raise
        self._pending = None
        self._place(kind, image, origin)

    def apply_spacing(self) -> None:
        """Read the file(s) that need a pixel spacing with ``spacing_mm``.

        That is the last upload refused for want of a spacing (it is then
        loaded, as :meth:`load_upload` would), or else the loaded uploads
        already read with a typed spacing.  Files with their own spacing
        keep it.
        """
        if self.spacing_mm is None:
            raise InputError("type the pixel spacing (mm) first")
        sp = float(self.spacing_mm)
        if self._pending is not None:
            kind, origin = self._pending
            origin = dataclasses.replace(origin, spacing_mm=sp)
            image = origin.read(kind, include_identifiers=self.include_identifiers, spacing_mm=sp)
            self._pending = None
            self._place(kind, image, origin)
            return
        targets = [k for k, o in self._origins.items() if o.spacing_mm is not None]
        if not targets:
            raise InputError("no loaded file needs a pixel spacing: the loaded images have their own")
        values = {}
        for kind in targets:
            origin = dataclasses.replace(self._origins[kind], spacing_mm=sp)
            values[f"{kind}_image"] = origin.read(kind, include_identifiers=self.include_identifiers, spacing_mm=sp)
            self._origins[kind] = origin
        self.param.update(**values)

    def remove_image(self, kind: str) -> None:
        """Remove the hip or whole-body image (and the corrections made on it); the rest of the case stays."""
        label = self._kind_label(kind)
        if getattr(self, f"{kind}_image") is None:
            raise InputError(f"there is no {label} image to remove")
        self._origins.pop(kind, None)
        values = {f"{kind}_image": None}
        values.update({n: self._default(n) for n in self._IMAGE_CORRECTIONS[kind]})
        self._publish_inputs(values)

    def loaded_images(self) -> list[dict[str, Any]]:
        """What is loaded, in the user's words: per image its kind, source, size (px) and spacing (mm)."""
        scans = {"hip": "hip scan", "whole_body": "whole-body scan", "unknown": "not stated in the file"}
        out = []
        for kind, label in IMAGE_KINDS.items():
            img = getattr(self, f"{kind}_image")
            if img is None:
                continue
            o = self._origins.get(kind)
            source = ("given directly (not from a file)" if o is None
                      else "demo patient" if o.source == "demo" else f"uploaded file {o.name}")
            rows, cols = img.shape
            out.append({
                "kind": kind, "label": label, "source": source,
                "scan": scans.get(img.scan_type, img.scan_type.replace("_", " ")),
                "size_px": (int(cols), int(rows)), "spacing_mm": float(img.spacing_mm),
                "spacing_from": "typed by you" if o is not None and o.spacing_mm is not None else "from the file",
                "side": img.side, "calibrated": img.intensity == "areal_bmd_g_cm2",
            })
        return out

    def hip_patient_id(self) -> str | None:
        """The DICOM Patient ID of the loaded hip scan, or None.

        Read from the file when the image was loaded without identifiers (the
        default); it is used for the store's keyed hash only and never shown.
        """
        img = self.hip_image
        if img is None:
            return None
        ident = img.provenance.identifiers or {}
        if str(ident.get("patient_id") or "").strip():
            return str(ident["patient_id"]).strip()
        origin = self._origins.get("hip")
        if origin is None:
            return None
        return dicom_patient_id(origin.data if origin.data is not None else origin.path)

    def patient_problems(self) -> list[str]:
        """Plain-words problems with the loaded scans and the data they need."""
        problems = []
        hip, wb = self.hip_image, self.whole_body_image
        if hip is None:
            problems.append("no hip image loaded: upload one or load the demo patient")
        else:
            if hip.scan_type not in ("hip", "unknown"):
                problems.append("the hip image says it is a whole-body scan, not a hip scan")
            if hip.intensity != "areal_bmd_g_cm2" and self.neck_abmd_g_cm2 is None:
                problems.append(
                    "the hip image is not calibrated: type the femoral-neck aBMD (g/cm²) from the scanner's report"
                )
        if wb is None:
            problems.append("no whole-body image: body segments come from de Leva proportions of height and weight")
        elif wb.scan_type not in ("whole_body", "unknown"):
            problems.append("the whole-body image says it is a hip scan, not a whole-body scan")
        return problems

    # ------------------------------------------------------------- helpers
    @staticmethod
    def _kind_label(kind) -> str:
        if kind not in IMAGE_KINDS:
            raise InputError(f"the image kind must be 'hip' or 'whole_body', got {kind!r}")
        return IMAGE_KINDS[kind]

    def _default(self, name):
        value = self.param[name].default
        return dict(value) if isinstance(value, dict) else value

    def _case_defaults(self) -> dict[str, Any]:
        return {n: self._default(n) for n in self._CASE_INPUTS}

    def _place(self, kind: str, image, origin: _Origin) -> None:
        """Put a freshly read image in the case: a new case, unless ``same_patient``."""
        if self.same_patient:
            values = {n: self._default(n) for n in self._IMAGE_CORRECTIONS[kind]}
            self._origins[kind] = origin
        else:
            values = self._case_defaults()
            values["include_identifiers"] = False  # a new patient's report is de-identified until asked again
            values["spacing_mm"] = origin.spacing_mm  # the spacing this very file was read with
            self._origins = {kind: origin}
        values[f"{kind}_image"] = image
        self._publish_inputs(values)

    def _publish_inputs(self, values: dict[str, Any], **extra) -> None:
        kinds = [k for k in IMAGE_KINDS if values.get(f"{k}_image", getattr(self, f"{k}_image")) is not None]
        sources = sorted({self._origins[k].source for k in kinds if k in self._origins})
        self.param.update(**values, patient_source=" + ".join(sources), inputs_reset=self.inputs_reset + 1, **extra)

    def _reread_with_identifiers(self) -> None:
        """Re-read the loaded files so their DICOM identifiers are there (same content: the case is unchanged)."""
        values = {}
        for kind, origin in self._origins.items():
            img = getattr(self, f"{kind}_image")
            if img is not None and img.provenance.identifiers is None:
                values[f"{kind}_image"] = origin.read(kind, include_identifiers=True, spacing_mm=origin.spacing_mm)
        if values:
            self.param.update(**values)
