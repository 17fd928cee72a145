"""The load cases of one femur share their FE work and get bitwise the results of separate solves (issue 25).

:class:`hipfrac_core.femur.analysis.FEWorkspace` builds the aBMD map, mesh,
material and stiffness once and :class:`hipfrac_core.femur.fem.ConstrainedSolver`
factorises the stiffness once per constraint set.  Sharing must not change a
single bit: every load case computed through one workspace equals the same
case computed alone, and the factorised solve equals a fresh ``spsolve``.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from hipfrac_core.femur import fem
from hipfrac_core.femur.analysis import FEWorkspace, run_femur_fe
from hipfrac_core.femur.segmentation import segment_femur
from hipfrac_core.phantoms.hip import make_hip_phantom

#: (case, impact force N, joint force N): the assessment's four load cases have two constraint sets.
CASES = (("subject-specific", 3000.0, 2000.0), ("fixed-head", 3000.0, None), ("fixed-head", 3600.0, None),
         ("fixed-head", 2500.0, None))

ARRAYS = ("von_mises_pa", "von_mises_qp_pa", "youngs_modulus_pa", "yield_stress_pa", "abmd_g_cm2")


@pytest.fixture(scope="module")
def femur():
    ph = make_hip_phantom(seed=3)
    geom = segment_femur(ph.image)
    assert geom
    return ph.image, geom


def _same(a, b) -> None:
    """Bitwise equality of two FE results (all numbers of to_dict but the timings, and the arrays)."""
    da, db = a.to_dict(), b.to_dict()
    da.pop("timing_s")
    db.pop("timing_s")
    assert da == db
    for k in ARRAYS:
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert np.array_equal(a.loads.f, b.loads.f)
    assert a.strain_energy_j == b.strain_energy_j


@pytest.mark.parametrize("element", ["p1", "p2"])
def test_cases_through_one_workspace_equal_each_case_alone(femur, element):
    image, geom = femur
    ws = FEWorkspace()
    shared, mesh = [], None
    for case, f_imp, f_joint in CASES:
        r = run_femur_fe(image, geom, impact_force_n=f_imp, joint_force_n=f_joint, case=case, element=element,
                         neck_abmd_g_cm2=0.8, mesh=mesh, workspace=ws)
        mesh = r.mesh
        shared.append(r)
    for (case, f_imp, f_joint), r in zip(CASES, shared):
        alone = run_femur_fe(image, geom, impact_force_n=f_imp, joint_force_n=f_joint, case=case, element=element,
                             neck_abmd_g_cm2=0.8)
        _same(r, alone)
    # the cases did share: one mesh, one material, and a different load gives a different answer
    assert all(r.mesh is shared[0].mesh for r in shared)
    assert all(r.youngs_modulus_pa is shared[0].youngs_modulus_pa for r in shared)
    assert shared[2].max_von_mises_pa > shared[1].max_von_mises_pa


def test_a_workspace_does_not_mix_inputs(femur):
    """Another thickness through the same workspace builds its own material and stiffness (keys are the inputs)."""
    image, geom = femur
    ws = FEWorkspace()
    a = run_femur_fe(image, geom, impact_force_n=3000.0, case="fixed-head", thickness_m=0.03, workspace=ws)
    b = run_femur_fe(image, geom, impact_force_n=3000.0, case="fixed-head", thickness_m=0.04, workspace=ws)
    _same(b, run_femur_fe(image, geom, impact_force_n=3000.0, case="fixed-head", thickness_m=0.04))
    assert not np.array_equal(a.youngs_modulus_pa, b.youngs_modulus_pa)
    assert b.max_von_mises_pa < a.max_von_mises_pa  # a thicker femur carries the same force at lower stress


def test_factorised_solve_is_bitwise_spsolve(femur):
    """ConstrainedSolver (splu once, then triangular solves) gives exactly spsolve's displacements."""
    image, geom = femur
    r = run_femur_fe(image, geom, impact_force_n=3000.0, case="fixed-head", neck_abmd_g_cm2=0.8)
    model = fem.build_model(r.mesh.nodes_m, r.mesh.triangles)
    K = fem.stiffness_matrix(model, r.youngs_modulus_pa, nu=0.3, thickness_m=r.thickness_m)
    D = r.loads.fixed_dofs
    free = np.ones(K.shape[0], bool)
    free[D] = False
    solver = fem.ConstrainedSolver(K)
    rng = np.random.default_rng(0)
    for _ in range(3):  # the second and third reuse the factorisation
        f = rng.normal(size=K.shape[0])
        u = solver.solve(f, D).u
        Kc = sp.csr_matrix(K)
        ref = spsolve(Kc[free][:, free].tocsc(), f[free])
        assert np.array_equal(u[free], ref)
        assert np.all(u[D] == 0.0)


def test_singular_system_keeps_spsolve_answer():
    """A mechanism (one fixed dof of a free square): spsolve's warning and non-finite answer, not a crash."""
    nodes = np.array([[0, 0], [1, 0], [1, 1], [0, 1]]) * 1e-3
    model = fem.build_model(nodes, [[0, 1, 2], [0, 2, 3]])
    K = fem.stiffness_matrix(model, 1e9, nu=0.3, thickness_m=1e-3)
    f = np.zeros(K.shape[0])
    f[2] = 1.0
    with pytest.warns(Warning):
        sol = fem.solve_linear(K, f, [0])
    assert not np.all(np.isfinite(sol.u))
