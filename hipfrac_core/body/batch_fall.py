"""Many sideways falls of one body integrated together (thesis Sections 4.2-4.3, vectorised).

:func:`simulate_falls` integrates Eq. (A.13), H(q) q_dd + C(q, q_dot) + G(q) = tau,
for every member of a :class:`FallBatch` at once, and :func:`impact_batch`
turns the impact states into effective masses (Appendix B), K and C
(Tables 4.1/4.2) and the peak force and joint force (Eqs. 4.13, 4.15).

Integrator
    Dormand-Prince 5(4) (the coefficients of ``scipy.integrate.RK45``) with a
    step size and an accept/reject decision **per member**: every iteration
    advances all unfinished members by their own step; error norm, step
    factor (safety 0.9, bounds 0.2-10) as in scipy; rtol 1e-8, atol 1e-10
    by default (impact time, hip velocity and peak force agree with
    ``simulate_fall`` + ``run_body_level`` at DOP853 1e-9 to about 1e-9).  The contact event
    (``contact="surface"``: L cos(alpha) - (w/2) sin(gamma) = 0; ``"angle"``:
    alpha = epsilon, see :mod:`hipfrac_core.body.fall`) and the knee limit
    of Eq. (A.4) are checked after every accepted step and located by
    bisection on the step's 4th-order dense output (scipy's RK45
    interpolant, 48 halvings: 4e-15 of a step), as ``solve_ivp`` does for its events.
Equations
    H and C + G of Eq. (A.13) come from ``_eom_vectorised_generated.py``,
    written by :mod:`hipfrac_core.body.equations` from the same derivation
    and common subexpressions as the scalar ``_eom_generated.py`` that
    :func:`~hipfrac_core.body.fall.simulate_fall` uses, with numpy's ufuncs:
    the same expressions, evaluated on arrays of members (kappa may differ
    per member).  The 3x3 systems are solved batched.
Joint moments
    ``passive`` (tau = 0) or the spring-damper of
    :meth:`~hipfrac_core.body.torques.JointStiffness.about_posture` (k_i =
    scale |dG_i/dq_i|(q0) by the same central difference, c_i = 2 zeta
    sqrt(k_i H_ii(q0)), joints beta and gamma), per member.
Impact
    The spring-damper of Eq. (4.13) has a closed-form solution (below);
    :func:`impact_batch` samples it at ``dt_s`` exactly like
    :func:`~hipfrac_core.body.impact.impact_response` samples its exact
    propagator (peak = largest sample, history ends at the first negative
    ground force after the first step, Eq. 4.15 on the sample interval of
    the peak), so the two agree to rounding.

Units: SI throughout (m, s, rad, kg, N).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import RK45

from hipfrac_core.body import _eom_vectorised_generated as vgen
from hipfrac_core.body import equations as eom
from hipfrac_core.body import kinematics as kin
from hipfrac_core.body.fall import drop_posture
from hipfrac_core.body.impact import KC_TABLES, lower_effective_mass, upper_effective_mass
from hipfrac_core.body.segments import BodyParameterError, BodySegments
from hipfrac_core.errors import InputError
from hipfrac_core.units import G

__all__ = ["FallBatch", "BatchFallResult", "BatchImpact", "simulate_falls", "impact_batch",
           "vectorised_dynamics", "spring_damper_state"]


# ----------------------------------------------------------------------------- equations on arrays
def vectorised_dynamics(p, q, qd):
    """H (n, 3, 3) and C + G (n, 3) of Eq. (A.13) for arrays of members.

    ``p`` the parameter tuple of :data:`~hipfrac_core.body.equations.PARAM_NAMES`
    (entries scalars or arrays (n,)), ``q`` and ``qd`` arrays (n, 3) in rad, rad/s.
    """
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    # the generated functions take (alpha, beta, gamma) as separate arrays: q.T unpacks into them
    return vgen.dynamics(p, q.T, qd.T)


def _gravity(p, q):
    """G(q) (n, 3) of Eq. (A.13), N m."""
    return vgen.gravity_vector(p, np.asarray(q, float).T)


# ----------------------------------------------------------------------------- members
@dataclass(frozen=True)
class FallBatch:
    """Fall inputs of n members (arrays of shape (n,)).

    Angles in deg, rates in deg/s (as :class:`~hipfrac_core.body.fall.FallOptions`),
    ``kappa_deg`` deg; ``stiffness`` True for the joint spring-damper model
    (else passive), with ``stiffness_scale`` and ``damping_ratio``;
    ``drop_height_m`` NaN for a fall from standing, else a protected
    hip-drop of Section 4.4 from that height (released from rest,
    ``drop_posture`` "straight" or "given" as in FallOptions).
    """

    alpha_deg: np.ndarray
    beta_deg: np.ndarray
    gamma_deg: np.ndarray
    alpha_rate_deg_s: np.ndarray
    beta_rate_deg_s: np.ndarray
    gamma_rate_deg_s: np.ndarray
    kappa_deg: np.ndarray
    stiffness: np.ndarray
    stiffness_scale: np.ndarray
    damping_ratio: np.ndarray
    drop_height_m: np.ndarray
    contact: str = "surface"
    epsilon_deg: float | None = None
    drop_posture: str = "straight"

    @property
    def n(self) -> int:
        return int(np.asarray(self.alpha_deg).size)

    @classmethod
    def from_options(cls, options, n: int = 1) -> "FallBatch":
        """n copies of one :class:`~hipfrac_core.body.fall.FallOptions` (torques passive or stiffness)."""
        if options.torques not in ("passive", "stiffness"):
            raise BodyParameterError(f"batch falls support torques 'passive' and 'stiffness', got {options.torques!r}")
        f = lambda v: np.full(n, float(v))  # noqa: E731
        return cls(alpha_deg=f(options.alpha_deg), beta_deg=f(options.beta_deg), gamma_deg=f(options.gamma_deg),
                   alpha_rate_deg_s=f(options.alpha_rate_deg_s), beta_rate_deg_s=f(options.beta_rate_deg_s),
                   gamma_rate_deg_s=f(options.gamma_rate_deg_s), kappa_deg=f(options.kappa_deg),
                   stiffness=np.full(n, options.torques == "stiffness"), stiffness_scale=f(options.stiffness_scale),
                   damping_ratio=f(options.damping_ratio),
                   drop_height_m=f(np.nan if options.drop_height_m is None else options.drop_height_m),
                   contact=options.contact, epsilon_deg=options.epsilon_deg, drop_posture=options.drop_posture)

    def take(self, idx) -> "FallBatch":
        """The members ``idx`` (index array or boolean mask)."""
        kw = {k: np.asarray(getattr(self, k))[idx] for k in _ARRAY_FIELDS}
        return FallBatch(**kw, contact=self.contact, epsilon_deg=self.epsilon_deg, drop_posture=self.drop_posture)


_ARRAY_FIELDS = ("alpha_deg", "beta_deg", "gamma_deg", "alpha_rate_deg_s", "beta_rate_deg_s", "gamma_rate_deg_s",
                 "kappa_deg", "stiffness", "stiffness_scale", "damping_ratio", "drop_height_m")


@dataclass(frozen=True)
class BatchFallResult:
    """End states of n falls (SI).

    ``impact_time_s`` (n,), ``q_rad`` and ``qdot_rad_s`` (n, 3) at the end,
    ``impacted`` (n,) bool, ``termination`` (n,) of "impact", "knee limit of
    Eq. (A.4)", "t_max"; ``impact_velocity_m_s`` (n,) downward vertical
    speed of the hip joint centre; ``kappa_rad`` (n,); ``n_steps``
    (accepted steps per member), ``n_iterations`` (batched RHS sweeps x 6).
    """

    impact_time_s: np.ndarray
    q_rad: np.ndarray
    qdot_rad_s: np.ndarray
    impacted: np.ndarray
    termination: np.ndarray
    impact_velocity_m_s: np.ndarray
    kappa_rad: np.ndarray
    n_steps: np.ndarray
    n_iterations: int


def _initial_state(body: BodySegments, batch: FallBatch):
    n = batch.n
    q0 = np.radians(np.stack([batch.alpha_deg, batch.beta_deg, batch.gamma_deg], 1).astype(float))
    qd0 = np.radians(np.stack([batch.alpha_rate_deg_s, batch.beta_rate_deg_s, batch.gamma_rate_deg_s], 1).astype(float))
    drop = np.isfinite(np.asarray(batch.drop_height_m, float))
    for i in np.flatnonzero(drop):  # protected falls of Section 4.4 (scalar root-finding, as simulate_fall)
        q0[i] = drop_posture(body, float(batch.drop_height_m[i]), beta_rad=q0[i, 1],
                             gamma_rad=q0[i, 2] if batch.drop_posture == "given" else None)
        qd0[i] = 0.0
    kin.delta(body, q0[:, 1])  # BodyParameterError for an impossible knee angle (Eq. A.4)
    z0 = kin.contact_height(body, q0)
    if np.any(z0 <= 0):
        raise BodyParameterError(f"{int(np.sum(z0 <= 0))} of {n} initial postures put the hip surface below the ground")
    return q0, qd0


def _joint_springs(p, q0, stiffness, scale, zeta):
    """k, c (n, 3) of JointStiffness.about_posture for every member (zeros where passive)."""
    n = q0.shape[0]
    k = np.zeros((n, 3))
    c = np.zeros((n, 3))
    if not np.any(stiffness):
        return k, c
    H, _ = vectorised_dynamics(p, q0, np.zeros_like(q0))
    h = 1e-6
    for i in (1, 2):
        dq = np.zeros(3)
        dq[i] = h
        dG = (_gravity(p, q0 + dq)[:, i] - _gravity(p, q0 - dq)[:, i]) / (2 * h)
        k[:, i] = np.where(stiffness, scale * np.abs(dG), 0.0)
        c[:, i] = 2.0 * zeta * np.sqrt(k[:, i] * H[:, i, i])
    return k, c


def simulate_falls(body: BodySegments, batch: FallBatch, *, rtol: float = 1e-8, atol: float = 1e-10,
                   t_max_s: float = 2.0, max_iterations: int = 100000) -> BatchFallResult:
    """Integrate every member's fall to its impact (see module docstring).

    Parameters
    ----------
    body : BodySegments
        The one body all members share.
    batch : FallBatch
    rtol, atol : float
        Per-member error tolerances of the 5(4) pair.
    t_max_s : float
        Members without impact by then end with termination "t_max".

    Returns
    -------
    BatchFallResult
    """
    n = batch.n
    q0, qd0 = _initial_state(body, batch)
    kappa = np.radians(np.asarray(batch.kappa_deg, float))
    pars = eom.params_from_body(body, kappa_rad=0.0).as_tuple()
    p = tuple(kappa if name == "kappa" else v for name, v in zip(eom.PARAM_NAMES, pars))
    stiff = np.asarray(batch.stiffness, bool)
    kk, cc = _joint_springs(p, q0, stiff, np.asarray(batch.stiffness_scale, float),
                            np.asarray(batch.damping_ratio, float))
    ratio = body.shank.length_m / body.thigh.length_m
    l1, l2 = body.shank.length_m, body.thigh.length_m
    w2 = 0.5 * body.hip_width_m
    eps = None if batch.epsilon_deg is None else math.radians(batch.epsilon_deg)

    def rhs(idx, y):
        q, qd = y[:, :3], y[:, 3:]
        pi = tuple(v[idx] if isinstance(v, np.ndarray) else v for v in p)
        H, cg = vectorised_dynamics(pi, q, qd)
        tau = -kk[idx] * (q - q0[idx]) - cc[idx] * qd
        return np.concatenate([qd, np.linalg.solve(H, (tau - cg)[..., None])[..., 0]], axis=1)

    def contact(y):
        a, b, g = y[..., 0], y[..., 1], y[..., 2]
        s = ratio * np.sin(b)
        L = l1 * np.cos(b) + l2 * np.sqrt(np.maximum(0.0, 1.0 - s * s))
        if batch.contact == "surface":
            return L * np.cos(a) - w2 * np.sin(g)
        e = eps if eps is not None else np.arccos(np.minimum(1.0, w2 / L))
        return e - a

    def knee(y):
        return 0.9999 - np.abs(ratio * np.sin(y[..., 1]))

    A, B, E, P = RK45.A, RK45.B, RK45.E, RK45.P  # the stage times RK45.C are not needed: autonomous ODE
    y = np.concatenate([q0, qd0], axis=1)
    t = np.zeros(n)
    h = np.full(n, 1e-3)
    f = rhs(np.arange(n), y)
    active = np.ones(n, bool)
    t_end = np.full(n, t_max_s)
    y_end = y.copy()
    term = np.full(n, "t_max", dtype=object)
    steps = np.zeros(n, int)
    it = 0
    while active.any():
        it += 1
        if it > max_iterations:
            raise RuntimeError("batch fall integration did not finish")
        idx = np.flatnonzero(active)
        yi, ti, hi, fi = y[idx], t[idx], h[idx], f[idx]
        hi = np.minimum(hi, t_max_s - ti)
        K = np.empty((7, idx.size, 6))
        K[0] = fi
        for s in range(1, 6):
            dy = np.einsum("k,kmj->mj", A[s, :s], K[:s]) * hi[:, None]
            K[s] = rhs(idx, yi + dy)
        y_new = yi + hi[:, None] * np.einsum("k,kmj->mj", B, K[:6])
        f_new = rhs(idx, y_new)
        K[6] = f_new
        scale = atol + rtol * np.maximum(np.abs(yi), np.abs(y_new))
        err = np.sqrt(np.mean((hi[:, None] * np.einsum("k,kmj->mj", E, K) / scale) ** 2, axis=1))
        ok = err < 1.0
        with np.errstate(divide="ignore"):
            fac = np.where(err == 0, 10.0, np.clip(0.9 * err ** -0.2, 0.2, 10.0))
        fac = np.where(ok, fac, np.minimum(fac, 1.0))
        # accepted steps: events on [t, t + h]
        acc = idx[ok]
        if acc.size:
            ya, yn, ha = yi[ok], y_new[ok], hi[ok]
            Ka = K[:, ok]
            ev_c = (contact(ya) > 0) & (contact(yn) <= 0)
            ev_k = (knee(ya) > 0) & (knee(yn) <= 0)
            hit = ev_c | ev_k
            if hit.any():
                Q = np.einsum("kmj,kp->mjp", Ka[:, hit], P)  # dense output coefficients (m, 6, 4)

                def dense(theta, Q=Q, y0=ya[hit], hh=ha[hit]):
                    pw = np.stack([theta ** (j + 1) for j in range(4)], -1)  # (m, 4)
                    return y0 + hh[:, None] * np.einsum("mjp,mp->mj", Q, pw)

                # contact first when both fire in the same step: locate each, keep the earlier
                th_c = _bisect(lambda th: np.where(ev_c[hit], contact(dense(th)), -1.0), hit.sum())
                th_k = _bisect(lambda th: np.where(ev_k[hit], knee(dense(th)), -1.0), hit.sum())
                th_c = np.where(ev_c[hit], th_c, np.inf)
                th_k = np.where(ev_k[hit], th_k, np.inf)
                th = np.minimum(th_c, th_k)
                is_c = th_c <= th_k
                who = acc[hit]
                y_end[who] = dense(th)
                t_end[who] = t[who] + th * ha[hit]
                term[who] = np.where(is_c, "impact", "knee limit of Eq. (A.4)")
                active[who] = False
            t[acc] = t[acc] + ha
            y[acc] = yn
            f[acc] = f_new[ok]
            steps[acc] += 1
            done = acc[(t[acc] >= t_max_s - 1e-15) & active[acc]]
            y_end[done] = y[done]
            t_end[done] = t_max_s
            active[done] = False
        h[idx] = hi * fac
    q, qd = y_end[:, :3], y_end[:, 3:]
    v = -kin.hip_velocity(body, q, qd)[:, 2]
    return BatchFallResult(impact_time_s=t_end, q_rad=q, qdot_rad_s=qd, impacted=term == "impact",
                           termination=term.astype(str), impact_velocity_m_s=v, kappa_rad=kappa, n_steps=steps,
                           n_iterations=it)


def _bisect(fun, m, iters: int = 48):
    """theta in (0, 1] where fun changes from > 0 (at 0) to <= 0 (at 1), vectorised bisection."""
    lo = np.zeros(m)
    hi = np.ones(m)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        pos = fun(mid) > 0
        lo = np.where(pos, mid, lo)
        hi = np.where(pos, hi, mid)
    return hi


# ----------------------------------------------------------------------------- impact
def spring_damper_state(t_s, *, mass_kg, stiffness_n_per_m, damping_n_s_per_m, velocity_m_s):
    """Exact solution of M z'' + C z' + K z = M g, z(0) = 0, z'(0) = V (Eq. 4.13 with gravity).

    With sigma = C / 2M, w0^2 = K / M, wd^2 = w0^2 - sigma^2 and z_p = g / w0^2:
    z = z_p + e^(-sigma t) [-z_p c(t) + (V - sigma z_p) s(t)],
    z' = e^(-sigma t) [V c(t) + (g - sigma V) s(t)],
    c = cos(wd t), s = sin(wd t) / wd (cosh, sinh / |wd| when overdamped; 1, t when critical).
    Arrays broadcast; returns (z_m, zdot_m_s), compression downward positive.

    >>> z, zd = spring_damper_state(np.array([0.0]), mass_kg=30.0, stiffness_n_per_m=4e4,
    ...                             damping_n_s_per_m=500.0, velocity_m_s=3.0)
    >>> float(z[0]), float(zd[0])
    (0.0, 3.0)
    """
    t = np.asarray(t_s, float)
    M, K, C, V = (np.asarray(x, float) for x in (mass_kg, stiffness_n_per_m, damping_n_s_per_m, velocity_m_s))
    sig = C / (2 * M)
    w02 = K / M
    wd2 = w02 - sig * sig
    wd = np.sqrt(np.abs(wd2))
    x = wd * t
    under = wd2 > 0
    over = wd2 < 0
    small = x < 1e-6
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        c = np.where(under, np.cos(x), np.where(over, np.cosh(x), 1.0))
        s_wd = np.where(small, t * (1 - np.where(under, 1, -1) * x * x / 6),
                        np.where(under, np.sin(x), np.sinh(x)) / np.where(wd > 0, wd, 1.0))
    s_wd = np.where(wd2 == 0, t, s_wd)
    zp = G / w02
    ex = np.exp(-sig * t)
    z = zp + ex * (-zp * c + (V - sig * zp) * s_wd)
    zd = ex * (V * c + (G - sig * V) * s_wd)
    return z, zd


@dataclass(frozen=True)
class BatchImpact:
    """Impact of n members (SI): effective masses (kg, Eq. B.14), K (N/m), C (N s/m), impact velocity (m/s),
    peak force (N), joint force at the peak (N, Eq. 4.15, positive towards the ground), time to peak (s)."""

    effective_mass_kg: np.ndarray
    upper_mass_kg: np.ndarray
    lower_mass_kg: np.ndarray
    stiffness_n_per_m: np.ndarray
    damping_n_s_per_m: np.ndarray
    velocity_m_s: np.ndarray
    peak_force_n: np.ndarray
    joint_force_at_peak_n: np.ndarray
    time_to_peak_s: np.ndarray
    ended: np.ndarray | None = field(default=None)  # hip left the ground before t_max


def kc_from_stt(sex: str, stt_m, source: str = "stt", *, body: BodySegments | None = None):
    """K (N/m) and C (N s/m) of Tables 4.1/4.2 for an array of STT values (the "stt" rows),
    or of the body's BW/BH/BMI for the other sources (the rows of the errata-corrected tables)."""
    a, b, c, d = KC_TABLES[sex][source]
    if source == "stt":
        x = np.asarray(stt_m, float)
    else:
        if body is None:
            raise InputError(f"the {source!r} rows of Tables 4.1/4.2 need the body (its BW, BH and BMI)")
        x = np.full(np.shape(stt_m), float({"bw": body.mass_kg, "bh": body.height_m, "bmi": body.bmi_kg_m2}[source]))
    return 1e3 * a * x ** b, 1e3 * c * x ** d


def impact_batch(body: BodySegments, falls: BatchFallResult, *, stiffness_n_per_m, damping_n_s_per_m,
                 dt_s: float = 1e-4, t_max_s: float = 0.5, block: int = 256) -> BatchImpact:
    """Effective mass at each impact posture (App. B), then the sampled spring-damper impact (Eqs. 4.13, 4.15).

    ``stiffness_n_per_m`` / ``damping_n_s_per_m``: arrays (n,) (e.g. from
    :func:`kc_from_stt` times scatter factors).  Velocities below zero are
    set to zero as in :func:`~hipfrac_core.body.level.run_body_level`.
    """
    n = falls.q_rad.shape[0]
    tr = body.trunk
    mu = np.array([upper_effective_mass(m3_kg=tr.mass_kg, inertia3_kg_m2=tr.inertia_kg_m2, com3_m=tr.com_m,
                                        gamma_rad=float(falls.q_rad[i, 2]), kappa_rad=float(falls.kappa_rad[i]))
                   for i in range(n)])
    ml = np.array([lower_effective_mass(body, float(falls.q_rad[i, 1])) for i in range(n)])
    M = mu + ml
    K = np.broadcast_to(np.asarray(stiffness_n_per_m, float), (n,)).copy()
    C = np.broadcast_to(np.asarray(damping_n_s_per_m, float), (n,)).copy()
    V = np.maximum(falls.impact_velocity_m_s, 0.0)
    n_max = int(round(t_max_s / dt_s)) + 1
    best = np.full(n, -np.inf)
    kbest = np.zeros(n, int)
    jbest = np.zeros(n)
    active = np.ones(n, bool)
    k0 = 0
    while active.any() and k0 < n_max:
        idx = np.flatnonzero(active)
        ks = np.arange(k0, min(k0 + block, n_max) + 1)  # one sample of overlap for Eq. (4.15)
        tt = ks[None, :] * dt_s
        z, zd = spring_damper_state(tt, mass_kg=M[idx, None], stiffness_n_per_m=K[idx, None],
                                    damping_n_s_per_m=C[idx, None], velocity_m_s=V[idx, None])
        fraw = K[idx, None] * z + C[idx, None] * zd
        inside = ks[None, :-1] < n_max
        neg = (fraw[:, :-1] < 0) & (ks[None, :-1] >= 2) & inside
        first = np.where(neg.any(1), neg.argmax(1), ks.size - 1)  # last sample kept in this block
        F = np.maximum(fraw, 0.0)
        valid = (np.arange(ks.size - 1)[None, :] <= first[:, None]) & inside
        Fm = np.where(valid, F[:, :-1], -np.inf)
        j = Fm.argmax(1)
        fj = F[np.arange(idx.size), j]
        # Eq. (4.15) on [t_j, t_j+1]: F_joint = M_l (zd_j+1 - zd_j) / dt + F_j - M_l g (towards the ground)
        zdd = (zd[np.arange(idx.size), j + 1] - zd[np.arange(idx.size), j]) / dt_s
        jf = ml[idx] * zdd + fj - ml[idx] * G
        better = fj > best[idx]
        best[idx[better]] = fj[better]
        kbest[idx[better]] = ks[j[better]]
        jbest[idx[better]] = jf[better]
        ended = neg.any(1)
        active[idx[ended]] = False
        k0 += block
    return BatchImpact(effective_mass_kg=M, upper_mass_kg=mu, lower_mass_kg=ml, stiffness_n_per_m=K,
                       damping_n_s_per_m=C, velocity_m_s=V, peak_force_n=best, joint_force_at_peak_n=jbest,
                       time_to_peak_s=kbest * dt_s, ended=~active)
