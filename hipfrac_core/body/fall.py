"""Forward simulation of the sideways fall up to the impact instant (thesis Section 4.2).

``simulate_fall(body, FallOptions(...))`` integrates Eq. (A.13),
H(q) q_dd + C(q, q_dot) + G(q) = tau, with scipy's ``solve_ivp`` from the
initial posture to the impact event.

Choices the thesis leaves open (errata), all fields of :class:`FallOptions`:

* ``kappa_deg`` (default **0 deg**): the constant angle between the trunk and
  the plane through the ankle-hip line (forward lean of the trunk).  The
  thesis gives no value.  In the anatomical standing posture the trunk's
  long axis lies in the coronal plane of the legs (kappa = 0); any forward
  lean lowers the trunk's centre of mass and so the energy available to the
  fall, so 0 is also the conservative (worst-case) value, matching the
  passive-torque default.
* ``contact`` (default ``"surface"``): impact when the lateral skin surface
  of the hip, ``hip + (w/2) n`` with n = (0, -cos g, -sin g) (the pelvis
  turns with the HAT link, w = hip width), reaches the ground z = 0.  The
  thesis's form, "the ankle angle alpha exceeds epsilon defined from the
  hip width", is ``contact="angle"``: epsilon = ``epsilon_deg`` or, by
  default, acos(w / (2 L(beta))) -- the angle at which the hip joint is
  half a hip width above the ground.
* Tolerances: DOP853 with rtol 1e-9, atol 1e-11 (energy drift ~1e-9);
  ``t_max_s`` 2 s.
* ``drop_height_m``: a protected fall of Section 4.4 -- the posture whose
  hip contact surface is h above the ground, released from rest.  With
  ``drop_posture="straight"`` (default) the body is straight sideways
  (gamma = alpha, beta = ``beta_deg``); with ``"given"`` beta and gamma are
  ``beta_deg`` and ``gamma_deg`` (e.g. a measured release posture) and only
  alpha is solved for.

Result times are sampled at ``sample_rate_hz`` (default 1 kHz) from the
dense output, plus the exact event time as the last sample.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from hipfrac_core.body import equations as eom
from hipfrac_core.body import kinematics as kin
from hipfrac_core.body.segments import BodyParameterError, BodySegments
from hipfrac_core.body.torques import JointStiffness, PassiveTorques, RecordedTorques

__all__ = ["FallOptions", "FallResult", "simulate_fall", "drop_posture", "THESIS_INITIAL_CONDITIONS",
           "FALL_INPUT_RANGES"]

#: Initial conditions of a sideways fall, thesis Section 4.2 (after van den
#: Kroonenberg et al.): angles in deg, rates in deg/s.  The one copy: the
#: CLI, the GUI and :class:`FallOptions` take their defaults from here.
THESIS_INITIAL_CONDITIONS = {
    "alpha_deg": 9.78,
    "beta_deg": 4.13,
    "gamma_deg": 12.7,
    "alpha_rate_deg_s": 46.9,
    "beta_rate_deg_s": 23.5,
    "gamma_rate_deg_s": 37.2,
}

TORQUE_MODELS = ("passive", "stiffness", "recorded")
#: Open ranges of the initial angles (deg) and rates (deg/s): beyond +-90 deg a segment is past
#: horizontal (not a fall from standing, and the angle would wrap); 1000 deg/s is some 20 times
#: the rates of Section 4.2.
FALL_INPUT_RANGES = {
    "alpha_deg": (-90.0, 90.0), "beta_deg": (-90.0, 90.0), "gamma_deg": (-90.0, 90.0), "kappa_deg": (-90.0, 90.0),
    "alpha_rate_deg_s": (-1000.0, 1000.0), "beta_rate_deg_s": (-1000.0, 1000.0), "gamma_rate_deg_s": (-1000.0, 1000.0),
}
CONTACTS = ("surface", "angle")


@dataclass(frozen=True)
class FallOptions:
    """Initial posture, joint torques, contact condition and tolerances.

    Angles in degrees and rates in deg/s (defaults: thesis Section 4.2,
    after van den Kroonenberg et al.); ``kappa_deg`` in degrees;
    ``drop_height_m`` in m; ``t_max_s`` in s.  ``torques`` is
    ``"passive"``, ``"stiffness"``, ``"recorded"`` or a callable
    ``tau(t, q, qd) -> (3,)`` in N m.  For ``"recorded"``, ``recording``
    is a CSV path (angles or markers), a
    :class:`~hipfrac_core.body.torques.PolynomialTrajectory`, or None for
    the thesis trajectory of a ``thesis-N`` body; the fall then starts from
    the recording's initial state (``start_from_recording``).
    """

    alpha_deg: float = THESIS_INITIAL_CONDITIONS["alpha_deg"]
    beta_deg: float = THESIS_INITIAL_CONDITIONS["beta_deg"]
    gamma_deg: float = THESIS_INITIAL_CONDITIONS["gamma_deg"]
    alpha_rate_deg_s: float = THESIS_INITIAL_CONDITIONS["alpha_rate_deg_s"]
    beta_rate_deg_s: float = THESIS_INITIAL_CONDITIONS["beta_rate_deg_s"]
    gamma_rate_deg_s: float = THESIS_INITIAL_CONDITIONS["gamma_rate_deg_s"]
    kappa_deg: float = 0.0
    torques: Any = "passive"
    recording: Any = None
    recording_method: str = "polynomial"
    start_from_recording: bool = True
    stiffness_scale: float = 1.0
    damping_ratio: float = 0.3
    contact: str = "surface"
    epsilon_deg: float | None = None
    drop_height_m: float | None = None
    drop_posture: str = "straight"
    method: str = "DOP853"
    rtol: float = 1e-9
    atol: float = 1e-11
    t_max_s: float = 2.0
    sample_rate_hz: float = 1000.0

    def __post_init__(self):
        # one rule for every angle and rate (none is wrapped silently)
        for name, (lo, hi) in FALL_INPUT_RANGES.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise BodyParameterError(f"{name} = {v!r} must be a finite number")
            if not lo < v < hi:
                unit = "deg/s" if name.endswith("_deg_s") else "deg"
                raise BodyParameterError(f"{name} = {v!r} is outside the valid range ({lo:g}, {hi:g}) {unit}")
        if isinstance(self.torques, str) and self.torques not in TORQUE_MODELS:
            raise BodyParameterError(f"torques = {self.torques!r} is not one of {', '.join(TORQUE_MODELS)}")
        if self.contact not in CONTACTS:
            raise BodyParameterError(f"contact = {self.contact!r} is not one of {', '.join(CONTACTS)}")
        if self.drop_posture not in ("straight", "given"):
            raise BodyParameterError(f"drop_posture = {self.drop_posture!r} is not one of straight, given")
        if self.drop_height_m is not None and not (0.0 < self.drop_height_m < 2.0):
            raise BodyParameterError(f"drop_height_m = {self.drop_height_m!r} is outside the valid range (0, 2)")
        if not (0.0 < self.t_max_s <= 60.0):
            raise BodyParameterError(f"t_max_s = {self.t_max_s!r} is outside the valid range (0, 60]")
        if not (self.rtol > 0 and self.atol > 0):
            raise BodyParameterError(f"rtol = {self.rtol!r}, atol = {self.atol!r}: both must be > 0")
        if not (10.0 <= self.sample_rate_hz <= 1e6):
            raise BodyParameterError(f"sample_rate_hz = {self.sample_rate_hz!r} is outside [10, 1e6]")

    def replace(self, **kw) -> "FallOptions":
        return replace(self, **kw)


@dataclass(frozen=True)
class FallResult:
    """Trajectory of the fall (SI units; frame of :mod:`hipfrac_core.body.kinematics`).

    ``t_s`` (n,), ``q_rad`` (n, 3) [alpha, beta, gamma], ``qdot_rad_s`` (n, 3),
    ``joint_positions_m`` (n, 5, 3) rows [ankle, knee, hip, head_top,
    hip_contact_point] (x anterior, y lateral, body falls towards -y, z up,
    ankle at origin, ground z = 0), ``hip_velocity_m_s`` (n, 3) of the hip
    joint centre, ``contact_velocity_m_s`` (n, 3) of the hip's lateral skin
    point, ``energy_j`` (n,) = T + V, ``tau_n_m`` (n, 3).  ``impact_index``
    is the last sample (the event) when ``impacted``.
    """

    t_s: np.ndarray
    q_rad: np.ndarray
    qdot_rad_s: np.ndarray
    joint_positions_m: np.ndarray
    hip_velocity_m_s: np.ndarray
    contact_velocity_m_s: np.ndarray
    energy_j: np.ndarray
    tau_n_m: np.ndarray
    impact_time_s: float
    impact_index: int
    impacted: bool
    sample_rate_hz: float
    kappa_rad: float
    contact: str
    torque_model: str
    termination: str
    integration_time_s: float
    n_rhs_evaluations: int
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return bool(self.impacted)

    @property
    def q_impact_rad(self) -> np.ndarray:
        return self.q_rad[self.impact_index]

    @property
    def impact_velocity_m_s(self) -> float:
        """Downward vertical speed of the hip joint centre at the last sample, m/s (positive)."""
        return float(-self.hip_velocity_m_s[self.impact_index, 2])

    def summary(self) -> dict:
        return {
            "impacted": self.impacted,
            "time_to_impact_s": self.impact_time_s,
            "impact_velocity_m_s": self.impact_velocity_m_s,
            "q_impact_deg": np.degrees(self.q_impact_rad).tolist(),
            "termination": self.termination,
            "torques": self.torque_model,
            "contact": self.contact,
            "kappa_deg": math.degrees(self.kappa_rad),
            "energy_drift_rel": float(np.max(np.abs(self.energy_j - self.energy_j[0])) / abs(self.energy_j[0])),
        }


def drop_posture(body: BodySegments, drop_height_m: float, *, beta_rad: float,
                 gamma_rad: float | None = None) -> np.ndarray:
    """Posture with the hip contact surface ``drop_height_m`` above ground, q_rad (3,).

    Straight body (``gamma_rad=None``): solves L(beta) cos(a) - (w/2) sin(a) = h
    for a in (0, 90 deg) and sets gamma = a.  Given gamma:
    a = acos((h + (w/2) sin gamma) / L).  Raises BodyParameterError when no
    such posture exists (h not below the standing contact height).
    """
    L = float(kin.leg_length(body, beta_rad))
    w2 = 0.5 * body.hip_width_m
    if gamma_rad is not None:
        c = (drop_height_m + w2 * math.sin(gamma_rad)) / L
        if not (0.0 < drop_height_m and 0.0 <= c < 1.0):
            raise BodyParameterError(
                f"drop_height_m = {drop_height_m!r} is outside the valid range (0, "
                f"{L - w2 * math.sin(gamma_rad):.3f}) for this body and gamma"
            )
        return np.array([math.acos(c), beta_rad, gamma_rad])

    def f(a):
        return L * math.cos(a) - w2 * math.sin(a) - drop_height_m

    if not (0.0 < drop_height_m < L):
        raise BodyParameterError(
            f"drop_height_m = {drop_height_m!r} is outside the valid range (0, {L:.3f}) for this body"
        )
    from scipy.optimize import brentq  # here, not at import: the classes of this module load without scipy's solvers

    a = brentq(f, 0.0, math.pi / 2, xtol=1e-14)
    return np.array([a, beta_rad, a])


def _torque_model(body, params, opts: FallOptions, q0):
    tq = opts.torques
    if callable(tq) and not isinstance(tq, str):
        return tq, getattr(tq, "name", type(tq).__name__), None
    if tq == "passive":
        return PassiveTorques(), "passive", None
    if tq == "stiffness":
        return (JointStiffness.about_posture(params, q0, stiffness_scale=opts.stiffness_scale,
                                             damping_ratio=opts.damping_ratio), "stiffness", None)
    # recorded
    from hipfrac_core.body import torques as T

    rec = opts.recording
    if rec is None:
        if body.source not in ("thesis-1", "thesis-2", "thesis-3"):
            raise BodyParameterError(
                "torques = 'recorded' needs a recording (CSV of t_s and angles or markers) "
                f"unless the body is a thesis subject; body source is {body.source!r}"
            )
        rec = T.thesis_trajectory(body.source, body, kappa_rad=params.kappa)
    if isinstance(rec, T.PolynomialTrajectory):
        model = RecordedTorques.from_polynomial(params, rec)
    elif isinstance(rec, RecordedTorques):
        model = rec
    else:
        t, q, _kappa = T.read_recording(rec)
        model = RecordedTorques.from_samples(params, t, q, method=opts.recording_method)
    return model, "recorded", model


def _terminal_event(fn: Any, *, direction: float) -> None:
    """Mark ``fn`` a terminal solve_ivp event crossing in ``direction`` (scipy reads function attributes)."""
    fn.terminal = True
    fn.direction = direction


def simulate_fall(body: BodySegments, options: FallOptions = FallOptions()) -> FallResult:
    """Integrate the fall from the initial posture to the impact instant.

    Parameters
    ----------
    body : BodySegments
    options : FallOptions

    Returns
    -------
    FallResult
        Falsy (``impacted=False``) when no impact happened before
        ``t_max_s`` or the knee reached the limit of Eq. (A.4); ``warnings``
        and ``termination`` say why.

    Examples
    --------
    >>> from hipfrac_core.body.segments import thesis_subject
    >>> r = simulate_fall(thesis_subject("thesis-1"))
    >>> r.impacted, 0.3 < r.impact_time_s < 0.8, 2.0 < r.impact_velocity_m_s < 5.0
    (True, True, True)
    """
    opts = options
    warns: list[str] = []
    kappa = math.radians(opts.kappa_deg)
    params = eom.params_from_body(body, kappa_rad=kappa)
    deg = np.radians
    q0 = deg([opts.alpha_deg, opts.beta_deg, opts.gamma_deg])
    qd0 = deg([opts.alpha_rate_deg_s, opts.beta_rate_deg_s, opts.gamma_rate_deg_s])
    if opts.drop_height_m is not None:
        h = opts.drop_height_m
        if not (0.05 <= h <= 0.40):
            warns.append(f"drop height {h:.3f} m is outside the 0.05-0.40 m of the thesis's fall tests (Section 4.4)")
        q0 = drop_posture(body, h, beta_rad=q0[1], gamma_rad=q0[2] if opts.drop_posture == "given" else None)
        qd0 = np.zeros(3)
    tau_fn, tau_name, recorded = _torque_model(body, params, opts, q0)
    if recorded is not None and opts.start_from_recording:
        q0 = np.asarray(recorded.q0_rad, dtype=float)
        qd0 = np.asarray(recorded.qd0_rad_s, dtype=float)
    kin.delta(body, q0[1])  # raises BodyParameterError for an impossible knee angle (Eq. A.4)
    z0 = float(kin.contact_height(body, q0))
    if z0 <= 0:
        raise BodyParameterError(
            f"initial posture puts the hip surface {z0:.3f} m below the ground (valid: above it, > 0 m)"
        )

    ratio = body.shank.length_m / body.thigh.length_m
    p = params.as_tuple()
    from hipfrac_core.body import _eom_generated as gen

    w2 = 0.5 * body.hip_width_m
    l1, l2 = body.shank.length_m, body.thigh.length_m
    nfev = [0]

    def rhs(t, y):
        nfev[0] += 1
        q = y[:3]
        qd = y[3:]
        # Python floats: the generated scalar code runs ~2x faster than on numpy scalars
        H, cg = gen.dynamics(p, q.tolist(), qd.tolist())
        tau = tau_fn(t, q, qd)
        return np.concatenate([qd, np.linalg.solve(H, tau - cg)])

    def ev_contact(t, y):
        a, b, g = y[0], y[1], y[2]
        s = ratio * math.sin(b)
        L = l1 * math.cos(b) + l2 * math.sqrt(max(0.0, 1.0 - s * s))
        if opts.contact == "surface":
            return L * math.cos(a) - w2 * math.sin(g)
        eps = math.radians(opts.epsilon_deg) if opts.epsilon_deg is not None else math.acos(min(1.0, w2 / L))
        return eps - a

    _terminal_event(ev_contact, direction=-1)

    def ev_knee(t, y):
        return 0.9999 - abs(ratio * math.sin(y[1]))

    _terminal_event(ev_knee, direction=-1)

    from scipy.integrate import solve_ivp  # scipy.integrate and scipy.optimize (0.14 s of CPU): only when a fall is run

    t_start = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, opts.t_max_s), np.concatenate([q0, qd0]), method=opts.method,
                    rtol=opts.rtol, atol=opts.atol, events=(ev_contact, ev_knee), dense_output=True)
    t_int = time.perf_counter() - t_start
    if sol.status == -1:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    impacted = bool(len(sol.t_events[0]))
    if impacted:
        t_end = float(sol.t_events[0][0])
        termination = "impact"
    elif len(sol.t_events[1]):
        t_end = float(sol.t_events[1][0])
        termination = "knee limit of Eq. (A.4)"
        warns.append("the knee angle beta reached the limit l1 sin(beta) = l2 of Eq. (A.4) before impact")
    else:
        t_end = float(sol.t[-1])
        termination = "t_max"
        warns.append(f"no impact within t_max_s = {opts.t_max_s} s")
    if recorded is not None and t_end > recorded.duration_s + 1e-9:
        warns.append(
            f"the fall ({t_end:.3f} s) outlasts the recording ({recorded.duration_s:.3f} s); "
            f"joints are {'passive' if recorded.after == 'zero' else 'held'} after it"
        )
    dt = 1.0 / opts.sample_rate_hz
    ts = np.arange(0.0, t_end, dt)
    if ts.size == 0 or t_end - ts[-1] > 1e-12:
        ts = np.append(ts, t_end)
    Y = sol.sol(ts).T
    Y[-1] = sol.y_events[0][0] if impacted else Y[-1]
    q = Y[:, :3]
    qd = Y[:, 3:]
    ql, qdl = q.tolist(), qd.tolist()
    energy = np.array([sum(gen.energy(p, ql[i], qdl[i])) for i in range(len(ts))])
    tau = np.array([tau_fn(ts[i], q[i], qd[i]) for i in range(len(ts))])
    return FallResult(
        t_s=ts, q_rad=q, qdot_rad_s=qd,
        joint_positions_m=kin.joint_positions(body, q, kappa_rad=kappa),
        hip_velocity_m_s=kin.hip_velocity(body, q, qd),
        contact_velocity_m_s=kin.contact_velocity(body, q, qd),
        energy_j=energy, tau_n_m=tau,
        impact_time_s=t_end, impact_index=len(ts) - 1, impacted=impacted,
        sample_rate_hz=float(opts.sample_rate_hz), kappa_rad=kappa, contact=opts.contact,
        torque_model=tau_name, termination=termination, integration_time_s=t_int,
        n_rhs_evaluations=nfev[0], warnings=tuple(warns),
    )
