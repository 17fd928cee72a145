"""FRI of many load sets from a few unit-load FE solutions (linear superposition, Chapter 5).

The 2-D FE model is linear (Eqs. 5.6-5.7): with the mesh, material and
constraints fixed, the stress at every quadrature point is linear in the
nodal loads, and the loads of Section 5.4 are linear in the force vectors
(:func:`~hipfrac_core.femur.loads.unit_load_vectors`).  So per load case

    sigma(F_imp, F_joint) = F_imp,x S_ix + F_imp,y S_iy + F_joint,x S_jx + F_joint,y S_jy

with S the stresses of four unit-load solutions (subject-specific: impact on
the trochanter and joint force on the head, Fig. 5.6a) or two (fixed-head:
impact only, head u_x = 0, Fig. 5.6b).  :class:`FESuperposition` solves them
once per patient on the assessment's own mesh and material (one sparse LU
per constraint set) and then, for n members at once, combines the stress
components, takes von Mises (Eq. 5.9) and the FRI per ROI (Eq. 5.10) with
the quadrature of :func:`~hipfrac_core.femur.analysis.run_femur_fe`.

Load model (the case's :class:`~hipfrac_core.options.FEOptions`)
    ``"uniform"`` (the default): the superposition above -- a uniform
    traction of fixed direction is linear in (Fx, Fy), so the unit loads are
    exact for any force and angle.  ``"normal"`` (P1 only): a pressure normal
    to the contact arc whose distribution depends on the *direction* of the
    force (:func:`~hipfrac_core.femur.loads.normal_pressure_tractions`), so
    x/y unit loads would not reproduce it once members turn the force.
    Instead each member's load vector is built with the single fall's own
    :func:`~hipfrac_core.femur.loads.normal_pressure_load` (once per distinct
    angle, for a unit force, scaled by the member's N: the pressure is
    linear in the force magnitude at fixed direction), and all members'
    right-hand sides are solved with the one sparse LU per constraint set
    (many RHS, in chunks of :data:`NORMAL_CHUNK_BYTES`), stresses by the P1
    strain-displacement matrices (Eqs. 5.5-5.7).  Exact like the uniform
    path; its cost is one pressure-direction solve per distinct angle and
    surface, and either one product with the stresses of unit nodal loads
    on the loaded surfaces (``"influence"``, while they fit in
    :data:`NORMAL_INFLUENCE_BYTES`) or one triangular solve pair per member
    and load case (``"solve"``); ``benchmarks/bench_ensemble.py --load-model
    normal`` prints its cost.

Units: forces N, stresses Pa, FRI dimensionless.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from hipfrac_core.errors import InputError
from hipfrac_core.femur import fem, loads, material
from hipfrac_core.femur.geometry import ROI_NAMES
from hipfrac_core.femur.mesh import FemurMesh

__all__ = ["FESuperposition", "ENSEMBLE_CASES", "NORMAL_CHUNK_BYTES", "NORMAL_INFLUENCE_BYTES",
           "p1_stress_operator"]

#: Load cases of the ensemble: name -> FE case of :mod:`hipfrac_core.femur.loads`.
ENSEMBLE_CASES = {"subject_specific": "subject-specific", "fixed_head": "fixed-head"}
#: Working memory of one chunk of members on the normal-pressure path, bytes (loads, displacements,
#: stresses of the chunk): bounds the memory whatever the number of members (N up to 65536 and more).
NORMAL_CHUNK_BYTES = 64 * 1024**2
#: Largest unit-nodal-load stress table of the normal-pressure path, bytes (both load cases; the
#: default mesh needs about 45 MB); a finer mesh solves each member's right-hand side instead.
NORMAL_INFLUENCE_BYTES = 512 * 1024**2


class _Constrained:
    """One constraint set's factorised stiffness: K_ff = LU (one sparse LU, any number of right-hand sides)."""

    def __init__(self, K, fixed):
        N = K.shape[0]
        self.free = np.ones(N, bool)
        self.free[fixed] = False
        self.lu = splu(sp.csr_matrix(K)[self.free][:, self.free].tocsc())

    def solve(self, F):
        """Solutions u (k, N) of K u = f for the k load vectors F (k, N) with u[fixed] = 0, m."""
        U = np.zeros_like(F)
        U[:, self.free] = self.lu.solve(np.ascontiguousarray(F[:, self.free].T)).T
        return U


def _solve_many(K, F, fixed):
    """Solutions u (k, N) of K u = f for the k load vectors F (k, N) with u[fixed] = 0 (one LU)."""
    return _Constrained(K, fixed).solve(F)


def p1_stress_operator(nodes_m, triangles, E_pa, *, nu: float) -> sp.csr_matrix:
    """Sparse (3 m, n_dofs) map from P1 nodal displacements (m) to element stresses (Pa).

    Row ``3 e + c`` gives component c (sx, sy, txy) of element e:
    sigma_e = E_e D0 B_e u_e (Eqs. 5.5-5.7, the B of
    :func:`~hipfrac_core.femur.fem.p1_stiffness`, D0 the plane-stress matrix
    over E), constant in the element.  Dofs (2 i, 2 i + 1) = (u_x, u_y) of
    vertex i, as :func:`~hipfrac_core.femur.fem.stress_field`.
    """
    B, _ = fem.p1_strain_displacement(nodes_m, triangles)  # Eqs. (5.4)-(5.5)
    nel = len(B)
    E = np.broadcast_to(np.asarray(E_pa, float), (nel,))
    DB = (fem.plane_stress_matrix(nu) @ B) * E[:, None, None]  # Eq. (5.7): sigma = E D0 eps
    t = np.asarray(triangles, np.int64)
    dofs = np.empty((nel, 6), dtype=np.int64)
    dofs[:, 0::2] = 2 * t
    dofs[:, 1::2] = 2 * t + 1
    rows = np.repeat(np.arange(3 * nel), 6)
    cols = np.repeat(dofs, 3, axis=0).ravel()
    return sp.csr_matrix((DB.ravel(), (rows, cols)), shape=(3 * nel, 2 * len(nodes_m)))


class _NormalPressure:
    """What the normal-pressure path needs: the P1 model, one LU per load case, the stress map.

    ``solvers[case]`` (:class:`_Constrained`), ``stress_op`` (3 m, n_dofs)
    Pa per m, ``normals[surface]`` the surfaces' inward edge normals (found
    once), ``thickness_m`` m, ``lateral_direction`` (2,).

    Two exact ways from a member's load vector f (N) to its element stresses:

    ``"influence"``
        f is zero off the loaded surfaces' free dofs L (trochanter, and head
        for the subject-specific case), so sigma = S_L f_L with S_L the
        stresses of unit nodal loads on L (|L| solves, once per load case;
        about 2 |L| x 3 m flops per member).  Used while S_L of both load
        cases fits in :data:`NORMAL_INFLUENCE_BYTES`.
    ``"solve"``
        Each member's right-hand side through the LU (memory independent of
        the mesh's surface; the fall-back for very fine meshes).
    """

    def __init__(self, model, mesh, solvers, stress_op, normals, thickness_m, lateral_direction, mode=None):
        self.model, self.mesh, self.solvers, self.stress_op = model, mesh, solvers, stress_op
        self.normals, self.thickness_m = normals, float(thickness_m)
        self.lateral_direction = tuple(float(v) for v in lateral_direction)
        nodes = {s: np.unique(mesh.boundary[s]) for s in ("trochanter", "head")}
        self.loaded = {}
        for name, case in ENSEMBLE_CASES.items():
            nd = np.concatenate([nodes["trochanter"]] + ([nodes["head"]] if case == "subject-specific" else []))
            dofs = np.unique(np.concatenate([2 * nd, 2 * nd + 1]))
            self.loaded[name] = dofs[solvers[name].free[dofs]]  # a fixed dof's load goes to the support
        need = 8 * stress_op.shape[0] * sum(d.size for d in self.loaded.values())
        if mode is None:
            mode = "influence" if need <= NORMAL_INFLUENCE_BYTES else "solve"
        if mode not in ("influence", "solve"):
            raise InputError(f"mode must be 'influence' or 'solve', got {mode!r}")
        self.mode = mode
        self._influence: dict[str, np.ndarray] = {}

    def unit_loads(self, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """Load vectors (n_dofs,) in N of a 1 N normal pressure on the trochanter and on the head.

        Directions as the single fall's (:func:`loads.sideways_fall_loads`):
        impact along :func:`loads.fall_directions`' impact direction at
        ``angle_deg``, joint force the opposite; the same
        :func:`loads.normal_pressure_load`.
        """
        imp, jnt = loads.fall_directions(self.mesh, self.lateral_direction, float(angle_deg))
        out = []
        for surf, d in (("trochanter", imp), ("head", jnt)):
            f, _, _ = loads.normal_pressure_load(self.model, self.mesh, surf, d, thickness_m=self.thickness_m,
                                                 inward_normals=self.normals[surf])
            out.append(f)
        return out[0], out[1]

    def chunk_size(self) -> int:
        """Members per chunk so that one chunk's arrays stay within :data:`NORMAL_CHUNK_BYTES`."""
        per_member = 8 * (4 * self.model.n_dofs + 4 * self.stress_op.shape[0])
        return int(max(1, min(4096, NORMAL_CHUNK_BYTES // per_member)))

    def influence(self, case: str) -> np.ndarray:
        """(3 m, |L|) element stresses (Pa) of a 1 N nodal load on each loaded free dof of ``case``."""
        if case not in self._influence:
            L = self.loaded[case]
            cols = []
            for s in range(0, L.size, self.chunk_size()):
                E = np.zeros((min(self.chunk_size(), L.size - s), self.model.n_dofs))
                E[np.arange(E.shape[0]), L[s:s + E.shape[0]]] = 1.0
                cols.append(self.stress_op @ self.solvers[case].solve(E).T)
            self._influence[case] = np.ascontiguousarray(np.hstack(cols))
        return self._influence[case]

    def stresses(self, case: str, f: np.ndarray) -> np.ndarray:
        """(3 m, k) element stresses (Pa) of k load vectors ``f`` (k, n_dofs), N."""
        if self.mode == "influence":
            return self.influence(case) @ f[:, self.loaded[case]].T
        return self.stress_op @ self.solvers[case].solve(f).T


@dataclass(frozen=True)
class FESuperposition:
    """Unit-load stresses of one patient's FE model.

    ``stress_pa[case]`` (k, 3, m*nq): (sx, sy, txy) of each unit load
    (order: impact x, impact y[, joint x, joint y]); ``weights[roi]``
    (m*nq,) = dx / (sigma_y * ROI area), so FRI = sum(sigma_VM * w) (Eq. 5.10);
    ``impact_dir``/``joint_dir`` (2,) the directions at angle 0
    (:func:`~hipfrac_core.femur.loads.fall_directions`).  ``element`` and
    ``load_model`` are the FE result's (the case's
    :class:`~hipfrac_core.options.FEOptions`); with ``load_model="normal"``
    ``stress_pa`` is empty and each member's load is built instead (module
    docstring, :class:`_NormalPressure`).
    """

    stress_pa: Mapping[str, np.ndarray]
    weights: Mapping[str, np.ndarray]
    mesh: FemurMesh
    lateral_direction: tuple
    n_elements: int
    element: str = "p1"
    load_model: str = "uniform"
    _normal: _NormalPressure | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_fe(cls, fe, lateral_direction, *, load_model: str | None = None,
                normal_mode: str | None = None) -> "FESuperposition":
        """Build from an :class:`~hipfrac_core.femur.analysis.FEResult`: its mesh, element, E, sigma_y, thickness.

        ``load_model`` (``"uniform"`` or ``"normal"``): default the FE
        result's own (``fe.loads.load_model``); a different one is refused,
        since the ensemble must load the femur as the single fall it is
        centred on does.  ``normal_mode`` (``"influence"``/``"solve"``, default
        by memory): how the normal-pressure path solves (:class:`_NormalPressure`).
        """
        own = getattr(fe.loads, "load_model", "uniform")
        load_model = own if load_model is None else load_model
        if load_model not in loads.LOAD_MODELS:
            raise InputError(f"the load model must be one of {loads.LOAD_MODELS}, got {load_model!r}")
        if load_model != own:
            raise InputError(f"the FE result was computed with the {own!r} load model, not {load_model!r}: "
                             "the ensemble takes the case's FE options")
        mesh = fe.mesh
        model = fem.build_model(mesh.nodes_m, mesh.triangles, element=fe.element)
        E = np.asarray(fe.youngs_modulus_pa, float)
        t = float(fe.thickness_m)
        K = fem.stiffness_matrix(model, E, nu=material.POISSON_RATIO, thickness_m=t)
        solvers = {name: _Constrained(K, loads.fixed_dofs(model, mesh, case)) for name, case in ENSEMBLE_CASES.items()}
        stress = {}
        normal = None
        if load_model == "uniform":
            f_imp = loads.unit_load_vectors(model, mesh, "trochanter", thickness_m=t)
            f_head = loads.unit_load_vectors(model, mesh, "head", thickness_m=t)
            for name, case in ENSEMBLE_CASES.items():
                F = np.vstack([f_imp, f_head]) if case == "subject-specific" else f_imp
                comps = []
                for u in solvers[name].solve(F):
                    S = fem.stress_field(model, u, E, nu=material.POISSON_RATIO)
                    comps.append(np.stack([S.sx.ravel(), S.sy.ravel(), S.txy.ravel()]))
                stress[name] = np.stack(comps)
        else:
            if fe.element != "p1":
                raise InputError("the normal-pressure load is implemented for P1 elements only")
            normal = _NormalPressure(
                model=model, mesh=mesh, solvers=solvers,
                stress_op=p1_stress_operator(mesh.nodes_m, mesh.triangles, E, nu=material.POISSON_RATIO),
                normals={s: loads.surface_inward_normals(mesh, s) for s in ("trochanter", "head")},
                thickness_m=t, lateral_direction=lateral_direction, mode=normal_mode)
        dx = np.asarray(model.post.dx)  # quadrature weights (m, nq), m^2, as stress_field's
        sy = np.asarray(fe.yield_stress_pa, float)[:, None] * np.ones_like(dx)
        w = {}
        for roi in ROI_NAMES:
            m = mesh.roi_mask(roi)
            area = dx[m].sum()
            wr = np.where(m[:, None], dx, 0.0) / sy / area
            w[roi] = wr.ravel()
        nel, nq = dx.shape
        if nq > 1 and fe.element == "p1":
            # P1: the stress is constant in each element (Eq. 5.6 with a constant B), so the nq
            # points of an element carry the same stress and the FRI integral collapses onto one
            # point with the summed weight (the same quadrature; differences are rounding only).
            stress = {k: v.reshape(v.shape[0], 3, nel, nq)[..., 0] for k, v in stress.items()}
            w = {k: v.reshape(nel, nq).sum(1) for k, v in w.items()}
        return cls(stress_pa=stress, weights=w, mesh=mesh,
                   lateral_direction=tuple(float(v) for v in lateral_direction), n_elements=mesh.n_elements,
                   element=fe.element, load_model=load_model, _normal=normal)

    def directions(self, angle_deg):
        """Impact and joint unit directions (n, 2) for angles (n,) in deg (see loads.fall_directions)."""
        a = np.atleast_1d(np.asarray(angle_deg, float))
        i0, _ = loads.fall_directions(self.mesh, self.lateral_direction, 0.0)
        i90, _ = loads.fall_directions(self.mesh, self.lateral_direction, 90.0)
        r = np.radians(a)[:, None]
        imp = np.cos(r) * i0 + np.sin(r) * i90
        return imp, -imp

    def load_coefficients(self, case: str, impact_force_n, joint_force_n=None, angle_deg=0.0) -> np.ndarray:
        """(n, k) force components multiplying the unit solutions of ``case``."""
        F = np.atleast_1d(np.asarray(impact_force_n, float))
        imp, jnt = self.directions(np.broadcast_to(angle_deg, F.shape))
        cols = [F * imp[:, 0], F * imp[:, 1]]
        if ENSEMBLE_CASES[case] == "subject-specific":
            if joint_force_n is None:
                raise InputError("the subject-specific case needs the joint force (N)")
            J = np.broadcast_to(np.asarray(joint_force_n, float), F.shape)
            cols += [J * jnt[:, 0], J * jnt[:, 1]]
        return np.stack(cols, axis=1)

    def fri(self, case: str, impact_force_n, joint_force_n=None, angle_deg=0.0, *, chunk: int = 128
            ) -> dict[str, np.ndarray]:
        """FRI per ROI (Eq. 5.10) for n members: ROI -> (n,) array.

        ``impact_force_n`` (n,) N, ``joint_force_n`` (n,) N (subject-specific
        case), ``angle_deg`` (n,) or scalar: direction of the forces
        (:func:`~hipfrac_core.femur.loads.fall_directions`).
        """
        if case not in ENSEMBLE_CASES:
            raise InputError(f"case must be one of {tuple(ENSEMBLE_CASES)}, got {case!r}")
        Wm = np.stack([self.weights[r] for r in ROI_NAMES], axis=1)  # (q, R)
        if self.load_model == "normal":
            out = self._fri_normal(case, impact_force_n, joint_force_n, angle_deg, Wm)
            return {r: out[:, i] for i, r in enumerate(ROI_NAMES)}
        a = self.load_coefficients(case, impact_force_n, joint_force_n, angle_deg)
        S = self.stress_pa[case]  # (k, 3, q)
        k, _, q = S.shape
        out = np.empty((a.shape[0], len(ROI_NAMES)))
        S2 = S.reshape(k, 3 * q)
        for s in range(0, a.shape[0], chunk):
            sig = (a[s:s + chunk] @ S2).reshape(-1, 3, q)
            out[s:s + chunk] = _von_mises(sig[:, 0], sig[:, 1], sig[:, 2]) @ Wm  # Eq. (5.10)
        return {r: out[:, i] for i, r in enumerate(ROI_NAMES)}

    def _fri_normal(self, case, impact_force_n, joint_force_n, angle_deg, Wm) -> np.ndarray:
        """(n, R) FRI of the normal-pressure path (module docstring): members' loads, one LU, in chunks."""
        npm = self._normal
        if npm is None:
            raise InputError("the normal-pressure FRI needs a superposition built with load_model='normal' "
                             "(FESuperposition.from_fe)")
        F = np.atleast_1d(np.asarray(impact_force_n, float))
        ang = np.broadcast_to(np.asarray(angle_deg, float), F.shape)
        ss = ENSEMBLE_CASES[case] == "subject-specific"
        if ss:
            if joint_force_n is None:
                raise InputError("the subject-specific case needs the joint force (N)")
            J = np.broadcast_to(np.asarray(joint_force_n, float), F.shape)
        nel = self.n_elements
        out = np.empty((F.size, Wm.shape[1]))
        step = npm.chunk_size()
        for s in range(0, F.size, step):
            sl = slice(s, s + step)
            # the pressure's shape depends on the direction only: one unit load per distinct angle
            # (all members at zero spread, or with the impact-angle component off), scaled by N
            ua, inv = np.unique(ang[sl], return_inverse=True)
            units = [npm.unit_loads(a) for a in ua]
            f_t = np.stack([u[0] for u in units])[inv]  # (k, n_dofs), N per N of force
            Fl = F[sl, None] * f_t
            if ss:
                Fl += J[sl, None] * np.stack([u[1] for u in units])[inv]
            sig = npm.stresses(case, Fl).reshape(nel, 3, -1)  # (m, 3, k), Pa: P1 stress constant per element
            out[sl] = (_von_mises(sig[:, 0], sig[:, 1], sig[:, 2]).T) @ Wm  # Eqs. (5.9), (5.10)
        return out


def _von_mises(sx, sy, txy):
    """Plane-stress von Mises stress (Eq. 5.9), Pa, of arrays of equal shape (computed in place).

    Eq. (5.9) in its expanded form, (1/2)((sx - sy)^2 + sx^2 + sy^2 + 6 txy^2)
    = sx^2 - sx sy + sy^2 + 3 txy^2 (risk.von_mises_plane_stress).
    """
    vm = sx * sx
    vm -= sx * sy
    vm += sy * sy
    vm += 3.0 * txy * txy
    np.sqrt(vm, out=vm)
    return vm
