"""The fall prior: distributions over plausible sideways falls of one patient (issue 15).

It lives in the body level because what it spreads are the body level's
inputs (initial conditions, torques, impact angle, STT, K and C); the fall
ensemble (:mod:`hipfrac_core.ensemble`) samples it, and a case's options
(:class:`~hipfrac_core.options.AssessOptions`) resolve the default prior
into the case hash without importing the ensemble.

A :class:`FallPrior` is read from a versioned JSON file
(``hipfrac_core/data/fall_prior_v1.json`` is the default) and maps points of
the unit hypercube to ensemble members.  Every component is centred on the
assessment's single fall (:class:`~hipfrac_core.body.fall.FallOptions`,
the patient's STT, K and C of Tables 4.1/4.2, the thesis's medial force) and
only adds spread about it, so a prior whose spreads are all zero
(:meth:`FallPrior.scaled` ``(0)``, or every component disabled) gives
members identical to the single fall.

JSON schema (version 1)
-----------------------
``schema`` = "hipfrac-fall-prior", ``version`` = 1, ``components``: an object
with these members, each with ``enabled`` (bool) and ``source`` (text):

``initial_angles``   ``distribution`` "truncated-normal", ``truncate_sd``,
                     ``cv``: {"alpha", "beta", "gamma"} coefficients of
                     variation, or "thesis-volunteers" (derived, see below).
                     SD_i = cv_i |centre_i| (deg).
``initial_rates``    as above with ``sd_deg_s``: {"alpha", "beta", "gamma"}
                     in deg/s, or "thesis-volunteers".
``kappa``            ``distribution`` "uniform-offset", ``low_deg``,
                     ``high_deg``: kappa = centre + U(low, high).
``impact_angle``     "uniform-offset", ``low_deg``, ``high_deg``: angle of
                     the forces from the FE horizontal (see
                     :func:`hipfrac_core.femur.loads.fall_directions`).
``torque_model``     mixture: ``p_stiffness`` (share of the joint
                     spring-damper model, else passive), ``stiffness_scale_low``,
                     ``stiffness_scale_high`` (uniform), ``damping_ratio``.
``stt_error``        "truncated-normal" additive error, ``sd_m`` by
                     ``BodySetup.stt_source`` (key "default" otherwise),
                     ``min_stt_m``, ``truncate_sd``.
``kc_scatter``       "lognormal" factors on K and C, ``sd_ln``: {"male":
                     {"K", "C"}, "female": {...}} or "tables-4.1-4.2"
                     (derived from ``r2`` and ``sd_ln_stt_fit``), ``truncate_sd``.
``protected_fall``   ``share`` of hip drops of Section 4.4 from a height
                     U(``drop_height_low_m``, ``drop_height_high_m``),
                     released from rest.

Derivations (:meth:`FallPrior.resolved` replaces the strings by numbers):

* "thesis-volunteers": Eqs. (4.5)-(4.7) give each volunteer's alpha, beta,
  gamma as quartics in t; their constant terms are the initial angles and
  their linear terms the initial rates.  Angles: cv = sample SD (ddof 1) /
  mean over the three volunteers (relative: the harness postures started
  from other absolute angles than a fall from standing).  Rates: the sample
  SD itself in deg/s (gamma'(0) changes sign between volunteers, so a
  relative spread is meaningless).
* "tables-4.1-4.2": for a power law y = a x^b fitted with coefficient of
  determination r^2, var(ln y) = b^2 var(ln x) / r^2 and the residual SD is
  |b| SD(ln x) sqrt((1 - r^2) / r^2); b from the STT rows of Tables 4.1/4.2.

Sampling dimensions: only components that are enabled **and** have a
non-zero spread take dimensions (:meth:`FallPrior.dimensions`), in a fixed
order, so the same seed gives the same members.
"""
from __future__ import annotations

import copy
import json
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy import stats

from hipfrac_core.errors import InputError

__all__ = ["FallPrior", "Members", "Centre", "DEFAULT_PRIOR_PATH", "COMPONENTS", "volunteer_spreads",
           "kc_residual_sd_ln"]

DEFAULT_PRIOR_PATH = Path(__file__).resolve().parents[1] / "data" / "fall_prior_v1.json"
COMPONENTS = ("initial_angles", "initial_rates", "kappa", "impact_angle", "torque_model", "stt_error",
              "kc_scatter", "protected_fall")
_ANG = ("alpha", "beta", "gamma")


def volunteer_spreads() -> dict:
    """cv of the initial angles and SD (deg/s) of the initial rates over the thesis's three volunteers.

    From the constant and linear coefficients of Eqs. (4.5)-(4.7)
    (``thesis_trajectories.json``; angles in rad).
    """
    from hipfrac_core.body.segments import _data_path

    d = json.loads(_data_path("thesis_trajectories.json").read_text())["subjects"]
    q0 = np.array([[d[s][a][-1] for a in _ANG] for s in sorted(d)])   # rad
    qd0 = np.array([[d[s][a][-2] for a in _ANG] for s in sorted(d)])  # rad/s
    cv = q0.std(axis=0, ddof=1) / np.abs(q0.mean(axis=0))
    sd = np.degrees(qd0.std(axis=0, ddof=1))
    return {"cv": dict(zip(_ANG, map(float, cv))), "sd_deg_s": dict(zip(_ANG, map(float, sd)))}


def kc_residual_sd_ln(*, exponent: float, r2: float, sd_ln_x: float) -> float:
    """Residual SD of ln y of a power-law fit y = a x^b with r^2: |b| SD(ln x) sqrt((1 - r^2) / r^2).

    >>> round(kc_residual_sd_ln(exponent=-1.0, r2=0.5, sd_ln_x=0.3), 12)
    0.3
    """
    if not 0 < r2 <= 1:
        raise InputError(f"r2 must be in (0, 1], got {r2!r}")
    return abs(exponent) * sd_ln_x * math.sqrt((1.0 - r2) / r2)


@dataclass(frozen=True)
class Centre:
    """The single fall the prior is centred on (SI, angles deg as FallOptions).

    ``fall`` a :class:`~hipfrac_core.body.fall.FallOptions`, ``stt_m`` and
    ``stt_source`` of the body, ``sex``.
    """

    fall: Any
    stt_m: float
    stt_source: str
    sex: str
    impact_angle_deg: float = 0.0


@dataclass(frozen=True)
class Members:
    """n ensemble members: fall inputs (:class:`~hipfrac_core.body.batch_fall.FallBatch`),
    STT (m), K and C factors, force angle (deg) and the unit-cube point each came from (n, d)."""

    falls: Any
    stt_m: np.ndarray
    k_factor: np.ndarray
    c_factor: np.ndarray
    impact_angle_deg: np.ndarray
    u: np.ndarray

    @property
    def n(self) -> int:
        return int(self.stt_m.size)


def _tn(u, sd, trunc):
    """Truncated standard normal quantile at u times sd (0 where sd == 0)."""
    z = stats.truncnorm.ppf(np.asarray(u, float), -trunc, trunc) if trunc else stats.norm.ppf(u)
    return np.asarray(sd, float) * z


@dataclass(frozen=True)
class FallPrior:
    """Versioned prior over falls (see module docstring for the schema)."""

    components: Mapping[str, Mapping[str, Any]]
    version: int = 1
    description: str = ""
    scale: float = 1.0
    source_path: str | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_json(cls, path: str | Path | None = None) -> "FallPrior":
        """Read a prior file (default :data:`DEFAULT_PRIOR_PATH`); refuses unknown schemas and components.

        The file is read through :func:`hipfrac_core.json_input.read_json_file`:
        a directory, a FIFO or a device, a file over 1 MiB or nested over 32
        deep is refused (:class:`InputError`) before it is read or parsed.
        """
        from hipfrac_core.json_input import read_json_file

        p = Path(path) if path is not None else DEFAULT_PRIOR_PATH
        d = read_json_file(p, what="fall prior file")
        if not isinstance(d, Mapping):
            raise InputError(f"fall prior file {str(p)!r} is not a hipfrac fall prior: expected a JSON object with "
                             f"\"schema\", \"version\" and \"components\", got a JSON {type(d).__name__}")
        return cls.from_dict(d, source_path=str(p))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source_path: str | None = None) -> "FallPrior":
        if d.get("schema") != "hipfrac-fall-prior" or d.get("version") != 1:
            raise InputError(f"not a version-1 hipfrac fall prior (schema {d.get('schema')!r}, "
                             f"version {d.get('version')!r})")
        comps = d.get("components", {})
        unknown = sorted(set(comps) - set(COMPONENTS))
        if unknown:
            raise InputError(f"unknown fall-prior components {unknown}; expected some of {list(COMPONENTS)}")
        full = {name: dict(comps.get(name, {"enabled": False})) for name in COMPONENTS}
        scale = d.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, numbers.Real):  # float("2") or True would pass
            from hipfrac_core.limits import PRIOR_RANGES

            raise InputError(f"scale must be a number in {PRIOR_RANGES['scale'].interval} "
                             f"({PRIOR_RANGES['scale'].unit}), got {scale!r}")
        return cls(components=full, version=1, description=str(d.get("description", "")),
                   scale=float(scale), source_path=source_path)

    @classmethod
    def default(cls) -> "FallPrior":
        return cls.from_json(DEFAULT_PRIOR_PATH)

    def to_dict(self) -> dict:
        return {"schema": "hipfrac-fall-prior", "version": self.version, "description": self.description,
                "scale": self.scale, "components": copy.deepcopy(dict(self.components))}

    def scaled(self, factor: float) -> "FallPrior":
        """Every spread (SDs, ranges, mixture shares) multiplied by ``factor`` (0: the single fall)."""
        if not (math.isfinite(factor) and factor >= 0):
            raise InputError(f"spread factor must be >= 0, got {factor!r}")
        return FallPrior(components=self.components, version=self.version, description=self.description,
                         scale=self.scale * float(factor), source_path=self.source_path)

    def without(self, *names: str) -> "FallPrior":
        """The prior with components ``names`` switched off."""
        bad = sorted(set(names) - set(COMPONENTS))
        if bad:
            raise InputError(f"unknown fall-prior components {bad}")
        comps = {k: ({**v, "enabled": False} if k in names else dict(v)) for k, v in self.components.items()}
        return FallPrior(components=comps, version=self.version, description=self.description, scale=self.scale,
                         source_path=self.source_path)

    def only(self, *names: str) -> "FallPrior":
        """The prior with every component but ``names`` switched off."""
        return self.without(*[c for c in COMPONENTS if c not in names])

    def resolved(self) -> "FallPrior":
        """A copy whose derived entries ("thesis-volunteers", "tables-4.1-4.2") are numbers."""
        from hipfrac_core.body.impact import KC_TABLES

        comps: dict[str, dict[str, Any]] = {k: copy.deepcopy(dict(v)) for k, v in self.components.items()}
        vs = None
        for name, key in (("initial_angles", "cv"), ("initial_rates", "sd_deg_s")):
            c = comps[name]
            if c.get(key) == "thesis-volunteers":
                vs = vs or volunteer_spreads()
                c[key] = vs[key]
                c["derived_from"] = "thesis-volunteers (Eqs. 4.5-4.7)"
        kc = comps["kc_scatter"]
        if kc.get("sd_ln") == "tables-4.1-4.2":
            sdx = float(kc["sd_ln_stt_fit"])
            kc["sd_ln"] = {sex: {"K": kc_residual_sd_ln(exponent=KC_TABLES[sex]["stt"][1], r2=kc["r2"][sex]["K"],
                                                        sd_ln_x=sdx),
                                 "C": kc_residual_sd_ln(exponent=KC_TABLES[sex]["stt"][3], r2=kc["r2"][sex]["C"],
                                                        sd_ln_x=sdx)}
                           for sex in ("male", "female")}
            kc["derived_from"] = "tables-4.1-4.2 (STT rows, r^2)"
        return FallPrior(components=comps, version=self.version, description=self.description, scale=self.scale,
                         source_path=self.source_path)

    # ------------------------------------------------------------------ sampling
    def _on(self, name: str) -> Mapping[str, Any] | None:
        c = self.components[name]
        return c if c.get("enabled", False) and self.scale > 0 else None

    def _sampled(self, name: str) -> Mapping[str, Any]:
        """Component ``name``, which has a sampling dimension (so it is on)."""
        c = self._on(name)
        if c is None:
            raise InputError(f"fall-prior component {name!r} is switched off but has a sampling dimension")
        return c

    def dimensions(self, centre: Centre) -> list[tuple[str, str]]:
        """(component, parameter) of each unit-cube dimension, in sampling order (resolved prior)."""
        r = self.resolved()
        dims: list[tuple[str, str]] = []
        c = r._on("initial_angles")
        if c:
            dims += [("initial_angles", a) for a in _ANG
                     if c["cv"][a] * abs(getattr(centre.fall, f"{a}_deg")) > 0]
        c = r._on("initial_rates")
        if c:
            dims += [("initial_rates", a) for a in _ANG if c["sd_deg_s"][a] > 0]
        for name in ("kappa", "impact_angle"):
            c = r._on(name)
            if c and c["high_deg"] != c["low_deg"]:
                dims.append((name, name))
        c = r._on("torque_model")
        if c and c["p_stiffness"] > 0:
            dims.append(("torque_model", "selector"))
            if c["stiffness_scale_high"] != c["stiffness_scale_low"]:
                dims.append(("torque_model", "stiffness_scale"))
        c = r._on("stt_error")
        if c and self._stt_sd(c, centre) > 0:
            dims.append(("stt_error", "stt"))
        c = r._on("kc_scatter")
        if c:
            dims += [("kc_scatter", k) for k in ("K", "C") if c["sd_ln"][centre.sex][k] > 0]
        c = r._on("protected_fall")
        if c and c["share"] > 0:
            dims += [("protected_fall", "selector"), ("protected_fall", "drop_height")]
        return dims

    @staticmethod
    def _stt_sd(c, centre) -> float:
        sd = c["sd_m"]
        return float(sd.get(centre.stt_source, sd.get("default", 0.0)))

    def members(self, u, centre: Centre) -> Members:
        """Members for unit-cube points ``u`` (n, d), d = len(self.dimensions(centre))."""
        from hipfrac_core.body.batch_fall import FallBatch

        r = self.resolved()
        s = self.scale
        dims = r.dimensions(centre)
        u = np.asarray(u, float).reshape(-1, len(dims)) if dims else np.zeros((np.asarray(u).shape[0], 0))
        n = u.shape[0]
        col = {d: u[:, i] for i, d in enumerate(dims)}
        f = centre.fall
        if f.torques not in ("passive", "stiffness"):
            raise InputError(f"the fall ensemble supports the 'passive' and 'stiffness' joint models, "
                             f"not {f.torques!r}")
        full = lambda v: np.full(n, float(v))  # noqa: E731
        ang = {a: full(getattr(f, f"{a}_deg")) for a in _ANG}
        rate = {a: full(getattr(f, f"{a}_rate_deg_s")) for a in _ANG}
        for a in _ANG:
            if ("initial_angles", a) in col:
                c = r._sampled("initial_angles")
                ang[a] = ang[a] + _tn(col[("initial_angles", a)], s * c["cv"][a] * abs(getattr(f, f"{a}_deg")),
                                      c.get("truncate_sd", 3.0))
        for a in _ANG:
            if ("initial_rates", a) in col:
                c = r._sampled("initial_rates")
                rate[a] = rate[a] + _tn(col[("initial_rates", a)], s * c["sd_deg_s"][a], c.get("truncate_sd", 3.0))
        kappa = full(f.kappa_deg)
        if ("kappa", "kappa") in col:
            c = r._sampled("kappa")
            kappa = kappa + s * (c["low_deg"] + col[("kappa", "kappa")] * (c["high_deg"] - c["low_deg"]))
        angle = full(centre.impact_angle_deg)
        if ("impact_angle", "impact_angle") in col:
            c = r._sampled("impact_angle")
            angle = angle + s * (c["low_deg"] + col[("impact_angle", "impact_angle")] * (c["high_deg"] - c["low_deg"]))
        stiff = np.full(n, f.torques == "stiffness")
        scale_k = full(f.stiffness_scale)
        zeta = full(f.damping_ratio)
        if ("torque_model", "selector") in col:
            c = r._sampled("torque_model")
            stiff = col[("torque_model", "selector")] < s * c["p_stiffness"]
            zeta = full(c["damping_ratio"])
            if ("torque_model", "stiffness_scale") in col:
                lo, hi = c["stiffness_scale_low"], c["stiffness_scale_high"]
                mid = 0.5 * (lo + hi)
                scale_k = mid + s * (lo - mid + col[("torque_model", "stiffness_scale")] * (hi - lo))
        stt = full(centre.stt_m)
        if ("stt_error", "stt") in col:
            c = r._sampled("stt_error")
            stt = np.maximum(stt + _tn(col[("stt_error", "stt")], s * self._stt_sd(c, centre),
                                       c.get("truncate_sd", 3.0)), c.get("min_stt_m", 0.002))
        kf, cf = np.ones(n), np.ones(n)
        for key, arr in (("K", kf), ("C", cf)):
            if ("kc_scatter", key) in col:
                c = r._sampled("kc_scatter")
                arr *= np.exp(_tn(col[("kc_scatter", key)], s * c["sd_ln"][centre.sex][key], c.get("truncate_sd", 3.0)))
        drop = full(np.nan if f.drop_height_m is None else f.drop_height_m)
        if ("protected_fall", "selector") in col:
            c = r._sampled("protected_fall")
            hit = col[("protected_fall", "selector")] < s * c["share"]
            h = c["drop_height_low_m"] + col[("protected_fall", "drop_height")] * (
                c["drop_height_high_m"] - c["drop_height_low_m"])
            drop = np.where(hit, h, drop)
        falls = FallBatch(alpha_deg=ang["alpha"], beta_deg=ang["beta"], gamma_deg=ang["gamma"],
                          alpha_rate_deg_s=rate["alpha"], beta_rate_deg_s=rate["beta"],
                          gamma_rate_deg_s=rate["gamma"], kappa_deg=kappa, stiffness=stiff,
                          stiffness_scale=scale_k, damping_ratio=zeta, drop_height_m=drop, contact=f.contact,
                          epsilon_deg=f.epsilon_deg, drop_posture=f.drop_posture)
        return Members(falls=falls, stt_m=stt, k_factor=kf, c_factor=cf, impact_angle_deg=angle, u=u)
