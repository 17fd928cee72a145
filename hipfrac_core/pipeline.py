"""The two levels of the model as typed stages: the one pipeline every front end runs.

    whole-body DXA --body_estimate--> body_setup (route, STT rule) --body_stage--> BodyStage (fall, impact, loads)
    hip DXA ------------------------------------------------------segment_stage--> FemurGeometry
    BodyStage + FemurGeometry --load_cases--> LoadCase per FE case --fe_stage--> FEResult --> FRI

:func:`hipfrac_core.assessment.assess`, the GUI model (:mod:`hipapp.state`)
and the CLI subcommands import these functions directly, so a patient goes
through one body-level setup (:func:`hipfrac_core.body.route.body_setup`:
one rule for the body route, the measured STT and the fallbacks) and one
femur level, whichever front end drives it.  Stage results are frozen.

Body level: whole-body DXA -> segments (``body_from_whole_body``, Section
4.1) or a de Leva body -> fall + impact (``run_body_level``, Chapter 4) and
the empirical forces (Eqs. 6.1-6.4).  Femur level: segmentation (Section
5.1) -> FE per load case (Sections 5.2-5.4; the first case's mesh is
reused) -> FRI (Eq. 5.10); neck aBMD and its T-score.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from hipfrac_core.body import empirical as emp
from hipfrac_core.body.from_dxa import WholeBodyEstimate, body_from_whole_body
from hipfrac_core.body.level import BodyLevelOptions, BodyLevelResult, run_body_level
from hipfrac_core.body.route import BodySetup, body_setup
from hipfrac_core.errors import AssessmentFailed, CalibrationError
from hipfrac_core.femur.analysis import FEResult, FEWorkspace, run_femur_fe
from hipfrac_core.femur.geometry import FemurGeometry
from hipfrac_core.femur.mesh import FemurMesh
from hipfrac_core.femur.segmentation import segment_femur
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.options import FEOptions
from hipfrac_core.tscore import TScore, t_score

__all__ = ["calibrating_abmd", "BodyStage", "FemurStage", "LoadCase", "body_estimate", "body_setup_for", "body_stage", "segment_stage", "load_cases",
           "fe_stage", "femur_stage", "neck_abmd", "FORCE_HISTORY_POINTS"]

#: Samples kept of the impact force history in the JSON record (for the report plot).
FORCE_HISTORY_POINTS = 300

Tick = Callable[[str], None]


def _no_tick(name: str) -> None:
    return None


# ---------------------------------------------------------------- body level
def body_estimate(whole_body: DXAImage, *, sex: str, height_m: float, mass_kg: float,
                  landmarks: Mapping[str, Any] | None = None) -> WholeBodyEstimate:
    """Segments from a whole-body DXA image (Section 4.1); falsy with a reason when they cannot be found."""
    return body_from_whole_body(whole_body, sex=sex, height_m=height_m, mass_kg=mass_kg,
                                landmarks=None if not landmarks else {k: tuple(v) for k, v in landmarks.items()})


@dataclass(frozen=True)
class BodyStage:
    """The body level of one case (SI units).

    ``setup`` the body and its route; ``level`` the fall/impact result (None
    when the fall never reached the ground); ``empirical`` the Eq. 6.1-6.4
    forces (N) by name; ``warnings`` everything a user should know.
    """

    ok: bool
    setup: BodySetup
    level: BodyLevelResult | None = None
    empirical: Mapping[str, float] = field(default_factory=dict)
    failed_step: str | None = None
    reason: str | None = None
    warnings: tuple[str, ...] = ()
    inputs_hash: str = ""

    def to_dict(self) -> dict:
        return self.setup.to_dict()

    def force_history(self) -> dict | None:
        """Impact force and joint force (N) vs time after impact (s), decimated to about 300 samples."""
        if self.level is None:
            return None
        imp = self.level.impact
        t = np.asarray(imp.t_s, float)
        step = max(1, int(np.ceil(t.size / FORCE_HISTORY_POINTS)))
        return {"t_s": t[::step].tolist(), "impact_force_N": np.asarray(imp.force_n, float)[::step].tolist(),
                "joint_force_N": np.asarray(imp.joint_force_n, float)[::step].tolist()}


def body_stage(setup: BodySetup, options: BodyLevelOptions | None = None) -> BodyStage:
    """Fall, impact and joint force (Chapter 4) and the empirical forces (Eqs. 6.1-6.4) for one body."""
    opts = options if options is not None else BodyLevelOptions()
    level = run_body_level(setup.body, opts)
    warnings = (*setup.warnings, *level.warnings)
    if not level:
        return BodyStage(ok=False, setup=setup, level=None, failed_step="fall simulation",
                         reason=f"the simulated fall never reached the ground ({level.fall.termination})",
                         warnings=warnings)
    b = setup.body
    empirical = {
        "kroonenberg": float(emp.kroonenberg_force_n(mass_kg=b.mass_kg, height_m=b.height_m)),
        "yoshikawa": float(emp.yoshikawa_force_n(mass_kg=b.mass_kg, height_m=b.height_m)),
        "regression": float(emp.regression_force_n(sex=b.sex, height_m=b.height_m, mass_kg=b.mass_kg,
                                                   stt_m=b.stt_m)),
    }
    return BodyStage(ok=True, setup=setup, level=level, empirical=empirical, warnings=warnings)


def body_setup_for(*, sex: str, height_m: float, mass_kg: float, stt_m: float | None,
                   whole_body: DXAImage | None, landmarks: Mapping[str, Any] | None = None) -> BodySetup:
    """:func:`~hipfrac_core.body.route.body_setup` from the patient's data and whole-body image (or None)."""
    est = None
    if whole_body is not None:
        est = body_estimate(whole_body, sex=sex, height_m=height_m, mass_kg=mass_kg, landmarks=landmarks)
    return body_setup(sex=sex, height_m=height_m, mass_kg=mass_kg, stt_m=stt_m, whole_body_estimate=est)


# --------------------------------------------------------------- femur level
def segment_stage(hip: DXAImage, *, side: str | None = None, corrections: Mapping[str, Any] | None = None
                  ) -> FemurGeometry:
    """Contour the proximal femur (Section 5.1) with the manual corrections (pixels) by kind."""
    corr = corrections or {}
    return segment_femur(hip, side=side or hip.side, head_circle=corr.get("head_circle"),
                         neck_region=corr.get("neck_region"), contour=corr.get("contour"))


@dataclass(frozen=True)
class LoadCase:
    """One FE load case: Fig. 5.6 (a) "subject-specific" or (b) "fixed-head"; forces in N."""

    name: str
    case: str
    impact_force_n: float
    joint_force_n: float | None
    source: str

    def to_dict(self) -> dict:
        return {"case": self.case, "impact_force_N": self.impact_force_n, "joint_force_N": self.joint_force_n,
                "source": self.source}


def load_cases(body: BodyStage, *, nonsubject_specific: bool = True) -> dict[str, LoadCase]:
    """The FE load cases of a body level (Sections 5.4, 6.3.3): the model's, and the empirical fixed-head ones."""
    lvl = body.level
    if lvl is None:
        raise AssessmentFailed(f"no load cases: the body level stopped at {body.failed_step}: {body.reason}")
    out = {"subject_specific": LoadCase(
        "subject_specific", "subject-specific", float(lvl.peak_impact_force_n), float(lvl.joint_force_at_peak_n),
        "model: peak impact force (Sec. 4.3) and joint force at that instant (Sec. 4.3.3)"),
        # Section 6.3.4 / Fig. 6.12: "two simulations are repeated for each subject with the same impact
        # force", the head loaded by the joint force, then fixed -- the thesis's own comparison of the
        # boundary conditions, so the model's force with the head fixed is a load case of every report.
        "fixed_head": LoadCase("fixed_head", "fixed-head", float(lvl.peak_impact_force_n), None,
                               "model: peak impact force (Sec. 4.3), femoral head fixed (Fig. 5.6b, Fig. 6.12)")}
    if nonsubject_specific:
        out["kroonenberg"] = LoadCase("kroonenberg", "fixed-head", body.empirical["kroonenberg"], None,
                                      "van den Kroonenberg et al., Eq. 6.1 (errata-corrected)")
        out["yoshikawa"] = LoadCase("yoshikawa", "fixed-head", body.empirical["yoshikawa"], None,
                                    "Yoshikawa et al., Eq. 6.2")
    if not body.setup.route.subject_specific:
        eq = "6.3" if body.setup.body.sex == "female" else "6.4"
        out["regression"] = LoadCase("regression", "fixed-head", body.empirical["regression"], None,
                                     f"regression of Eq. {eq} (BH, BW, STT)")
    return out


def fe_stage(hip: DXAImage, geometry: FemurGeometry, load: LoadCase, *, fe: FEOptions | None = None,
             neck_abmd_g_cm2: float | None = None, calibration: Any = None, mesh: FemurMesh | None = None,
             progress: bool | None = None, workspace: FEWorkspace | None = None) -> FEResult:
    """FE stress and FRI of one load case (Sections 5.2-5.5) with the case's :class:`~hipfrac_core.options.FEOptions`.

    ``neck_abmd_g_cm2`` (a reported neck aBMD, g/cm^2) or ``calibration`` (a
    :class:`~hipfrac_core.femur.calibration.Calibration`) calibrate an
    uncalibrated image (see :mod:`hipfrac_core.femur.calibration`).  A
    reported neck aBMD calibrates only an image that is not calibrated
    already (:func:`calibrating_abmd`; ``run_femur_fe`` applies the rule): for
    a calibrated image it is the T-score's value alone (:func:`neck_abmd`),
    never a rescaling of the scanner's own aBMD map.  ``workspace`` shares the
    mesh, material, stiffness and its factorisations with the case's other
    load cases (:class:`~hipfrac_core.femur.analysis.FEWorkspace`).
    """
    fe = fe if fe is not None else FEOptions()
    return run_femur_fe(hip, geometry, impact_force_n=float(load.impact_force_n), joint_force_n=load.joint_force_n,
                        case=load.case, element=fe.element, max_area_mm2=fe.max_area_mm2,
                        neck_abmd_g_cm2=neck_abmd_g_cm2, calibration=calibration, yield_law=fe.yield_law, mesh=mesh,
                        progress=progress, load_model=fe.load_model, workspace=workspace)


def calibrating_abmd(reported_g_cm2: float | None, hip: DXAImage) -> float | None:
    """The reported neck aBMD (g/cm^2) if it must calibrate ``hip`` (the image is not aBMD already), else None."""
    return None if hip.intensity == "areal_bmd_g_cm2" else reported_g_cm2


def neck_abmd(reported_g_cm2: float | None, hip: DXAImage, geometry: FemurGeometry) -> tuple[float | None, str]:
    """The femoral-neck aBMD (g/cm^2) and where it came from."""
    if reported_g_cm2 is not None:
        return float(reported_g_cm2), "reported by the scanner (user input)"
    if hip.intensity == "areal_bmd_g_cm2" and geometry.neck_abmd_g_cm2 is not None:
        return float(geometry.neck_abmd_g_cm2), "mean over the neck ROI of the calibrated hip image"
    return None, "unavailable (uncalibrated image and no reported neck aBMD)"


@dataclass(frozen=True)
class FemurStage:
    """The femur level of one case: geometry, FE result per load case, loads, neck aBMD and T-score."""

    ok: bool
    geometry: FemurGeometry | None = None
    fe: Mapping[str, FEResult] = field(default_factory=dict)
    loads: Mapping[str, LoadCase] = field(default_factory=dict)
    bmd: Mapping[str, Any] = field(default_factory=lambda: {
        "neck_abmd_g_cm2": None, "source": "not computed (an earlier step failed)", "t_score": None})
    tscore: TScore | None = None
    failed_step: str | None = None
    reason: str | None = None
    warnings: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        """Plain JSON (SI suffixes): loads per case, the segmentation, the FE summary per case, neck aBMD."""
        fe = {}
        for k, v in self.fe.items():
            d = v.to_dict()
            d.pop("timing_s", None)  # timings are reported once, by the assessment
            fe[k] = d
        return {"loads": {k: v.to_dict() for k, v in self.loads.items()},
                "segmentation": None if self.geometry is None else self.geometry.to_dict(),
                "fe": fe, "bmd": dict(self.bmd)}


def femur_stage(hip: DXAImage, body: BodyStage, *, corrections: Mapping[str, Any], side: str | None,
                fe: FEOptions, nonsubject_specific: bool, neck_abmd_g_cm2: float | None, tscore_reference: str,
                tick: Tick = _no_tick, segment: Callable[..., FemurGeometry] = segment_stage,
                solve: Callable[..., FEResult] = fe_stage, workspace: FEWorkspace | None = None) -> FemurStage:
    """Segmentation, then FE for every load case of ``body``, then neck aBMD and T-score.

    ``segment`` and ``solve`` have the signatures of :func:`segment_stage` and
    :func:`fe_stage` (``solve`` is handed the cases' one ``workspace``, a fresh
    :class:`~hipfrac_core.femur.analysis.FEWorkspace` unless given); the stage graph (:class:`hipfrac_core.stages.StageGraph`)
    hands in its memoised ones.
    """
    warnings: list[str] = []
    geom = segment(hip, side=side, corrections=corrections)
    tick("segmentation")
    warnings.extend(geom.warnings)
    if not geom:
        return FemurStage(ok=False, geometry=geom, failed_step=f"segmentation: {geom.failed_step}",
                          reason=geom.reason, warnings=tuple(warnings))
    cases = load_cases(body, nonsubject_specific=nonsubject_specific)
    results: dict[str, FEResult] = {}
    mesh = None
    # the cases share mesh, material, stiffness and factorisations (bitwise the same results)
    workspace = workspace if workspace is not None else FEWorkspace()
    for name, load in cases.items():
        try:
            res = solve(hip, geom, load, fe=fe, neck_abmd_g_cm2=neck_abmd_g_cm2, mesh=mesh, workspace=workspace)
        except CalibrationError as e:
            return FemurStage(ok=False, geometry=geom, loads=cases, failed_step="calibration", reason=str(e),
                              warnings=tuple(warnings))
        mesh = res.mesh
        results[name] = res
        warnings.extend(f"FE ({name}): {w}" for w in res.warnings)
        tick(f"fe_{name}")
    abmd, src = neck_abmd(neck_abmd_g_cm2, hip, geom)
    if neck_abmd_g_cm2 is not None and calibrating_abmd(neck_abmd_g_cm2, hip) is None:
        warnings.append("the hip image is calibrated (aBMD): the reported neck aBMD gives the T-score only and "
                        "does not rescale the image")
    ts = None
    if abmd is not None:
        ts = t_score(abmd, sex=body.setup.body.sex, reference=tscore_reference)
        if src.startswith("mean over"):
            warnings.append("T-score from the image's neck-ROI mean aBMD, not a scanner's standard neck box; "
                            "indicative only")
    else:
        warnings.append("no T-score: the hip image is not calibrated and no neck aBMD was reported")
    bmd = {"neck_abmd_g_cm2": abmd, "source": src, "t_score": None if ts is None else ts.to_dict()}
    return FemurStage(ok=True, geometry=geom, fe=results, loads=cases, bmd=bmd, tscore=ts,
                      warnings=tuple(warnings))
