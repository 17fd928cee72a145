"""The normal-pressure load option of hipfrac_core.femur.loads (issue 15, item 7)."""
import numpy as np
import pytest

from hipfrac_core.errors import InputError
from hipfrac_core.femur import fem, loads, material


@pytest.fixture(scope="module")
def setup(demo_assessment):
    fe = demo_assessment.fe["subject_specific"]
    model = fem.build_model(fe.mesh.nodes_m, fe.mesh.triangles)
    return demo_assessment, fe, model


@pytest.mark.parametrize("angle", [0.0, 15.0])
def test_resultant_is_the_prescribed_force_and_the_traction_is_normal(setup, angle):
    a, fe, model = setup
    kw = dict(case="subject-specific", impact_force_n=3000.0, joint_force_n=2000.0,
              lateral_direction=a.geometry.lateral_direction, thickness_m=fe.thickness_m, direction_angle_deg=angle)
    uni = loads.sideways_fall_loads(model, fe.mesh, **kw)
    nor = loads.sideways_fall_loads(model, fe.mesh, load_model="normal", **kw)
    np.testing.assert_allclose(model.resultant(nor.f)[:2], model.resultant(uni.f)[:2], rtol=1e-10, atol=1e-9)
    for surf, F in nor.forces_n.items():
        T, resid = loads.normal_pressure_tractions(fe.mesh, surf, F, thickness_m=fe.thickness_m)
        n = loads._inward_normals(fe.mesh, fe.mesh.boundary[surf])
        # normal: T x n = 0; compressive: T . n_in >= 0
        assert np.max(np.abs(T[:, 0] * n[:, 1] - T[:, 1] * n[:, 0])) <= 1e-9 * np.max(np.abs(T))
        assert np.all(np.sum(T * n, axis=1) >= 0)
        assert resid < 1e-9 * np.linalg.norm(F) and nor.residual_tangential_n[surf] == resid
    d = nor.to_dict()
    assert d["load_model"] == "normal" and set(d["residual_tangential_N"]) == {"trochanter", "head"}
    assert "load_model" not in uni.to_dict()  # the default FE JSON is unchanged


def test_normal_pressure_fe_is_in_equilibrium(setup):
    a, fe, model = setup
    K = fem.stiffness_matrix(model, fe.youngs_modulus_pa, nu=material.POISSON_RATIO, thickness_m=fe.thickness_m)
    s = loads.sideways_fall_loads(model, fe.mesh, case="subject-specific", impact_force_n=3000.0, joint_force_n=2000.0,
                                  lateral_direction=a.geometry.lateral_direction, thickness_m=fe.thickness_m,
                                  load_model="normal")
    sol = fem.solve_linear(K, s.f, s.fixed_dofs)
    np.testing.assert_allclose(model.resultant(sol.reactions)[:2], -model.resultant(s.f)[:2], atol=1e-6)


def test_an_unreachable_direction_reports_its_residual(setup):
    a, fe, model = setup
    lat = np.asarray(a.geometry.lateral_direction, float)
    # pulling the trochanter laterally cannot be done by a compressive pressure on its lateral face
    with pytest.raises(InputError, match="no compressive normal pressure"):
        loads.normal_pressure_tractions(fe.mesh, "trochanter", 3000.0 * lat, thickness_m=fe.thickness_m)
    perp = np.array([-lat[1], lat[0]])
    # along the surface (85 deg from its mean normal): pushable only partly -- the rest is reported
    F = 3000.0 * (-lat * np.cos(np.radians(85)) + perp * np.sin(np.radians(85)))
    T, resid = loads.normal_pressure_tractions(fe.mesh, "trochanter", F, thickness_m=fe.thickness_m)
    L = np.linalg.norm(np.diff(fe.mesh.nodes_m[fe.mesh.boundary["trochanter"]], axis=1)[:, 0], axis=1)
    R = (T * L[:, None]).sum(0) * fe.thickness_m
    d = F / np.linalg.norm(F)
    assert R @ d == pytest.approx(3000.0, rel=1e-9)
    assert resid == pytest.approx(abs(R @ np.array([-d[1], d[0]])), rel=1e-9, abs=1e-9)


def test_p2_is_refused(setup):
    a, fe, _ = setup
    m2 = fem.build_model(fe.mesh.nodes_m, fe.mesh.triangles, element="p2")
    with pytest.raises(InputError, match="P1"):
        loads.sideways_fall_loads(m2, fe.mesh, case="fixed-head", impact_force_n=1.0, joint_force_n=None,
                                  lateral_direction=(1, 0), thickness_m=0.02, load_model="normal")
