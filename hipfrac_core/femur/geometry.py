"""The femur geometry that segmentation produces and the FE model consumes.

This is the contract between :mod:`hipfrac_core.femur.segmentation`
(thesis Section 5.1) and :mod:`hipfrac_core.femur.mesh` /
:mod:`hipfrac_core.femur.fem` (Sections 5.2-5.5).  All coordinates are
image pixels ``(x, y) = (column, row)``, origin at the centre of the top-left
pixel, y downward; multiply by ``spacing_mm`` for mm.

A failed segmentation is still a :class:`FemurGeometry`: ``ok`` is False,
``bool(result)`` is False, ``failed_step`` and ``reason`` say what went
wrong, and every field computed before the failure is kept (the others are
``None``) so the user can correct the failed step by hand.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

__all__ = [
    "ROI_NAMES",
    "LOAD_SURFACES",
    "Correction",
    "HeadEvidence",
    "FemurGeometry",
    "polygon_area",
]

#: The four regions of interest of Section 5.5 / Figure 5.7.
ROI_NAMES = ("neck", "intertrochanter", "subtrochanter", "whole")
#: Boundary parts the FE model loads or constrains (Section 5.4, Fig. 5.6).
LOAD_SURFACES = ("trochanter", "head", "distal")

Point = tuple[float, float]
Chord = tuple[Point, Point]


def polygon_area(poly) -> float:
    """Unsigned shoelace area of a polygon given as (N, 2) vertices.

    >>> polygon_area([(0, 0), (2, 0), (2, 1), (0, 1)])
    2.0
    """
    p = np.asarray(poly, dtype=float)
    x, y = p[:, 0], p[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)


@dataclass(frozen=True)
class Correction:
    """One manual correction, kept with the result for the reviewer.

    ``kind`` is ``"head_circle"``, ``"neck_region"``, ``"contour"`` (or
    another documented kind); ``value`` is plain JSON (pixels);
    ``previous`` is what the automatic step had found (or None).
    """

    kind: str
    value: Any
    previous: Any = None

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "value": self.value, "previous": self.previous}


@dataclass(frozen=True)
class HeadEvidence:
    """How the head circle was found and how well the head edge supports it (pixels unless named).

    Attributes
    ----------
    circle_px : (cx, cy, r)
        The head circle this evidence is about (the geometry's, automatic or
        corrected); a geometry whose circle was changed afterwards no longer
        matches it, and readers (:mod:`hipfrac_core.qa.flags`) then measure
        afresh.
    method : str
        ``"corners+apex ..."`` (the thesis's three-point circle, refined),
        ``"least-squares head-edge fit (fallback: ...)"``, or ``"manual"``
        (a ``head_circle`` correction).
    edge_residual_mm : float or None
        Median |distance| from the circle to the head edge (strongest outward
        intensity drop on rays round it, moved to the threshold crossing;
        rays into the neck skipped); None when too few edges were found.
    edge_support : float or None
        Fraction of the circle's non-neck circumference on which such an edge
        lies within 0.75 mm.
    edge_refit_mm : float or None
        Centre shift + |radius change| (mm) of a circle refitted to those edges.
    three_point_px : (cx, cy, r) or None
        The corner/apex circle (two head-neck corners and the apex) the
        automatic step found: of the circles of its two corner detectors, the
        one closest to ``circle_px``; None when no corners or no apex were
        found.
    edge_fit_px : (cx, cy, r) or None
        The least-squares edge-fit circle the automatic step compared it with.
    n_edges : int
        Rays with an edge (of ``n_rays`` non-neck rays).
    n_rays : int
    """

    circle_px: tuple[float, float, float]
    method: str
    edge_residual_mm: float | None = None
    edge_support: float | None = None
    edge_refit_mm: float | None = None
    three_point_px: tuple[float, float, float] | None = None
    edge_fit_px: tuple[float, float, float] | None = None
    n_edges: int = 0
    n_rays: int = 0

    def matches(self, center_px, radius_px, tol_px: float = 1e-6) -> bool:
        """True when this evidence is about the circle ``(center_px, radius_px)``."""
        if center_px is None or radius_px is None:
            return False
        cx, cy, r = self.circle_px
        return abs(cx - center_px[0]) <= tol_px and abs(cy - center_px[1]) <= tol_px and abs(r - radius_px) <= tol_px

    def to_dict(self) -> dict[str, Any]:
        def circ(c):
            return None if c is None else [float(v) for v in c]

        return {"circle_px": circ(self.circle_px), "method": self.method, "edge_residual_mm": self.edge_residual_mm,
                "edge_support": self.edge_support, "edge_refit_mm": self.edge_refit_mm,
                "three_point_px": circ(self.three_point_px), "edge_fit_px": circ(self.edge_fit_px),
                "n_edges": int(self.n_edges), "n_rays": int(self.n_rays)}


@dataclass(frozen=True)
class FemurGeometry:
    """Proximal-femur geometry from a hip DXA image (thesis Section 5.1).

    Attributes (pixels unless named otherwise)
    ------------------------------------------
    ok, failed_step, reason
        Success flag; name of the first failed step and why (plain words).
    side : "left" | "right"
    spacing_mm : float
    image_shape : (rows, cols)
    mask : bool ndarray (rows, cols) or None
        Femur pixels.
    contour_px : (N, 2) float ndarray or None
        Closed outline of the proximal femur, counter-clockwise in (x, y)
        as drawn on screen, no repeated end vertex.  The distal shaft cut is
        part of it (a straight run across the shaft).
    head_center_px : (x, y); head_radius_px : float
    neck_section_px : Chord
        The narrowest neck cross-section, endpoints on the contour.
    neck_width_px : float
    neck_axis_px, shaft_axis_px : Chord
        Two points on each axis (neck axis: through the head centre and
        orthogonal to the narrowest section; shaft axis: fitted through the
        midpoints of six shaft sections).
    neck_shaft_angle_deg : float
    intertrochanter_section_px, subtrochanter_section_px : Chord
        Endpoints on the contour.
    roi_chords_px : mapping ROI name -> (Chord, Chord)
        For "neck", "intertrochanter" and "subtrochanter": the two chords
        (endpoints on the contour) that bound the ROI; the ROI is the part
        of the femur between them.  ROIs are disjoint.  The FE mesher
        inserts these chords so that every element lies in one ROI.
    roi_polygons_px : mapping ROI name -> (M, 2) ndarray
        The same ROIs as polygons (plus "whole" = the contour), for display
        and areas.
    load_surfaces : mapping name -> int ndarray
        For "trochanter" (lateral surface of the greater trochanter, where
        the ground's impact force acts), "head" (head surface facing the
        acetabulum, where the joint force acts) and "distal" (the shaft
        cut, constrained): indices of consecutive contour vertices; the
        contour edges between consecutive listed vertices form the surface.
    lateral_direction : (dx, dy)
        Unit vector in the image pointing laterally (from head towards the
        greater trochanter side) -- the impact force acts opposite to it.
    neck_abmd_g_cm2 : float or None
        Mean aBMD over the neck ROI when the image is calibrated.
    shaft_sections_used : int or None
        Shaft cross-sections the shaft axis was fitted through (6, fewer
        when the field ends a short way below the lesser trochanter).
    neck_shaft_angle_uncertainty_deg : float or None
        Standard uncertainty of the neck-shaft angle from the shaft axis (deg;
        :func:`hipfrac_core.femur.axes.axis_uncertainty`): the line fit's
        error and the turn a bent shaft's axis makes against one resting on
        :data:`hipfrac_core.femur.axes.REFERENCE_SPAN_MM` of straight shaft.
        Above 1 deg the angle is reported as uncertain (a warning and the
        QA flag ``angle_uncertain``).
    marks_inpainted : mapping or None
        Burned-in marks filled by inpainting: ``image_fraction``,
        ``head_fraction`` and ``neck_fraction`` (shares of the image, head
        disc and neck band) and ``marks`` (their plain-words descriptions).
    head_evidence : HeadEvidence or None
        The head step's evidence: method, edge residual and support, the
        corner/apex and edge-fit circles (None for a failure before the
        contour step, or a geometry built elsewhere).
    failure_cause : str or None
        On a failure, what in the input caused it when that is known:
        ``"annotation"``, ``"short_field"``, ``"border"`` or ``"correction"``
        (:data:`hipfrac_core.femur.pipeline.CAUSES`).
    refused_correction : str or None
        On a failure: the kind of the manual correction that caused it
        (``"head_circle"``), whose value the user must change -- ``reason``
        then names it and says what to change; None when the image is the
        cause (or on success).
    corrections : tuple of Correction
    warnings : tuple of str
    """

    ok: bool
    side: str | None
    spacing_mm: float
    image_shape: tuple[int, ...]  # (rows, cols); shorter for an input that is no image (a failed result)
    failed_step: str | None = None
    reason: str | None = None
    mask: np.ndarray | None = None
    contour_px: np.ndarray | None = None
    head_center_px: Point | None = None
    head_radius_px: float | None = None
    neck_section_px: Chord | None = None
    neck_width_px: float | None = None
    neck_axis_px: Chord | None = None
    shaft_axis_px: Chord | None = None
    neck_shaft_angle_deg: float | None = None
    intertrochanter_section_px: Chord | None = None
    subtrochanter_section_px: Chord | None = None
    roi_chords_px: Mapping[str, tuple[Chord, Chord]] | None = None
    roi_polygons_px: Mapping[str, np.ndarray] | None = None
    load_surfaces: Mapping[str, np.ndarray] | None = None
    lateral_direction: Point | None = None
    neck_abmd_g_cm2: float | None = None
    shaft_sections_used: int | None = None
    neck_shaft_angle_uncertainty_deg: float | None = None
    marks_inpainted: Mapping[str, Any] | None = None
    head_evidence: HeadEvidence | None = None
    refused_correction: str | None = None
    failure_cause: str | None = None
    corrections: tuple[Correction, ...] = field(default_factory=tuple)
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return bool(self.ok)

    # -- mm views -------------------------------------------------------------
    @property
    def head_center_mm(self) -> Point | None:
        if self.head_center_px is None:
            return None
        x, y = self.head_center_px
        return (x * self.spacing_mm, y * self.spacing_mm)

    @property
    def head_radius_mm(self) -> float | None:
        return None if self.head_radius_px is None else self.head_radius_px * self.spacing_mm

    @property
    def neck_width_mm(self) -> float | None:
        return None if self.neck_width_px is None else self.neck_width_px * self.spacing_mm

    @property
    def contour_mm(self) -> np.ndarray | None:
        return None if self.contour_px is None else np.asarray(self.contour_px) * self.spacing_mm

    def roi_area_mm2(self) -> dict[str, float]:
        """Area of each ROI polygon in mm^2."""
        if not self.roi_polygons_px:
            return {}
        s2 = self.spacing_mm**2
        return {k: polygon_area(v) * s2 for k, v in self.roi_polygons_px.items()}

    def replace(self, **changes: Any) -> "FemurGeometry":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``hipfrac segment --json`` (pixels and mm)."""

        def chord(c):
            return None if c is None else [[float(c[0][0]), float(c[0][1])], [float(c[1][0]), float(c[1][1])]]

        return {
            "ok": bool(self.ok),
            "failed_step": self.failed_step,
            "reason": self.reason,
            "refused_correction": self.refused_correction,
            "failure_cause": self.failure_cause,
            "side": self.side,
            "pixel_spacing_mm": self.spacing_mm,
            "head_center_px": None if self.head_center_px is None else [float(v) for v in self.head_center_px],
            "head_radius_px": None if self.head_radius_px is None else float(self.head_radius_px),
            "head_center_mm": None if self.head_center_mm is None else [float(v) for v in self.head_center_mm],
            "head_radius_mm": None if self.head_radius_mm is None else float(self.head_radius_mm),
            "neck_width_mm": None if self.neck_width_mm is None else float(self.neck_width_mm),
            "neck_shaft_angle_deg": None if self.neck_shaft_angle_deg is None else float(self.neck_shaft_angle_deg),
            "neck_axis_px": chord(self.neck_axis_px),
            "shaft_axis_px": chord(self.shaft_axis_px),
            "sections_px": {
                "neck": chord(self.neck_section_px),
                "intertrochanter": chord(self.intertrochanter_section_px),
                "subtrochanter": chord(self.subtrochanter_section_px),
            },
            "roi_area_mm2": self.roi_area_mm2(),
            "neck_abmd_g_cm2": self.neck_abmd_g_cm2,
            "shaft_sections_used": self.shaft_sections_used,
            "neck_shaft_angle_uncertainty_deg": self.neck_shaft_angle_uncertainty_deg,
            "marks_inpainted": None if self.marks_inpainted is None else dict(self.marks_inpainted),
            "head_evidence": None if self.head_evidence is None else self.head_evidence.to_dict(),
            "corrections": [c.to_dict() for c in self.corrections],
            "warnings": list(self.warnings),
        }
