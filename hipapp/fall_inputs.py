"""The fall inputs of a case (thesis Chapter 4): initial conditions, torques, fall height, hip K and C.

:class:`FallInputs` is a :class:`param.Parameterized` model (no panel) whose
defaults are the core's one copy of the thesis's initial conditions
(``hipfrac_core.body.fall.THESIS_INITIAL_CONDITIONS``).
:meth:`FallInputs.body_level_options` turns them into the core's options;
:func:`fall_conditions` lists the conditions a result was computed with, in
words, and says "standard fall" only when they are the thesis defaults
(:func:`is_standard_fall`).  Both are the core's
(:mod:`hipfrac_core.report.fall_conditions`, which the report uses too),
imported here so that ``hipapp.fall_inputs.fall_conditions`` keeps working.
"""
from __future__ import annotations

import dataclasses
import hashlib
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import param

from hipfrac_core.body.fall import THESIS_INITIAL_CONDITIONS, TORQUE_MODELS, FallOptions
from hipfrac_core.body.kinematics import delta
from hipfrac_core.body.level import BodyLevelOptions
from hipfrac_core.body.torques import fit_polynomial_trajectory, read_recording
from hipfrac_core.errors import HipfracError, InputError
from hipfrac_core.report.fall_conditions import fall_conditions, is_standard_fall

from .words import MAX_RECORDING_BYTES, checked_upload

__all__ = ["FallInputs", "FallRecording", "FALL_INPUTS", "fall_conditions", "is_standard_fall"]

#: The fall inputs of a case (a new case resets them).
FALL_INPUTS = (*THESIS_INITIAL_CONDITIONS, "kappa_deg", "torques", "fall_from", "drop_height_m", "fall_recording",
               "kc_source", "stiffness_kn_per_m", "damping_kn_s_per_m")


@dataclasses.dataclass(frozen=True, repr=False)
class FallRecording:
    """A user's fall recording, read by ``hipfrac_core.body.torques.read_recording``.

    ``t_s`` (n,) s from the file, ``q_rad`` (n, 3) [alpha, beta, gamma] rad,
    ``kind`` "angles" or "markers", ``sha256`` of the file's bytes,
    ``trajectory`` the core's 4th-order fit of it (``fit_polynomial_trajectory``,
    the thesis's method of Eqs. 4.5-4.7 and FallOptions' default
    ``recording_method``) that the fall is given.
    """

    filename: str
    sha256: str
    kind: str
    t_s: Any
    q_rad: Any
    trajectory: Any

    @property
    def n_samples(self) -> int:
        return int(len(self.t_s))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def __repr__(self):  # short and content-addressed
        return f"FallRecording(sha256={self.sha256[:12]}, {self.kind}, n={self.n_samples})"


class FallInputs(param.Parameterized):
    """Fall conditions of one case (thesis Section 4.2; units in the names)."""

    alpha_deg = param.Number(default=THESIS_INITIAL_CONDITIONS["alpha_deg"], bounds=(-45.0, 45.0), doc="Initial alpha (whole leg from vertical, frontal plane), deg.")
    beta_deg = param.Number(default=THESIS_INITIAL_CONDITIONS["beta_deg"], bounds=(-45.0, 45.0), doc="Initial beta (shank, sagittal plane), deg.")
    gamma_deg = param.Number(default=THESIS_INITIAL_CONDITIONS["gamma_deg"], bounds=(-60.0, 60.0), doc="Initial gamma (trunk lateral flexion), deg.")
    alpha_rate_deg_s = param.Number(default=THESIS_INITIAL_CONDITIONS["alpha_rate_deg_s"], bounds=(-300.0, 300.0), doc="Initial d(alpha)/dt, deg/s.")
    beta_rate_deg_s = param.Number(default=THESIS_INITIAL_CONDITIONS["beta_rate_deg_s"], bounds=(-300.0, 300.0), doc="Initial d(beta)/dt, deg/s.")
    gamma_rate_deg_s = param.Number(default=THESIS_INITIAL_CONDITIONS["gamma_rate_deg_s"], bounds=(-300.0, 300.0), doc="Initial d(gamma)/dt, deg/s.")
    kappa_deg = param.Number(default=None, allow_None=True, bounds=(-60.0, 60.0), doc="Constant trunk angle kappa, deg (empty: the default).")
    torques = param.Selector(default=FallOptions.torques, objects=list(TORQUE_MODELS), doc="Joint torque model (default: the core's, passive joints).")
    fall_from = param.Selector(default="standing", objects=["standing", "drop"], doc="Standing (Section 4.2 initial conditions) or a protected drop from the hip drop height, released from rest (Section 4.4).")
    drop_height_m = param.Number(default=0.20, bounds=(0.05, 0.40), doc="Hip drop height of a protected drop, m (0.05-0.40, the fall tests of Section 4.4).")
    fall_recording = param.Parameter(default=None, doc="The fall recording used with torques from a recording (see load_fall_recording), or None.")
    kc_source = param.Selector(default="stt", objects=["stt", "bw", "bh", "bmi"], doc="Body parameter the K and C correlations use (Tables 4.1/4.2).")
    stiffness_kn_per_m = param.Number(default=None, allow_None=True, bounds=(1.0, 1000.0), doc="Given hip stiffness K, kN/m (overrides the correlation).")
    damping_kn_s_per_m = param.Number(default=None, allow_None=True, bounds=(0.0, 100.0), doc="Given hip damping C, kN s/m (overrides the correlation).")

    def fall_option_values(self) -> dict[str, Any]:
        """The fall inputs as FallOptions keyword arguments (deg, deg/s, m).

        ``drop_height_m`` is None when falling from standing; ``recording``
        is the uploaded recording's trajectory, given only with the
        "recorded" torque model (without one the core explains what is missing).
        """
        d = {k: getattr(self, k) for k in THESIS_INITIAL_CONDITIONS}
        if self.kappa_deg is not None:
            d["kappa_deg"] = self.kappa_deg
        d["torques"] = self.torques
        d["drop_height_m"] = float(self.drop_height_m) if self.fall_from == "drop" else None
        if self.torques == "recorded" and self.fall_recording is not None:
            d["recording"] = self.fall_recording.trajectory
        return d

    def body_level_options(self) -> BodyLevelOptions:
        """The fall and impact options of the Fall step (core types, SI units)."""
        fall = FallOptions(**self.fall_option_values())
        if (self.stiffness_kn_per_m is None) != (self.damping_kn_s_per_m is None):
            raise InputError("give both the hip stiffness K and the damping C, or neither (then the correlations give them)")
        kw = {}
        if self.stiffness_kn_per_m is not None:
            kw["stiffness_n_per_m"] = self.stiffness_kn_per_m * 1e3
            kw["damping_n_s_per_m"] = self.damping_kn_s_per_m * 1e3
        return BodyLevelOptions(fall=fall, kc_source=self.kc_source, **kw)

    def reset_fall_defaults(self) -> None:
        """Back to the thesis's initial conditions (Section 4.2): standing, default torques.

        A loaded recording is kept (it is unused until torques='recorded').
        """
        reset = {"inputs_reset": self.inputs_reset + 1} if "inputs_reset" in self.param else {}
        self.param.update(**THESIS_INITIAL_CONDITIONS, kappa_deg=None, torques=self.param.torques.default,
                          fall_from="standing", **reset)

    def load_fall_recording(self, data: bytes, filename: str) -> FallRecording:
        """Read an uploaded fall recording CSV with the core's reader.

        An angle CSV (``t_s`` and ``alpha_rad, beta_rad, gamma_rad`` or
        ``*_deg``) or a joint-marker CSV (``t_s`` and
        ``{ankle,knee,hip,head}_{x,y,z}_m``), as
        ``hipfrac_core.body.torques.read_recording`` takes them.

        Raises
        ------
        InputError
            Empty or too large a file, or one the core cannot read (its
            message, naming the file, is kept).
        """
        name = str(filename or "recording.csv")
        data = checked_upload(data, name, "recording", MAX_RECORDING_BYTES)
        # The core reads a path: a private temporary copy, whose path is put
        # back to the user's file name in messages.
        with tempfile.TemporaryDirectory(prefix="hipapp-recording-") as tmp:
            path = Path(tmp) / "recording.csv"
            path.write_bytes(data)
            try:
                t, q, kappa = read_recording(path)
                traj = fit_polynomial_trajectory(t, q, source="recording (4th-order fit)")
            except UnicodeDecodeError:
                raise InputError(f"could not read {name!r} as a recording: it is not a text (CSV) file") from None
            except HipfracError as exc:  # RecordingError: the core's words, with the user's file name
                msg = str(exc).replace(str(path), name).replace("recording.csv", name)
                raise InputError(f"could not read {name!r} as a recording: {msg}") from None
        rec = FallRecording(filename=name, sha256=hashlib.sha256(data).hexdigest(),
                            kind="angles" if kappa is None else "markers", t_s=t, q_rad=q, trajectory=traj)
        self.fall_recording = rec
        return rec

    def clear_fall_recording(self) -> None:
        self.fall_recording = None

    def check_recording_fits(self, body) -> None:
        """Plain words, instead of a failure deep in the inverse dynamics, when the recorded knee angle is
        impossible for this body's shank and thigh (the core's Eq. A.4 check, kinematics.delta)."""
        rec = self.fall_recording if self.torques == "recorded" else None
        if rec is None:
            return
        traj = rec.trajectory
        ts = np.linspace(0.0, float(traj.duration_s), 201)
        try:
            delta(body, traj.q(ts)[1])
        except HipfracError as exc:  # BodyParameterError
            raise InputError(f"the recording {rec.filename!r} does not fit this body: {exc}") from None
