"""The three-segment body model of thesis Section 4.2 (Figure 4.2, Table 6.1).

Link 1 is the shank (ankle to knee), link 2 the thigh (knee to hip), link 3
the head-arms-trunk (HAT, hip upward).  Each link carries its length ``l``,
mass ``m``, the distance ``l'`` of its centre of mass from its *distal* end
(ankle, knee and hip respectively, as in the thesis) and its moment of
inertia about its own centre of mass (errata: Table 6.1's inertias are
centroidal, which is what the Lagrangian of Appendix A needs).

Units are SI throughout: m, kg, kg m^2.
"""
from __future__ import annotations

import dataclasses
import json
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from hipfrac_core.errors import BodyParameterError
from hipfrac_core.limits import RANGES
from hipfrac_core.units import bmi

__all__ = [
    "Segment",
    "BodySegments",
    "BodyParameterError",
    "REFERENCE_SUBJECTS",
    "thesis_subject",
    "from_de_leva",
    "default_hip_width_m",
    "default_stt_m",
]




def _check_range(name: str, value: float, lo: float, hi: float, *, lo_open=True, hi_open=True) -> None:
    # numbers.Real, not (int, float): numpy scalars (np.float32, np.int64 from a pandas
    # column) are valid inputs and used to be reported as "outside the valid range".
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise BodyParameterError(f"{name} = {value!r} must be a real number, got {type(value).__name__}")
    ok_lo = value > lo if lo_open else value >= lo
    ok_hi = value < hi if hi_open else value <= hi
    if not (math.isfinite(value) and ok_lo and ok_hi):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise BodyParameterError(
            f"{name} = {value!r} is outside the valid range {lb}{lo:g}, {hi:g}{rb}"
        )


def _check_limit(name: str, value: float) -> None:
    """``name`` within its closed interval of :data:`hipfrac_core.limits.RANGES`.

    One table for every level: a height or mass that
    :class:`~hipfrac_core.patient.Patient` accepts builds a body too.
    """
    r = RANGES[name]
    _check_range(name, value, r.lo, r.hi, lo_open=False, hi_open=False)


@dataclass(frozen=True)
class Segment:
    """One rigid link.

    Parameters
    ----------
    length_m : float
        Joint-to-joint length ``l`` in m.
    mass_kg : float
        Mass ``m`` in kg.
    com_m : float
        Centre of mass ``l'`` measured from the distal end, in m; must lie
        strictly inside the segment (0 < l' < l).
    inertia_kg_m2 : float
        Moment of inertia about the segment's own centre of mass, about an
        axis perpendicular to the segment, in kg m^2.

    Examples
    --------
    >>> s = Segment(length_m=0.43, mass_kg=8.0, com_m=0.24, inertia_kg_m2=0.13)
    >>> round(s.com_ratio, 3)
    0.558
    >>> Segment(length_m=0.43, mass_kg=8.0, com_m=0.5, inertia_kg_m2=0.13)
    Traceback (most recent call last):
    ...
    hipfrac_core.errors.BodyParameterError: segment.com_m = 0.5 is outside the valid range (0, 0.43)
    """

    length_m: float
    mass_kg: float
    com_m: float
    inertia_kg_m2: float
    name: str = "segment"

    def __post_init__(self) -> None:
        _check_range(f"{self.name}.length_m", self.length_m, 0.0, 3.0)
        _check_range(f"{self.name}.mass_kg", self.mass_kg, 0.0, 500.0)
        _check_range(f"{self.name}.com_m", self.com_m, 0.0, float(self.length_m))
        _check_range(f"{self.name}.inertia_kg_m2", self.inertia_kg_m2, 0.0, 100.0)

    @property
    def com_ratio(self) -> float:
        """``l'/l`` (P, Q and R of Appendix A), dimensionless."""
        return self.com_m / self.length_m

    @property
    def inertia_distal_kg_m2(self) -> float:
        """Moment of inertia about the distal joint (parallel axis), kg m^2.

        This is the printed form of Eq. (4.3) (``r_i`` from the distal end);
        the dynamics use the centroidal value.
        """
        return self.inertia_kg_m2 + self.mass_kg * self.com_m**2

    @property
    def radius_of_gyration_m(self) -> float:
        """Centroidal radius of gyration sqrt(I/m), m."""
        return math.sqrt(self.inertia_kg_m2 / self.mass_kg)


@dataclass(frozen=True)
class BodySegments:
    """Subject-specific parameters of the 3-link fall model.

    Parameters
    ----------
    shank, thigh, trunk : Segment
        Links 1, 2 and 3 (the trunk is head-arms-trunk).  For the 3-link
        model the two legs are combined: the shank mass is both shanks',
        the thigh mass both thighs'.
    height_m : float
        Body height in m, within ``RANGES["height_m"]`` of :mod:`hipfrac_core.limits`.
    mass_kg : float
        Body mass (the thesis's "body weight", BW) in kg, within ``RANGES["mass_kg"]``.
    sex : {"female", "male"}
        Selects the sex-specific correlations of Tables 4.1 and 4.2.
    hip_width_m : float
        Full body width at the level of the greater trochanters, skin to
        skin, in m; half of it is the lateral offset of the hip's contact
        surface from the body mid-line (the impact condition).
    stt_m : float
        Trochanteric soft-tissue thickness, skin to bone over the greater
        trochanter, in m.
    source : str
        Where the numbers came from (``"thesis-1"``, ``"de Leva 1996"``,
        ``"whole-body DXA"``, a JSON path ...).
    notes : tuple of str
        Assumptions made while building the body (shown in reports).
    """

    shank: Segment
    thigh: Segment
    trunk: Segment
    height_m: float
    mass_kg: float
    sex: str
    hip_width_m: float
    stt_m: float
    source: str = "user"
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.sex not in ("female", "male"):
            raise BodyParameterError(f"sex = {self.sex!r} is not one of 'female', 'male'")
        _check_limit("height_m", self.height_m)
        _check_limit("mass_kg", self.mass_kg)
        _check_range("hip_width_m", self.hip_width_m, 0.05, 1.0)
        _check_range("stt_m", self.stt_m, 0.0, 0.25)
        for name in ("shank", "thigh", "trunk"):
            seg = getattr(self, name)
            if not isinstance(seg, Segment):
                raise BodyParameterError(f"{name} must be a Segment, got {type(seg).__name__}")
        seg_mass = self.shank.mass_kg + self.thigh.mass_kg + self.trunk.mass_kg
        if seg_mass > 1.05 * self.mass_kg:
            raise BodyParameterError(
                f"segment masses sum to {seg_mass:.2f} kg, more than the body mass "
                f"mass_kg = {self.mass_kg:.2f} kg (valid: at most 105 % of it)"
            )

    @property
    def bmi_kg_m2(self) -> float:
        """Body-mass index, kg/m^2."""
        return bmi(mass_kg=self.mass_kg, height_m=self.height_m)

    @property
    def weight_n(self) -> float:
        """Body weight in N (g = 9.81 m/s^2)."""
        return self.mass_kg * 9.81

    def replace(self, **changes: Any) -> "BodySegments":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- serialisation -------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form, SI units in the key names' docs (m, kg, kg m^2)."""
        d = dataclasses.asdict(self)
        d["notes"] = list(self.notes)
        for k in ("shank", "thigh", "trunk"):
            d[k].pop("name", None)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "BodySegments":
        """Inverse of :meth:`to_dict`; errors name the missing key."""
        try:
            segs = {k: Segment(name=k, **{kk: float(vv) for kk, vv in d[k].items() if kk != "name"})
                    for k in ("shank", "thigh", "trunk")}
            return cls(
                **segs,
                height_m=float(d["height_m"]),
                mass_kg=float(d["mass_kg"]),
                sex=str(d["sex"]),
                hip_width_m=float(d["hip_width_m"]),
                stt_m=float(d["stt_m"]),
                source=str(d.get("source", "json")),
                notes=tuple(d.get("notes", ())),
            )
        except KeyError as e:
            raise BodyParameterError(f"body parameters are missing the key {e.args[0]!r}") from None
        except TypeError as e:
            raise BodyParameterError(f"body parameters are malformed: {e}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> "BodySegments":
        """Read a body from a JSON file written by :meth:`to_dict`."""
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise BodyParameterError(f"segments file {str(p)!r} does not exist") from None
        except UnicodeDecodeError:
            raise BodyParameterError(f"segments file {str(p)!r} is not UTF-8 text; expected a JSON file") from None
        except json.JSONDecodeError as e:
            raise BodyParameterError(f"segments file {str(p)!r} is not valid JSON: {e}") from None
        body = cls.from_dict(d)
        return dataclasses.replace(body, source=str(d.get("source", p.name)))


# ---------------------------------------------------------------------------
# Constructors (helper A): reference subjects of Table 6.1 and de Leva 1996
# ---------------------------------------------------------------------------

#: Names accepted by :func:`thesis_subject` (the volunteers of Table 6.1).
REFERENCE_SUBJECTS = ("thesis-1", "thesis-2", "thesis-3")

#: Hip width (skin to skin at the greater trochanters) as a fraction of body
#: height: 0.191 H, the "hip width" of the Drillis & Contini (1966) segment
#: proportions reproduced in Winter, *Biomechanics and Motor Control of Human
#: Movement* (4th ed. 2009), Fig. 4.1.  An assumption whenever used.
HIP_WIDTH_PER_HEIGHT = 0.191

# Group means of trochanteric soft-tissue thickness (mm) against BMI (kg/m^2)
# and group sizes, thesis Tables 6.4 (women) and 6.5 (men).  A size-weighted
# straight line through them is the default STT when none is measured.
_STT_BMI_GROUPS = {
    "female": ((5, 16.6, 24.3), (34, 22.5, 44.7), (17, 26.9, 55.5), (24, 35.9, 73.4)),
    "male": ((6, 17.6, 20.3), (18, 21.0, 36.3), (20, 27.3, 64.5), (6, 31.4, 71.8)),
}


def default_hip_width_m(height_m: float) -> float:
    """Default hip width in m: 0.191 x body height (Drillis & Contini 1966).

    >>> round(default_hip_width_m(1.73), 3)
    0.33
    """
    return HIP_WIDTH_PER_HEIGHT * float(height_m)


def _stt_line(sex: str) -> tuple[float, float]:
    rows = _STT_BMI_GROUPS[sex]
    w = [r[0] for r in rows]
    x = [r[1] for r in rows]
    y = [r[2] for r in rows]
    sw = sum(w)
    xm = sum(wi * xi for wi, xi in zip(w, x)) / sw
    ym = sum(wi * yi for wi, yi in zip(w, y)) / sw
    b = sum(wi * (xi - xm) * (yi - ym) for wi, xi, yi in zip(w, x, y)) / sum(
        wi * (xi - xm) ** 2 for wi, xi in zip(w, x)
    )
    return ym - b * xm, b


def default_stt_m(*, sex: str, mass_kg: float, height_m: float) -> float:
    """Default trochanteric soft-tissue thickness in m from BMI.

    A size-weighted least-squares line through the BMI-group means of STT
    in thesis Tables 6.4 (80 women) and 6.5 (50 men), clipped to 5-120 mm.
    Use a measured STT whenever there is one: the spread within a BMI group
    is about +-15-25 mm.

    >>> round(default_stt_m(sex="female", mass_kg=62.0, height_m=1.60) * 1e3, 1)
    47.8
    """
    if sex not in _STT_BMI_GROUPS:
        raise BodyParameterError(f"sex = {sex!r} is not one of 'female', 'male'")
    a, b = _stt_line(sex)
    bmi = float(mass_kg) / float(height_m) ** 2
    return min(max(a + b * bmi, 5.0), 120.0) * 1e-3


def _data_path(name: str):
    from importlib.resources import files

    return files("hipfrac_core").joinpath("data", name)


def thesis_subject(name: str, *, stt_m: float | None = None, hip_width_m: float | None = None) -> BodySegments:
    """One of the three volunteers of thesis Table 6.1 (``"thesis-1"`` .. ``"thesis-3"``).

    Segment lengths, masses, centres of mass (from the distal end) and
    centroidal inertias are Table 6.1's.  The thesis does not give the
    volunteers' hip width or STT; unless passed (m), they come from
    :func:`default_hip_width_m` and :func:`default_stt_m`, and ``notes``
    says so.

    >>> b = thesis_subject("thesis-1")
    >>> b.trunk.mass_kg, b.height_m, b.sex
    (48.43878, 1.73, 'male')
    >>> thesis_subject("thesis-4")
    Traceback (most recent call last):
    ...
    hipfrac_core.errors.BodyParameterError: subject = 'thesis-4' is not one of 'thesis-1', 'thesis-2', 'thesis-3'
    """
    if name not in REFERENCE_SUBJECTS:
        raise BodyParameterError(
            f"subject = {name!r} is not one of " + ", ".join(repr(n) for n in REFERENCE_SUBJECTS)
        )
    data = json.loads(_data_path("thesis_subjects.json").read_text())
    d = dict(data["subjects"][name])
    sex = data["sex"]
    notes = [f"segment parameters: thesis Table 6.1 ({name})"]
    if hip_width_m is None:
        hip_width_m = default_hip_width_m(d["height_m"])
        notes.append("hip width assumed 0.191 x height (Drillis & Contini 1966); not given in the thesis")
    if stt_m is None:
        stt_m = default_stt_m(sex=sex, mass_kg=d["mass_kg"], height_m=d["height_m"])
        notes.append("STT assumed from BMI (line through thesis Tables 6.4/6.5 group means); not given in the thesis")
    segs = {k: Segment(name=k, **d[k]) for k in ("shank", "thigh", "trunk")}
    return BodySegments(
        **segs, height_m=d["height_m"], mass_kg=d["mass_kg"], sex=sex,
        hip_width_m=float(hip_width_m), stt_m=float(stt_m), source=name, notes=tuple(notes),
    )


# de Leva (1996) J Biomech 29:1223, adjustments of Zatsiorsky-Seluyanov's
# parameters.  Mass fractions (of body mass), CoM (fraction of segment length
# from the proximal end) and sagittal radii of gyration (fraction of length)
# of thigh and shank, and the HAT mass fractions, are those collected in the
# errata file.  Segment lengths (fractions of the reference statures 1741 mm
# men, 1735 mm women) and the head/trunk/arm CoM and radii are de Leva's
# Table 4 values as recalled by the implementer (flagged in ``notes``).
_DE_LEVA = {
    "male": {
        "thigh": (0.1416, 0.4095, 0.329, 422.2 / 1741.0),
        "shank": (0.0433, 0.4459, 0.255, 434.0 / 1741.0),
        # piece: (mass fraction, length/stature, CoM from proximal, r_sag)
        "head": (0.0694, 242.9 / 1741.0, 0.5002, 0.303),     # vertex -> C7, CoM from vertex
        "trunk": (0.4346, 603.3 / 1741.0, 0.4486, 0.372),    # C7 -> mid-hip, CoM from C7
        "upper_arm": (0.0271, 281.7 / 1741.0, 0.5772, 0.285),
        "forearm": (0.0162, 268.9 / 1741.0, 0.4574, 0.276),
        "hand": (0.0061, 86.2 / 1741.0, 0.7900, 0.628),
    },
    "female": {
        "thigh": (0.1478, 0.3612, 0.369, 368.5 / 1735.0),
        "shank": (0.0481, 0.4416, 0.271, 432.3 / 1735.0),
        "head": (0.0668, 243.7 / 1735.0, 0.4841, 0.271),
        "trunk": (0.4257, 614.8 / 1735.0, 0.4151, 0.357),
        "upper_arm": (0.0255, 275.1 / 1735.0, 0.5754, 0.278),
        "forearm": (0.0138, 264.3 / 1735.0, 0.4559, 0.261),
        "hand": (0.0056, 78.0 / 1735.0, 0.7474, 0.531),
    },
}

#: Lateral distance of the (hanging) arms' axes from the body mid-line as a
#: fraction of height (assumption: about half the biacromial breadth).
ARM_OFFSET_PER_HEIGHT = 0.10
#: Shoulder joint centre height above the hip as a fraction of the de Leva
#: trunk length C7 -> mid-hip (assumption: glenohumeral centres ~10 % of the
#: trunk length below C7).
SHOULDER_LEVEL = 0.90


def _hat(sex: str, height_m: float, mass_kg: float, l3: float) -> tuple[float, float, float]:
    """Mass (kg), CoM above the hip (m) and centroidal inertia (kg m^2) of the HAT link.

    The pieces (trunk, head+neck, two arms hanging at the sides) are stacked
    in the standing posture along the HAT axis, their positions scaled so
    that the vertex lands at the link's top (l3 above the hip).  The inertia
    is about the anterior-posterior axis through the HAT centre of mass
    (the axis of the lateral-flexion angle gamma): each piece's own
    sagittal radius of gyration plus parallel-axis terms, including the
    arms' lateral offset from the mid-line.
    """
    t = _DE_LEVA[sex]
    H = height_m
    mt, lt_f, ct, rt = t["trunk"]
    mh, lh_f, ch, rh = t["head"]
    lt, lh = lt_f * H, lh_f * H
    scale = l3 / (lt + lh)
    pieces = []  # (mass, z above hip, lateral offset, centroidal I)
    pieces.append((mt * mass_kg, (lt - ct * lt) * scale, 0.0, mt * mass_kg * (rt * lt) ** 2))
    pieces.append((mh * mass_kg, (lt + lh - ch * lh) * scale, 0.0, mh * mass_kg * (rh * lh) ** 2))
    z_sh = SHOULDER_LEVEL * lt * scale
    y_arm = ARM_OFFSET_PER_HEIGHT * H
    z = z_sh
    for piece in ("upper_arm", "forearm", "hand"):
        mf, lf, cf, rf = t[piece]
        m = 2 * mf * mass_kg
        length = lf * H
        # two arms at +-y_arm: lateral offset enters the AP-axis inertia
        pieces.append((m, z - cf * length, y_arm, m * (rf * length) ** 2))
        z -= length
    M = sum(p[0] for p in pieces)
    zc = sum(p[0] * p[1] for p in pieces) / M
    inertia = sum(p[3] + p[0] * ((p[1] - zc) ** 2 + p[2] ** 2) for p in pieces)
    return M, zc, inertia


def from_de_leva(
    *, sex: str, height_m: float, mass_kg: float, stt_m: float | None = None, hip_width_m: float | None = None
) -> BodySegments:
    """Body segments from sex, height (m) and mass (kg) through de Leva (1996).

    Height and mass must lie in the closed intervals ``RANGES["height_m"]``
    and ``RANGES["mass_kg"]`` of :mod:`hipfrac_core.limits` (else
    :class:`BodyParameterError`).

    * Links 1-2 combine both legs: masses and centroidal inertias are
      doubled (the legs' lateral separation is neglected, as in Table 6.1
      whose radii of gyration are ~0.28 of the length); centres of mass are
      converted from de Leva's proximal convention to the thesis's distal
      one (``l' = (1 - c) l``).  The feet stay on the ground in the model
      (the ankle is the fixed pivot) and are left out.
    * The HAT link runs from the hip to the vertex, ``l3 = H - l1 - l2``
      (the thesis's subjects satisfy ``l1 + l2 + l3 = H`` within 2 cm); its mass,
      centre of mass and inertia combine trunk, head+neck and both arms
      (see :func:`_hat`).
    * STT and hip width default to :func:`default_stt_m` and
      :func:`default_hip_width_m`.

    >>> b = from_de_leva(sex="female", height_m=1.60, mass_kg=62.0)
    >>> round(b.thigh.mass_kg, 2), round(b.trunk.com_ratio, 2)
    (18.33, 0.46)
    """
    if sex not in _DE_LEVA:
        raise BodyParameterError(f"sex = {sex!r} is not one of 'female', 'male'")
    _check_limit("height_m", height_m)
    _check_limit("mass_kg", mass_kg)
    t = _DE_LEVA[sex]
    notes = [
        "segment parameters: de Leva 1996 proportions (both legs combined in links 1-2; feet excluded)",
        "de Leva segment lengths and head/trunk/arm CoM and radii recalled from de Leva 1996 Table 4 (not in the errata file)",
        "HAT inertia assembled from trunk, head and hanging arms (arms 0.10 H lateral, shoulders at 0.9 trunk length)",
    ]
    segs = {}
    lengths = {}
    for name in ("shank", "thigh"):
        mf, c_prox, r, lf = t[name]
        length = lf * height_m
        lengths[name] = length
        m = 2 * mf * mass_kg
        segs[name] = Segment(length_m=length, mass_kg=m, com_m=(1.0 - c_prox) * length,
                             inertia_kg_m2=m * (r * length) ** 2, name=name)
    l3 = height_m - lengths["shank"] - lengths["thigh"]
    m3, zc, i3 = _hat(sex, height_m, mass_kg, l3)
    segs["trunk"] = Segment(length_m=l3, mass_kg=m3, com_m=zc, inertia_kg_m2=i3, name="trunk")
    if hip_width_m is None:
        hip_width_m = default_hip_width_m(height_m)
        notes.append("hip width assumed 0.191 x height (Drillis & Contini 1966)")
    if stt_m is None:
        stt_m = default_stt_m(sex=sex, mass_kg=mass_kg, height_m=height_m)
        notes.append("STT assumed from BMI (line through thesis Tables 6.4/6.5 group means)")
    return BodySegments(
        **segs, height_m=float(height_m), mass_kg=float(mass_kg), sex=sex,
        hip_width_m=float(hip_width_m), stt_m=float(stt_m), source="de Leva 1996", notes=tuple(notes),
    )
