"""One patient through both levels of the model (thesis Figure 3.1).

    hip DXA ------------------------------> segmentation (Sec. 5.1) --+
    whole-body DXA -> segments (Sec. 4.1) -> fall (4.2) -> impact (4.3)  +-> FE (5.2-5.4) -> FRI (5.5)
                   (no image: de Leva body; Eqs. 6.3/6.4 reported)  --+

:func:`assess` calls the public functions of each stage -- it never
re-implements them -- and returns one frozen :class:`Assessment` that keeps

* the live stage results (body estimate, body level, femur geometry, the
  FE results of every load case) for figures and the GUI, and
* ``record``: a plain-JSON summary (SI units, names carry units) of every
  number a report shows, with provenance -- software versions, image hashes,
  options, manual corrections -- so that :meth:`Assessment.rerun` on the
  same images reproduces the same numbers, also after a JSON round trip
  (:meth:`Assessment.to_dict` / :meth:`Assessment.from_dict`).

FE load cases (Sections 5.4, 6.3.3; Figures 6.7-6.9):

``subject_specific``
    the model's peak impact force on the greater trochanter and the joint
    force on the femoral head at that instant (Fig. 5.6a);
``kroonenberg`` / ``yoshikawa``
    "non-subject-specific 1 and 2": the empirical forces of Eqs. (6.1) and
    (6.2) with the femoral head fixed (Fig. 5.6b);
``regression``
    when there is no whole-body image: the force of Eq. (6.3)/(6.4) from
    BH, BW and STT, head fixed -- the route of the clinical validation of
    Section 6.4.  The dynamics still run on a de Leva (1996) body so that
    the subject-specific case exists, with a warning saying so.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping

from hipfrac_core.assessment_record import build_record, image_input, reproducible
from hipfrac_core.case import CORRECTION_KINDS, CaseInputs
from hipfrac_core.errors import InputError
from hipfrac_core.femur.geometry import Correction
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.options import AssessOptions, FEOptions
from hipfrac_core.patient import ImageLike, Patient
from hipfrac_core.pipeline import BodyStage, FemurStage
from hipfrac_core.stages import StageGraph
from hipfrac_core.two_levels import can_fork

if TYPE_CHECKING:
    from hipfrac_core.two_levels import ForkedBody

__all__ = ["Patient", "AssessOptions", "FEOptions", "Assessment", "assess", "CORRECTION_KINDS", "FE_CASES"]

#: The FE load cases an assessment can have (:func:`hipfrac_core.pipeline.load_cases`).
FE_CASES = ("subject_specific", "fixed_head", "kroonenberg", "yoshikawa", "regression")


@dataclass(frozen=True)
class Assessment:
    """The result of :func:`assess` (frozen; falsy when a step failed).

    ``record`` is the JSON summary (see module doc); the live objects
    (``body_level``, ``body_estimate``, ``geometry``, ``fe`` case -> FEResult,
    ``hip_image``, ``whole_body_image``) are None in an assessment reloaded
    from JSON.
    """

    ok: bool
    failed_step: str | None
    reason: str | None
    patient: Patient
    options: AssessOptions
    corrections: tuple[Correction, ...]
    record: Mapping[str, Any]
    warnings: tuple[str, ...] = ()
    timing_s: Mapping[str, float] = field(default_factory=dict)
    hip_image: DXAImage | None = None
    whole_body_image: DXAImage | None = None
    body_estimate: Any = None
    body: BodyStage | None = None
    geometry: Any = None
    fe: Mapping[str, Any] = field(default_factory=dict)
    tscore: Any = None

    def __bool__(self) -> bool:
        return bool(self.ok)

    @property
    def case(self) -> CaseInputs:
        """The case this assessment was computed from (needs the images: not for one reloaded without paths)."""
        return CaseInputs(self.patient, self.options, tuple(self.corrections))

    @property
    def case_hash(self) -> str | None:
        """SHA-256 naming this case's inputs (:mod:`hipfrac_core.case`)."""
        return self.record.get("case_hash")

    @property
    def body_level(self):
        """The fall/impact result (BodyLevelResult), or None."""
        return None if self.body is None else self.body.level

    def fri(self, case: str = "subject_specific") -> dict[str, float]:
        """FRI per ROI (Eq. 5.10) of one load case, from the record."""
        return dict(self.record.get("fe", {}).get(case, {}).get("fri", {}))

    def to_dict(self, *, include_identifiers: bool = False, include_paths: bool = False) -> dict:
        """JSON form.  De-identified unless asked: no patient ID, DICOM identifiers or image paths."""
        d = dict(self.record)
        d["patient"] = dict(d.get("patient", {}))
        d["inputs"] = {k: (None if v is None else dict(v)) for k, v in d.get("inputs", {}).items()}
        ident = d["patient"].pop("identifiers", None)
        pid = d["patient"].pop("patient_id", None)
        for v in d["inputs"].values():
            if v is not None:
                path = v.pop("path", None)
                v.pop("identifiers", None)
                if include_paths and path is not None:
                    v["path"] = path
        if include_identifiers:
            if pid is not None:
                d["patient"]["patient_id"] = pid
            if ident:
                d["patient"]["identifiers"] = ident
        d["timing_s"] = dict(self.timing_s)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Assessment":
        """Reload an assessment from :meth:`to_dict` output (numbers only; re-run to get live objects)."""
        try:
            p = d["patient"]
            inputs = d.get("inputs", {})
            patient = Patient(
                hip=(inputs.get("hip") or {}).get("path"), whole_body=(inputs.get("whole_body") or {}).get("path"),
                sex=p["sex"], height_m=float(p["height_m"]), mass_kg=float(p["mass_kg"]),
                age_years=p.get("age_years"), stt_m=p.get("stt_m_input"),
                neck_abmd_g_cm2=p.get("neck_abmd_g_cm2_reported"), fracture=p.get("fracture"),
                patient_id=p.get("patient_id"))
            options = AssessOptions.from_dict(d["options"])
            corr = tuple(Correction(kind=c["kind"], value=c["value"], previous=c.get("previous"))
                         for c in d.get("corrections", []))
        except KeyError as e:
            raise ValueError(f"not an assessment JSON: missing key {e.args[0]!r}") from None
        status = d.get("status", {})
        return cls(ok=bool(status.get("ok", False)), failed_step=status.get("failed_step"),
                   reason=status.get("reason"), patient=patient, options=options, corrections=corr,
                   record=dict(d), warnings=tuple(d.get("warnings", ())), timing_s=dict(d.get("timing_s", {})))

    def reproducible_dict(self) -> dict:
        """``to_dict()`` without what legitimately changes between runs (timings, creation time)."""
        return reproducible(self.to_dict())

    def rerun(self, *, hip: ImageLike | None = None, whole_body: ImageLike | None = None) -> "Assessment":
        """Run :func:`assess` again with the recorded inputs, options and corrections.

        The images (given here, or the recorded paths) must have the recorded
        SHA-256 hashes; a different image raises ``ValueError``.
        """
        patient = self.patient.replace(hip=hip if hip is not None else self.patient.hip,
                                       whole_body=whole_body if whole_body is not None else self.patient.whole_body)
        if patient.hip is None:
            raise ValueError("this assessment was saved without image paths; pass hip= (and whole_body=)")
        new = assess(patient, options=self.options, corrections=self.corrections)
        for key in ("hip", "whole_body"):
            want = (self.record.get("inputs", {}).get(key) or {}).get("sha256")
            got = (new.record.get("inputs", {}).get(key) or {}).get("sha256")
            if want != got:
                raise ValueError(f"the {key} image differs from the recorded one (sha256 {got} != {want})")
        return new


def assess(patient: Patient | CaseInputs, *, options: AssessOptions | None = None, corrections=(),
           graph: StageGraph | None = None, fork_body: bool = False,
           body_child: "ForkedBody | None" = None) -> Assessment:
    """Assess one patient with the two-level model (Figure 3.1).

    Parameters
    ----------
    patient : Patient or CaseInputs
        The patient (then ``options`` and ``corrections`` complete the case),
        or a whole :class:`~hipfrac_core.case.CaseInputs`.
    options : AssessOptions
    corrections : sequence of :class:`~hipfrac_core.femur.geometry.Correction`
        Manual corrections (kinds :data:`CORRECTION_KINDS`, pixel values),
        e.g. ``Correction("head_circle", (x_px, y_px, r_px))``.
    graph : StageGraph, optional
        The stage memo to compute through (the GUI keeps one per session, so a
        head-circle drag re-runs only the femur level); default: a fresh one.
    fork_body : bool
        Compute the body level in a forked child process while this one
        segments the hip and prepares the FE (:mod:`hipfrac_core.two_levels`;
        Linux; the same results).  For a command that assesses one case per
        process; off by default (a server or a worker does not fork).
    body_child : ForkedBody, optional
        A child already computing this case's body level on ``graph``
        (:class:`~hipfrac_core.two_levels.ForkedBody`, started by the caller
        before the femur level's modules were imported, as ``run_case`` does
        for ``hipfrac assess``); used as ``fork_body`` uses its own.  The
        caller closes it.

    Returns
    -------
    Assessment
        Falsy, with ``failed_step`` and ``reason``, when segmentation or the
        body estimate fails; the steps before the failure are kept.  Its
        ``case_hash`` names the case's inputs (:attr:`CaseInputs.hash`).

    Raises
    ------
    HipfracError
        Unreadable images or inputs outside their valid ranges (one line saying what was expected).
    """
    if isinstance(patient, CaseInputs):
        if options is not None or tuple(corrections):
            raise TypeError("assess(case) takes its options and corrections from the case")
        case = patient
    elif isinstance(patient, Patient):
        case = CaseInputs(patient, options if options is not None else AssessOptions(), tuple(corrections))
    else:
        raise TypeError(f"assess needs a Patient or CaseInputs, got {type(patient).__name__}")
    patient, options, corrections = case.patient, case.options, case.corrections
    if patient.hip is None:
        raise InputError("the patient has no hip image; expected a path or a DXAImage in Patient.hip")
    graph = graph if graph is not None else StageGraph()
    if body_child is not None and body_child.graph is not graph:
        raise ValueError("body_child computes on another stage graph than this assessment's")
    timing: dict[str, float] = {}
    t0 = time.perf_counter()

    def tick(name: str) -> None:
        nonlocal t0
        now = time.perf_counter()
        timing[name] = timing.get(name, 0.0) + now - t0
        t0 = now

    hip = graph.image(case, "hip")
    wb = graph.image(case, "whole_body")
    tick("load_images")
    # after loading, so that an unreadable file is refused by the loader's message
    chash, inputs = case.hash, case.inputs
    workspace = None
    if body_child is not None or (fork_body and can_fork()):
        workspace = _femur_while_body_forks(graph, case, tick, body_child)
    body = graph.body(case)
    tick("body_level")
    warnings = list(body.warnings)
    # without loads there is no femur level to run (the failure is the body level's)
    femur = graph.femur(case, body, tick=tick, workspace=workspace) if body.ok else FemurStage(ok=False)
    warnings.extend(femur.warnings)
    if not body.setup.route.subject_specific and wb is None:
        warnings.append("no whole-body image: the fall dynamics use de Leva (1996) segment proportions; "
                        "the regression force of Eq. 6.3/6.4 (Section 6.4) is also reported")
    timing["total"] = sum(v for k, v in timing.items() if k != "total")
    record = build_record(patient=patient, options=options, corrections=corrections, hip=hip, wb=wb, body=body,
                          femur=femur, warnings=warnings, case_hash=chash, case_inputs=inputs)
    record["inputs"] = {"hip": image_input(hip, patient.hip), "whole_body": image_input(wb, patient.whole_body)}
    return Assessment(ok=femur.ok and body.ok, failed_step=body.failed_step or femur.failed_step,
                      reason=body.reason or femur.reason, patient=patient, options=options,
                      corrections=corrections, record=record, warnings=tuple(dict.fromkeys(warnings)),
                      timing_s=timing, hip_image=hip, whole_body_image=wb, body_estimate=body.setup.estimate,
                      body=body, geometry=femur.geometry, fe=dict(femur.fe), tscore=femur.tscore)


def _femur_while_body_forks(graph: StageGraph, case: CaseInputs, tick, child: "ForkedBody | None" = None) -> Any:
    """Fork the body level (:class:`~hipfrac_core.two_levels.ForkedBody`; or ``child``, forked already),
    segment and prepare the FE meanwhile, join.

    Returns the prepared :class:`~hipfrac_core.femur.analysis.FEWorkspace`
    (None when the segmentation failed: the femur level then reports it).
    A refusal of the preparation (calibration, model size) is left to the
    femur level, which raises or records it as it does without the fork.
    """
    from hipfrac_core.errors import HipfracError
    from hipfrac_core.femur.analysis import FEWorkspace, prepare_femur_fe
    from hipfrac_core.two_levels import ForkedBody

    child = child if child is not None else ForkedBody(graph, case)
    try:
        geom = graph.segmentation(case)
        tick("segmentation")
        workspace = None
        if geom:
            workspace = FEWorkspace()
            fe, hip = case.options.fe, graph.image(case, "hip")
            assert hip is not None  # a segmentation is only ever made from a hip image
            try:
                prepare_femur_fe(workspace, hip, geom, element=fe.element, max_area_mm2=fe.max_area_mm2,
                                 neck_abmd_g_cm2=case.patient.neck_abmd_g_cm2, yield_law=fe.yield_law)
            except HipfracError:
                pass  # raised again, with the loads, by the femur level
            tick("fe_prepare")
    finally:
        child.join()
    return workspace
