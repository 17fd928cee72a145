"""A case is its inputs: the content hash that names one patient case.

Two runs share a case hash exactly when they share every input that can
change a number: the image files (SHA-256 of their bytes), the patient
parameters, the model options, the manual corrections and the software
version.  Identifiers (patient ID, names) and file paths are *not* inputs:
they change no number, and a hash must not carry them.

Every report, cohort record and GUI export carries the hash, so a stale
result (a changed manifest row, a replaced image) is recognised by content,
never by a patient ID.  :func:`case_inputs` is kept beside the hash so that
a difference can be explained ("hip image changed", "patient parameters
changed").

>>> a = case_hash({"images": {"hip": "ab"}, "patient": {"mass_kg": 60.0}})
>>> b = case_hash({"patient": {"mass_kg": 60.0}, "images": {"hip": "ab"}})
>>> a == b, len(a)
(True, 64)
>>> a == case_hash({"images": {"hip": "ab"}, "patient": {"mass_kg": 60.5}})
False
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, overload

import numpy as np

from hipfrac_core._version import __version__
from hipfrac_core.errors import ImageError, InputError
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.io_utils import to_jsonable

if TYPE_CHECKING:  # the case module stays light: the option classes import the body level
    from hipfrac_core.femur.geometry import Correction
    from hipfrac_core.options import AssessOptions
    from hipfrac_core.patient import Patient

__all__ = ["CaseInputs", "CORRECTION_KINDS", "CASE_HASH_VERSION", "file_sha256", "image_fingerprint", "case_inputs", "case_hash",
           "explain_difference"]

#: Version of the hashing rule itself (changes when the rule changes).
CASE_HASH_VERSION = 1

#: Manual corrections a case can hold (values in image pixels).
CORRECTION_KINDS = ("head_circle", "neck_region", "contour", "whole_body_landmarks")

#: The parts of :func:`case_inputs`, in the words a progress line uses.
_PART_WORDS = {"images": "image", "patient": "patient parameters", "options": "options",
               "corrections": "manual corrections", "software": "software version"}


def file_sha256(path: str | os.PathLike, *, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes (hex), read in chunks (a DXA file never sits in memory twice)."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(chunk), b""):
                h.update(block)
    except FileNotFoundError:
        raise ImageError(f"image file {str(path)!r} does not exist; expected a DXA image file") from None
    except IsADirectoryError:
        raise ImageError(f"{str(path)!r} is a folder; expected a DXA image file") from None
    return h.hexdigest()


@overload
def image_fingerprint(source: None) -> None: ...
@overload
def image_fingerprint(source: DXAImage | str | os.PathLike) -> dict: ...
@overload
def image_fingerprint(source: Any) -> dict | None: ...
def image_fingerprint(source: Any) -> dict | None:
    """What of an image input enters the case hash.

    A path: the SHA-256 of the file.  A :class:`DXAImage` read from a file
    with its own spacing: the file's SHA-256 (so the GUI and the CLI agree on
    the same file).  An in-memory image, or one whose spacing the caller set:
    the SHA-256 of the pixels plus spacing, intensity, scan type and side.
    """
    if source is None:
        return None
    if isinstance(source, DXAImage):
        prov = source.provenance
        if prov.sha256 and prov.format != "array" and prov.spacing_source != "user":
            return {"sha256": prov.sha256}
        h = hashlib.sha256(np.ascontiguousarray(source.pixels, dtype=np.float64).tobytes())
        h.update(repr(source.shape).encode())
        return {"sha256": prov.sha256 or None, "pixels_sha256": h.hexdigest(),
                "spacing_mm": float(source.spacing_mm), "intensity": source.intensity,
                "scan_type": source.scan_type, "side": source.side}
    return {"sha256": file_sha256(Path(source))}


def case_inputs(*, images: Mapping[str, Any], patient: Mapping[str, Any], options: Mapping[str, Any],
                corrections: list | tuple = ()) -> dict:
    """The canonical inputs of a case (plain JSON).

    ``images`` maps a role ("hip", "whole_body") to a path, a DXAImage or
    None; ``patient`` holds the patient parameters (no identifiers);
    ``options`` the model options; ``corrections`` the manual corrections as
    dicts.
    """
    return to_jsonable({
        "case_hash_version": CASE_HASH_VERSION,
        "images": {k: image_fingerprint(v) for k, v in sorted(images.items())},
        "patient": dict(patient),
        "options": dict(options),
        "corrections": list(corrections),
        "software": __version__,
    })


def case_hash(inputs: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of canonical JSON of ``inputs`` (sorted keys, floats by repr)."""
    text = json.dumps(to_jsonable(inputs), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def explain_difference(old: Mapping[str, Any] | None, new: Mapping[str, Any]) -> str:
    """Plain words for why two case inputs differ, e.g. "hip image changed".

    >>> explain_difference({"images": {"hip": {"sha256": "a"}}, "patient": {"mass_kg": 60}},
    ...                    {"images": {"hip": {"sha256": "b"}}, "patient": {"mass_kg": 61}})
    'hip image changed; patient parameters changed (mass_kg)'
    >>> explain_difference(None, {})
    'no earlier result'
    """
    if not old:
        return "no earlier result"
    why = []
    for part, word in _PART_WORDS.items():
        a, b = old.get(part), new.get(part)
        if a == b:
            continue
        if part == "images" and isinstance(a, Mapping) and isinstance(b, Mapping):
            why += [f"{k.replace('_', '-')} image changed" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif isinstance(a, Mapping) and isinstance(b, Mapping):
            keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            why.append(f"{word} changed ({', '.join(keys)})")
        else:
            why.append(f"{word} changed")
    return "; ".join(why) or "case hash rule changed"


@dataclass(frozen=True)
class CaseInputs:
    """One case: a patient, the options and the manual corrections -- and the one hash that names them.

    Every front end (``hipfrac assess``, the GUI, the cohort worker, a
    notebook) builds this object and asks it for :attr:`hash`; no other
    place assembles case identity.  The hash covers the images (SHA-256 of
    the files, or of the pixels of an in-memory image), the patient
    parameters (no identifiers), the model options (the fall ensemble's N,
    seed and resolved prior included when an ensemble is asked for), the
    corrections and the software version.

    Parameters
    ----------
    patient : Patient
    options : AssessOptions
    corrections : tuple of Correction
        At most one per kind of :data:`CORRECTION_KINDS` (pixels of their image).
    """

    patient: "Patient"
    options: "AssessOptions" = field(default=None)  # type: ignore[assignment]
    corrections: tuple["Correction", ...] = ()

    def __post_init__(self) -> None:
        from hipfrac_core.femur.geometry import Correction
        from hipfrac_core.options import AssessOptions
        from hipfrac_core.patient import Patient

        if not isinstance(self.patient, Patient):
            raise TypeError(f"a case needs a Patient, got {type(self.patient).__name__}")
        if self.options is None:
            object.__setattr__(self, "options", AssessOptions())
        elif not isinstance(self.options, AssessOptions):
            raise TypeError(f"a case's options are AssessOptions, got {type(self.options).__name__}")
        corr = tuple(self.corrections)
        kinds = []
        for c in corr:
            if not isinstance(c, Correction):
                raise TypeError(f"corrections must be Correction objects, got {type(c).__name__}")
            if c.kind not in CORRECTION_KINDS:
                raise InputError(f"unknown correction kind {c.kind!r}; expected one of {', '.join(CORRECTION_KINDS)}")
            if c.kind in kinds:
                raise InputError(f"two {c.kind.replace('_', ' ')} corrections in one case; expected at most one")
            kinds.append(c.kind)
        object.__setattr__(self, "corrections", corr)

    @cached_property
    def inputs(self) -> dict:
        """The canonical inputs (plain JSON, :func:`case_inputs`); image files are hashed once."""
        p = self.patient
        return case_inputs(images={"hip": p.hip, "whole_body": p.whole_body}, patient=p.parameters(),
                           options=self.options.model_options(),
                           corrections=[{"kind": c.kind, "value": c.value} for c in self.corrections])

    @cached_property
    def hash(self) -> str:
        """SHA-256 (hex) naming this case (:func:`case_hash` of :attr:`inputs`)."""
        return case_hash(self.inputs)

    @property
    def short_hash(self) -> str:
        """The first 12 hex digits of :attr:`hash` (folder names, labels)."""
        return self.hash[:12]

    def correction(self, kind: str) -> Any:
        """The value of the correction of ``kind``, or None."""
        for c in self.corrections:
            if c.kind == kind:
                return c.value
        return None

    def corrections_by_kind(self) -> dict[str, Any]:
        """``kind -> value`` of every correction."""
        return {c.kind: c.value for c in self.corrections}

    def replace(self, **changes: Any) -> "CaseInputs":
        """A new case with some fields changed (its hash is computed afresh)."""
        return CaseInputs(**{"patient": self.patient, "options": self.options, "corrections": self.corrections,
                             **changes})
