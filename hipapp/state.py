"""The application model of hipapp: one patient case, six steps, cached per step.

:class:`AppState` is a :class:`param.Parameterized` model (it never imports
panel, so it can be driven from a notebook, a test or a script).  It holds
the inputs of one case (images, patient data, fall conditions, FE options,
manual corrections) and the results of each step of the two-level model,
computed by the core's one pipeline (:mod:`hipfrac_core.pipeline`, the same
stages :func:`hipfrac_core.assessment.assess` and the CLI run):

==========  =================================================  ===========================
step        core call                                          re-runs when
==========  =================================================  ===========================
patient     ``imaging.loader.load_image``, ``demo``            an image is loaded or removed
wb          ``pipeline.body_estimate``                         whole-body image, sex/height/mass, landmarks
body        ``body.route.body_setup`` (the one body rule)      the above, STT
fall        ``assessment.patient_body_stage`` -> BodyStage     the above, fall options, recording
contour     ``pipeline.segment_stage``                         hip image, head circle, neck region
stress      ``pipeline.load_cases`` + ``pipeline.fe_stage``    contour, loads, FE options
report      ``assessment.assess(body=<cached BodyStage>)``     on export only
ensemble    ``ensemble.run_ensemble`` (a background thread)    after any of the above changed
==========  =================================================  ===========================

**The fall ensemble** (issue 15) is computed off the caller's thread, after
the FRIs are published and the inputs stay unchanged for
:data:`ENSEMBLE_DEBOUNCE_S` (never inside a head-circle drag): first
:data:`ENSEMBLE_PREVIEW_N` falls (the first picture), then the case's
``ensemble_n``.  ``ensemble_auto`` turns that on, ``ensemble_in_process`` runs it in a process of
its own (:func:`ensemble_pool`, so it never holds this interpreter's lock; the GUI turns both on);
:meth:`AppState.compute_ensemble` runs it now.  The report includes it
(``include_ensemble``), reusing the computed one when its case hash matches.

Every step is cached on a key of exactly its inputs, so dragging the head
circle re-runs segmentation and FE only (the cached body stage is reused,
also by the report), and changing an initial angle re-runs the fall and FE
only.

**A case is its inputs.**  Loading a hip or whole-body image for a new
patient starts a new case: every input of the previous one (the other image,
the patient's data, the spacing override, corrections, landmarks, the fall
recording and fall options) goes back to its default.  Keeping them is the
user's visible choice, ``same_patient``.  :meth:`AppState.case_hash` names
the case (:mod:`hipfrac_core.case`), as the report does.

**Refusals and bugs.**  A step whose input the core refuses
(:class:`~hipfrac_core.errors.HipfracError`, or ``OSError`` for files) says
so in the core's one line; any other exception is a bug in hipfrac: its
traceback is logged and the step says "internal error in hipfrac (a bug,
please report it): ...".

Units follow the core: SI inside, except where a name says otherwise
(``*_deg``, ``*_mm``, ``*_px``, ``*_g_cm2``, ``*_kn_per_m``) because that
is what users type.

Examples
--------
>>> s = AppState()
>>> s.has_patient
False
>>> s.set_head_circle(10, 10, 5)
Traceback (most recent call last):
...
hipfrac_core.errors.InputError: load a hip image before correcting the head circle
>>> s.param.stt_mm.bounds  # the core's one STT range, in mm
(2.0, 150.0)
"""
from __future__ import annotations

import atexit
import dataclasses
import hashlib
import json
import logging
import math
import os
import re
import tempfile
import threading
import time
import types
from pathlib import Path
from typing import Any, Callable

import numpy as np
import param

from hipfrac_core.assessment import AssessOptions, FEOptions, Patient, assess
from hipfrac_core.body.fall import THESIS_INITIAL_CONDITIONS, TORQUE_MODELS, FallOptions
from hipfrac_core.body.from_dxa import LANDMARK_NAMES
from hipfrac_core.body.kinematics import delta
from hipfrac_core.body.level import BodyLevelOptions
from hipfrac_core.body.route import STT_RANGE_M, body_setup
from hipfrac_core.body.torques import fit_polynomial_trajectory, read_recording
from hipfrac_core.case import CaseInputs, image_fingerprint
from hipfrac_core.demo import demo_patient
from hipfrac_core.errors import HipfracError, InputError
from hipfrac_core.femur.geometry import Correction
from hipfrac_core.imaging.loader import load_image
from hipfrac_core.pipeline import body_estimate, fe_stage, load_cases, segment_stage
from hipfrac_core.report import prepare_output_folder, write_report
from hipfrac_core.stages import StageGraph
from hipfrac_core.store.visits import dicom_patient_id

# The fall ensemble (issue 15) is imported when first computed (scipy.stats, SALib).

__all__ = [
    "AppState",
    "InputError",
    "HipfracError",
    "MAX_UPLOAD_BYTES",
    "MAX_RECORDING_BYTES",
    "FallRecording",
    "StepOutcome",
    "STEPS",
    "THESIS_FALL_DEFAULTS",
    "INTERNAL_ERROR",
    "IMAGE_KINDS",
    "internal_error",
    "refusal_text",
    "plain_words",
    "EnsembleStatus",
    "ENSEMBLE_PREVIEW_N",
    "ENSEMBLE_DEBOUNCE_S",
    "ensemble_pool",
    "start_ensemble_process",
]

log = logging.getLogger("hipapp")

#: Largest accepted upload (a DXA export is a few MB; 64 MB leaves room for
#: uncompressed whole-body DICOM while refusing accidental huge files).
MAX_UPLOAD_BYTES = 64 * 1024 * 1024

#: Largest accepted torque recording: a 200 frames/s marker CSV of a 2 s
#: fall is ~50 kB, so 8 MB refuses a wrong file without limiting real ones.
MAX_RECORDING_BYTES = 8 * 1024 * 1024

STEPS = ("patient", "contour", "fall", "animation", "stress", "report")

#: Initial conditions of thesis Section 4.2 (deg, deg/s): a read-only view
#: of the core's one copy, ``hipfrac_core.body.fall.THESIS_INITIAL_CONDITIONS``.
THESIS_FALL_DEFAULTS = types.MappingProxyType(THESIS_INITIAL_CONDITIONS)

#: How a step (or a view) names an exception that is not a refusal of input.
INTERNAL_ERROR = "internal error in hipfrac (a bug, please report it)"

#: Image kinds, with the words the user sees.
IMAGE_KINDS = {"hip": "Hip DXA", "whole_body": "Whole-body DXA"}

#: The measured-STT range of the core (Patient / body_setup), in mm.
_STT_RANGE_MM = (round(STT_RANGE_M[0] * 1e3, 6), round(STT_RANGE_M[1] * 1e3, 6))

# Inputs of a case, by what they belong to (a new case resets them all).
_PATIENT_DATA = ("sex", "height_m", "mass_kg", "age_years", "stt_mm", "neck_abmd_g_cm2", "patient_id")
_FALL_INPUTS = (*THESIS_INITIAL_CONDITIONS, "kappa_deg", "torques", "fall_from", "drop_height_m", "fall_recording",
                "kc_source", "stiffness_kn_per_m", "damping_kn_s_per_m")
_IMAGE_CORRECTIONS = {"hip": ("head_circle", "neck_region"), "whole_body": ("landmarks",)}
_CASE_INPUTS = ("hip_image", "whole_body_image", *_PATIENT_DATA, "spacing_mm", *_FALL_INPUTS,
                *_IMAGE_CORRECTIONS["hip"], *_IMAGE_CORRECTIONS["whole_body"])


_CLASS_PREFIX = re.compile(r"\b[A-Z][A-Za-z]*(?:Error|Exception|Warning)\s*:\s*")


def plain_words(text: str) -> str:
    """A message without Python exception class names (the GUI shows words, not classes).

    >>> plain_words("the body is invalid: BodyParameterError: shank length 0.0 m must be > 0")
    'the body is invalid: shank length 0.0 m must be > 0'
    """
    return _CLASS_PREFIX.sub("", str(text))


def refusal_text(exc: BaseException) -> str:
    """The one line a user sees for a refused input (a HipfracError's message; an OSError in words)."""
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}: {exc.filename}" if exc.filename else str(exc.strerror)
    return plain_words(str(exc))


def internal_error(exc: BaseException, *, during: str) -> str:
    """Log the traceback of a bug and return the line the GUI shows for it (the class name is in the log only).

    >>> internal_error(ZeroDivisionError("division by zero"), during="a doctest")
    'internal error in hipfrac (a bug, please report it): division by zero (details in the server log)'
    """
    log.error("hipapp: %s while %s", INTERNAL_ERROR, during, exc_info=(type(exc), exc, exc.__traceback__))
    return f"{INTERNAL_ERROR}: {plain_words(str(exc)) or 'no message'} (details in the server log)"


@dataclasses.dataclass(frozen=True, repr=False)
class FallRecording:
    """A user's fall recording, read by ``hipfrac_core.body.torques.read_recording``.

    ``t_s`` (n,) s from the file, ``q_rad`` (n, 3) [alpha, beta, gamma] rad,
    ``kind`` "angles" or "markers", ``sha256`` of the file's bytes (the
    cache key), ``trajectory`` the core's 4th-order fit of it
    (``fit_polynomial_trajectory``, the thesis's method of Eqs. 4.5-4.7 and
    FallOptions' default ``recording_method``) that the fall is given.
    """

    filename: str
    sha256: str
    kind: str
    t_s: Any
    q_rad: Any
    trajectory: Any

    @property
    def n_samples(self) -> int:
        return int(len(self.t_s))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def __repr__(self):  # short and content-addressed: it is part of the fall cache key
        return f"FallRecording(sha256={self.sha256[:12]}, {self.kind}, n={self.n_samples})"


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


def _round_key(values, ndigits=2):
    """Hashable, rounded key (sub-pixel jitter of a drag must not miss the cache)."""
    if values is None:
        return None
    if isinstance(values, dict):
        return tuple(sorted((k, _round_key(v, ndigits)) for k, v in values.items()))
    if isinstance(values, (list, tuple)):
        return tuple(_round_key(v, ndigits) for v in values)
    if isinstance(values, float):
        return round(values, ndigits)
    return values


class _StepCache:
    """Least-recently-used cache of a step's results (small: the GUI has one patient)."""

    def __init__(self, size: int = 16):
        self.size = size
        self._lock = threading.RLock()
        self._d: dict[Any, Any] = {}
        self.hits = 0
        self.misses = 0

    def get(self, key, compute):
        with self._lock:
            if key in self._d:
                self.hits += 1
                value = self._d.pop(key)
                self._d[key] = value  # most recently used last
                return value
            self.misses += 1
            value = compute()
            self._d[key] = value
            while len(self._d) > self.size:
                self._d.pop(next(iter(self._d)))
            return value

    def clear(self):
        with self._lock:
            self._d.clear()

    def peek(self, key, default=None):
        """The cached value of ``key`` (no computing), or ``default``."""
        with self._lock:
            return self._d.get(key, default)

    def put(self, key, value) -> None:
        with self._lock:
            self._d.pop(key, None)
            self._d[key] = value
            while len(self._d) > self.size:
                self._d.pop(next(iter(self._d)))


# Process-wide: every step is a pure function of its key and its result is
# frozen, so browser sessions share them (a new session on the demo patient
# is served from the cache).
_SHARED_CACHES = {k: _StepCache(32) for k in ("wb", "fall", "contour", "auto_contour", "stress", "ensemble")}

#: Falls of the first, quick ensemble picture (well under a second), before the case's full N.
ENSEMBLE_PREVIEW_N = 200
#: Quiet time (s) after the last change before the ensemble starts (a drag sends many changes).
ENSEMBLE_DEBOUNCE_S = 0.35


@dataclasses.dataclass(frozen=True)
class EnsembleStatus:
    """What the fall ensemble of a session shows now.

    ``phase``: "none" (no FRIs to vary yet), "waiting" (queued), "preview"
    (the first ``ENSEMBLE_PREVIEW_N`` falls shown, the full N being
    computed), "done", or "failed" (``message`` says why).  ``result`` is
    the :class:`~hipfrac_core.ensemble.EnsembleResult` shown (preview or
    full), ``record`` the report's ``ensemble`` object of the full run
    (``case_hash`` + ``EnsembleResult.to_dict()``, as
    :func:`~hipfrac_core.ensemble.run_case_ensemble` gives it), ``drivers``
    the Spearman rank correlation of each varied part of the fall with the
    subject-specific femoral-neck FRI (:func:`~hipfrac_core.ensemble.rank_correlations`).
    ``current`` is False while the shown result belongs to earlier inputs.
    """

    phase: str = "none"
    n_target: int = 0
    result: Any = None
    record: dict | None = None
    drivers: dict | None = None
    case_hash: str | None = None
    current: bool = True
    message: str | None = None
    seconds: float = 0.0

    @property
    def n_shown(self) -> int:
        return 0 if self.result is None else int(self.result.n)


_POOL = None
_POOL_LOCK = threading.Lock()
#: The ensemble process's last case: (case hash, assessment, EnsembleContext) -- reused by the full run.
_CASE_CONTEXT: dict = {}


def _pool_init() -> None:
    try:  # below the GUI's process
        os.nice(5)
    except (AttributeError, OSError):
        pass
    import hipfrac_core.ensemble  # noqa: F401  (its imports once, before the first case)


def ensemble_pool():
    """The one process the background ensembles run in (spawned on first use; no panel in it).

    In a process of its own the ensemble never holds the GUI's interpreter
    lock, so a drag on the Contour step is as fast as without it.
    """
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            _POOL = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_pool_init)
            # shut it down while the interpreter is still whole (its weakref callback fails at teardown)
            atexit.register(_POOL.shutdown, wait=False, cancel_futures=True)
        return _POOL


def start_ensemble_process() -> None:
    """Spawn the ensemble process now and let it import the core (the first case is then quick)."""
    ensemble_pool().submit(_pool_init)


#: Stage results of this process (an interim bridge until AppState asks the core's graph directly).
_GRAPH = StageGraph(max_entries=64)


def _case_ensemble(job, case_hash: str, n: int):
    """(assessment's case hash, EnsembleResult of n falls, its rank correlations) of ``job``; the
    assessment and the FE unit solutions are reused for the same case (in whichever process this runs)."""
    from hipfrac_core.ensemble import EnsembleContext, FallPrior, rank_correlations, run_ensemble

    hit = _CASE_CONTEXT.get(case_hash)
    if hit is None:
        a = assess(job.patient, options=job.options, corrections=job.corrections)
        if not a:
            raise InputError("the assessment of this case did not complete")
        hit = (a, EnsembleContext(a))
        _CASE_CONTEXT.clear()
        _CASE_CONTEXT[case_hash] = hit
    a, ctx = hit
    res = run_ensemble(a, n=int(n), prior=FallPrior.default(), seed=job.seed, context=ctx)
    return a.case_hash, res, rank_correlations(res)


@dataclasses.dataclass(frozen=True)
class _EnsembleJob:
    """The inputs of one ensemble run, taken from the state when it was asked for."""

    patient: Any
    options: Any
    corrections: tuple
    stage: Any
    n: int
    seed: int


@dataclasses.dataclass(frozen=True)
class StepOutcome:
    """What one step produced: a value, or a plain-words reason it did not.

    ``internal`` is True when the reason is a bug in hipfrac (not the input).
    A step may keep a value with a message (a body stage whose fall failed).
    """

    value: Any = None
    message: str | None = None
    seconds: float = 0.0
    internal: bool = False

    @property
    def ok(self) -> bool:
        return self.value is not None and self.message is None


def _run(compute: Callable[[], Any], step: str) -> StepOutcome:
    """Run one step: a refused input gives its one line, anything else is a bug (logged)."""
    t0 = time.perf_counter()
    try:
        value = compute()
    except (HipfracError, OSError) as exc:
        return StepOutcome(None, refusal_text(exc), time.perf_counter() - t0)
    except Exception as exc:  # a bug in hipfrac: logged with its traceback, said to be one
        return StepOutcome(None, internal_error(exc, during=f"the {step} step"), time.perf_counter() - t0,
                           internal=True)
    return StepOutcome(value, None, time.perf_counter() - t0)


def _needs(step: str, outcome: StepOutcome) -> StepOutcome:
    """The outcome of a step that cannot run because ``step`` (an earlier one) did not."""
    if outcome.internal:
        return StepOutcome(None, outcome.message, internal=True)
    return StepOutcome(None, f"needs the {step} step: {outcome.message or ''}")


class AppState(param.Parameterized):
    """State of one hipapp session (one patient case), independent of any GUI.

    Inputs are parameters with units and valid ranges; setting one re-runs
    only the steps that depend on it (``auto_compute``), each from its cache
    when its inputs did not change.  Results are read from ``outcomes``
    (``StepOutcome`` per step) or the convenience properties.
    """

    # -- patient (step 1) ------------------------------------------------------
    sex = param.Selector(default="female", objects=["female", "male"], doc="Sex (selects the correlations of Tables 4.1/4.2).")
    height_m = param.Number(default=1.60, bounds=(0.5, 2.5), doc="Body height, m.")
    mass_kg = param.Number(default=62.0, bounds=(10.0, 400.0), doc="Body mass (weight), kg.")
    age_years = param.Number(default=70.0, bounds=(0.0, 120.0), doc="Age, years.")
    stt_mm = param.Number(default=None, allow_None=True, bounds=_STT_RANGE_MM,
                          doc="Measured trochanteric soft-tissue thickness, mm (optional; replaces the estimate).")
    neck_abmd_g_cm2 = param.Number(default=None, allow_None=True, bounds=(0.05, 3.0), doc="Femoral-neck aBMD from the scanner's report, g/cm^2 (needed when the hip image is not calibrated).")
    spacing_mm = param.Number(default=None, allow_None=True, bounds=(0.05, 5.0), doc="Pixel spacing for an uploaded file without one, mm (read with it by 'Use this spacing').")
    hip_image = param.Parameter(default=None, doc="hipfrac_core DXAImage of the hip, or None.")
    whole_body_image = param.Parameter(default=None, doc="hipfrac_core DXAImage of the whole body, or None.")
    patient_source = param.String(default="", doc="'demo', 'upload', 'demo + upload' or '' (nothing loaded).")
    patient_id = param.String(default="", doc="Identifier for the report (kept out of it unless identifiers are included).")
    same_patient = param.Boolean(default=False, doc="Loading an image keeps the other image and the patient's data (off: a new case).")

    # -- fall (step 3), thesis Section 4.2 ------------------------------------
    alpha_deg = param.Number(default=THESIS_FALL_DEFAULTS["alpha_deg"], bounds=(-45.0, 45.0), doc="Initial alpha (whole leg from vertical, frontal plane), deg.")
    beta_deg = param.Number(default=THESIS_FALL_DEFAULTS["beta_deg"], bounds=(-45.0, 45.0), doc="Initial beta (shank, sagittal plane), deg.")
    gamma_deg = param.Number(default=THESIS_FALL_DEFAULTS["gamma_deg"], bounds=(-60.0, 60.0), doc="Initial gamma (trunk lateral flexion), deg.")
    alpha_rate_deg_s = param.Number(default=THESIS_FALL_DEFAULTS["alpha_rate_deg_s"], bounds=(-300.0, 300.0), doc="Initial d(alpha)/dt, deg/s.")
    beta_rate_deg_s = param.Number(default=THESIS_FALL_DEFAULTS["beta_rate_deg_s"], bounds=(-300.0, 300.0), doc="Initial d(beta)/dt, deg/s.")
    gamma_rate_deg_s = param.Number(default=THESIS_FALL_DEFAULTS["gamma_rate_deg_s"], bounds=(-300.0, 300.0), doc="Initial d(gamma)/dt, deg/s.")
    kappa_deg = param.Number(default=None, allow_None=True, bounds=(-60.0, 60.0), doc="Constant trunk angle kappa, deg (empty: the default).")
    torques = param.Selector(default=FallOptions.torques, objects=list(TORQUE_MODELS), doc="Joint torque model (default: the core's, passive joints).")
    fall_from = param.Selector(default="standing", objects=["standing", "drop"], doc="Standing (Section 4.2 initial conditions) or a protected drop from the hip drop height, released from rest (Section 4.4).")
    drop_height_m = param.Number(default=0.20, bounds=(0.05, 0.40), doc="Hip drop height of a protected drop, m (0.05-0.40, the fall tests of Section 4.4).")
    fall_recording = param.Parameter(default=None, doc="The fall recording used with torques from a recording (see load_fall_recording), or None.")
    kc_source = param.Selector(default="stt", objects=["stt", "bw", "bh", "bmi"], doc="Body parameter the K and C correlations use (Tables 4.1/4.2).")
    stiffness_kn_per_m = param.Number(default=None, allow_None=True, bounds=(1.0, 1000.0), doc="Given hip stiffness K, kN/m (overrides the correlation).")
    damping_kn_s_per_m = param.Number(default=None, allow_None=True, bounds=(0.0, 100.0), doc="Given hip damping C, kN s/m (overrides the correlation).")

    # -- stress (step 5) --------------------------------------------------------
    fe_case = param.Selector(default="subject-specific", objects=["subject-specific", "fixed-head"], doc="Load case (Figure 5.6).")
    element = param.Selector(default="p1", objects=["p1", "p2"], doc="Element order: 3-node (thesis) or 6-node triangles.")

    # -- manual corrections (step 2) ------------------------------------------
    head_circle = param.Parameter(default=None, doc="Manual head circle (x_px, y_px, r_px), or None (automatic).")
    neck_region = param.Parameter(default=None, doc="Manual neck region ((x0, y0), (x1, y1)) px, or None.")
    landmarks = param.Dict(default={}, doc="Manual whole-body landmarks name -> (x_px, y_px).")

    # -- report (step 6) --------------------------------------------------------
    include_identifiers = param.Boolean(default=False, doc="Put DICOM patient identifiers in the report (off: de-identified).")
    output_folder = param.String(default="", doc="Folder the report is written to (the user's choice).")
    include_ensemble = param.Boolean(default=True, doc="Put the fall ensemble (many simulated falls) in the report.")
    ensemble_n = param.Integer(default=1000, bounds=(8, 65536), doc="Simulated falls of the fall ensemble.")
    ensemble_seed = param.Integer(default=0, bounds=(0, None), doc="Seed of the fall ensemble (same seed, same falls).")
    ensemble_auto = param.Boolean(default=False, doc="Compute the fall ensemble in a background thread after every "
                                  "change (the GUI turns it on).")
    ensemble_in_process = param.Boolean(default=False, doc="Run the background ensemble in a process of its own "
                                        "(ensemble_pool; the GUI turns it on, so a drag never waits for it).")

    # -- behaviour / results ----------------------------------------------------
    auto_compute = param.Boolean(default=True, doc="Re-run the affected steps whenever an input changes.")
    outcomes = param.Dict(default={}, doc="step name -> StepOutcome (read-only for views).")
    problems = param.List(default=[], doc="Plain-words problems with the patient's inputs.")
    revision = param.Integer(default=0, doc="Incremented after every recomputation (views watch it).")

    _INPUTS = ([n for n in _CASE_INPUTS if n != "spacing_mm"]
               + ["fe_case", "element", "include_ensemble", "ensemble_n", "ensemble_seed"])

    def __init__(self, **params):
        super().__init__(**params)
        self._caches = _SHARED_CACHES
        self._lock = threading.RLock()
        #: kind -> _Origin of each loaded image (the bytes, for a re-read)
        self._origins: dict[str, _Origin] = {}
        #: the last upload that could not be read (kind, _Origin), for apply_spacing
        self._pending: tuple[str, _Origin] | None = None
        self._fingerprints: dict[int, tuple[Any, str]] = {}
        self.timings: dict[str, float] = {}
        self._ens_cond = threading.Condition()
        self._ens_job: _EnsembleJob | None = None
        self._ens_job_t = 0.0
        self._ens_thread: threading.Thread | None = None
        self._ens_status = EnsembleStatus()
        self._ens_listeners: list[Callable[[EnsembleStatus], None]] = []
        self.param.watch(self._on_input, self._INPUTS)

    # ------------------------------------------------------------------ inputs
    @property
    def has_patient(self) -> bool:
        return self.hip_image is not None

    def fall_option_values(self) -> dict[str, Any]:
        """The fall inputs as FallOptions keyword arguments (deg, deg/s, m).

        ``drop_height_m`` is None when falling from standing; ``recording``
        is the uploaded recording's trajectory, given only with the
        "recorded" torque model (without one the core explains what is missing).
        """
        d = {k: getattr(self, k) for k in THESIS_FALL_DEFAULTS}
        if self.kappa_deg is not None:
            d["kappa_deg"] = self.kappa_deg
        d["torques"] = self.torques
        d["drop_height_m"] = float(self.drop_height_m) if self.fall_from == "drop" else None
        if self.torques == "recorded" and self.fall_recording is not None:
            d["recording"] = self.fall_recording.trajectory
        return d

    def reset_fall_defaults(self) -> None:
        """Back to the thesis's initial conditions (Section 4.2): standing, default torques.

        A loaded recording is kept (it is unused until torques='recorded').
        """
        self.param.update(**THESIS_FALL_DEFAULTS, kappa_deg=None, torques=self._default("torques"), fall_from="standing")

    def load_fall_recording(self, data: bytes, filename: str) -> FallRecording:
        """Read an uploaded fall recording CSV with the core's reader.

        An angle CSV (``t_s`` and ``alpha_rad, beta_rad, gamma_rad`` or
        ``*_deg``) or a joint-marker CSV (``t_s`` and
        ``{ankle,knee,hip,head}_{x,y,z}_m``), as
        ``hipfrac_core.body.torques.read_recording`` takes them.

        Raises
        ------
        InputError
            Empty or too large a file, or one the core cannot read (its
            message, naming the file, is kept).
        """
        name = str(filename or "recording.csv")
        if data is None or len(data) == 0:
            raise InputError(f"the recording file {name!r} is empty")
        if len(data) > MAX_RECORDING_BYTES:
            raise InputError(
                f"the recording file {name!r} is {len(data) / 2**20:.1f} MB; "
                f"the limit is {MAX_RECORDING_BYTES / 2**20:.0f} MB"
            )
        data = bytes(data)
        # The core reads a path: a private temporary copy, whose path is put
        # back to the user's file name in messages.
        with tempfile.TemporaryDirectory(prefix="hipapp-recording-") as tmp:
            path = Path(tmp) / "recording.csv"
            path.write_bytes(data)
            try:
                t, q, kappa = read_recording(path)
                traj = fit_polynomial_trajectory(t, q, source="recording (4th-order fit)")
            except UnicodeDecodeError:
                raise InputError(f"could not read {name!r} as a recording: it is not a text (CSV) file") from None
            except HipfracError as exc:  # RecordingError: the core's words, with the user's file name
                msg = str(exc).replace(str(path), name).replace("recording.csv", name)
                raise InputError(f"could not read {name!r} as a recording: {msg}") from None
        rec = FallRecording(filename=name, sha256=hashlib.sha256(data).hexdigest(),
                            kind="angles" if kappa is None else "markers", t_s=t, q_rad=q, trajectory=traj)
        self.fall_recording = rec
        return rec

    def clear_fall_recording(self) -> None:
        self.fall_recording = None

    # ------------------------------------------------------------- images / cases
    def load_demo(self) -> None:
        """Load the bundled demo patient (``hipfrac_core.demo.demo_patient``).

        The demo is a whole patient (both scans and the patient's data), so
        it always starts a new case, whatever ``same_patient`` says.
        """
        p = demo_patient()
        origins = {"hip": _Origin("demo", "", path=Path(p.hip))}
        if p.whole_body is not None:
            origins["whole_body"] = _Origin("demo", "", path=Path(p.whole_body))
        images = {k: o.read(k, include_identifiers=self.include_identifiers) for k, o in origins.items()}
        values = self._case_defaults()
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
        if data is None or len(data) == 0:
            raise InputError(f"the {label} file {name!r} is empty")
        if len(data) > MAX_UPLOAD_BYTES:
            raise InputError(
                f"the {label} file {name!r} is {len(data) / 2**20:.1f} MB; "
                f"the limit is {MAX_UPLOAD_BYTES / 2**20:.0f} MB"
            )
        origin = _Origin("upload", name, data=bytes(data))
        try:
            image = origin.read(kind, include_identifiers=self.include_identifiers)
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
        values.update({n: self._default(n) for n in _IMAGE_CORRECTIONS[kind]})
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

    @staticmethod
    def _kind_label(kind) -> str:
        if kind not in IMAGE_KINDS:
            raise InputError(f"the image kind must be 'hip' or 'whole_body', got {kind!r}")
        return IMAGE_KINDS[kind]

    def _default(self, name):
        value = self.param[name].default
        return dict(value) if isinstance(value, dict) else value

    def _case_defaults(self) -> dict[str, Any]:
        return {n: self._default(n) for n in _CASE_INPUTS}

    def _place(self, kind: str, image, origin: _Origin) -> None:
        """Put a freshly read image in the case: a new case, unless ``same_patient``."""
        if self.same_patient:
            values = {n: self._default(n) for n in _IMAGE_CORRECTIONS[kind]}
            self._origins[kind] = origin
        else:
            values = self._case_defaults()
            values["spacing_mm"] = origin.spacing_mm  # the spacing this very file was read with
            self._origins = {kind: origin}
        values[f"{kind}_image"] = image
        self._publish_inputs(values)

    def _publish_inputs(self, values: dict[str, Any], **extra) -> None:
        kinds = [k for k in IMAGE_KINDS if values.get(f"{k}_image", getattr(self, f"{k}_image")) is not None]
        sources = sorted({self._origins[k].source for k in kinds if k in self._origins})
        self.param.update(**values, patient_source=" + ".join(sources), **extra)

    def _reread_with_identifiers(self) -> None:
        """Re-read the loaded files so their DICOM identifiers are there (same content: the case is unchanged)."""
        values = {}
        for kind, origin in self._origins.items():
            img = getattr(self, f"{kind}_image")
            if img is not None and img.provenance.identifiers is None:
                values[f"{kind}_image"] = origin.read(kind, include_identifiers=True, spacing_mm=origin.spacing_mm)
        if values:
            self.param.update(**values)

    def _image_key(self, image) -> str | None:
        """Content key of an image (:func:`hipfrac_core.case.image_fingerprint`), memoised per object."""
        if image is None:
            return None
        hit = self._fingerprints.get(id(image))
        if hit is not None and hit[0] is image:
            return hit[1]
        key = json.dumps(image_fingerprint(image), sort_keys=True)
        if len(self._fingerprints) > 8:
            self._fingerprints.clear()
        self._fingerprints[id(image)] = (image, key)
        return key

    # ------------------------------------------------------------- corrections
    def corrections_state(self) -> dict[str, Any]:
        return {"head_circle": self.head_circle, "neck_region": self.neck_region, "landmarks": dict(self.landmarks)}

    def set_head_circle(self, x_px: float, y_px: float, r_px: float) -> None:
        """Manual head circle in image pixels (x = column, y = row).

        Raises InputError if there is no hip image or the circle is not
        inside it with a radius between 2 px and half the smaller side.
        """
        if self.hip_image is None:
            raise InputError("load a hip image before correcting the head circle")
        rows, cols = self.hip_image.shape
        vals = [float(x_px), float(y_px), float(r_px)]
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"head circle must be finite numbers, got {tuple(vals)}")
        x, y, r = vals
        if not (0 <= x <= cols - 1 and 0 <= y <= rows - 1):
            raise InputError(
                f"head centre ({x:.1f}, {y:.1f}) px is outside the image (0..{cols - 1}, 0..{rows - 1})"
            )
        rmax = min(rows, cols) / 2
        if not (2.0 <= r <= rmax):
            raise InputError(f"head radius {r:.1f} px is outside the valid range [2, {rmax:.0f}] px")
        self.head_circle = (round(x, 2), round(y, 2), round(r, 2))

    def move_head_centre(self, x_px: float, y_px: float) -> None:
        """Drag the centre, keeping the current radius."""
        r = self.current_head_circle()
        if r is None:
            raise InputError("there is no head circle to move yet; set one with its radius")
        self.set_head_circle(x_px, y_px, r[2])

    def set_head_radius(self, r_px: float) -> None:
        c = self.current_head_circle()
        if c is None:
            raise InputError("there is no head circle yet; place its centre first")
        self.set_head_circle(c[0], c[1], r_px)

    def set_neck_region(self, ends) -> None:
        """Manual neck region: the two ends (x_px, y_px) of the segment along
        which segmentation searches the narrowest neck."""
        if self.hip_image is None:
            raise InputError("load a hip image before moving the neck region")
        try:
            (x0, y0), (x1, y1) = [(float(p[0]), float(p[1])) for p in ends]
        except (TypeError, ValueError, IndexError):
            raise InputError(f"neck region must be two (x, y) points in pixels, got {ends!r}") from None
        rows, cols = self.hip_image.shape
        for x, y in ((x0, y0), (x1, y1)):
            if not (math.isfinite(x) and math.isfinite(y) and 0 <= x <= cols - 1 and 0 <= y <= rows - 1):
                raise InputError(f"neck region end ({x:.1f}, {y:.1f}) px is outside the image (0..{cols - 1}, 0..{rows - 1})")
        if math.hypot(x1 - x0, y1 - y0) < 2.0:
            raise InputError("the neck region's two ends must be at least 2 px apart")
        self.neck_region = ((round(x0, 2), round(y0, 2)), (round(x1, 2), round(y1, 2)))

    def set_landmark(self, name: str, x_px: float, y_px: float) -> None:
        if self.whole_body_image is None:
            raise InputError("load a whole-body image before moving its landmarks")
        names = self.landmark_names()
        if name not in names:
            raise InputError(f"unknown landmark {name!r}; expected one of {', '.join(names)}")
        rows, cols = self.whole_body_image.shape
        if not (0 <= x_px <= cols - 1 and 0 <= y_px <= rows - 1):
            raise InputError(f"landmark {name!r} at ({x_px:.1f}, {y_px:.1f}) px is outside the whole-body image")
        lm = dict(self.landmarks)
        lm[name] = (round(float(x_px), 2), round(float(y_px), 2))
        self.landmarks = lm

    @staticmethod
    def landmark_names() -> tuple[str, ...]:
        """Whole-body landmarks a user may move (the core's LANDMARK_NAMES)."""
        return tuple(LANDMARK_NAMES)

    def reset_corrections(self, kind: str | None = None) -> None:
        """Drop manual corrections (all, or one of "head_circle", "neck_region", "landmarks")."""
        if kind not in (None, "head_circle", "neck_region", "landmarks"):
            raise InputError(f"unknown correction kind {kind!r}; expected head_circle, neck_region or landmarks")
        names = ("head_circle", "neck_region", "landmarks") if kind is None else (kind,)
        self.param.update(**{n: self._default(n) for n in names})

    def current_head_circle(self):
        """(x, y, r) px in use: the manual one, else the automatic one, else None."""
        if self.head_circle is not None:
            return tuple(self.head_circle)
        g = self.auto_geometry
        if g is not None and g.head_center_px is not None and g.head_radius_px is not None:
            return (float(g.head_center_px[0]), float(g.head_center_px[1]), float(g.head_radius_px))
        return None

    def correction_records(self) -> list[dict[str, Any]]:
        """The manual corrections in use, as the reviewer sees them: kind, value, automatic value.

        Built from the inputs (so never stale); the automatic value is the
        segmentation's record of it when there is one.
        """
        g = self.geometry
        core = {c.kind: c.to_dict() for c in (g.corrections if g is not None else ())}
        auto = self.auto_geometry
        out = []
        if self.head_circle is not None:
            prev = None
            if auto is not None and auto.head_center_px is not None:
                prev = [float(auto.head_center_px[0]), float(auto.head_center_px[1]), float(auto.head_radius_px)]
            out.append({"kind": "head_circle", "value": list(self.head_circle), "previous": prev})
        if self.neck_region is not None:
            prev = core.get("neck_region", {}).get("previous")
            out.append({"kind": "neck_region", "value": self.neck_region, "previous": prev})
        return out + self._landmark_records()

    def _landmark_records(self):
        return [{"kind": "landmark", "value": {k: list(v)}, "previous": None} for k, v in self.landmarks.items()]

    def _landmarks_arg(self):
        """The landmark corrections as the core takes them (None: none), the same object for the
        body stage and the report's corrections, so that their hashes agree."""
        return {k: tuple(v) for k, v in self.landmarks.items()} or None

    # ------------------------------------------------------------- computation
    def _on_input(self, *events):
        if self.auto_compute:
            self.recompute()

    def recompute(self) -> dict[str, StepOutcome]:
        """Run every step whose inputs exist, each from its cache if unchanged."""
        with self._lock:
            out: dict[str, StepOutcome] = {"patient": self._patient_outcome()}
            if self.hip_image is None and self.whole_body_image is None:
                for step in STEPS[1:]:
                    out[step] = StepOutcome(None, "load a patient first (step 1)")
                self._publish(out)
                return out
            out.update(self._body_outcomes())
            out["animation"] = out["fall"]
            if self.hip_image is None:
                for step in ("contour", "stress", "report"):
                    out[step] = StepOutcome(None, "load a hip image first (step 1)")
                self._publish(out)
                return out
            out["auto_contour"] = _run(lambda: self._segment(corrected=False), "contour")
            out["contour"] = (_run(lambda: self._segment(corrected=True), "contour")
                              if self._has_femur_corrections() else out["auto_contour"])
            out["stress"] = self._stress_outcome(out)
            out["report"] = StepOutcome(True, None) if out["stress"].ok else _needs("stress", out["stress"])
            self._publish(out)
            return out

    def _publish(self, out):
        self.timings = {k: v.seconds for k, v in out.items()}
        self.outcomes = out
        self.revision += 1
        if self.ensemble_auto:
            self._request_ensemble(out)

    def _patient_outcome(self):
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
        self.problems = problems
        return StepOutcome(hip, None if hip is not None else problems[0])

    def _has_femur_corrections(self):
        return self.head_circle is not None or self.neck_region is not None

    def _segment(self, *, corrected: bool):
        corr = {}
        if corrected:
            if self.head_circle is not None:
                corr["head_circle"] = tuple(float(v) for v in self.head_circle)
            if self.neck_region is not None:
                corr["neck_region"] = tuple(tuple(float(v) for v in p) for p in self.neck_region)
        img = self.hip_image
        key = (self._image_key(img), img.side, _round_key(corr))
        cache = self._caches["contour" if corrected else "auto_contour"]
        return cache.get(key, lambda: segment_stage(img, side=img.side, corrections=corr))

    def _whole_body(self):
        """The whole-body estimate (Section 4.1), cached on the image, sex, height, mass and landmarks."""
        img = self.whole_body_image
        lm = self._landmarks_arg()
        key = (self._image_key(img), self.sex, _round_key(self.height_m, 6), _round_key(self.mass_kg, 6),
               _round_key(lm))
        return self._caches["wb"].get(key, lambda: body_estimate(
            img, sex=self.sex, height_m=self.height_m, mass_kg=self.mass_kg, landmarks=lm))

    def _stt_m(self):
        return None if self.stt_mm is None else self.stt_mm / 1e3

    def _body_outcomes(self) -> dict[str, StepOutcome]:
        """The whole-body estimate ("wb"), the body setup ("body") and the body stage ("fall")."""
        out = {"wb": _run(self._whole_body, "whole-body") if self.whole_body_image is not None
               else StepOutcome(None, None)}
        if out["wb"].message is not None:
            # the estimate itself crashed (a bug, or an unreadable image): no fallback would be honest
            out["body"] = out["fall"] = _needs("whole-body", out["wb"])
            return out
        est = out["wb"].value
        out["body"] = _run(lambda: self._body_setup(est), "body")
        if not out["body"].ok:
            out["fall"] = _needs("body model", out["body"])
            return out
        fall = _run(lambda: self._body_stage(out["body"].value, est), "fall")
        if fall.ok and not fall.value.ok:  # the fall never reached the ground: the stage says why
            fall = StepOutcome(fall.value, f"the {fall.value.failed_step} failed: {fall.value.reason}", fall.seconds)
        out["fall"] = fall
        return out

    def _body_setup(self, estimate):
        """The body of the fall model by the core's one rule (route, measured STT, fallback)."""
        return body_setup(sex=self.sex, height_m=self.height_m, mass_kg=self.mass_kg, stt_m=self._stt_m(),
                          whole_body_estimate=estimate)

    def _body_stage(self, setup, estimate):
        """The body stage of this case (``patient_body_stage``), cached on exactly its inputs."""
        opts = self.assess_options()
        # repr(body_level) holds every fall option, the recording's fit included;
        # the recording's hash names its content explicitly.
        rec = self.fall_recording if self.torques == "recorded" else None
        if rec is not None:
            self._check_recording_fits(setup.body, rec)
        lm = self._landmarks_arg()
        key = (self._image_key(self.whole_body_image), self.sex, _round_key(self.height_m, 6),
               _round_key(self.mass_kg, 6), _round_key(self._stt_m(), 9), _round_key(lm),
               repr(opts.body_level), None if rec is None else rec.sha256)
        return self._caches["fall"].get(key, lambda: _GRAPH.body(
            CaseInputs(self._patient(), opts, self.core_corrections())))

    def body_level_options(self) -> BodyLevelOptions:
        """The fall and impact options of the Fall step (core types, SI units)."""
        fall = FallOptions(**self.fall_option_values())
        if (self.stiffness_kn_per_m is None) != (self.damping_kn_s_per_m is None):
            raise InputError("give both the hip stiffness K and the damping C, or neither (then the correlations give them)")
        kw = {}
        if self.stiffness_kn_per_m is not None:
            kw["stiffness_n_per_m"] = self.stiffness_kn_per_m * 1e3
            kw["damping_n_s_per_m"] = self.damping_kn_s_per_m * 1e3
        return BodyLevelOptions(fall=fall, kc_source=self.kc_source, **kw)

    def assess_options(self, *, ensemble: bool | None = None) -> AssessOptions:
        """The options of this case as :func:`hipfrac_core.assessment.assess` takes them.

        With the fall ensemble (``include_ensemble``, or ``ensemble``) its N and
        seed are options of the case (they enter the case hash).
        """
        ens = self.include_ensemble if ensemble is None else ensemble
        kw = {"ensemble_n": int(self.ensemble_n), "ensemble_seed": int(self.ensemble_seed)} if ens else {}
        return AssessOptions(body_level=self.body_level_options(), fe=FEOptions(element=self.element),
                             include_identifiers=self.include_identifiers, **kw)

    @staticmethod
    def _check_recording_fits(body, rec):
        """Plain words, instead of a failure deep in the inverse dynamics, when the
        recorded knee angle is impossible for this body's shank and thigh (the
        core's Eq. A.4 check, kinematics.delta)."""
        traj = rec.trajectory
        ts = np.linspace(0.0, float(traj.duration_s), 201)
        try:
            delta(body, traj.q(ts)[1])
        except HipfracError as exc:  # BodyParameterError
            raise InputError(f"the recording {rec.filename!r} does not fit this body: {exc}") from None

    def _stress_outcome(self, out):
        if not out["contour"].ok:
            return _needs("contour", out["contour"])
        geometry = out["contour"].value
        if not geometry:
            return StepOutcome(
                None,
                f"the contour failed at '{geometry.failed_step}': {geometry.reason} -- fix it by hand in step 2",
            )
        if not out["fall"].ok:
            return _needs("fall (loads)", out["fall"])
        return _run(lambda: self._fe(geometry, out["fall"].value, self.fe_case), "stress")

    def _load_case(self, stage, fe_case: str):
        """The FE load case: the model's loads (Fig. 5.6a), or its impact force with the head fixed (Fig. 5.6b)."""
        model = load_cases(stage, nonsubject_specific=False)["subject_specific"]
        if fe_case == "subject-specific":
            return model
        return dataclasses.replace(model, name="fixed_head", case="fixed-head", joint_force_n=None,
                                   source="model: peak impact force (Sec. 4.3), femoral head fixed (Fig. 5.6b)")

    def _fe(self, geometry, stage, fe_case: str):
        load = self._load_case(stage, fe_case)
        key = (
            self._image_key(self.hip_image),
            _round_key((self.head_circle, self.neck_region)),
            load.case, _round_key(load.impact_force_n, 6), _round_key(load.joint_force_n, 6),
            self.element, self.neck_abmd_g_cm2,
        )
        return self._caches["stress"].get(key, lambda: fe_stage(
            self.hip_image, geometry, load, fe=FEOptions(element=self.element), neck_abmd_g_cm2=self.neck_abmd_g_cm2,
            progress=False))

    # ---------------------------------------------------------------- results
    def _value(self, step):
        o = self.outcomes.get(step)
        return None if o is None else o.value

    def message(self, step) -> str | None:
        o = self.outcomes.get(step)
        return None if o is None else o.message

    @property
    def geometry(self):
        """FemurGeometry in use (with the corrections), or None."""
        return self._value("contour")

    @property
    def auto_geometry(self):
        """FemurGeometry of the automatic segmentation (no corrections), or None."""
        return self._value("auto_contour")

    @property
    def body_setup(self):
        """The body of the fall model and its route (``hipfrac_core.body.route.BodySetup``), or None."""
        return self._value("body")

    @property
    def body_stage(self):
        """The body stage of this case (``hipfrac_core.pipeline.BodyStage``), or None."""
        return self._value("fall")

    @property
    def body_level(self):
        """The fall/impact result (``BodyLevelResult``: ``BodyStage.level``), or None."""
        stage = self.body_stage
        return None if stage is None else stage.level

    @property
    def fe_result(self):
        """The FE result of the chosen load case (``fe_case``), or None."""
        return self._value("stress")

    @property
    def whole_body_estimate(self):
        return self._value("wb")

    def subject_specific_fri(self) -> dict[str, float]:
        """FRI per ROI (Eq. 5.10) of the subject-specific load case (Fig. 5.6a), as assess() reports it.

        The Stress step's FRI when it shows that case; otherwise computed
        (cached) for it.  Raises InputError saying which step is missing.
        """
        with self._lock:
            out = self.outcomes or self.recompute()
            if self.fe_case == "subject-specific":
                if not out["stress"].ok:
                    raise InputError(f"no FRI yet: {out['stress'].message}")
                return dict(out["stress"].value.fri)
            for step in ("contour", "fall"):
                if not out[step].ok or not out[step].value:
                    raise InputError(f"no FRI yet: {_needs(step, out[step]).message}")
            return dict(self._fe(out["contour"].value, out["fall"].value, "subject-specific").fri)

    # ---------------------------------------------------------------- report
    def _patient(self) -> Patient:
        return Patient(
            hip=self.hip_image,
            whole_body=self.whole_body_image,
            sex=self.sex,
            height_m=self.height_m,
            mass_kg=self.mass_kg,
            age_years=self.age_years,
            stt_m=self._stt_m(),
            neck_abmd_g_cm2=self.neck_abmd_g_cm2,
            patient_id=self.patient_id or None,
        )

    def patient(self) -> Patient:
        """The hipfrac_core.assessment.Patient of the current inputs."""
        if self.hip_image is None:
            raise InputError("load a patient first (step 1)")
        return self._patient()

    def core_corrections(self) -> tuple:
        """The manual corrections as hipfrac_core Correction objects (pixels)."""
        out = []
        if self.head_circle is not None:
            out.append(Correction("head_circle", tuple(float(v) for v in self.head_circle)))
        if self.neck_region is not None:
            out.append(Correction("neck_region", tuple(tuple(float(v) for v in p) for p in self.neck_region)))
        lm = self._landmarks_arg()
        if lm is not None:
            out.append(Correction("whole_body_landmarks", lm))
        return tuple(out)

    def case_hash(self) -> str:
        """SHA-256 naming this case's inputs, as the report's ``case_hash`` (:mod:`hipfrac_core.case`)."""
        return CaseInputs(self.patient(), self.assess_options(), self.core_corrections()).hash

    def assessment(self):
        """The full assessment (hipfrac_core.assess), reusing the cached body stage.

        The body stage comes from the step caches (the one the Fall step
        shows); a refusal raises its HipfracError, a bug its own exception.
        """
        with self._lock:
            patient = self.patient()
            return assess(patient, options=self.assess_options(), corrections=self.core_corrections(), graph=_GRAPH)

    def export_report(self, out_dir: str | None = None, *, trend_for: Callable[[Any], Any] | None = None
                      ) -> dict[str, Path]:
        """Write report.json/.pdf/.html into ``out_dir`` (default: ``output_folder``).

        The folder is the user's choice; the file names are the core's and go
        through ``hipfrac_core.io_utils.safe_join`` inside ``write_report``.
        ``trend_for(assessment)``, when given, runs after the folder is checked
        and before the report is written; what it returns (a
        :class:`hipfrac_core.report.trend.Trend` or None) is the report's
        trend over visits (the patient history files the assessment there).
        """
        folder = out_dir if out_dir is not None else self.output_folder
        if not folder:
            raise InputError("choose an output folder first")
        folder_p = Path(folder).expanduser()
        if folder_p.exists() and not folder_p.is_dir():
            raise InputError(f"{str(folder_p)!r} is a file, expected a folder")
        prepare_output_folder(folder_p)
        if self.include_identifiers:
            self._reread_with_identifiers()
        a = self.assessment()
        ensemble = self.ensemble_record(a) if self.include_ensemble and a else None
        trend = trend_for(a) if trend_for is not None else None
        paths = write_report(a, folder_p, include_identifiers=self.include_identifiers, ensemble=ensemble,
                             trend=trend)
        return {k: Path(v) for k, v in dict(paths).items()}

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

    # ---------------------------------------------------------------- fall ensemble
    @property
    def ensemble_status(self) -> EnsembleStatus:
        """What the fall ensemble shows now (:class:`EnsembleStatus`)."""
        return self._ens_status

    def add_ensemble_listener(self, fn: Callable[[EnsembleStatus], None]) -> None:
        """Call ``fn(status)`` whenever the ensemble's status changes -- from the ensemble's thread
        (a view must hand it to its own document)."""
        self._ens_listeners.append(fn)

    def ensemble_record(self, a) -> dict:
        """The report's ``ensemble`` object of assessment ``a``: the computed one if its case hash
        matches, else :func:`hipfrac_core.ensemble.run_case_ensemble` (``a`` must ask for one)."""
        hit = self._caches["ensemble"].peek(a.case_hash)
        if hit is not None and hit.record is not None and hit.record.get("case_hash") == a.case_hash:
            return hit.record
        from hipfrac_core.ensemble import run_case_ensemble

        return run_case_ensemble(a)

    def compute_ensemble(self) -> EnsembleStatus:
        """Compute the fall ensemble of the current inputs now, in this thread (a notebook, a test)."""
        with self._lock:
            out = self.outcomes or self.recompute()
            job = self._ensemble_job(out)
        if job is None:
            raise InputError(f"no fall ensemble yet: {self.message('stress') or 'no FRIs to vary'}")
        self._run_ensemble_job(job, background=False)
        return self._ens_status

    def wait_ensemble(self, timeout: float = 60.0) -> EnsembleStatus:
        """Wait until the background ensemble has nothing left to do (or ``timeout`` s); its status."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._ens_cond:
                busy = self._ens_job is not None or self._ens_thread is not None
            if not busy:
                break
            time.sleep(0.05)
        return self._ens_status

    def _set_ens_status(self, status: EnsembleStatus) -> None:
        self._ens_status = status
        for fn in list(self._ens_listeners):
            try:
                fn(status)
            except Exception as exc:  # a view's bug must not stop the ensemble
                internal_error(exc, during="showing the fall ensemble")

    def _ensemble_job(self, out) -> _EnsembleJob | None:
        """The ensemble's inputs now; None when there are no FRIs to vary."""
        stress, fall = out.get("stress"), out.get("fall")
        if stress is None or not stress.ok or fall is None or not fall.ok or self.hip_image is None:
            return None
        try:
            options = self.assess_options(ensemble=True)
        except HipfracError:
            return None
        return _EnsembleJob(patient=self._patient(), options=options, corrections=self.core_corrections(),
                            stage=fall.value, n=int(self.ensemble_n), seed=int(self.ensemble_seed))

    def _request_ensemble(self, out) -> None:
        """Queue the ensemble of these outcomes' inputs (run after ENSEMBLE_DEBOUNCE_S of no change)."""
        job = self._ensemble_job(out)
        with self._ens_cond:
            self._ens_job = job
            self._ens_job_t = time.monotonic()
            self._ens_cond.notify_all()
            if job is not None and self._ens_thread is None:
                self._ens_thread = threading.Thread(target=self._ens_loop, name="hipapp-ensemble", daemon=True)
                self._ens_thread.start()
        if job is None and self._ens_status.phase != "none":
            self._set_ens_status(EnsembleStatus(message=None))

    def _ens_loop(self) -> None:
        try:  # below the GUI's threads where the OS allows it (Linux: per thread)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
        except (AttributeError, OSError):
            pass
        while True:
            with self._ens_cond:
                while True:
                    job = self._ens_job
                    if job is None:
                        self._ens_thread = None
                        return
                    wait = self._ens_job_t + ENSEMBLE_DEBOUNCE_S - time.monotonic()
                    if wait <= 0:
                        break
                    self._ens_cond.wait(wait)
                self._ens_job = None
            try:
                self._run_ensemble_job(job, background=True)
            except Exception as exc:  # a bug in hipfrac: logged, and said to be one
                self._set_ens_status(dataclasses.replace(
                    self._ens_status, phase="failed", current=False,
                    message=internal_error(exc, during="the fall ensemble")))

    def _superseded(self) -> bool:
        with self._ens_cond:
            return self._ens_job is not None

    def _run_ensemble_job(self, job: _EnsembleJob, *, background: bool) -> None:
        """Preview (background only) then the full ensemble of ``job``; each published as it comes."""
        t0 = time.perf_counter()
        try:
            h = CaseInputs(job.patient, job.options, job.corrections).hash
        except HipfracError as exc:
            self._set_ens_status(EnsembleStatus("failed", job.n, message=refusal_text(exc), current=False))
            return
        cur = self._ens_status
        if cur.phase == "done" and cur.case_hash == h:
            return
        hit = self._caches["ensemble"].peek(h)
        if hit is not None:
            self._set_ens_status(hit)
            return
        self._set_ens_status(dataclasses.replace(cur, phase="waiting", n_target=job.n, current=False, message=None))
        pool = ensemble_pool() if background and self.ensemble_in_process else None

        def compute(n):
            if pool is not None:
                try:
                    return pool.submit(_case_ensemble, job, h, n).result()
                except (HipfracError, ValueError):
                    raise
                except Exception as exc:  # the process died or could not take the job: here instead
                    log.warning("hipapp: the ensemble process failed (%s); computing in this process", exc)
            return _case_ensemble(job, h, n)

        try:
            if background and job.n > ENSEMBLE_PREVIEW_N:
                _, pre, pre_drivers = compute(ENSEMBLE_PREVIEW_N)
                if self._superseded():
                    return
                self._set_ens_status(EnsembleStatus("preview", job.n, pre, None, pre_drivers, h,
                                                    True, None, time.perf_counter() - t0))
            a_hash, res, drivers = compute(job.n)
        except (HipfracError, ValueError) as exc:
            self._set_ens_status(EnsembleStatus("failed", job.n, message=refusal_text(exc), case_hash=h,
                                                current=False))
            return
        # the report's ensemble object, as run_case_ensemble(a) gives it
        record = {"case_hash": a_hash, **res.to_dict()}
        done = EnsembleStatus("done", job.n, res, record, drivers, a_hash, True, None,
                              time.perf_counter() - t0)
        self._caches["ensemble"].put(a_hash, done)
        if background and self._superseded():
            return
        self._set_ens_status(done)

    def report_bytes(self, *, trend_for: Callable[[Any], Any] | None = None) -> dict[str, bytes]:
        """The report files as bytes keyed by suffix ("pdf", "json", "html"), via a temp folder."""
        with tempfile.TemporaryDirectory(prefix="hipapp-report-") as tmp:
            paths = self.export_report(tmp, trend_for=trend_for)
            return {Path(p).suffix.lstrip("."): Path(p).read_bytes() for p in paths.values()}
