"""The generated equations of motion against a fresh sympy derivation and the printed Appendix A."""
import math

import numpy as np
import pytest

from hipfrac_core.body import equations as eom
from hipfrac_core.body.fall import FallOptions, simulate_fall
from hipfrac_core.body.segments import from_de_leva, thesis_subject


def _random_params(rng):
    l1, l2 = rng.uniform(0.35, 0.5), rng.uniform(0.38, 0.5)
    l3 = rng.uniform(0.7, 0.95)
    return eom.EomParams(l1=l1, l2=l2, l3=l3, lc1=rng.uniform(0.3, 0.7) * l1, lc2=rng.uniform(0.3, 0.7) * l2,
                         lc3=rng.uniform(0.3, 0.6) * l3, m1=rng.uniform(5, 10), m2=rng.uniform(15, 25),
                         m3=rng.uniform(30, 60), I1=rng.uniform(0.05, 0.2), I2=rng.uniform(0.2, 0.5),
                         I3=rng.uniform(1.5, 3.5), kappa=rng.uniform(-0.3, 0.3))


# The fresh derivation and the generator share one raw sympy derivation (derive_symbolic caches it per
# process): one xdist group, so that under ``pytest -n 2`` both run on one worker and it is derived once.
_ONE_DERIVATION = pytest.mark.xdist_group("fall-equations-derivation")


@pytest.fixture(scope="module")
def sym():
    import sympy as sp

    d = eom.derive_symbolic(simplify=False)
    args = list(d["params"]) + list(d["q"]) + list(d["qd"])
    f = {k: sp.lambdify(args, d[k], "numpy") for k in ("H", "C", "G", "T", "V")}
    return f


@pytest.mark.slow
@_ONE_DERIVATION
def test_generated_matches_fresh_sympy_derivation(sym):
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = _random_params(rng)
        q = rng.uniform([-0.5, -0.6, -0.8], [1.4, 0.9, 1.4])
        qd = rng.uniform(-3, 3, 3)
        a = list(p.as_tuple()) + list(q) + list(qd)
        np.testing.assert_allclose(eom.mass_matrix(p, q), np.array(sym["H"](*a), dtype=float), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(eom.bias_vector(p, q, qd), np.array(sym["C"](*a), dtype=float).ravel(),
                                   rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(eom.gravity_vector(p, q), np.array(sym["G"](*a), dtype=float).ravel(),
                                   rtol=1e-10, atol=1e-10)
        T, V = eom.energy(p, q, qd)
        assert T == pytest.approx(sym["T"](*a), rel=1e-11)
        assert V == pytest.approx(sym["V"](*a), rel=1e-11)


@pytest.mark.slow
@_ONE_DERIVATION
def test_committed_generated_modules_are_what_the_generator_writes():
    # the scalar and the vectorised module come from one derivation: neither can drift from it
    from pathlib import Path

    here = Path(eom.__file__).parent
    sources = eom.generated_sources()
    assert set(sources) == set(eom.GENERATED_FILES) == {"_eom_generated.py", "_eom_vectorised_generated.py"}
    for name, text in sources.items():
        assert (here / name).read_text() == text, f"{name} differs from the generator: python -m hipfrac_core.body.equations"


def _printed_energy(p, q, qd):
    """Eqs. (A.11)-(A.12) typed from the thesis, with the errata's A.9 fix (trunk's own velocity, Eq. A.6)."""
    a, b, g = q
    ad, bd, gd = qd
    l1, l2, l3 = p.l1, p.l2, p.l3
    P, Q, R = p.lc1 / l1, p.lc2 / l2, p.lc3 / l3
    k = p.kappa
    d = math.asin(l1 / l2 * math.sin(b))  # (A.4)
    dd = l1 * math.cos(b) * bd / (l2 * math.cos(d))
    T = 0.5 * p.m1 * (P * l1) ** 2 * (bd**2 + ad**2 * math.cos(b) ** 2) + 0.5 * p.I1 * (bd**2 + ad**2 * math.cos(b) ** 2)
    vy2 = -ad * math.cos(a) * (l1 * math.cos(b) + Q * l2 * math.cos(d)) + math.sin(a) * (l1 * bd * math.sin(b) + Q * l2 * dd * math.sin(d))
    vz2 = -ad * math.sin(a) * (l1 * math.cos(b) + Q * l2 * math.cos(d)) + math.cos(a) * (-l1 * bd * math.sin(b) - Q * l2 * dd * math.sin(d))
    T += 0.5 * p.m2 * (((Q - 1) * l1 * bd * math.cos(b)) ** 2 + vy2**2 + vz2**2)
    T += 0.5 * p.I2 * (dd**2 + ad**2 * math.cos(d) ** 2)
    vy3 = (-ad * math.cos(a) * (l1 * math.cos(b) + l2 * math.cos(d)) + math.sin(a) * (l1 * bd * math.sin(b) + l2 * dd * math.sin(d))
           - R * l3 * gd * math.cos(k) * math.cos(g))
    vz3 = (-ad * math.sin(a) * (l1 * math.cos(b) + l2 * math.cos(d)) + math.cos(a) * (-l1 * bd * math.sin(b) - l2 * dd * math.sin(d))
           - R * l3 * gd * math.cos(k) * math.sin(g))
    T += 0.5 * p.m3 * (vy3**2 + vz3**2) + 0.5 * p.I3 * gd**2 * math.cos(k) ** 2
    V = p.g * (p.m1 * P * l1 * math.cos(b) * math.cos(a) + p.m2 * (l1 * math.cos(a) * math.cos(b) + Q * l2 * math.cos(a) * math.cos(d))
               + p.m3 * (l1 * math.cos(a) * math.cos(b) + l2 * math.cos(a) * math.cos(d) + R * l3 * math.cos(k) * math.cos(g)))
    return T, V


def test_energy_matches_printed_appendix_a():
    rng = np.random.default_rng(2)
    for _ in range(50):
        p = _random_params(rng)
        q = rng.uniform([-0.5, -0.6, -0.8], [1.4, 0.9, 1.4])
        qd = rng.uniform(-3, 3, 3)
        T, V = eom.energy(p, q, qd)
        Tp, Vp = _printed_energy(p, q, qd)
        assert T == pytest.approx(Tp, rel=1e-12)
        assert V == pytest.approx(Vp, rel=1e-12)


def test_mass_matrix_is_the_hessian_of_T():
    # T = 1/2 qd^T H qd exactly (no linear terms: scleronomic constraints)
    rng = np.random.default_rng(3)
    p = _random_params(rng)
    q = np.array([0.4, 0.3, 0.5])
    for _ in range(10):
        qd = rng.normal(size=3)
        assert eom.energy(p, q, qd)[0] == pytest.approx(0.5 * qd @ eom.mass_matrix(p, q) @ qd, rel=1e-12)


@pytest.mark.parametrize("name", ["thesis-1", "thesis-2", "thesis-3"])
def test_passive_fall_conserves_energy_and_H_is_spd(name):
    body = thesis_subject(name)
    r = simulate_fall(body, FallOptions(rtol=1e-10, atol=1e-12))
    assert r.impacted
    drift = np.max(np.abs(r.energy_j - r.energy_j[0])) / abs(r.energy_j[0])
    assert drift < 1e-6
    p = eom.params_from_body(body, kappa_rad=r.kappa_rad)
    for q in r.q_rad[::10]:
        H = eom.mass_matrix(p, q)
        np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-12)
        assert np.linalg.eigvalsh(H).min() > 0


def test_energy_conserved_with_kappa_and_de_leva_body():
    body = from_de_leva(sex="female", height_m=1.58, mass_kg=55.0)
    r = simulate_fall(body, FallOptions(kappa_deg=15.0, rtol=1e-10, atol=1e-12))
    assert np.max(np.abs(r.energy_j - r.energy_j[0])) / abs(r.energy_j[0]) < 1e-6


def test_gravity_is_gradient_of_potential():
    rng = np.random.default_rng(4)
    p = _random_params(rng)
    q = np.array([0.3, 0.2, 0.4])
    h = 1e-6
    num = [(eom.energy(p, q + h * e, np.zeros(3))[1] - eom.energy(p, q - h * e, np.zeros(3))[1]) / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(eom.gravity_vector(p, q), num, rtol=1e-7, atol=1e-7)
