"""Plane-stress linear elasticity with P1 or P2 triangles (thesis Sections 5.2-5.3).

Assembly uses scikit-fem: ``K = t * integral(sigma(u) : eps(v)) dA`` with the
plane-stress law of Eq. (5.7) and a per-element Young's modulus, which for
P1 triangles is exactly Eq. (5.6), ``K_e = integral(B^T D B) dV_e``, with
``dV = t dA``.  P1 is the thesis's element (Fig. 5.3); P2 is offered because
P1 triangles are stiff in bending.  Units: nodes in m, E in Pa, thickness in
m, tractions in Pa, forces in N, displacements in m.

A 1 mm square of two triangles pulled by 1 MPa (E = 1 GPa, nu = 0): the
right edge moves sigma / E * L = 1e-6 m.

>>> nodes = np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) * 1e-3
>>> model = build_model(nodes, [[0, 1, 2], [0, 2, 3]])
>>> K = stiffness_matrix(model, 1e9, nu=0.0, thickness_m=1e-3)
>>> f = traction_load(model, model.facets_of([[1, 2]]), (1e6, 0.0), thickness_m=1e-3)
>>> fixed = np.r_[model.dofs_on(model.facets_of([[3, 0]]), (0,)), 1]  # u_x = 0 left, u_y = 0 at origin
>>> sol = solve_linear(K, f, fixed)
>>> [round(float(v) * 1e6, 9) for v in sol.u[[2, 4]]]  # u_x of vertices 1 and 2, in um
[1.0, 1.0]
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu, spsolve
from skfem import Basis, BilinearForm, ElementTriP1, ElementTriP2, ElementVector, FacetBasis, LinearForm, MeshTri, asm
from skfem.helpers import ddot, eye, sym_grad, trace

from hipfrac_core.errors import InputError

__all__ = [
    "p1_strain_displacement",
    "ELEMENTS",
    "PlaneStressModel",
    "Solution",
    "StressField",
    "build_model",
    "plane_stress_matrix",
    "plane_stress_sigma",
    "stiffness_matrix",
    "p1_stiffness",
    "traction_load",
    "ConstrainedSolver",
    "solve_linear",
    "stress_field",
]

ELEMENTS = ("p1", "p2")


@dataclass(frozen=True)
class PlaneStressModel:
    """A mesh with its scikit-fem bases.

    ``basis`` integrates the stiffness exactly for piecewise-constant E
    (1 point for P1, 3 for P2); ``post`` is a richer rule used for stresses
    and the FRI integral (1 point for P1, where stress is constant; 6 for P2).
    """

    mesh: MeshTri
    element: str
    basis: Basis
    post: Basis

    @property
    def n_dofs(self) -> int:
        return int(self.basis.N)

    @property
    def n_nodes(self) -> int:
        """FE nodes (vertices, plus edge midpoints for P2)."""
        return self.n_dofs // 2

    def facets_of(self, edges) -> np.ndarray:
        """scikit-fem facet indices of boundary edges given as (k, 2) vertex pairs."""
        e = np.sort(np.asarray(edges, dtype=np.int64).reshape(-1, 2), axis=1)
        f = np.sort(self.mesh.facets.T.astype(np.int64), axis=1)
        n = int(self.mesh.p.shape[1])
        keys = f[:, 0] * n + f[:, 1]
        order = np.argsort(keys)
        want = e[:, 0] * n + e[:, 1]
        pos = np.searchsorted(keys[order], want)
        pos = np.minimum(pos, len(order) - 1)
        hit = keys[order][pos] == want
        if not hit.all():
            raise ValueError(f"{int((~hit).sum())} of {len(e)} edges are not facets of the mesh")
        return order[pos]

    def component_dofs(self, c: int) -> np.ndarray:
        """All dof indices of displacement component c (0 = x, 1 = y)."""
        parts = [self.basis.nodal_dofs[c]]
        if self.basis.facet_dofs.size:
            parts.append(self.basis.facet_dofs[c])
        return np.concatenate(parts)

    def resultant(self, f) -> np.ndarray:
        """(Fx, Fy, Mz about the origin) of a nodal force vector (N, N m).

        Exact for consistent loads: x and y lie in the P1/P2 spaces."""
        f = np.asarray(f, float)
        ix, iy = self.component_dofs(0), self.component_dofs(1)
        X = self.basis.doflocs
        return np.array([f[ix].sum(), f[iy].sum(), (X[0, iy] * f[iy]).sum() - (X[1, ix] * f[ix]).sum()])

    def dofs_on(self, facets, components=(0, 1)) -> np.ndarray:
        """Global dof indices of the given displacement components on facets."""
        d = self.basis.get_dofs(facets=np.asarray(facets))
        return np.unique(np.concatenate([d.all(f"u^{c + 1}") for c in components]))


def build_model(nodes_m, triangles, *, element: str = "p1") -> PlaneStressModel:
    """Wrap nodes (n, 2) in m and triangles (m, 3) into a :class:`PlaneStressModel`."""
    if element not in ELEMENTS:
        raise InputError(f"element must be one of {ELEMENTS}, got {element!r}")
    mesh = MeshTri(np.ascontiguousarray(np.asarray(nodes_m, float).T),
                   np.ascontiguousarray(np.asarray(triangles, np.int64).T))
    if element == "p1":
        e = ElementVector(ElementTriP1())
        basis = Basis(mesh, e, intorder=1)
        post = basis
    else:
        e = ElementVector(ElementTriP2())
        basis = Basis(mesh, e, intorder=2)
        post = Basis(mesh, e, intorder=4)
    return PlaneStressModel(mesh, element, basis, post)


def plane_stress_matrix(nu: float) -> np.ndarray:
    """D / E of Eq. (5.7), (3, 3), acting on (eps_xx, eps_yy, gamma_xy) (engineering shear strain).

    >>> plane_stress_matrix(0.0).tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.5]]
    """
    return np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, (1.0 - nu) / 2.0]]) / (1.0 - nu**2)


def plane_stress_sigma(eps, E, nu):
    """Stress tensor from strain tensor, plane stress (Eq. 5.7):
    sigma = E/(1-nu^2) [(1-nu) eps + nu tr(eps) I]."""
    return E / (1.0 - nu**2) * ((1.0 - nu) * eps + nu * eye(trace(eps), 2))


@BilinearForm
def _elasticity(u, v, w):
    return w["t"] * ddot(plane_stress_sigma(sym_grad(u), w["E"], w["nu"]), sym_grad(v))


def stiffness_matrix(model: PlaneStressModel, E_pa, *, nu: float, thickness_m: float,
                     backend: str = "auto") -> sp.csr_matrix:
    """Global stiffness (N/m); ``E_pa`` scalar or per element (m,).

    ``backend="auto"`` uses the closed-form P1 assembly (:func:`p1_stiffness`,
    Eqs. 5.4-5.6) for P1 and scikit-fem otherwise; ``"skfem"`` forces
    scikit-fem (the two agree to round-off, see the tests).
    """
    nel = model.mesh.t.shape[1]
    E = np.broadcast_to(np.asarray(E_pa, float), (nel,))
    if not np.all(np.isfinite(E) & (E > 0)):
        raise ValueError("Young's modulus must be positive and finite in every element")
    if model.element == "p1" and backend == "auto":
        return p1_stiffness(model.mesh.p.T, model.mesh.t.T, E, nu=nu, thickness_m=thickness_m)
    Eq = np.repeat(E[:, None], model.basis.X.shape[1], axis=1)
    return asm(_elasticity, model.basis, E=Eq, nu=float(nu), t=float(thickness_m)).tocsr()


def p1_strain_displacement(nodes_m, triangles) -> tuple[np.ndarray, np.ndarray]:
    """Strain-displacement matrices of 3-node triangles, eps_e = B_e u_e (Eqs. 5.4-5.5).

    Parameters
    ----------
    nodes_m : (n, 2) array of float
        Node coordinates, m.
    triangles : (m, 3) array of int
        Vertex indices per element (counter-clockwise).

    Returns
    -------
    B : (m, 3, 6) array of float
        Rows (eps_x, eps_y, gamma_xy), 1/m; dofs (2i, 2i+1) = (u_x, u_y) of vertex i.
    two_area : (m,) array of float
        Twice each element's signed area, m^2.
    """
    p = np.asarray(nodes_m, float)[np.asarray(triangles)]  # (m, 3, 2)
    x, y = p[..., 0], p[..., 1]
    # Eq. (5.4): dN_i/dx = (y_j - y_k) / 2A, dN_i/dy = (x_k - x_j) / 2A, (i, j, k) cyclic
    b = np.stack([y[:, 1] - y[:, 2], y[:, 2] - y[:, 0], y[:, 0] - y[:, 1]], 1)
    c = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], 1)
    twoA = x[:, 0] * b[:, 0] + x[:, 1] * b[:, 1] + x[:, 2] * b[:, 2]
    B = np.zeros((len(p), 3, 6))  # Eq. (5.5)
    B[:, 0, 0::2] = b
    B[:, 1, 1::2] = c
    B[:, 2, 0::2] = c
    B[:, 2, 1::2] = b
    B /= twoA[:, None, None]
    return B, twoA


def p1_stiffness(nodes_m, triangles, E_pa, *, nu: float, thickness_m: float) -> sp.csr_matrix:
    """Vectorised 3-node-triangle stiffness, K_e = t A B^T D B (Eqs. 5.4-5.7).

    Dof numbering as scikit-fem's ElementVector(ElementTriP1): (2i, 2i+1)
    are (u_x, u_y) of vertex i.
    """
    B, twoA = p1_strain_displacement(nodes_m, triangles)
    nel = len(B)
    D0 = plane_stress_matrix(nu)  # Eq. (5.7) / E
    scale = np.broadcast_to(np.asarray(E_pa, float), (nel,)) * thickness_m * 0.5 * np.abs(twoA)
    Ke = np.matmul(B.transpose(0, 2, 1), D0 @ B) * scale[:, None, None]  # Eq. (5.6)
    t = np.asarray(triangles, np.int64)
    dofs = np.empty((nel, 6), dtype=np.int64)
    dofs[:, 0::2] = 2 * t
    dofs[:, 1::2] = 2 * t + 1
    rows = np.repeat(dofs, 6, axis=1).ravel()
    cols = np.tile(dofs, (1, 6)).ravel()
    n = 2 * len(nodes_m)
    return sp.csr_matrix((Ke.ravel(), (rows, cols)), shape=(n, n))


def traction_load(model: PlaneStressModel, facets, traction, *, thickness_m: float) -> np.ndarray:
    """Load vector (N) of a surface traction on boundary facets.

    ``traction`` is a constant (tx, ty) in Pa or a callable ``f(x) -> (tx,
    ty)`` of the quadrature points x (2, ...) in m.  The force on a facet of
    length l is ``traction * l * thickness``.
    """
    fb = FacetBasis(model.mesh, model.basis.elem, facets=np.asarray(facets),
                    intorder=2 * (1 if model.element == "p1" else 2) + 2)
    if callable(traction):
        fn = traction
    else:
        tx, ty = (float(v) for v in traction)
        fn = lambda x: (tx + 0 * x[0], ty + 0 * x[0])  # noqa: E731

    @LinearForm
    def _load(v, w):
        gx, gy = fn(w.x)
        return w["t"] * (gx * v[0] + gy * v[1])

    return asm(_load, fb, t=float(thickness_m))


@dataclass(frozen=True)
class Solution:
    """Displacements u (N dofs, m), reactions K u - f (N) and the load f (N)."""

    u: np.ndarray
    reactions: np.ndarray
    f: np.ndarray
    fixed: np.ndarray
    strain_energy_j: float


class ConstrainedSolver:
    """K u = f with u prescribed on a set of dofs, for any number of load vectors (sparse direct, SuperLU).

    The reduced stiffness K_II of a constraint set (I the free dofs) is
    factorised once, on the first load vector with that set, and kept: the
    load cases of one femur (Section 5.4) share a stiffness matrix, and the
    three fixed-head ones also their constraints, so their solves cost a
    forward and back substitution each.  ``splu(K_II).solve(b)`` runs the
    same SuperLU factorisation and triangular solves as
    ``spsolve(K_II, b)`` (default column ordering, COLAMD), so the
    displacements are bitwise those of a fresh :func:`spsolve`
    (tests/femur/test_fe_shared.py).  Thread-safe: concurrent solves of one
    constraint set factorise it once.
    """

    def __init__(self, K) -> None:
        self.K = sp.csr_matrix(K)
        self._parts: dict[bytes, tuple] = {}
        self._lock = threading.Lock()

    def factorise(self, fixed_dofs) -> None:
        """Factorise the reduced stiffness of the constraint set ``fixed_dofs`` now (before a load is known)."""
        self._factor(np.unique(np.asarray(fixed_dofs, dtype=np.int64)))

    def _factor(self, D: np.ndarray) -> tuple:
        """(I, K_ID, LU of K_II, or K_II itself when singular) of the constrained dofs ``D`` (sorted, unique)."""
        key = D.tobytes()
        with self._lock:
            parts = self._parts.get(key)
            if parts is None:
                free = np.ones(self.K.shape[0], dtype=bool)
                free[D] = False
                I = np.flatnonzero(free)
                KI = self.K[I]
                A = KI[:, I].tocsc()
                try:
                    lu = splu(A)
                except RuntimeError:  # exactly singular: spsolve's answer (a warning and NaN) is kept
                    lu = None
                parts = (I, KI[:, D], A if lu is None else lu)
                self._parts[key] = parts
        return parts

    def solve(self, f, fixed_dofs, fixed_values=None) -> Solution:
        """Displacements (m) and reactions (N) of the load ``f`` (N) with u[fixed_dofs] = fixed_values (m, default 0)."""
        K = self.K
        N = K.shape[0]
        D = np.unique(np.asarray(fixed_dofs, dtype=np.int64))
        if len(D) == 0:
            raise ValueError("no constrained dofs: the model is a free body (rigid motions are not fixed)")
        x = np.zeros(N)
        if fixed_values is not None:
            vals = np.zeros(N)
            vals[np.asarray(fixed_dofs, dtype=np.int64)] = fixed_values
            x[D] = vals[D]
        f = np.asarray(f, float)
        I, KID, lu = self._factor(D)
        rhs = f[I] - KID @ x[D]
        x[I] = lu.solve(rhs) if not sp.issparse(lu) else spsolve(lu, rhs)
        r = K @ x - f
        return Solution(u=x, reactions=r, f=f, fixed=D, strain_energy_j=0.5 * float(x @ (K @ x)))


def solve_linear(K, f, fixed_dofs, fixed_values=None) -> Solution:
    """Solve K u = f with u[fixed] = fixed_values (sparse direct, SuperLU); see :class:`ConstrainedSolver`."""
    return ConstrainedSolver(K).solve(f, fixed_dofs, fixed_values)


@dataclass(frozen=True)
class StressField:
    """Stresses (Pa) at the quadrature points of ``model.post``, shape (m, nq); dx: weights (m^2)."""

    sx: np.ndarray
    sy: np.ndarray
    txy: np.ndarray
    dx: np.ndarray
    points_m: np.ndarray  # (2, m, nq)


def stress_field(model: PlaneStressModel, u, E_pa, *, nu: float) -> StressField:
    """Stresses from displacements (Eq. 5.6 eps = B U, then Eq. 5.7)."""
    G = model.post.interpolate(u).grad  # (2, 2, m, nq): G[i, j] = d u_i / d x_j
    nel, _nq = G.shape[2], G.shape[3]
    E = np.broadcast_to(np.asarray(E_pa, float), (nel,))[:, None]
    eps = np.stack([G[0, 0], G[1, 1], G[0, 1] + G[1, 0]])  # (eps_xx, eps_yy, gamma_xy), (3, m, nq)
    sig = E * np.einsum("ij,jmq->imq", plane_stress_matrix(nu), eps)  # Eq. (5.7), same D as the stiffness
    return StressField(
        sx=sig[0], sy=sig[1], txy=sig[2],
        dx=np.asarray(model.post.dx), points_m=np.asarray(model.post.global_coordinates()),
    )
