"""The femur-level FE step: mesh -> material -> loads -> solve -> FRI (Chapter 5).

:func:`run_femur_fe` is the one call the assessment, the GUI and the
``hipfrac fe`` command use; it returns a frozen :class:`FEResult` whose
``to_dict()`` is the ``hipfrac fe --json`` object.
"""
from __future__ import annotations

import numbers
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from hipfrac_core.errors import CalibrationError, InputError
from hipfrac_core.femur import fem, loads, material, risk
from hipfrac_core.femur.geometry import ROI_NAMES, FemurGeometry
from hipfrac_core.femur.mesh import FemurMesh, check_fe_size, mesh_femur
from hipfrac_core.imaging.image import DXAImage

__all__ = ["FEResult", "FEWorkspace", "run_femur_fe", "prepare_femur_fe", "PROGRESS_MIN_ELEMENTS", "THICKNESS_RANGE_M"]

#: Meshes with at least this many elements show a progress bar (stderr).
PROGRESS_MIN_ELEMENTS = 20000
#: Accepted range of a caller-given model thickness, m (5-100 mm).
THICKNESS_RANGE_M = (0.005, 0.1)


@dataclass(frozen=True)
class FEResult:
    """Result of the femur FE step (SI units unless the name says otherwise).

    Attributes
    ----------
    fri : mapping ROI -> float
        Eq. (5.10) for "neck", "intertrochanter", "subtrochanter", "whole".
    fri_max : mapping ROI -> float
        Largest sigma_VM / sigma_y at a quadrature point of the ROI;
        ``fri_max_location_px`` where it occurs (image pixels).
    max_von_mises_pa, max_von_mises_location_px
        Largest von Mises stress (Pa) and where (pixels, x = column).
    mesh : FemurMesh
    von_mises_pa : (m,) element-mean von Mises stress (Pa); ``von_mises_qp_pa`` (m, nq).
    youngs_modulus_pa, yield_stress_pa, abmd_g_cm2 : (m,) per element.
    n_nodes, n_elements : FE nodes (P2 counts edge midpoints) and triangles.
    clipped_elements : elements whose aBMD was raised to the floor.
    thickness_m, calibration, case, element, loads (LoadSetup), strain_energy_j,
    equilibrium_residual : |sum(loads + reactions)| / |loads| (force and moment).
    timing_s : mapping stage -> seconds ("mesh", "material", "assembly",
        "loads", "solve", "post", "total").
    """

    fri: Mapping[str, float]
    fri_max: Mapping[str, float]
    fri_max_location_px: Mapping[str, tuple]
    max_von_mises_pa: float
    max_von_mises_location_px: tuple
    mesh: FemurMesh
    von_mises_pa: np.ndarray
    von_mises_qp_pa: np.ndarray
    youngs_modulus_pa: np.ndarray
    yield_stress_pa: np.ndarray
    abmd_g_cm2: np.ndarray
    n_nodes: int
    n_elements: int
    clipped_elements: int
    thickness_m: float
    thickness_rule: str
    calibration: material.Calibration
    yield_law: str
    case: str
    element: str
    impact_force_n: float
    joint_force_n: float | None
    loads: loads.LoadSetup
    strain_energy_j: float
    equilibrium_residual: float
    timing_s: Mapping[str, float]
    warnings: tuple = field(default_factory=tuple)

    @property
    def max_von_mises_mpa(self) -> float:
        return self.max_von_mises_pa * 1e-6

    def to_dict(self) -> dict[str, Any]:
        """The ``hipfrac fe --json`` object (stresses in MPa, lengths in mm)."""
        s = self.mesh.spacing_mm

        def mm(p):
            return [float(p[0]) * s, float(p[1]) * s]

        return {
            "ok": True,
            "fri": {k: float(v) for k, v in self.fri.items()},
            "fri_max": {k: float(v) for k, v in self.fri_max.items()},
            "fri_max_location_px": {k: [float(v[0]), float(v[1])] for k, v in self.fri_max_location_px.items()},
            "max_von_mises_MPa": self.max_von_mises_mpa,
            "max_von_mises_location_px": [float(v) for v in self.max_von_mises_location_px],
            "max_von_mises_location_mm": mm(self.max_von_mises_location_px),
            "n_nodes": self.n_nodes,
            "n_vertices": self.mesh.n_nodes,
            "n_elements": self.n_elements,
            "max_area_mm2": self.mesh.max_area_mm2,
            "clipped_elements": self.clipped_elements,
            "thickness_mm": self.thickness_m * 1e3,
            "thickness_rule": self.thickness_rule,
            "case": self.case,
            "element": self.element,
            "impact_force_N": self.impact_force_n,
            "joint_force_N": self.joint_force_n,
            "loads": self.loads.to_dict(),
            "calibration": self.calibration.to_dict(),
            "material": {"E_law": "E = 6850 rho^1.49 MPa (Morgan et al. 2003, Eq. 5.8)",
                         "poisson_ratio": material.POISSON_RATIO, "yield_law": self.yield_law,
                         "yield_law_source": material.get_yield_law(self.yield_law).source,
                         "abmd_floor_g_cm2": material.ABMD_FLOOR_G_CM2,
                         "median_E_MPa": float(np.median(self.youngs_modulus_pa)) * 1e-6},
            "strain_energy_J": self.strain_energy_j,
            "equilibrium_residual": self.equilibrium_residual,
            "timing_s": {k: float(v) for k, v in self.timing_s.items()},
            "warnings": list(self.warnings),
        }


class _Stages:
    """Stage timer with an optional tqdm bar on stderr (opened by :meth:`show` once the mesh size is known)."""

    def __init__(self) -> None:
        self.t: dict[str, float] = {}
        self._last = time.perf_counter()
        self.bar = None

    def show(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=6, desc="FE", unit="stage", file=sys.stderr, leave=False)

    def done(self, name: str) -> None:
        now = time.perf_counter()
        self.t[name] = now - self._last
        self._last = now
        if self.bar is not None:
            self.bar.set_postfix_str(name)
            self.bar.update(1)

    def close(self) -> dict:
        if self.bar is not None:
            self.bar.close()
        self.t["total"] = sum(self.t.values())
        return self.t


def _key_part(v: Any) -> Any:
    """A workspace key part: plain values by value, objects (frozen inputs, earlier parts) by identity."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return (type(v).__name__, v)
    return ("id", id(v))


class FEWorkspace:
    """What the FE load cases of one femur share: calibrated aBMD map, mesh, material, stiffness, factorisations.

    The load cases of an assessment (Section 5.4) differ only in their loads
    and constraints; passed to each :func:`run_femur_fe` call of a
    segmentation, one workspace builds the aBMD map, the mesh, the element
    material (Eq. 5.8) and the stiffness matrix (Eqs. 5.4-5.7) once, and
    factorises the stiffness once per constraint set
    (:class:`~hipfrac_core.femur.fem.ConstrainedSolver`).  The results are
    bitwise those of separate calls (tests/femur/test_fe_shared.py).  Each
    part is keyed by the values of the options that shape it and by the
    identity of the (frozen) objects it is built from, which the workspace
    keeps alive, so a call with other inputs builds parts of its own.
    Thread-safe.
    """

    def __init__(self) -> None:
        self._parts: dict[tuple, tuple[tuple, Any]] = {}
        self._lock = threading.RLock()

    def part(self, name: str, inputs: tuple, build: Callable[[], Any]) -> Any:
        """The kept part ``name`` built from ``inputs``, or ``build()`` (kept unless it raises)."""
        key = (name, *(_key_part(v) for v in inputs))
        with self._lock:
            if key not in self._parts:
                self._parts[key] = (inputs, build())  # the inputs are kept: their ids stay theirs
            return self._parts[key][1]


def _material(amap, mesh: FemurMesh, geometry: FemurGeometry, law, *, thickness_rule: str,
              thickness_m: float | None, abmd_floor_g_cm2: float) -> tuple:
    """(thickness m, its rule, element aBMD g/cm^2, clipped count, E Pa, sigma_y Pa) of Section 5.3 / Eq. 5.8."""
    if thickness_m is None:
        if geometry.neck_width_mm is None:
            raise InputError("the geometry has no neck width; give thickness_m")
        thickness_m = material.femur_thickness_m(geometry.neck_width_mm * 1e-3, thickness_rule)
    else:
        # a given thickness in mm (25 instead of 0.025) would give a 1000x lower vBMD and a
        # meaningless FRI; a proximal femur is some 10-60 mm thick
        t_given = float(thickness_m)
        if not (np.isfinite(t_given) and THICKNESS_RANGE_M[0] <= t_given <= THICKNESS_RANGE_M[1]):
            raise InputError(f"thickness_m must be a femur thickness in m between {THICKNESS_RANGE_M[0]:g} and "
                             f"{THICKNESS_RANGE_M[1]:g}, got {thickness_m!r}")
        thickness_rule = "given"
    abmd, n_clipped = material.element_abmd(amap.values_g_cm2, mesh.nodes_m, mesh.triangles,
                                            spacing_mm=mesh.spacing_mm, floor_g_cm2=abmd_floor_g_cm2)
    rho = abmd / (thickness_m * 100.0)  # vBMD = aBMD / thickness, g/cm^3 (thickness in cm)
    E = material.youngs_modulus_pa(rho)
    sigma_y = np.asarray(law.sigma_y_pa(rho), float)
    return thickness_m, thickness_rule, abmd, n_clipped, E, sigma_y


def _assembly(mesh: FemurMesh, element: str, E, thickness_m: float) -> tuple:
    """(model, its stiffness solver) of the mesh with per-element E (Pa) and thickness (m)."""
    model = fem.build_model(mesh.nodes_m, mesh.triangles, element=element)
    K = fem.stiffness_matrix(model, E, nu=material.POISSON_RATIO, thickness_m=thickness_m)
    return model, fem.ConstrainedSolver(K)


def _shared(ws: FEWorkspace, image: DXAImage, geometry: FemurGeometry, *, neck_abmd_g_cm2, calibration, yield_law,
            mesh: FemurMesh | None, max_area_mm2, element: str, thickness_rule: str, thickness_m, abmd_floor_g_cm2: float,
            progress: bool | None = None, stages: _Stages | None = None) -> tuple:
    """(aBMD map, yield law, mesh, material, model, solver) of one femur, through ``ws`` (built once, then kept).

    ``stages`` times "mesh", "material" and "assembly" (and opens the
    progress bar for a large mesh).
    """
    st = stages if stages is not None else _Stages()
    if image.intensity == "areal_bmd_g_cm2":
        # a calibrated image keeps the scanner's aBMD: a reported neck aBMD gives the T-score only
        # (hipfrac_core.pipeline.neck_abmd), never a rescaling of the map (issue 13)
        neck_abmd_g_cm2 = None
    amap = ws.part("abmd_map", (image, geometry, neck_abmd_g_cm2, calibration), lambda: material.abmd_map(
        image, geometry, neck_abmd_g_cm2=neck_abmd_g_cm2, calibration=calibration))
    law = material.get_yield_law(yield_law)
    st._last = time.perf_counter()  # the stages' clock starts after the calibration, as it always did
    if mesh is None:
        def build_mesh() -> FemurMesh:
            check_fe_size(geometry, max_area_mm2, element)  # before meshing: no memory blow-up
            return mesh_femur(geometry, max_area_mm2=max_area_mm2)

        mesh = ws.part("mesh", (geometry, max_area_mm2, element), build_mesh)
    if progress if progress is not None else mesh.n_elements >= PROGRESS_MIN_ELEMENTS:
        st.show()
    st.done("mesh")
    # -- material (Section 5.3)
    mat = ws.part("material", (amap, mesh, geometry, law, thickness_rule, thickness_m, abmd_floor_g_cm2),
                  lambda: _material(amap, mesh, geometry, law, thickness_rule=thickness_rule, thickness_m=thickness_m,
                                    abmd_floor_g_cm2=abmd_floor_g_cm2))
    st.done("material")
    # -- assembly (Section 5.2)
    model, solver = ws.part("assembly", (mesh, element, mat[4], mat[0]), lambda: _assembly(mesh, element, mat[4], mat[0]))
    st.done("assembly")
    return amap, law, mesh, mat, model, solver


def prepare_femur_fe(workspace: FEWorkspace, image: DXAImage, geometry: FemurGeometry, *, element: str = "p1",
                     max_area_mm2: float | None = None, neck_abmd_g_cm2: float | None = None, calibration=None,
                     yield_law=None, thickness_rule: str = "equivalent-circle", thickness_m: float | None = None,
                     abmd_floor_g_cm2: float = material.ABMD_FLOOR_G_CM2, cases=loads.CASES) -> None:
    """Build in ``workspace`` what :func:`run_femur_fe` with these arguments will take from it, before the loads are known.

    The mesh, material and stiffness of the femur and the factorisation of
    each of ``cases``' constraint sets (which do not depend on the forces):
    the assessment prepares them while the body level computes the forces
    (:mod:`hipfrac_core.two_levels`).  Arguments as :func:`run_femur_fe`'s;
    a refusal (calibration, size) is raised here as there.
    """
    _, _, mesh, _, model, solver = _shared(
        workspace, image, geometry, neck_abmd_g_cm2=neck_abmd_g_cm2, calibration=calibration, yield_law=yield_law,
        mesh=None, max_area_mm2=max_area_mm2, element=element, thickness_rule=thickness_rule, thickness_m=thickness_m,
        abmd_floor_g_cm2=abmd_floor_g_cm2, progress=False)
    for case in cases:
        solver.factorise(loads.fixed_dofs(model, mesh, case))


def run_femur_fe(image: DXAImage, geometry: FemurGeometry, *, impact_force_n: float,
                 joint_force_n: float | None = None, case: str = "subject-specific", element: str = "p1",
                 max_area_mm2: float | None = None, neck_abmd_g_cm2: float | None = None, calibration=None,
                 yield_law=None, thickness_rule: str = "equivalent-circle", thickness_m: float | None = None,
                 abmd_floor_g_cm2: float = material.ABMD_FLOOR_G_CM2, mesh: FemurMesh | None = None,
                 progress: bool | None = None, load_model: str = "uniform",
                 direction_angle_deg: float = 0.0, workspace: FEWorkspace | None = None) -> FEResult:
    """Run the 2-D DXA finite-element model of a sideways fall (Sections 5.2-5.5).

    Parameters
    ----------
    image : DXAImage
        The hip image the geometry was segmented from.
    geometry : FemurGeometry
        A successful segmentation.
    impact_force_n : float
        Peak impact force on the greater trochanter (N).
    joint_force_n : float, optional
        Joint force on the femoral head (N); required for
        ``case="subject-specific"``, ignored (with a warning) for "fixed-head".
    case : {"subject-specific", "fixed-head"}
        Fig. 5.6 (a) / (b); see :mod:`hipfrac_core.femur.loads`.
    element : {"p1", "p2"}
    max_area_mm2 : float, optional
        Target element area (mm^2); default
        :data:`hipfrac_core.femur.mesh.DEFAULT_MAX_AREA_MM2`.
    neck_abmd_g_cm2, calibration
        How to get aBMD from pixels (see :mod:`hipfrac_core.femur.calibration`);
        raises :class:`~hipfrac_core.femur.calibration.CalibrationError` when
        the image is uncalibrated and neither is given.
    yield_law : str or YieldLaw, optional
        Default "morgan-yield-strain" (see :data:`material.YIELD_LAWS`).
    thickness_rule, thickness_m
        Uniform thickness from the neck width (default pi/4 * width) or given (m).
    mesh : FemurMesh, optional
        Reuse a mesh (then ``max_area_mm2`` is ignored).
    progress : bool, optional
        Show a progress bar; default: for meshes of at least
        :data:`PROGRESS_MIN_ELEMENTS` elements.
    load_model : {"uniform", "normal"}
        Load model of the surfaces (:mod:`hipfrac_core.femur.loads`):
        "uniform" (default) a traction of fixed direction, resultant exactly
        the force; "normal" a pressure normal to the surface with the same
        resultant (P1 only).  See docs/model.md, "Load model and Figure 6.12".
    direction_angle_deg : float
        Angle (deg) of the ground force from the model's horizontal, positive
        towards the distal shaft (:func:`~hipfrac_core.femur.loads.fall_directions`);
        0, the thesis's medial force, by default.
    workspace : FEWorkspace, optional
        Share the aBMD map, mesh, material, stiffness and its factorisations
        with the other load cases of this image and geometry (the results
        are the same as without it); default: a fresh one.
    """
    if case not in loads.CASES:
        raise InputError(f"case must be one of {loads.CASES}, got {case!r}")
    if element not in fem.ELEMENTS:
        raise InputError(f"element must be one of {fem.ELEMENTS}, got {element!r}")
    if load_model not in loads.LOAD_MODELS:
        raise InputError(f"the load model must be one of {loads.LOAD_MODELS}, got {load_model!r}")
    if load_model == "normal" and element != "p1":
        raise InputError("the normal-pressure load is implemented for P1 elements only (element='p1')")
    if not (isinstance(direction_angle_deg, numbers.Real) and np.isfinite(direction_angle_deg)
            and abs(float(direction_angle_deg)) < 90.0):
        raise InputError(f"direction_angle_deg must be a finite angle in (-90, 90) deg, got {direction_angle_deg!r}")
    if not geometry:
        raise ValueError(f"the FE step needs a successful segmentation; got failed step "
                         f"{geometry.failed_step!r}: {geometry.reason}")
    warnings = []
    if case == "fixed-head" and joint_force_n is not None:
        warnings.append("joint force ignored: the fixed-head case constrains the head instead")
        joint_force_n = None
    # Calibrate first: refuse before any work if the image cannot be calibrated.
    if neck_abmd_g_cm2 is not None:
        v = float(neck_abmd_g_cm2)
        if not (np.isfinite(v) and 0.05 <= v <= 3.0):  # refused whatever the image (a typo stays a typo)
            raise CalibrationError(f"neck aBMD must be between 0.05 and 3 g/cm^2, got {neck_abmd_g_cm2!r}")
    st = _Stages()
    amap, law, mesh, mat, model, solver = _shared(
        workspace if workspace is not None else FEWorkspace(), image, geometry, neck_abmd_g_cm2=neck_abmd_g_cm2,
        calibration=calibration, yield_law=yield_law, mesh=mesh, max_area_mm2=max_area_mm2, element=element,
        thickness_rule=thickness_rule, thickness_m=thickness_m, abmd_floor_g_cm2=abmd_floor_g_cm2,
        progress=progress, stages=st)
    thickness_m, thickness_rule, abmd, n_clipped, E, sigma_y = mat
    warnings.extend(f"mesh: {w}" for w in getattr(mesh, "warnings", ()))
    if n_clipped:
        warnings.append(f"{n_clipped} elements had aBMD below {abmd_floor_g_cm2} g/cm^2 (or NaN) and were raised to it")
    setup = loads.sideways_fall_loads(model, mesh, case=case, impact_force_n=impact_force_n,
                                      joint_force_n=joint_force_n, lateral_direction=geometry.lateral_direction,
                                      thickness_m=thickness_m, direction_angle_deg=float(direction_angle_deg),
                                      load_model=load_model)
    st.done("loads")
    sol = solver.solve(setup.f, setup.fixed_dofs)
    st.done("solve")
    # -- stresses, von Mises (Eq. 5.9), FRI (Eq. 5.10)
    S = fem.stress_field(model, sol.u, E, nu=material.POISSON_RATIO)
    vm = risk.von_mises(S.sx, S.sy, S.txy)
    ratio = vm / sigma_y[:, None]
    masks = {name: mesh.roi_mask(name) for name in ROI_NAMES}
    fri = risk.roi_fri(ratio, S.dx, masks)
    pts_px = np.moveaxis(S.points_m, 0, -1) * 1e3 / mesh.spacing_mm  # (m, nq, 2)
    fri_max, fri_loc = {}, {}
    for name, m in masks.items():
        r = np.where(m[:, None], ratio, -np.inf)
        k = np.unravel_index(int(np.argmax(r)), r.shape)
        fri_max[name] = float(ratio[k])
        fri_loc[name] = tuple(float(v) for v in pts_px[k])
    kmax = np.unravel_index(int(np.argmax(vm)), vm.shape)
    vm_el = (vm * S.dx).sum(1) / S.dx.sum(1)
    applied = model.resultant(setup.f)
    react = model.resultant(sol.reactions)
    scale = max(np.abs(applied[:2]).sum(), 1e-300)
    length = float(np.ptp(mesh.nodes_m, axis=0).max())
    resid = float(max(np.abs(applied[:2] + react[:2]).max() / scale,
                      abs(applied[2] + react[2]) / (scale * length)))
    st.done("post")
    return FEResult(
        fri=fri, fri_max=fri_max, fri_max_location_px=fri_loc, max_von_mises_pa=float(vm[kmax]),
        max_von_mises_location_px=tuple(float(v) for v in pts_px[kmax]), mesh=mesh, von_mises_pa=vm_el,
        von_mises_qp_pa=vm, youngs_modulus_pa=E, yield_stress_pa=sigma_y, abmd_g_cm2=abmd,
        n_nodes=model.n_nodes, n_elements=mesh.n_elements, clipped_elements=n_clipped,
        thickness_m=float(thickness_m), thickness_rule=thickness_rule, calibration=amap.calibration,
        yield_law=law.name, case=case, element=element, impact_force_n=float(impact_force_n),
        joint_force_n=None if joint_force_n is None else float(joint_force_n), loads=setup,
        strain_energy_j=sol.strain_energy_j, equilibrium_residual=resid, timing_s=st.close(),
        warnings=tuple(warnings),
    )
