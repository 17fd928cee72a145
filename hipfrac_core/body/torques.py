"""Joint moments tau(t, q, q_dot) on the right-hand side of Eq. (4.4) / (A.13).

Three models (thesis Section 4.2 and the errata's "points left open"):

* :class:`PassiveTorques` -- no joint action at all: the worst case and the
  default.
* :class:`JointStiffness` -- linear springs and dampers on the knee angle
  beta and the hip angle gamma about the initial posture q0,
  ``tau_i = -k_i (q_i - q0_i) - c_i qdot_i``; the ankle (alpha) stays free,
  as in the thesis, which only reports tau_beta and tau_gamma.  By default
  (:meth:`JointStiffness.about_posture`) ``k_i`` equals the joint's
  gravitational stiffness ``|dG_i/dq_i|`` at q0 (so the joint just holds the
  posture against gravity to first order) and ``c_i = 2 zeta sqrt(k_i H_ii)``
  with zeta = 0.3.
* :class:`RecordedTorques` -- inverse dynamics of a recorded trajectory
  (Eqs. 4.4-4.7): tau(t) = H(q) q_dd + C(q, q_dot) + G(q) with q(t) either a
  fourth-order polynomial fit (the thesis's method, :class:`PolynomialTrajectory`)
  or finite-difference derivatives of the samples.  All three moments are
  applied so that re-substituting them reproduces the recording (the thesis
  reports tau_beta and tau_gamma; tau_alpha is the ankle's).  After the end
  of the recording the joints are passive (``after="zero"``) or keep the
  last moment (``after="hold"``).

Recordings: :func:`read_angle_csv` (columns ``t_s, alpha_rad, beta_rad,
gamma_rad`` -- or ``_deg``) and :func:`read_marker_csv` (``t_s`` and
``ankle_x_m .. head_z_m``: joint-centre markers, left/right already
averaged as in Section 4.4) converted by :func:`markers_to_angles`.
Marker frame: x anterior, y lateral with the fall towards -y, z up.
Units: s, rad, N m.
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hipfrac_core.body import equations as eom
from hipfrac_core.body.segments import BodyParameterError
from hipfrac_core.errors import RecordingError

__all__ = [
    "PassiveTorques",
    "JointStiffness",
    "PolynomialTrajectory",
    "RecordedTorques",
    "thesis_trajectory",
    "fit_polynomial_trajectory",
    "markers_to_angles",
    "read_angle_csv",
    "read_marker_csv",
    "RecordingError",
]




@dataclass(frozen=True)
class PassiveTorques:
    """No joint moments (tau = 0): the worst case."""

    name: str = "passive"

    def __call__(self, t, q, qd):
        return np.zeros(3)


@dataclass(frozen=True)
class JointStiffness:
    """Linear spring-damper joints about ``q0_rad`` (N m/rad, N m s/rad).

    Examples
    --------
    >>> js = JointStiffness(q0_rad=(0.0, 0.1, 0.2), stiffness_n_m_per_rad=(0.0, 100.0, 200.0),
    ...                     damping_n_m_s_per_rad=(0.0, 1.0, 2.0))
    >>> js(0.0, np.array([0.3, 0.2, 0.2]), np.array([0.0, 1.0, 0.0]))
    array([  0., -11.,   0.])
    """

    q0_rad: tuple[float, float, float]
    stiffness_n_m_per_rad: tuple[float, float, float]
    damping_n_m_s_per_rad: tuple[float, float, float]
    name: str = "stiffness"

    def __call__(self, t, q, qd):
        k = np.asarray(self.stiffness_n_m_per_rad)
        c = np.asarray(self.damping_n_m_s_per_rad)
        return -k * (np.asarray(q) - np.asarray(self.q0_rad)) - c * np.asarray(qd)

    @classmethod
    def about_posture(cls, params: "eom.EomParams", q0_rad, *, stiffness_scale: float = 1.0,
                      damping_ratio: float = 0.3, joints=(1, 2)) -> "JointStiffness":
        """Default joint springs: k_i = scale |dG_i/dq_i|(q0), c_i = 2 zeta sqrt(k_i H_ii).

        ``joints`` are the indices that get a spring (default beta, gamma).
        """
        if stiffness_scale < 0 or damping_ratio < 0:
            raise BodyParameterError(
                f"stiffness_scale = {stiffness_scale!r}, damping_ratio = {damping_ratio!r}: both must be >= 0"
            )
        q0 = np.asarray(q0_rad, dtype=float)
        H = eom.mass_matrix(params, q0)
        k = np.zeros(3)
        c = np.zeros(3)
        h = 1e-6
        for i in joints:
            dq = np.zeros(3)
            dq[i] = h
            dG = (eom.gravity_vector(params, q0 + dq)[i] - eom.gravity_vector(params, q0 - dq)[i]) / (2 * h)
            k[i] = stiffness_scale * abs(dG)
            c[i] = 2.0 * damping_ratio * np.sqrt(k[i] * H[i, i])
        return cls(q0_rad=(float(q0[0]), float(q0[1]), float(q0[2])),
                   stiffness_n_m_per_rad=(float(k[0]), float(k[1]), float(k[2])),
                   damping_n_m_s_per_rad=(float(c[0]), float(c[1]), float(c[2])))


@dataclass(frozen=True)
class PolynomialTrajectory:
    """q_i(t) = sum_j a_ij t^(4-j), the form of Eqs. (4.5)-(4.7).

    ``coeffs`` (3, order+1), highest power first, angles in rad, t in s;
    valid on [0, ``duration_s``].

    >>> p = PolynomialTrajectory(coeffs=((0, 0, 1.0, 0, 0.1), (0, 0, 0, 0, 0.2), (0, 0, 0, 1.0, 0)), duration_s=1.0)
    >>> p.q(0.5), p.qdd(0.5)
    (array([0.35, 0.2 , 0.5 ]), array([2., 0., 0.]))
    """

    coeffs: tuple
    duration_s: float
    source: str = "polynomial"

    def _c(self):
        return np.asarray(self.coeffs, dtype=float)

    def q(self, t):
        return np.array([np.polyval(c, t) for c in self._c()])

    def qd(self, t):
        return np.array([np.polyval(np.polyder(c), t) for c in self._c()])

    def qdd(self, t):
        return np.array([np.polyval(np.polyder(c, 2), t) for c in self._c()])

    def state(self, t: float):
        """(q, q_dot, q_dd) at a scalar time t, as lists of Python floats (fast path, Horner)."""
        out_q, out_qd, out_qdd = [], [], []
        t = float(t)
        for c in self.coeffs:
            n = len(c) - 1
            v = d1 = d2 = 0.0
            for j, a in enumerate(c):
                p = n - j  # power of t
                v = v * t + a
                if p >= 1:
                    d1 = d1 * t + p * a
                if p >= 2:
                    d2 = d2 * t + p * (p - 1) * a
            out_q.append(v)
            out_qd.append(d1)
            out_qdd.append(d2)
        return out_q, out_qd, out_qdd


def fit_polynomial_trajectory(t_s, q_rad, *, order: int = 4, source: str = "fit") -> PolynomialTrajectory:
    """Least-squares polynomial fit of recorded angles (the method of Eqs. 4.5-4.7).

    ``t_s`` (n,), ``q_rad`` (n, 3); time is shifted so the recording starts at 0.
    """
    t, q = _check_recording(t_s, q_rad)
    t = t - t[0]
    coeffs = tuple(tuple(np.polyfit(t, q[:, i], order)) for i in range(3))
    return PolynomialTrajectory(coeffs=coeffs, duration_s=float(t[-1]), source=source)


def thesis_trajectory(name: str, body=None, *, kappa_rad: float = 0.0) -> PolynomialTrajectory:
    """The polynomial trajectory of Eq. (4.5), (4.6) or (4.7) for ``thesis-1..3``.

    The thesis does not say over which time span the fits hold; the fits
    were made "from the release point to the impact moment".  With ``body``
    given, the span ends at the polynomial posture's lowest hip contact
    surface (the first ground crossing, else the minimum of the contact
    height before the quartic runs away, searched on 0-0.6 s in 1 ms steps) -- the impact of the
    harness fall; without it, 0.25 s (an assumption).  Beyond its span the
    quartic runs away, so torques after it are not taken from it.
    """
    from hipfrac_core.body.segments import _data_path

    data = json.loads(_data_path("thesis_trajectories.json").read_text())
    if name not in data["subjects"]:
        raise RecordingError(f"no thesis trajectory for {name!r}; expected one of {sorted(data['subjects'])}")
    d = data["subjects"][name]
    traj = PolynomialTrajectory(coeffs=tuple(tuple(d[k]) for k in ("alpha", "beta", "gamma")),
                                duration_s=0.25, source=f"thesis Eq. ({d['equation']})")
    if body is not None:
        from hipfrac_core.body.kinematics import contact_height

        ts = np.arange(0.0, 0.6, 1e-3)
        qs = traj.q(ts).T
        qs[:, 1] = np.clip(qs[:, 1], -1.5, 1.5)
        try:
            z = contact_height(body, qs)
        except BodyParameterError:
            z = None
        dur = 0.25
        if z is not None:
            # lowest point before the quartic runs away (z back above z(0) + 5 cm)
            away = np.nonzero(z > z[0] + 0.05)[0]
            stop = away[0] if away.size else z.size
            below = np.nonzero(z[:stop] <= 0)[0]
            dur = float(ts[below[0]] if below.size else ts[int(np.argmin(z[:stop]))])
        traj = PolynomialTrajectory(coeffs=traj.coeffs, duration_s=max(dur, 0.01), source=traj.source)
    return traj


@dataclass(frozen=True)
class RecordedTorques:
    """Joint moments by inverse dynamics of a recorded trajectory (Eq. 4.4).

    Build with :meth:`from_polynomial` or :meth:`from_samples`.
    ``t_s`` (n,) and ``tau_n_m`` (n, 3) are the sampled moments (for
    plotting/export); with a polynomial the moments are evaluated exactly.
    """

    t_s: np.ndarray
    tau_n_m: np.ndarray
    q0_rad: tuple
    qd0_rad_s: tuple
    duration_s: float
    after: str = "zero"
    trajectory: PolynomialTrajectory | None = None
    params: eom.EomParams | None = None
    name: str = "recorded"
    source: str = "recording"

    def __call__(self, t, q, qd):
        if t > self.duration_s:
            if self.after == "zero":
                return np.zeros(3)
            t = self.duration_s
        if self.trajectory is not None:
            q, qd, qdd = self.trajectory.state(t)
            H, rhs = self._dyn(q, qd)
            return H @ np.asarray(qdd) + rhs
        return np.array([np.interp(t, self.t_s, self.tau_n_m[:, i]) for i in range(3)])

    def _dyn(self, q, qd):
        from hipfrac_core.body import _eom_generated as gen

        if self.params is None:
            raise RecordingError("recorded moments from a trajectory need the body's EomParams; build with "
                                 "from_polynomial or from_samples")
        return gen.dynamics(self.params.as_tuple(), q, qd)

    @classmethod
    def from_polynomial(cls, params, traj: PolynomialTrajectory, *, after: str = "zero", dt_s: float = 5e-3):
        _check_after(after)
        ts = np.arange(0.0, traj.duration_s + 0.5 * dt_s, dt_s)
        tau = np.array([eom.inverse_dynamics(params, traj.q(t), traj.qd(t), traj.qdd(t)) for t in ts])
        return cls(t_s=ts, tau_n_m=tau, q0_rad=tuple(traj.q(0.0)), qd0_rad_s=tuple(traj.qd(0.0)),
                   duration_s=float(traj.duration_s), after=after, trajectory=traj, params=params,
                   source=traj.source)

    @classmethod
    def from_samples(cls, params, t_s, q_rad, *, method: str = "polynomial", after: str = "zero"):
        """From sampled angles: ``method`` "polynomial" (4th-order fit, thesis) or
        "finite-difference" (second-order central differences, np.gradient)."""
        _check_after(after)
        t, q = _check_recording(t_s, q_rad)
        if method == "polynomial":
            return cls.from_polynomial(params, fit_polynomial_trajectory(t, q, source="recording (4th-order fit)"),
                                       after=after)
        if method != "finite-difference":
            raise RecordingError(f"method = {method!r} is not one of 'polynomial', 'finite-difference'")
        t = t - t[0]
        qd = np.gradient(q, t, axis=0, edge_order=2)
        qdd = np.gradient(qd, t, axis=0, edge_order=2)
        tau = np.array([eom.inverse_dynamics(params, q[i], qd[i], qdd[i]) for i in range(len(t))])
        return cls(t_s=t, tau_n_m=tau, q0_rad=tuple(q[0]), qd0_rad_s=tuple(qd[0]), duration_s=float(t[-1]),
                   after=after, params=params, source="recording (finite differences)")


def _check_after(after):
    if after not in ("zero", "hold"):
        raise RecordingError(f"after = {after!r} is not one of 'zero', 'hold'")


def _check_recording(t_s, q_rad):
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(q_rad, dtype=float)
    if t.ndim != 1 or q.shape != (t.size, 3):
        raise RecordingError(f"expected t_s of shape (n,) and q_rad of shape (n, 3), got {t.shape} and {q.shape}")
    if t.size < 6:
        raise RecordingError(f"a recording needs at least 6 samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise RecordingError("the recording contains non-finite values")
    if np.any(np.diff(t) <= 0):
        raise RecordingError("recording times must increase strictly")
    return t, q


def markers_to_angles(ankle_m, knee_m, hip_m, head_m):
    """Generalized coordinates from joint-centre marker positions (Section 4.4).

    Each argument has shape (n, 3) in m (x anterior, y lateral with the
    fall towards -y, z up).  Returns ``q_rad`` (n, 3) = (alpha, beta, gamma)
    and ``kappa_rad`` (n,):

    * alpha: angle of the ankle->hip line's projection on the yz plane from vertical;
    * beta: angle between the shank and the ankle->hip line (positive with the
      knee behind it, the model's convention knee = l1 (-sin b, ...));
    * gamma: angle of the hip->head line's projection on the yz plane from vertical;
    * kappa: inclination of the hip->head line out of the yz plane.

    >>> a = np.zeros((1, 3)); k = np.array([[0.0, 0.0, 0.43]]); h = np.array([[0.0, 0.0, 0.88]])
    >>> q, kap = markers_to_angles(a, k, h, np.array([[0.0, -0.85, 0.88]]))
    >>> np.round(np.degrees(q), 1) + 0.0
    array([[ 0.,  0., 90.]])
    """
    ankle, knee, hip, head = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (ankle_m, knee_m, hip_m, head_m))
    k = knee - ankle
    h = hip - ankle
    tr = head - hip
    alpha = np.arctan2(-h[:, 1], h[:, 2])
    eL = h / np.linalg.norm(h, axis=1, keepdims=True)
    ex = np.array([1.0, 0.0, 0.0]) - eL[:, :1] * eL
    ex /= np.linalg.norm(ex, axis=1, keepdims=True)
    beta = np.arctan2(-np.sum(k * ex, axis=1), np.sum(k * eL, axis=1))
    gamma = np.arctan2(-tr[:, 1], tr[:, 2])
    kappa = np.arcsin(np.clip(tr[:, 0] / np.linalg.norm(tr, axis=1), -1, 1))
    return np.stack([alpha, beta, gamma], axis=1), kappa


def _read_csv(path):
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecordingError(f"recording file {str(p)!r} does not exist") from None
    except UnicodeDecodeError:
        raise RecordingError(f"recording file {str(p)!r} is not UTF-8 text; expected a CSV file") from None
    rows = [r for r in csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#"))]
    if len(rows) < 2:
        raise RecordingError(f"recording file {str(p)!r} has no data rows")
    header = [h.strip() for h in rows[0]]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]])
    except ValueError as e:
        raise RecordingError(f"recording file {str(p)!r}: non-numeric value ({e})") from None
    if data.shape[1] != len(header):
        raise RecordingError(f"recording file {str(p)!r}: rows have {data.shape[1]} values, header {len(header)}")
    return header, data


def read_angle_csv(path):
    """Read ``t_s, alpha_rad, beta_rad, gamma_rad`` (or ``*_deg``); returns (t_s, q_rad)."""
    header, data = _read_csv(path)
    cols = {h: i for i, h in enumerate(header)}
    if "t_s" not in cols:
        raise RecordingError(f"angle recording needs a 't_s' column; got columns {header}")
    q = []
    for name in ("alpha", "beta", "gamma"):
        if f"{name}_rad" in cols:
            q.append(data[:, cols[f"{name}_rad"]])
        elif f"{name}_deg" in cols:
            q.append(np.radians(data[:, cols[f"{name}_deg"]]))
        else:
            raise RecordingError(f"angle recording needs '{name}_rad' or '{name}_deg'; got columns {header}")
    return _check_recording(data[:, cols["t_s"]], np.stack(q, axis=1))


MARKERS = ("ankle", "knee", "hip", "head")


def read_marker_csv(path):
    """Read ``t_s`` and ``{ankle,knee,hip,head}_{x,y,z}_m``; returns (t_s, q_rad, kappa_rad)."""
    header, data = _read_csv(path)
    cols = {h: i for i, h in enumerate(header)}
    need = ["t_s"] + [f"{m}_{c}_m" for m in MARKERS for c in "xyz"]
    missing = [n for n in need if n not in cols]
    if missing:
        raise RecordingError(f"marker recording is missing columns {missing}; got {header}")
    pos = [data[:, [cols[f"{m}_{c}_m"] for c in "xyz"]] for m in MARKERS]
    q, kappa = markers_to_angles(*pos)
    t, q = _check_recording(data[:, cols["t_s"]], q)
    return t, q, kappa


def read_recording(path):
    """Angle or marker CSV, recognised by its header; returns (t_s, q_rad, kappa_rad or None)."""
    header, _ = _read_csv(path)
    if "ankle_x_m" in header:
        return read_marker_csv(path)
    t, q = read_angle_csv(path)
    return t, q, None


__all__ += ["read_recording", "MARKERS"]
