"""QA flags and a review priority for every automatic segmentation (issue 14).

:func:`flag_segmentation` reads the evidence a segmentation already has --
its :class:`~hipfrac_core.femur.geometry.FemurGeometry` and the image it was
made from -- and returns a :class:`QAResult`: one :class:`QAFlag` per check
with a *severity* in [0, 1) and a *priority* that orders the review queue.

Severity of a measured quantity ``x`` with a tolerated value ``ok`` and a
scale: ``1 - exp(-(x - ok) / scale)`` above ``ok``, else 0 -- continuous
(so the priority ranks within the flagged scans too) and 0.5 at
``ok + scale * ln 2`` (the flag's *alarm* value, printed in its message).
A flag's *score* is ``-w ln(1 - s)`` with its weight ``w`` -- for a measured
value ``w (x - ok) / scale``, linear in the evidence.  The priority is
``1 - exp(-sum_g max_{i in g} score_i)``: checks that see the same error
(the head circle's residual, support and refit) form one group
(:data:`GROUPS`) and count once, the groups add up.  So the queue is ordered
by how much evidence of error there is, not by how many checks fired; a
failed segmentation has priority 1.

The head checks read the segmentation's own evidence,
``geometry.head_evidence`` (:class:`~hipfrac_core.femur.geometry.HeadEvidence`:
method, edge residual, support and refit, the corner/apex and edge-fit
circles), when it is about the geometry's circle; a geometry without it (or
whose circle was replaced afterwards) is measured from the image as below
(``evidence["head_evidence_source"]`` says which).  For the
``head_three_point`` check the recorded corner/apex circle is the one the
automatic step found round its own circle (not round a corrected one; of
its two corner detectors' circles, the closer to the geometry's circle).

Checks (``code``: evidence)

``head_edge_residual``
    median |distance| (mm) from the head circle to the head edge found on
    rays round it (strongest outward intensity drop within 4 mm, moved by
    the image's own steepest-drop-to-threshold offset so that edge and
    contour share one definition; rays into the neck skipped);
``head_edge_support``
    1 - the fraction of the circle's non-neck circumference on which such
    an edge lies within 0.75 mm (low support: the circle rests on nothing);
``head_edge_refit``
    how far (mm: centre shift + |radius change|) a circle refitted to those
    edge points lies from the given circle;
``head_three_point``
    disagreement (mm: centre shift + |radius change|) between the thesis's
    corner/apex circle (two head-neck corners and the apex, recomputed here
    round the given circle) and the given circle; not found -> a low flag;
``head_fallback``
    the automatic head circle came from the edge-fit fallback (the
    corner/apex circle disagreed or was not found: the segmentation's
    ``head circle:`` warning);
``contour_edge``
    the largest local distance (mm; running median over 7 vertices) from
    the outline to the bone edge (threshold crossing) along the vertices'
    normals (distal cut and pelvis-covered vertices not measured): a bump
    or a dent of the outline;
``pelvis_overlap``
    fraction of the non-neck circumference where bone continues 0.5-3 mm
    outside the circle without a joint space (the pelvis hides the edge);
``neck_shaft_angle``, ``neck_width``, ``head_radius``
    outside population ranges (see :data:`POPULATION_RANGES`);
``shaft_sections``
    fewer than six shaft sections behind the shaft axis
    (``FemurGeometry.shaft_sections_used``);
``angle_uncertain``
    the neck-shaft angle's standard uncertainty (deg,
    ``FemurGeometry.neck_shaft_angle_uncertainty_deg``): a shaft axis
    resting on a short stretch of a bent shaft, or on a stretch too short
    to show whether the shaft the field lost bends
    (:func:`hipfrac_core.femur.axes.axis_uncertainty`); twice it covers
    the angle's move from the full field on bent phantom shafts;
``contour_self_intersection``
    the outline crosses itself (count of crossing edge pairs);
``head_contour_asymmetry``
    |mean deviation of the head outline from the circle on one side of the
    neck axis - on the other| (mm): a circle off the head's centre;
``calibration``
    aBMD from the scanner (0), scaled to the report's neck aBMD (low) or
    uncalibrated (no aBMD);
``overlay``
    burned-in overlay filled by inpainting: fraction of the head disc (or
    of the image) that is inpainted -- a colour export's overlay and the
    grey, white or black marks the segmentation found
    (``FemurGeometry.marks_inpainted``);
``warnings``
    other segmentation warnings (neck axis off the head centre, narrowed ROIs ...).
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy import ndimage

from hipfrac_core.femur import contour as ct
from hipfrac_core.femur import head as hd

__all__ = ["QAFlag", "QAResult", "POPULATION_RANGES", "CHECKS", "GROUPS", "flag_segmentation", "head_edge_evidence",
           "recorded_head_evidence", "three_point_evidence", "contour_edge_evidence", "pelvis_overlap", "self_intersections", "severity"]

#: Plausible adult ranges (low, high) of the segmentation's measures.  Outside them the
#: segmentation, not the patient, is the likelier explanation.
#:
#: * neck-shaft angle 120-140 deg: the normal adult range on AP radiographs (Boese et al., "The
#:   femoral neck-shaft angle on plain radiographs: a systematic review", Skeletal Radiol
#:   2016;45:19-28: pooled mean about 128 deg; coxa vara below 120, valga above 140);
#: * neck width 25-40 mm: the DXA narrow-neck width of adult women and men in hip structural
#:   analysis (Beck et al., Invest Radiol 1990;25:6-18; typical means 30-35 mm);
#: * head radius 19-28 mm (diameter 38-56 mm): adult femoral heads (Noble et al., Clin Orthop
#:   Relat Res 1988;235:148-165 and the hip-arthroplasty sizing literature: means about 43 mm in
#:   women and 48-50 mm in men).
#:
#: The lead should check the last two against the sources before a clinical release.
POPULATION_RANGES: dict[str, tuple[float, float]] = {
    "neck_shaft_angle_deg": (120.0, 140.0),
    "neck_width_mm": (25.0, 40.0),
    "head_radius_mm": (19.0, 28.0),
}

#: code -> (tolerated value, scale, weight in the priority) -- see the module doc.
CHECKS: dict[str, tuple[float, float, float]] = {
    "head_edge_residual": (0.4, 0.8, 1.0),
    "head_edge_support": (0.35, 0.25, 0.6),
    "head_edge_refit": (0.6, 1.2, 1.0),
    "head_three_point": (2.0, 2.0, 0.4),
    "pelvis_overlap": (0.35, 0.3, 0.3),
    "contour_edge": (1.0, 1.0, 1.0),
    "neck_shaft_angle_deg": (0.0, 4.0, 0.7),
    "neck_width_mm": (0.0, 3.0, 0.7),
    "head_radius_mm": (0.0, 2.0, 0.7),
    "head_contour_asymmetry": (0.5, 1.0, 0.6),
    # the neck-shaft angle's standard uncertainty (deg): alarm (raised) at 1 deg, UNCERTAIN_ANGLE_DEG, where
    # the angle's warning starts -- twice it (the expanded uncertainty) would exceed the 2 deg acceptance
    # tolerance.  (The alarm at 2 deg let 2.3-3.4 deg tilts of a cropped CT femur pass unflagged at 1.3-1.8.)
    "angle_uncertain": (0.5, 0.5 / math.log(2), 0.7),
}


def severity(x: float | None, ok: float, scale: float) -> float:
    """``1 - exp(-(x - ok) / scale)`` above ``ok``, else 0 (None -> 0).

    >>> severity(0.3, 0.4, 0.8), round(severity(0.4 + 0.8 * math.log(2), 0.4, 0.8), 3)
    (0.0, 0.5)
    """
    if x is None or not math.isfinite(x) or x <= ok:
        return 0.0
    return float(1.0 - math.exp(-(x - ok) / scale))


@dataclass(frozen=True)
class QAFlag:
    """One check: its severity in [0, 1), the measured value and what was expected."""

    code: str
    severity: float
    value: Any
    expected: str
    message: str
    weight: float = 1.0

    @property
    def raised(self) -> bool:
        """Severity at or above 0.5 (the value at or beyond its alarm value)."""
        return self.severity >= 0.5

    @property
    def score(self) -> float:
        """``-weight * ln(1 - severity)``: for a measured value ``weight * (x - ok) / scale``, linear in it."""
        return float(-self.weight * math.log(max(1.0 - self.severity, 1e-12)))

    def to_dict(self) -> dict[str, Any]:
        return {"code": self.code, "severity": self.severity, "raised": self.raised, "value": self.value,
                "expected": self.expected, "message": self.message, "weight": self.weight, "score": self.score}


@dataclass(frozen=True)
class QAResult:
    """The QA flags of one segmentation and its review priority (0 = nothing found, 1 = failed)."""

    priority: float
    flags: tuple[QAFlag, ...]
    evidence: Mapping[str, Any] = field(default_factory=dict)

    @property
    def raised(self) -> tuple[QAFlag, ...]:
        return tuple(f for f in self.flags if f.raised)

    def to_dict(self) -> dict[str, Any]:
        return {"priority": self.priority, "raised": [f.code for f in self.raised],
                "flags": [f.to_dict() for f in self.flags], "evidence": dict(self.evidence)}


# -- evidence ---------------------------------------------------------------------------------
def _neck_dir(geometry, center) -> np.ndarray | None:
    return hd.neck_direction_from(geometry.neck_axis_px, geometry.lateral_direction, center)


def _neck_rays(geometry, circle, ang, h) -> np.ndarray:
    """True for rays that leave the head into the neck (femur just outside the circle, towards the neck)."""
    return hd.neck_rays(geometry.mask, circle, ang, h, _neck_dir(geometry, circle[:2]))


def head_edge_evidence(smoothed: np.ndarray, threshold: float, geometry, *, n_rays: int = 120,
                       search_mm: float = 6.0, tol_mm: float = 0.75) -> dict[str, Any]:
    """Residual, support and refit of the head circle against the head edge (see module doc; mm).

    Measured from the image (:func:`hipfrac_core.femur.head.edge_evidence`);
    :func:`flag_segmentation` reads the segmentation's own
    ``geometry.head_evidence`` instead when it is about the geometry's circle.
    """
    h = geometry.spacing_mm
    circle = (*geometry.head_center_px, geometry.head_radius_px)
    return hd.edge_evidence(smoothed, threshold, circle, lambda ang: _neck_rays(geometry, circle, ang, h), h,
                            n_rays=n_rays, search_mm=search_mm, tol_mm=tol_mm)


def recorded_head_evidence(geometry) -> dict[str, Any] | None:
    """The head evidence the segmentation recorded (``geometry.head_evidence``) in this module's terms.

    None when the geometry has none or it is about another circle (a
    geometry whose head circle was replaced after segmentation): the caller
    then measures from the image.
    """
    ev = getattr(geometry, "head_evidence", None)
    if ev is None or not ev.matches(geometry.head_center_px, geometry.head_radius_px):
        return None
    out: dict[str, Any] = {"head_evidence_source": "segmentation", "head_method": ev.method,
                           "n_rays": ev.n_rays, "n_edges": ev.n_edges}
    if ev.edge_residual_mm is not None:
        out.update(residual_mm=ev.edge_residual_mm, support_fraction=ev.edge_support, refit_mm=ev.edge_refit_mm)
    h = geometry.spacing_mm
    cx, cy = geometry.head_center_px
    r = geometry.head_radius_px
    three = ev.three_point_px
    out["three_point_circle_px"] = None if three is None else [float(v) for v in three]
    out["three_point_mm"] = None if three is None else float((math.hypot(three[0] - cx, three[1] - cy)
                                                              + abs(three[2] - r)) * h)
    out["edge_fit_circle_px"] = None if ev.edge_fit_px is None else [float(v) for v in ev.edge_fit_px]
    return out


def three_point_evidence(smoothed: np.ndarray, bone: np.ndarray, geometry) -> dict[str, Any]:
    """The corner/apex (thesis three-point) circle round the given circle and its distance from it (mm)."""
    h = geometry.spacing_mm
    cx, cy = geometry.head_center_px
    r = geometry.head_radius_px
    dn = _neck_dir(geometry, (cx, cy))
    femur0, _ = ct.femur_component(bone, int(10.0 / h))
    if dn is None or femur0 is None:
        return {"three_point_circle_px": None, "three_point_mm": None}
    apex = hd.head_apex(smoothed, (cx, cy), -dn, r)
    best = None
    if apex is not None:
        # both corner detectors of the segmentation; it accepts the one that agrees, so the closer counts
        for corners in (hd.head_corners(femur0, (cx, cy), r, dn, sigma_px=1.0 / h,
                                        min_distance_px=max(int(2.0 / h), 1)),
                        hd.outline_corners(femur0, (cx, cy), r, dn, arc_px=2.0 / h)):
            three = None if corners is None else hd.circle_through(corners[0], corners[1], apex)
            if three is not None:
                d = (math.hypot(three[0] - cx, three[1] - cy) + abs(three[2] - r)) * h
                if best is None or d < best[1]:
                    best = (three, d)
    if best is None:
        return {"three_point_circle_px": None, "three_point_mm": None}
    return {"three_point_circle_px": [float(v) for v in best[0]], "three_point_mm": float(best[1])}


def contour_edge_evidence(smoothed: np.ndarray, threshold: float, geometry, *, search_mm: float = 8.0,
                          off_mm: float = 1.0, window: int = 7) -> dict[str, Any]:
    """How far the outline lies from the bone edge (the threshold crossing along each vertex's normal; mm).

    A vertex with soft tissue all along its normal (+-``search_mm``) is
    ``search_mm`` off the edge; one with bone all along it, the distal
    cut's vertices and the head's (within 1.1 head radii of the centre: the
    head circle is checked by :func:`head_edge_evidence`) are not measured.
    ``contour_edge_max_mm``: the largest running median (over ``window``
    consecutive vertices) of the distances -- a bump or a dent, however
    short the rest of the outline makes it; ``contour_off_edge_fraction``:
    measured vertices farther than ``off_mm``.
    """
    c = np.asarray(geometry.contour_px, float)
    h = geometry.spacing_mm
    tang = np.roll(c, -1, axis=0) - np.roll(c, 1, axis=0)
    nrm = np.column_stack([tang[:, 1], -tang[:, 0]]) / np.maximum(np.hypot(*tang.T), 1e-9)[:, None]
    t = np.arange(-search_mm, search_mm + 1e-9, 0.25) / h
    xs = c[:, 0, None] + t[None, :] * nrm[:, 0, None]
    ys = c[:, 1, None] + t[None, :] * nrm[:, 1, None]
    phi = ndimage.map_coordinates(np.asarray(smoothed, float), [ys.ravel(), xs.ravel()], order=1,
                                  mode="nearest").reshape(xs.shape) - threshold
    neg = np.signbit(phi)
    change = neg[:, 1:] != neg[:, :-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = phi[:, :-1] / (phi[:, :-1] - phi[:, 1:])
    pos = np.where(change, t[None, :-1] + frac * (t[1] - t[0]), np.inf)
    dist = np.min(np.abs(pos), axis=1)  # the crossing nearest the vertex (px)
    soft = neg.all(axis=1)
    dist[soft] = search_mm / h
    valid = np.isfinite(dist)
    distal = (geometry.load_surfaces or {}).get("distal")
    if distal is not None:
        valid[np.asarray(distal, int)] = False
    if geometry.head_center_px is not None and geometry.head_radius_px:
        # the head's outline is the head circle's (checked against the head edge above)
        rho = np.hypot(c[:, 0] - geometry.head_center_px[0], c[:, 1] - geometry.head_center_px[1])
        valid &= rho > 1.1 * geometry.head_radius_px
    if valid.sum() < max(10, window):
        return {"contour_edge_max_mm": None, "contour_off_edge_fraction": None}
    d = np.where(valid, dist * h, np.nan)
    idx = (np.arange(len(d))[:, None] + np.arange(-(window // 2), window // 2 + 1)[None, :]) % len(d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # windows wholly unmeasured
        run = np.nanmedian(d[idx], axis=1)
    return {"contour_edge_max_mm": float(np.nanmax(run)),
            "contour_off_edge_fraction": float(np.mean(d[valid] > off_mm)),
            "contour_unmeasured_fraction": float(1.0 - valid.mean())}


def pelvis_overlap(smoothed: np.ndarray, threshold: float, geometry, *, n_rays: int = 120) -> float | None:
    """Fraction of non-neck rays on which bone continues 0.5-3 mm outside the head circle."""
    h = geometry.spacing_mm
    cx, cy = geometry.head_center_px
    r = geometry.head_radius_px
    ang = np.linspace(0, 2 * np.pi, n_rays, endpoint=False)
    ang = ang[~_neck_rays(geometry, (cx, cy, r), ang, h)]
    if len(ang) == 0:
        return None
    rr = r + np.arange(0.5, 3.0 + 1e-9, 0.25) / h
    xs, ys = cx + rr[None, :] * np.cos(ang)[:, None], cy + rr[None, :] * np.sin(ang)[:, None]
    prof = ndimage.map_coordinates(np.asarray(smoothed, float), [ys.ravel(), xs.ravel()], order=1,
                                   mode="nearest").reshape(xs.shape)
    return float(np.mean((prof > threshold).all(axis=1)))


def self_intersections(poly) -> int:
    """Number of pairs of non-adjacent edges of a closed polygon that cross.

    >>> self_intersections([(0, 0), (2, 0), (2, 2), (0, 2)]), self_intersections([(0, 0), (2, 2), (2, 0), (0, 2)])
    (0, 1)
    """
    p = np.asarray(poly, float)
    n = len(p)
    if n < 4:
        return 0
    a, b = p, np.roll(p, -1, axis=0)

    def orient(p1, p2, p3):
        return np.sign((p2[..., 0] - p1[..., 0]) * (p3[..., 1] - p1[..., 1])
                       - (p2[..., 1] - p1[..., 1]) * (p3[..., 0] - p1[..., 0]))

    A, B = a[:, None, :], b[:, None, :]
    C, D = a[None, :, :], b[None, :, :]
    cross = (orient(A, B, C) * orient(A, B, D) < 0) & (orient(C, D, A) * orient(C, D, B) < 0)
    i, j = np.triu_indices(n, k=2)
    adjacent = (j - i) % n == n - 1
    return int(np.count_nonzero(cross[i, j] & ~adjacent))


def _head_asymmetry(geometry) -> float | None:
    c = geometry.contour_px
    if c is None or geometry.head_center_px is None:
        return None
    c = np.asarray(c, float)
    cx, cy = geometry.head_center_px
    r = geometry.head_radius_px
    dn = _neck_dir(geometry, (cx, cy))
    if dn is None:
        return None
    v = c - [cx, cy]
    rho = np.hypot(*v.T)
    cosang = (v @ dn) / np.maximum(rho, 1e-9)
    near = (rho < 1.3 * r) & (rho > 0.7 * r) & (cosang < 0.0)  # the head's far half, away from the neck
    side = v[:, 0] * dn[1] - v[:, 1] * dn[0]
    a, b = near & (side > 0), near & (side < 0)
    if a.sum() < 3 or b.sum() < 3:
        return None
    return float(abs(np.mean(rho[a] - r) - np.mean(rho[b] - r)) * geometry.spacing_mm)


# -- the flags --------------------------------------------------------------------------------
def _measured(code: str, value: float | None, what: str, unit: str) -> QAFlag:
    ok, scale, w = CHECKS[code]
    alarm = ok + scale * math.log(2)
    s = severity(value, ok, scale)
    shown = "not measured" if value is None else f"{value:.2f}{unit}"
    return QAFlag(code, s, None if value is None else float(value), f"<= {ok:g}{unit} (alarm at {alarm:.2f}{unit})",
                  f"{what}: {shown}", w)


def _range_flag(code: str, key: str, value: float | None, what: str, unit: str) -> QAFlag:
    lo, hi = POPULATION_RANGES[key]
    ok, scale, w = CHECKS[key]
    out = 0.0 if value is None else max(lo - value, value - hi, 0.0)
    s = severity(out, ok, scale)
    shown = "not measured" if value is None else f"{value:.1f} {unit}"
    return QAFlag(code, s, None if value is None else float(value), f"{lo:g}-{hi:g} {unit}",
                  f"{what} {shown} ({'inside' if s == 0 else 'outside'} the adult range {lo:g}-{hi:g} {unit})", w)


def _head_method(geometry) -> str | None:
    for w in geometry.warnings:
        if w.startswith("head circle: "):
            return w[len("head circle: "):]
    return None


def _calibration_flag(image, calibration_source: str | None) -> QAFlag:
    """Scanner-calibrated image (0), aBMD from the report / a linear calibration (0.2), none (0.4)."""
    src = calibration_source
    if src is None and image is not None:
        src = "calibrated-image" if getattr(image, "intensity", None) == "areal_bmd_g_cm2" else "unavailable"
    low = (src or "unavailable").lower()
    if low.startswith(("unavailable", "none", "uncalibrated")):
        return QAFlag("calibration", 0.4, src, "scanner-calibrated image",
                      "uncalibrated image and no reported neck aBMD: no aBMD", 0.5)
    if any(w in low for w in ("reported", "report", "neck-abmd", "linear", "user")):
        return QAFlag("calibration", 0.2, src, "scanner-calibrated image",
                      "aBMD from the report's neck aBMD / a linear calibration: check the reported value", 0.5)
    if any(w in low for w in ("calibrated-image", "calibrated hip image", "scanner")):
        return QAFlag("calibration", 0.0, src, "scanner-calibrated image", "aBMD from the scanner's calibrated image",
                      0.5)
    return QAFlag("calibration", 0.4, src, "scanner-calibrated image",
                  "uncalibrated image and no reported neck aBMD: no aBMD", 0.5)


def _overlay_flag(image, geometry) -> QAFlag:
    mask = getattr(image, "overlay_mask", None) if image is not None else None
    prov = getattr(image, "provenance", None)
    details = getattr(prov, "details", None) or {}
    frac = getattr(image, "overlay_fraction", None) if image is not None else None
    if frac is None:
        frac = details.get("overlay_fraction")
    head_frac = None
    if mask is not None and np.any(mask) and geometry.head_center_px is not None:
        rows, cols = mask.shape
        yy, xx = np.mgrid[0:rows, 0:cols]
        cx, cy = geometry.head_center_px
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= geometry.head_radius_px ** 2
        head_frac = float(np.count_nonzero(mask & disc) / max(int(np.count_nonzero(disc)), 1))
    marks = getattr(geometry, "marks_inpainted", None) or {}
    neck_frac = marks.get("neck_fraction")
    if marks:  # the segmentation's own record covers the colour overlay too (it inpainted both)
        frac = max(float(frac or 0.0), float(marks.get("image_fraction") or 0.0))
        head_frac = max(head_frac or 0.0, float(marks.get("head_fraction") or 0.0))
    if not frac and not head_frac:
        return QAFlag("overlay", 0.0, 0.0, "no burned-in overlay", "no overlay pixels were filled", 0.8)
    s = max(severity(max(head_frac or 0.0, neck_frac or 0.0), 0.0, 0.05), 0.2)
    where = "" if head_frac is None else f", {100 * head_frac:.1f} % of the head disc"
    where += "" if neck_frac is None else f", {100 * neck_frac:.1f} % of the neck band"
    what = "overlay" if not marks else "burned-in marks"
    return QAFlag("overlay", s, {"image_fraction": float(frac or 0.0), "head_fraction": head_frac,
                                 "neck_fraction": neck_frac},
                  "no burned-in overlay", f"{what} filled by inpainting: {100 * float(frac or 0):.1f} % of the image"
                  f"{where}", 0.8)


#: Checks that measure the same error share a group; a group counts once (its largest score),
#: so that three views of one wrong head circle do not outrank one view of a wrong outline.
GROUPS: dict[str, str] = {
    "head_edge_residual": "head", "head_edge_support": "head", "head_edge_refit": "head",
    "head_three_point": "head", "head_fallback": "head", "head_contour_asymmetry": "head", "head_radius": "head",
    "contour_edge": "outline", "contour_self_intersection": "outline",
    "neck_shaft_angle": "neck", "neck_width": "neck", "angle_uncertain": "neck",
}


def _priority(flags) -> float:
    worst: dict[str, float] = {}
    for f in flags:
        g = GROUPS.get(f.code, f.code)
        worst[g] = max(worst.get(g, 0.0), f.score)
    return float(1.0 - math.exp(-sum(worst.values())))


def flag_segmentation(geometry, image=None, *, calibration_source: str | None = None) -> QAResult:
    """QA flags and review priority of one segmentation (see module doc).

    Parameters
    ----------
    geometry : FemurGeometry
        The segmentation (automatic, or one with manual corrections).
    image : DXAImage, optional
        The image it was made from; without it only the geometry's own
        evidence is used (ranges, shaft sections, contour, warnings).
    calibration_source : str, optional
        The aBMD source of the assessment: ``record["bmd"]["source"]``
        ("reported by the scanner (user input)", "mean over the neck ROI of
        the calibrated hip image", "unavailable ...") or a calibration method
        ("calibrated-image", "neck-abmd", "linear"); default from the
        image's intensity.

    Returns
    -------
    QAResult
    """
    if geometry is None or not geometry:
        why = "no segmentation" if geometry is None else f"segmentation failed at {geometry.failed_step}: " \
                                                         f"{geometry.reason}"
        return QAResult(1.0, (QAFlag("failed", 1.0, None, "a segmentation", why, 1.0),),
                        {"failed_step": getattr(geometry, "failed_step", None)})
    h = geometry.spacing_mm
    ev: dict[str, Any] = {"head_method": _head_method(geometry)}
    recorded = recorded_head_evidence(geometry) if geometry.head_center_px is not None else None
    if recorded is not None:
        ev.update(recorded)
        if recorded["head_method"] == "manual":
            ev["head_method"] = None  # a corrected circle: no automatic method to flag
    flags: list[QAFlag] = []
    if image is not None and geometry.head_center_px is not None:
        sm = ct.smooth_image(np.asarray(image.pixels, float), h, 0.4)
        T = ct.bone_threshold(sm, 0.6)
        if T is not None:
            if recorded is None:  # a geometry without (matching) head evidence: measure it here
                ev["head_evidence_source"] = "image"
                ev.update(head_edge_evidence(sm, T, geometry))
                ev.update(three_point_evidence(sm, ndimage.binary_opening(sm > T, iterations=1), geometry))
            ev["pelvis_overlap"] = pelvis_overlap(sm, T, geometry)
            if geometry.contour_px is not None:
                ev.update(contour_edge_evidence(sm, T, geometry))
    if "residual_mm" in ev:
        flags.append(_measured("head_edge_residual", ev["residual_mm"], "head circle to head edge (median)", " mm"))
        flags.append(_measured("head_edge_support", 1.0 - ev["support_fraction"],
                               "share of the head circumference without an edge on the circle", ""))
        flags.append(_measured("head_edge_refit", ev.get("refit_mm"), "circle refitted to the head edge moves",
                               " mm"))
    if "three_point_mm" in ev:
        if ev["three_point_mm"] is None:
            flags.append(QAFlag("head_three_point", 0.25, None, "corner/apex circle found",
                                "the corner/apex (three-point) circle was not found round this head circle",
                                CHECKS["head_three_point"][2]))
        else:
            flags.append(_measured("head_three_point", ev["three_point_mm"],
                                   "corner/apex circle vs the head circle", " mm"))
    method = ev["head_method"]
    if method is not None and "fallback" in method:
        flags.append(QAFlag("head_fallback", 0.3, method, "corners+apex circle",
                            f"head circle from the fallback: {method}", 1.0))
    if "contour_edge_max_mm" in ev:
        flags.append(_measured("contour_edge", ev["contour_edge_max_mm"],
                               "largest local distance of the outline from the bone edge", " mm"))
    if ev.get("pelvis_overlap") is not None:
        flags.append(_measured("pelvis_overlap", ev["pelvis_overlap"],
                               "share of the head edge hidden by the pelvis", ""))
    flags.append(_range_flag("neck_shaft_angle", "neck_shaft_angle_deg", geometry.neck_shaft_angle_deg,
                             "neck-shaft angle", "deg"))
    flags.append(_range_flag("neck_width", "neck_width_mm", geometry.neck_width_mm, "neck width", "mm"))
    flags.append(_range_flag("head_radius", "head_radius_mm", geometry.head_radius_mm, "head radius", "mm"))
    n_sec = getattr(geometry, "shaft_sections_used", None)
    if n_sec is not None:
        s = 0.0 if n_sec >= 6 else min(0.25 * (6 - n_sec), 0.9)
        flags.append(QAFlag("shaft_sections", s, int(n_sec), "6 shaft sections",
                            f"shaft axis from {n_sec} of 6 sections", 0.6))
    unc = getattr(geometry, "neck_shaft_angle_uncertainty_deg", None)
    if unc is not None:
        fl = _measured("angle_uncertain", unc, "neck-shaft angle uncertainty", " deg")
        if fl.raised:
            fl = dataclasses.replace(fl, message=f"angle uncertain: neck-shaft angle {geometry.neck_shaft_angle_deg:.1f}"
                                                 f" +- {unc:.1f} deg")
        flags.append(fl)
    if geometry.contour_px is not None:
        n_x = self_intersections(geometry.contour_px)
        ev["self_intersections"] = n_x
        flags.append(QAFlag("contour_self_intersection", 0.9 if n_x else 0.0, n_x, "0 crossings",
                            f"the outline crosses itself {n_x} time(s)" if n_x else "the outline is simple", 1.0))
        asym = _head_asymmetry(geometry)
        ev["head_contour_asymmetry_mm"] = asym
        flags.append(_measured("head_contour_asymmetry", asym, "head outline asymmetry about the neck axis", " mm"))
    flags.append(_calibration_flag(image, calibration_source))
    flags.append(_overlay_flag(image, geometry))
    others = [w for w in geometry.warnings if not w.startswith("head circle: ")]
    if others:
        flags.append(QAFlag("warnings", min(0.15 * len(others), 0.6), others, "no warnings", "; ".join(others), 1.0))
    return QAResult(_priority(flags), tuple(flags), {k: v for k, v in ev.items()})
