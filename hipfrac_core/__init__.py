"""hipfrac_core: the numerical core of hipfrac (no GUI imports).

The public face -- what a script, a notebook or the GUI needs -- is importable from the top level::

    from hipfrac_core import Patient, AssessOptions, assess, write_report, demo_patient

    a = assess(demo_patient(), options=AssessOptions())
    write_report(a, "report")

* one patient: :class:`Patient` (its images and body data), :class:`AssessOptions` / :class:`FEOptions`,
  :class:`Correction` (a manual segmentation correction), :func:`assess` -> :class:`Assessment` over a
  memoised :class:`StageGraph`; a case is its inputs, :class:`CaseInputs` (``.hash``);
* the one use case: :func:`run_case` -> :class:`CaseRun` (assess, ensemble, publish the report, file the
  visit); :func:`write_report` alone; :func:`run_ensemble` with a :class:`FallPrior`;
* images and data: :func:`load_image` -> :class:`DXAImage`, :func:`demo_patient`, the phantoms
  (:func:`make_hip_phantom`, :func:`make_whole_body_phantom`, :func:`write_dicom`), the case
  :class:`Store`, a cohort (:func:`read_manifest`, :func:`run_cohort`, :func:`load_results`);
* the two levels on their own: :func:`thesis_subject`, :func:`from_de_leva`, :class:`FallOptions`,
  :class:`BodyLevelOptions`, :func:`run_body_level`; :func:`segment_femur`, :func:`run_femur_fe`,
  :data:`ROI_NAMES`;
* :data:`RANGES` (every input's accepted range) and :class:`HipfracError` (every refusal of input).

Packages, for what is not on the face: :mod:`~hipfrac_core.imaging` (DXA images in),
:mod:`~hipfrac_core.body` (level 1: segments, fall, impact), :mod:`~hipfrac_core.femur` (level 2:
contour, FE, FRI), :mod:`~hipfrac_core.report`, :mod:`~hipfrac_core.cohort`, :mod:`~hipfrac_core.ensemble`,
:mod:`~hipfrac_core.qa`, :mod:`~hipfrac_core.store`, :mod:`~hipfrac_core.phantoms`; each is also an
attribute of this package (``hipfrac_core.femur``), imported on first use.

**Importing this package is cheap**: the names above are loaded on first access (PEP 562 module
``__getattr__``, as scikit-image does), so ``import hipfrac_core`` and ``hipfrac --help`` import no
numerical stack (``tests/test_public_api.py`` checks it in a subprocess).  Type checkers and IDEs read
the ``TYPE_CHECKING`` block below, which the same test keeps equal to the table.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from hipfrac_core._version import __version__

#: Public name -> the module that defines it (imported on first access of the name).
_LAZY: dict[str, str] = {
    # one patient, one case
    "Patient": "hipfrac_core.patient",
    "AssessOptions": "hipfrac_core.options",
    "FEOptions": "hipfrac_core.options",
    "CaseInputs": "hipfrac_core.case",
    "StageGraph": "hipfrac_core.stages",
    "assess": "hipfrac_core.assessment",
    "Assessment": "hipfrac_core.assessment",
    "Correction": "hipfrac_core.femur.geometry",
    "run_case": "hipfrac_core.use_case",
    "CaseRun": "hipfrac_core.use_case",
    "write_report": "hipfrac_core.report",
    "run_ensemble": "hipfrac_core.ensemble",
    "FallPrior": "hipfrac_core.ensemble",
    # images and data
    "load_image": "hipfrac_core.imaging",
    "DXAImage": "hipfrac_core.imaging",
    "demo_patient": "hipfrac_core.demo",
    "make_hip_phantom": "hipfrac_core.phantoms",
    "make_whole_body_phantom": "hipfrac_core.phantoms",
    "write_dicom": "hipfrac_core.phantoms",
    "Store": "hipfrac_core.store",
    "read_manifest": "hipfrac_core.cohort",
    "run_cohort": "hipfrac_core.cohort",
    "load_results": "hipfrac_core.cohort",
    # the body level
    "thesis_subject": "hipfrac_core.body",
    "from_de_leva": "hipfrac_core.body",
    "FallOptions": "hipfrac_core.body",
    "BodyLevelOptions": "hipfrac_core.body",
    "run_body_level": "hipfrac_core.body",
    # the femur level
    "segment_femur": "hipfrac_core.femur",
    "run_femur_fe": "hipfrac_core.femur",
    "ROI_NAMES": "hipfrac_core.femur",
    # limits and refusals
    "RANGES": "hipfrac_core.limits",
    "HipfracError": "hipfrac_core.errors",
}

#: Subpackages reachable as attributes (``hipfrac_core.femur``) without importing them first.
_SUBPACKAGES = ("body", "cohort", "ensemble", "femur", "imaging", "phantoms", "qa", "report", "store", "units")

#: The face, spelled out (static tools read a literal ``__all__``); the same names as :data:`_LAZY`.
__all__ = [
    "__version__",
    "Patient", "AssessOptions", "FEOptions", "CaseInputs", "StageGraph", "assess", "Assessment", "Correction",
    "run_case", "CaseRun", "write_report", "run_ensemble", "FallPrior",
    "load_image", "DXAImage", "demo_patient", "make_hip_phantom", "make_whole_body_phantom", "write_dicom",
    "Store", "read_manifest", "run_cohort", "load_results",
    "thesis_subject", "from_de_leva", "FallOptions", "BodyLevelOptions", "run_body_level",
    "segment_femur", "run_femur_fe", "ROI_NAMES",
    "RANGES", "HipfracError",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif name in _SUBPACKAGES:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # later look-ups do not come back here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__, *_SUBPACKAGES})


if TYPE_CHECKING:  # what static tools see; keep it equal to _LAZY (tests/test_public_api.py)
    from hipfrac_core import body as body
    from hipfrac_core import cohort as cohort
    from hipfrac_core import ensemble as ensemble
    from hipfrac_core import femur as femur
    from hipfrac_core import imaging as imaging
    from hipfrac_core import phantoms as phantoms
    from hipfrac_core import qa as qa
    from hipfrac_core import report as report
    from hipfrac_core import store as store
    from hipfrac_core import units as units
    from hipfrac_core.assessment import Assessment, assess
    from hipfrac_core.body import BodyLevelOptions, FallOptions, from_de_leva, run_body_level, thesis_subject
    from hipfrac_core.case import CaseInputs
    from hipfrac_core.cohort import load_results, read_manifest, run_cohort
    from hipfrac_core.demo import demo_patient
    from hipfrac_core.ensemble import FallPrior, run_ensemble
    from hipfrac_core.errors import HipfracError
    from hipfrac_core.femur import ROI_NAMES, run_femur_fe, segment_femur
    from hipfrac_core.femur.geometry import Correction
    from hipfrac_core.imaging import DXAImage, load_image
    from hipfrac_core.limits import RANGES
    from hipfrac_core.options import AssessOptions, FEOptions
    from hipfrac_core.patient import Patient
    from hipfrac_core.phantoms import make_hip_phantom, make_whole_body_phantom, write_dicom
    from hipfrac_core.report import write_report
    from hipfrac_core.stages import StageGraph
    from hipfrac_core.store import Store
    from hipfrac_core.use_case import CaseRun, run_case
