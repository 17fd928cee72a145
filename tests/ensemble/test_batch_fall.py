"""Batched falls and impacts against the one-fall path (simulate_fall + run_body_level)."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hipfrac_core.body import _eom_generated as gen
from hipfrac_core.body import equations as eom
from hipfrac_core.body.batch_fall import (
    _ARRAY_FIELDS,
    FallBatch,
    impact_batch,
    kc_from_stt,
    simulate_falls,
    spring_damper_state,
    vectorised_dynamics,
)
from hipfrac_core.body.fall import FallOptions
from hipfrac_core.body.impact import impact_response
from hipfrac_core.body.level import BodyLevelOptions, run_body_level
from hipfrac_core.body.segments import thesis_subject
from hipfrac_core.units import G


def _options(n, seed=3):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append(FallOptions(
            alpha_deg=9.78 + 3 * rng.normal(), beta_deg=4.13 + rng.normal(), gamma_deg=12.7 + 2 * rng.normal(),
            alpha_rate_deg_s=46.9 + 5 * rng.normal(), beta_rate_deg_s=23.5 + 10 * rng.normal(),
            gamma_rate_deg_s=37.2 + 10 * rng.normal(), kappa_deg=abs(8 * rng.normal()),
            torques="stiffness" if i % 2 else "passive", stiffness_scale=0.5 + rng.random(),
            drop_height_m=(0.1 + 0.25 * rng.random()) if i % 6 == 5 else None))
    return out


def _batch(opts):
    cols = {k: np.array([np.nan if getattr(o, k) is None else getattr(o, k) for o in opts], float)
            for k in _ARRAY_FIELDS if k != "stiffness"}
    return FallBatch(**cols, stiffness=np.array([o.torques == "stiffness" for o in opts]))


@pytest.mark.parametrize("subject", ["thesis-1", "thesis-3"])
def test_batch_matches_simulate_fall_and_run_body_level(subject):
    body = thesis_subject(subject, stt_m=0.03)
    opts = _options(24)
    res = simulate_falls(body, _batch(opts))
    K, C = kc_from_stt(body.sex, np.full(len(opts), body.stt_m))
    imp = impact_batch(body, res, stiffness_n_per_m=K, damping_n_s_per_m=C)
    for i, o in enumerate(opts):
        lv = run_body_level(body, BodyLevelOptions(fall=o))
        assert res.termination[i] == lv.fall.termination
        assert abs(res.impact_time_s[i] - lv.fall.impact_time_s) < 1e-4
        assert res.impact_velocity_m_s[i] == pytest.approx(lv.impact_velocity_m_s, rel=1e-4)
        assert imp.effective_mass_kg[i] == pytest.approx(lv.effective_mass.total_kg, rel=1e-4)
        assert imp.stiffness_n_per_m[i] == pytest.approx(lv.stiffness_n_per_m, rel=1e-12)
        assert imp.peak_force_n[i] == pytest.approx(lv.peak_impact_force_n, rel=1e-4)
        assert imp.joint_force_at_peak_n[i] == pytest.approx(lv.joint_force_at_peak_n, rel=1e-4)


def test_angle_contact_and_per_member_steps():
    body = thesis_subject("thesis-2", stt_m=0.025)
    o = FallOptions(contact="angle")
    b = FallBatch.from_options(o, 3)
    b = FallBatch(**{**{k: getattr(b, k) for k in _ARRAY_FIELDS}, "kappa_deg": np.array([0.0, 5.0, 10.0])},
                  contact="angle")
    res = simulate_falls(body, b)
    from hipfrac_core.body.fall import simulate_fall

    for i, k in enumerate((0.0, 5.0, 10.0)):
        f = simulate_fall(body, o.replace(kappa_deg=k))
        assert abs(res.impact_time_s[i] - f.impact_time_s) < 1e-4
        assert res.impact_velocity_m_s[i] == pytest.approx(f.impact_velocity_m_s, rel=1e-4)


def test_vectorised_equations_are_the_generated_ones():
    body = thesis_subject("thesis-1")
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.5, 0.8, (7, 3))
    qd = rng.normal(size=(7, 3))
    kap = rng.uniform(0, 0.3, 7)
    p0 = eom.params_from_body(body, kappa_rad=0.0).as_tuple()
    p = tuple(kap if n == "kappa" else v for n, v in zip(eom.PARAM_NAMES, p0))
    H, rhs = vectorised_dynamics(p, q, qd)
    assert H.shape == (7, 3, 3) and rhs.shape == (7, 3)
    for i in range(7):
        pi = eom.params_from_body(body, kappa_rad=float(kap[i])).as_tuple()
        Hs, rs = gen.dynamics(pi, q[i].tolist(), qd[i].tolist())
        np.testing.assert_allclose(H[i], Hs, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(rhs[i], rs, rtol=1e-13, atol=1e-12)


def test_every_vectorised_function_equals_the_scalar_one_member_by_member():
    # every parameter differs per member (not only kappa), and members broadcast against scalars
    from hipfrac_core.body import _eom_vectorised_generated as vgen

    rng = np.random.default_rng(7)
    n = 9
    base = np.array(eom.params_from_body(thesis_subject("thesis-2"), kappa_rad=0.1).as_tuple())
    P = base[None, :] * rng.uniform(0.9, 1.1, (n, base.size))
    P[:, eom.PARAM_NAMES.index("kappa")] = rng.uniform(-0.3, 0.3, n)
    q = rng.uniform([-0.5, -0.6, -0.8], [1.4, 0.9, 1.4], (n, 3))
    qd = rng.uniform(-3, 3, (n, 3))
    pv = tuple(P.T)
    out = {
        "mass_matrix": vgen.mass_matrix(pv, q.T),
        "bias_vector": vgen.bias_vector(pv, q.T, qd.T),
        "gravity_vector": vgen.gravity_vector(pv, q.T),
        "energy": np.stack(vgen.energy(pv, q.T, qd.T), -1),
    }
    Hv, rv = vgen.dynamics(pv, q.T, qd.T)
    for i in range(n):
        pi, qi, qdi = tuple(P[i].tolist()), q[i].tolist(), qd[i].tolist()
        ref = {"mass_matrix": gen.mass_matrix(pi, qi), "bias_vector": gen.bias_vector(pi, qi, qdi),
               "gravity_vector": gen.gravity_vector(pi, qi), "energy": np.array(gen.energy(pi, qi, qdi))}
        for name, r in ref.items():
            np.testing.assert_allclose(out[name][i], r, rtol=1e-12, atol=1e-12, err_msg=name)
        Hs, rs = gen.dynamics(pi, qi, qdi)
        np.testing.assert_allclose(Hv[i], Hs, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rv[i], rs, rtol=1e-12, atol=1e-12)
    # one member given as scalars gives the scalar result with an empty member shape
    H0 = vgen.mass_matrix(tuple(P[0].tolist()), q[0].tolist())
    assert H0.shape == (3, 3)
    np.testing.assert_allclose(H0, gen.mass_matrix(tuple(P[0].tolist()), q[0].tolist()), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("zeta", [0.2, 0.999, 1.0, 1.001, 2.0])
def test_spring_damper_closed_form_solves_the_ode(zeta):
    M, K, V = 30.0, 4e4, 3.0
    C = 2 * zeta * math.sqrt(K * M)
    t = np.linspace(0, 0.2, 41)
    sol = solve_ivp(lambda _, y: [y[1], G - (K * y[0] + C * y[1]) / M], (0, 0.2), [0.0, V], t_eval=t,
                    rtol=1e-12, atol=1e-14)
    z, zd = spring_damper_state(t, mass_kg=M, stiffness_n_per_m=K, damping_n_s_per_m=C, velocity_m_s=V)
    np.testing.assert_allclose(z, sol.y[0], atol=1e-10)
    np.testing.assert_allclose(zd, sol.y[1], atol=1e-9)


def test_impact_batch_is_impact_response_including_heavy_damping():
    body = thesis_subject("thesis-1", stt_m=0.03)
    res = simulate_falls(body, FallBatch.from_options(FallOptions(), 4))
    K = np.array([2e4, 4e4, 8e4, 4e4])
    C = np.array([300.0, 600.0, 200.0, 4000.0])  # the last: overdamped
    imp = impact_batch(body, res, stiffness_n_per_m=K, damping_n_s_per_m=C)
    for i in range(4):
        r = impact_response(effective_mass_kg=imp.effective_mass_kg[i], lower_mass_kg=imp.lower_mass_kg[i],
                            velocity_m_s=imp.velocity_m_s[i], stiffness_n_per_m=K[i], damping_n_s_per_m=C[i])
        assert imp.peak_force_n[i] == pytest.approx(r.peak_force_n, rel=1e-9)
        assert imp.joint_force_at_peak_n[i] == pytest.approx(r.joint_force_at_peak_n, rel=1e-7)
        assert imp.time_to_peak_s[i] == pytest.approx(r.time_to_peak_s, abs=1e-12)


def test_undamped_peak_is_the_closed_form_of_errata_eq_6_1():
    # F = M g (1 + sqrt(1 + n^2)), n = V sqrt(K / M) / g for a mass on a linear spring under gravity
    body = thesis_subject("thesis-1", stt_m=0.03)
    res = simulate_falls(body, FallBatch.from_options(FallOptions(), 1))
    K = 5e4
    imp = impact_batch(body, res, stiffness_n_per_m=np.array([K]), damping_n_s_per_m=np.array([0.0]), dt_s=1e-5)
    M, V = imp.effective_mass_kg[0], imp.velocity_m_s[0]
    n = V * math.sqrt(K / M) / G
    assert imp.peak_force_n[0] == pytest.approx(M * G * (1 + math.sqrt(1 + n * n)), rel=1e-6)
    # Eq. (4.15) at the peak in the continuum limit: the joint force carries the upper body's share
    assert imp.joint_force_at_peak_n[0] == pytest.approx(imp.peak_force_n[0] * imp.upper_mass_kg[0] / M, rel=1e-3)
