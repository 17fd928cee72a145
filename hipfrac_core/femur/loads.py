"""Load and boundary conditions of a sideways fall (thesis Section 5.4, Fig. 5.6).

Two cases:

``"subject-specific"``
    Impact force on the greater-trochanter surface and joint force on the
    femoral-head surface, both evenly distributed; distal shaft cut fully
    constrained (u = 0).
``"fixed-head"`` (the thesis's non-subject-specific case)
    Impact force on the trochanter; head surface constrained in the
    image-horizontal direction (u_x = 0, "horizontal direction of the
    coronal plane"); distal shaft fully constrained.

Directions (errata, "Force directions"): the ground pushes the greater
trochanter *medially*, i.e. along ``-geometry.lateral_direction`` in the
image plane; the acetabulum pushes the head the other way, along
``+lateral_direction`` (in a sideways fall the pelvis keeps moving towards
the ground, so the joint force opposes the impact), with the magnitude the
body level computed.

"Evenly distributed pressure" is applied as a uniform surface traction of
fixed direction: a force F (N) on a surface of length L (m, along the
contour) in a model of thickness t (m) becomes the traction F / (L t) (Pa)
along the force direction, so the resultant is exactly F in that
direction (a normal pressure on a curved surface would not be).

Direction angle (fall ensembles, :mod:`hipfrac_core.ensemble`):
``direction_angle_deg`` rotates both forces in the image plane by the angle
of the ground force from the FE model's horizontal; positive turns the
impact force from medial towards the distal shaft (the ground normal when
the shaft lies inclined with its distal end raised, as in the sideways-fall
set-ups of Courtney et al. 1994, 10 deg, and Keyak et al. 2001, 0-30 deg).
0 (default) is the thesis's medial force.  Being linear, the load vector of
a force (Fx, Fy) is Fx f_x + Fy f_y with :func:`unit_load_vectors`.

Normal pressure (``load_model="normal"``, P1 only; default ``"uniform"``, the
traction above): a pressure normal to the surface over the contact arc,
p(s) = p0 max(0, n_in(s) . e) -- the contact of a rigid plane pushing along
e, zero where the surface faces away -- with n_in the inward normal of each
boundary edge, traction p n_in.  Its resultant p0 t sum_e max(0, n_in . e)
n_in l_e is not along e on an asymmetric arc, so e is turned (root of the
resultant's component across the prescribed direction, scipy brentq over
+-80 deg) until the resultant points along the prescribed force, and p0 is
scaled to its magnitude.  What cannot be matched (no compressive pressure on
that arc gives the direction) is reported per surface as
``residual_tangential_n``: the resultant's component across the prescribed
direction, N (0 to rounding when matched).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hipfrac_core.errors import InputError
from hipfrac_core.femur.fem import PlaneStressModel, traction_load
from hipfrac_core.femur.mesh import FemurMesh

__all__ = ["CASES", "LOAD_MODELS", "LoadSetup", "force_to_traction_pa", "sideways_fall_loads", "fall_directions",
           "unit_load_vectors", "fixed_dofs", "normal_pressure_tractions", "normal_pressure_load",
           "surface_inward_normals", "p1_edge_load"]

CASES = ("subject-specific", "fixed-head")
LOAD_MODELS = ("uniform", "normal")


def force_to_traction_pa(force_n: float, length_m: float, thickness_m: float) -> float:
    """Uniform traction (Pa) carrying ``force_n`` over a surface ``length_m`` x ``thickness_m``.

    >>> force_to_traction_pa(3000.0, 0.03, 0.025)
    4000000.0
    """
    if not (length_m > 0 and thickness_m > 0):
        raise ValueError(f"surface length and thickness must be positive, got {length_m!r} m, {thickness_m!r} m")
    return float(force_n) / (float(length_m) * float(thickness_m))


@dataclass(frozen=True)
class LoadSetup:
    """Assembled loads (N per dof), constrained dofs and what was applied.

    ``forces_n`` maps surface -> applied force vector (N, image axes);
    ``traction_pa`` maps surface -> traction magnitude (Pa).
    """

    case: str
    f: np.ndarray
    fixed_dofs: np.ndarray
    forces_n: dict
    traction_pa: dict
    surface_length_m: dict
    load_model: str = "uniform"
    residual_tangential_n: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "case": self.case,
            "forces_N": {k: [float(v[0]), float(v[1])] for k, v in self.forces_n.items()},
            "traction_MPa": {k: v * 1e-6 for k, v in self.traction_pa.items()},
            "surface_length_mm": {k: v * 1e3 for k, v in self.surface_length_m.items()},
            "constraints": ("distal: u=0" if self.case == "subject-specific"
                            else "distal: u=0; head: u_x=0 (image horizontal)"),
            **({"load_model": self.load_model, "residual_tangential_N": dict(self.residual_tangential_n)}
               if self.load_model != "uniform" else {}),
        }


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float).reshape(2)
    n = np.linalg.norm(v)
    if not (np.isfinite(n) and n > 0):
        raise ValueError(f"lateral_direction must be a non-zero 2-vector, got {v.tolist()}")
    return v / n


def p1_edge_load(n_dofs: int, nodes_m, edges, traction, thickness_m: float) -> np.ndarray:
    """Consistent P1 load (N per dof) of a traction constant on each edge: each edge end gets T * l * t / 2.

    ``traction`` (2,) for all edges or (k, 2) per edge, Pa; ``nodes_m`` m; ``thickness_m`` m."""
    e = np.asarray(edges, np.int64)
    half = 0.5 * thickness_m * np.linalg.norm(nodes_m[e[:, 1]] - nodes_m[e[:, 0]], axis=1)
    T = np.broadcast_to(np.asarray(traction, float), (len(e), 2))
    f = np.zeros(n_dofs)
    for c in (0, 1):
        np.add.at(f, 2 * e[:, 0] + c, T[:, c] * half)
        np.add.at(f, 2 * e[:, 1] + c, T[:, c] * half)
    return f


def fall_directions(mesh: FemurMesh, lateral_direction, direction_angle_deg: float = 0.0):
    """Unit directions (image axes) of the impact force and of the joint force.

    The impact force is ``-lateral`` turned by ``direction_angle_deg``
    towards the distal surface (the side of the trochanter's normal line on
    which the distal cut lies); the joint force is its opposite.

    Returns ``(impact_dir, joint_dir)``, each a (2,) unit vector.
    """
    lat = _unit(lateral_direction)
    perp = np.array([-lat[1], lat[0]])
    troch = mesh.nodes_m[np.unique(mesh.boundary["trochanter"])].mean(axis=0)
    dist = mesh.nodes_m[np.unique(mesh.boundary["distal"])].mean(axis=0)
    if float(np.dot(dist - troch, perp)) < 0:
        perp = -perp
    a = np.radians(float(direction_angle_deg))
    imp = -lat * np.cos(a) + perp * np.sin(a)
    return imp, -imp


def unit_load_vectors(model: PlaneStressModel, mesh: FemurMesh, surface: str, *, thickness_m: float,
                      closed_form_p1: bool = True) -> np.ndarray:
    """Load vectors (2, n_dofs) of a 1 N force along image x and along image y spread evenly on ``surface``.

    The traction is 1 N / (L t) (Pa) along the axis, the same construction
    as :func:`sideways_fall_loads`, so a force (Fx, Fy) loads Fx f[0] + Fy f[1].
    """
    L = mesh.surface_length_m(surface)
    out = np.zeros((2, model.n_dofs))
    for c in (0, 1):
        T = np.zeros(2)
        T[c] = force_to_traction_pa(1.0, L, thickness_m)
        if closed_form_p1 and model.element == "p1":
            out[c] = p1_edge_load(model.n_dofs, mesh.nodes_m, mesh.boundary[surface], T, thickness_m)
        else:
            out[c] = traction_load(model, model.facets_of(mesh.boundary[surface]), T, thickness_m=thickness_m)
    return out


def fixed_dofs(model: PlaneStressModel, mesh: FemurMesh, case: str, *, closed_form_p1: bool = True) -> np.ndarray:
    """Constrained dofs of ``case``: distal u = 0; fixed-head also head u_x = 0 (image horizontal)."""
    if case not in CASES:
        raise InputError(f"case must be one of {CASES}, got {case!r}")
    if closed_form_p1 and model.element == "p1":
        dn, hn = np.unique(mesh.boundary["distal"]), np.unique(mesh.boundary["head"])
        fixed = [2 * dn, 2 * dn + 1] + ([2 * hn] if case == "fixed-head" else [])
    else:
        fixed = [model.dofs_on(model.facets_of(mesh.boundary["distal"]), (0, 1))]
        if case == "fixed-head":
            fixed.append(model.dofs_on(model.facets_of(mesh.boundary["head"]), (0,)))
    return np.unique(np.concatenate(fixed))


def _inward_normals(mesh: FemurMesh, edges) -> np.ndarray:
    """(k, 2) unit normals of boundary edges pointing into the element that owns each edge."""
    e = np.asarray(edges, np.int64)
    tri = np.asarray(mesh.triangles, np.int64)
    key = {}
    for t_idx, t in enumerate(tri):
        for a, b, c in ((t[0], t[1], t[2]), (t[1], t[2], t[0]), (t[2], t[0], t[1])):
            key[(min(a, b), max(a, b))] = c
    X = mesh.nodes_m
    d = X[e[:, 1]] - X[e[:, 0]]
    n = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1)[:, None]
    third = np.array([key[(min(a, b), max(a, b))] for a, b in e])
    mid = 0.5 * (X[e[:, 0]] + X[e[:, 1]])
    flip = np.sum((X[third] - mid) * n, axis=1) < 0
    n[flip] *= -1
    return n


def surface_inward_normals(mesh: FemurMesh, surface: str) -> np.ndarray:
    """(k, 2) unit inward normals of the boundary edges of ``surface`` (for :func:`normal_pressure_tractions`)."""
    return _inward_normals(mesh, mesh.boundary[surface])


def normal_pressure_tractions(mesh: FemurMesh, surface: str, force_n, *, thickness_m: float,
                              inward_normals: np.ndarray | None = None):
    """Per-edge tractions (k, 2) in Pa of a normal pressure whose resultant is ``force_n`` (module docstring).

    Parameters
    ----------
    mesh : FemurMesh
    surface : {"trochanter", "head"}
    force_n : (2,) array
        Prescribed resultant, N (image axes).
    thickness_m : float
        Model thickness, m.
    inward_normals : (k, 2) array, optional
        The surface's inward edge normals (:func:`surface_inward_normals`);
        given by callers that load one surface many times (the fall
        ensemble), which saves finding each edge's element again (the
        dominant cost of a call).  Default: computed here.

    Returns
    -------
    tractions : (k, 2) ndarray
        Pa, one per boundary edge of ``surface``.
    residual_tangential_n : float
        The resultant's component across the prescribed direction, N.
    """
    from scipy.optimize import brentq

    F = np.asarray(force_n, float).reshape(2)
    mag = float(np.linalg.norm(F))
    edges = mesh.boundary[surface]
    if mag == 0:
        return np.zeros((len(edges), 2)), 0.0
    d = F / mag
    dp = np.array([-d[1], d[0]])
    n = _inward_normals(mesh, edges) if inward_normals is None else np.asarray(inward_normals, float)
    if n.shape != (len(edges), 2):
        raise ValueError(f"inward_normals must be ({len(edges)}, 2) for the {surface} surface, got {n.shape}")
    X = mesh.nodes_m
    le = np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1)

    def resultant(theta):
        e = np.cos(theta) * d + np.sin(theta) * dp
        w = np.maximum(0.0, n @ e)
        return (w * le) @ n * thickness_m, w

    def phi(theta):
        """Angle of the resultant from the prescribed direction, rad."""
        R, _ = resultant(theta)
        return float(np.arctan2(R @ dp, R @ d))

    lim = np.radians(80.0)
    grid = np.linspace(-lim, lim, 33)
    # the 33 grid directions at once (one product instead of 33 calls: the ensemble loads many members)
    E_grid = np.cos(grid)[:, None] * d + np.sin(grid)[:, None] * dp
    R_grid = (np.maximum(0.0, n @ E_grid.T) * le[:, None]).T @ n * thickness_m
    ok = R_grid @ d > 0
    if not ok.any():
        raise InputError(f"no compressive normal pressure on the {surface} surface pushes along {d.tolist()}")
    ph = np.arctan2(R_grid @ dp, R_grid @ d)
    cand = np.flatnonzero(np.where(ok, np.abs(ph), np.inf) == np.min(np.where(ok, np.abs(ph), np.inf)))
    theta = float(grid[cand[0]])
    # a sign change of phi between two neighbours that both push along d: the exact direction
    sc = np.flatnonzero(ok[:-1] & ok[1:] & (np.sign(ph[:-1]) * np.sign(ph[1:]) <= 0))
    if sc.size:
        i = sc[np.argmin(np.abs(grid[sc]))]
        theta = brentq(phi, grid[i], grid[i + 1], xtol=1e-14) if ph[i] != 0 else float(grid[i])
    R, w = resultant(theta)
    along = float(R @ d)
    p0 = mag / along
    return (p0 * w)[:, None] * n, abs(p0 * float(R @ dp))


def normal_pressure_load(model: PlaneStressModel, mesh: FemurMesh, surface: str, force_n, *, thickness_m: float,
                         inward_normals: np.ndarray | None = None):
    """Load vector (n_dofs,) in N of a normal pressure on ``surface`` with resultant ``force_n`` (N, (2,)), P1.

    The one construction of the normal-pressure load (module docstring):
    :func:`sideways_fall_loads` calls it for the single fall, the fall
    ensemble (:mod:`hipfrac_core.ensemble.superposition`) for each member's
    direction.  ``inward_normals`` as in :func:`normal_pressure_tractions`.

    Returns ``(f, tractions_pa, residual_tangential_n)``.
    """
    if model.element != "p1":
        raise InputError("the normal-pressure load is implemented for P1 elements only")
    T, resid = normal_pressure_tractions(mesh, surface, force_n, thickness_m=thickness_m,
                                         inward_normals=inward_normals)
    return p1_edge_load(model.n_dofs, mesh.nodes_m, mesh.boundary[surface], T, thickness_m), T, resid


def sideways_fall_loads(model: PlaneStressModel, mesh: FemurMesh, *, case: str, impact_force_n: float,
                        joint_force_n: float | None, lateral_direction, thickness_m: float,
                        closed_form_p1: bool = True, direction_angle_deg: float = 0.0,
                        load_model: str = "uniform") -> LoadSetup:
    """Loads and constraints of ``case`` (see module docstring); forces in N.

    For P1 the consistent loads and constrained dofs are formed directly from
    the boundary edges (``closed_form_p1``, faster); otherwise through
    scikit-fem facet bases.  Both give the same vector (tested).
    ``direction_angle_deg`` turns both forces (module docstring; 0 = medial).
    ``load_model``: "uniform" (traction of fixed direction, the default) or
    "normal" (normal pressure with the prescribed resultant, P1 only).
    """
    if load_model not in ("uniform", "normal"):
        raise InputError(f"the load model must be 'uniform' or 'normal', got {load_model!r}")
    if load_model == "normal" and model.element != "p1":
        raise InputError("the normal-pressure load is implemented for P1 elements only")
    if case not in CASES:
        raise InputError(f"case must be one of {CASES}, got {case!r}")
    if not (np.isfinite(impact_force_n) and impact_force_n >= 0):
        raise InputError(f"impact force must be a non-negative number of newtons, got {impact_force_n!r}")
    lat = _unit(lateral_direction)
    if direction_angle_deg:
        lat = -fall_directions(mesh, lat, direction_angle_deg)[0]
    fast = closed_form_p1 and model.element == "p1"
    facets = {} if fast else {k: model.facets_of(mesh.boundary[k]) for k in ("trochanter", "head", "distal")}
    lengths = {k: mesh.surface_length_m(k) for k in ("trochanter", "head", "distal")}
    forces = {"trochanter": -lat * float(impact_force_n)}
    if case == "subject-specific":
        if joint_force_n is None:
            raise InputError("the subject-specific case needs the joint force (joint_force_n, N) from the body level")
        if not (np.isfinite(joint_force_n) and joint_force_n >= 0):
            raise InputError(f"joint force must be a non-negative number of newtons, got {joint_force_n!r}")
        forces["head"] = lat * float(joint_force_n)
    f = np.zeros(model.n_dofs)
    traction = {}
    residual = {}
    for surf, F in forces.items():
        p = force_to_traction_pa(float(np.linalg.norm(F)), lengths[surf], thickness_m)
        traction[surf] = p
        if load_model == "normal":
            f_s, T, residual[surf] = normal_pressure_load(model, mesh, surf, F, thickness_m=thickness_m)
            traction[surf] = float(np.max(np.linalg.norm(T, axis=1)))  # peak pressure, Pa
            f += f_s
            continue
        if p > 0:
            T = p * F / np.linalg.norm(F)
            if fast:
                f += p1_edge_load(model.n_dofs, mesh.nodes_m, mesh.boundary[surf], T, thickness_m)
            else:
                f += traction_load(model, facets[surf], T, thickness_m=thickness_m)
    if fast:
        dn, hn = np.unique(mesh.boundary["distal"]), np.unique(mesh.boundary["head"])
        fixed = [2 * dn, 2 * dn + 1] + ([2 * hn] if case == "fixed-head" else [])
    else:
        fixed = [model.dofs_on(facets["distal"], (0, 1))]
        if case == "fixed-head":
            fixed.append(model.dofs_on(facets["head"], (0,)))
    return LoadSetup(case=case, f=f, fixed_dofs=np.unique(np.concatenate(fixed)), forces_n=forces,
                     traction_pa=traction, surface_length_m=lengths, load_model=load_model,
                     residual_tangential_n=residual)
