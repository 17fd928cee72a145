"""Hip DXA phantoms with exact ground truth (issue 4; thesis Section 5.1).

A phantom is a calibrated areal-BMD image (g/cm^2, the pixel value a DXA
scanner reports after its bone/soft-tissue separation) of

* a proximal femur (:mod:`.femur_shape`): head sphere, neck tube with a
  unique narrowest "waist", shaft cylinder, intertrochanteric metaphysis,
  greater and lesser trochanters, each a cortical shell (``cortical
  thickness``) around trabecular bone (``trabecular density``);
* the pelvis: the acetabular roof and the pelvic bone around the head beyond
  a joint space, and the acetabular walls projected *over* the femoral head
  (they add aBMD on its supero-medial part and blur its edge -- the thesis's
  main segmentation difficulty);
* a small smooth soft-tissue residual (after the dual-energy separation soft
  tissue contributes about 0 g/cm^2), a Gaussian point-spread blur and
  Gaussian noise.

The left hip is drawn as a clinical AP scan shows it (patient facing the
viewer): head on the image left, greater trochanter on the right; the right
hip is its mirror image.  Realistic ranges (errata file, adult women/men):
neck-shaft angle 123-135 deg, neck width 26-36 mm, head radius 20-25 mm,
femoral-neck aBMD 0.6-1.0 g/cm^2.

Ground truth (``HipPhantom.truth``), pixels unless named ``_mm``:
``mask`` (bool array, femur only), ``head_center_px``, ``head_radius_px``,
``neck_axis_px`` (head centre, axes' intersection), ``shaft_axis_px``
(intersection, a distal point), ``axes_intersection_px``,
``neck_section_px`` (the waist chord), ``neck_width_mm``,
``neck_shaft_angle_deg``, ``contour_px`` (exact outline, (N, 2), counter-
clockwise in (x, y); it closes below the last row where the shaft leaves
the image), ``neck_abmd_g_cm2`` (mean bone aBMD, without blur
and noise, over the neck ROI: the band of total width ``0.5 * neck width``
centred on the waist), ``side``, ``spacing_mm``, ``params``.

Examples
--------
>>> ph = make_hip_phantom(side="left", seed=1, spacing_mm=1.0)
>>> ph.image.intensity, ph.image.side, ph.truth["side"]
('areal_bmd_g_cm2', 'left', 'left')
>>> 0.4 < ph.truth["neck_abmd_g_cm2"] < 1.3
True
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from hipfrac_core.errors import InputError
from hipfrac_core.imaging.image import DXAImage, Provenance
from hipfrac_core.phantoms.common import add_noise, dxa_blur
from hipfrac_core.phantoms.femur_shape import FemurFrame, chord_maps, femur_solids, waist_distance_mm
from hipfrac_core.units import unit_of

__all__ = [
    "HipPhantomParams",
    "PARAM_RANGES",
    "sample_hip_params",
    "HipPhantom",
    "make_hip_phantom",
    "mask_to_rle",
    "rle_to_mask",
    "truth_for_json",
    "NECK_ROI_HALF_WIDTH_FRACTION",
]

#: Half-width of the neck ROI band as a fraction of the neck width (the same
#: definition :mod:`hipfrac_core.femur.rois` uses).
NECK_ROI_HALF_WIDTH_FRACTION = 0.25

#: (low, high) of each parameter for :func:`sample_hip_params` (mm, deg, g/cm^3, g/cm^2).
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "neck_shaft_angle_deg": (123.0, 135.0),
    "neck_width_mm": (26.0, 36.0),
    "neck_length_mm": (46.0, 58.0),
    "head_radius_mm": (20.0, 25.0),
    "shaft_width_mm": (26.0, 34.0),
    "cortical_thickness_mm": (1.0, 2.2),
    "trabecular_density_g_cm3": (0.10, 0.24),
    "waist_offset_mm": (3.0, 8.0),
    "neck_base_flare_mm": (6.0, 10.0),
    "neck_depth_ratio": (0.75, 0.9),
    "gt_height_mm": (24.0, 34.0),
    "gt_half_height_mm": (17.0, 22.0),
    "gt_half_width_mm": (11.0, 14.0),
    "gt_overhang_mm": (3.0, 8.0),
    "gt_tilt_deg": (5.0, 20.0),
    "lt_distance_mm": (22.0, 30.0),
    "lt_size_mm": (5.0, 7.5),
    "rotation_deg": (-5.0, 5.0),
    "joint_space_mm": (2.0, 4.0),
    "pelvis_abmd_g_cm2": (0.5, 1.0),
    "wall_abmd_g_cm2": (0.12, 0.4),
    "rim_angle_deg": (45.0, 65.0),
    "wall_angle_deg": (110.0, 150.0),
    "wall_offset_fraction": (0.1, 0.5),
    "posterior_wall_abmd_g_cm2": (0.0, 0.25),
    "posterior_wall_position": (0.2, 0.6),
    "posterior_wall_width_mm": (3.0, 6.0),
    "blur_fwhm_mm": (0.8, 1.5),
    "noise_g_cm2": (0.01, 0.03),
}


@dataclass(frozen=True)
class HipPhantomParams:
    """Anatomy and imaging parameters of a hip phantom (see :data:`PARAM_RANGES`).

    Lengths in mm, angles in deg, densities in g/cm^3 (volumetric) or g/cm^2
    (areal).  ``neck_length_mm`` is the distance from the head centre to the
    intersection of the neck and shaft axes; ``waist_offset_mm`` puts the
    narrowest neck section that far lateral of where a cylinder of the neck's
    width leaves the head; ``rotation_deg`` rotates the femur in the image
    plane; ``rim_angle_deg`` is the direction (from lateral, towards
    superior) of the lateral acetabular rim seen from the head centre;
    ``wall_*`` place the projected acetabular wall over the head;
    ``posterior_wall_*`` add the posterior-wall line: a curved dense band
    crossing the head (its medial edge ``position`` x R lateral of the head
    centre), whose lateral edge is an intensity drop *inside* the head.
    """

    neck_shaft_angle_deg: float = 128.0
    neck_width_mm: float = 31.0
    neck_length_mm: float = 52.0
    head_radius_mm: float = 22.5
    shaft_width_mm: float = 30.0
    cortical_thickness_mm: float = 1.6
    cortical_density_g_cm3: float = 1.0
    trabecular_density_g_cm3: float = 0.17
    shaft_cortex_factor: float = 2.5
    waist_offset_mm: float = 5.0
    neck_base_flare_mm: float = 8.0
    neck_depth_ratio: float = 0.82
    gt_height_mm: float = 29.0
    gt_half_height_mm: float = 19.0
    gt_half_width_mm: float = 12.5
    gt_overhang_mm: float = 5.0
    gt_tilt_deg: float = 12.0
    lt_distance_mm: float = 26.0
    lt_size_mm: float = 6.0
    rotation_deg: float = 0.0
    joint_space_mm: float = 3.0
    pelvis_abmd_g_cm2: float = 0.75
    wall_abmd_g_cm2: float = 0.25
    rim_angle_deg: float = 55.0
    wall_angle_deg: float = 130.0
    wall_offset_fraction: float = 0.3
    posterior_wall_abmd_g_cm2: float = 0.12
    posterior_wall_position: float = 0.4
    posterior_wall_width_mm: float = 4.5
    include_pelvis: bool = True
    soft_tissue_g_cm2: float = 0.02
    blur_fwhm_mm: float = 1.2
    noise_g_cm2: float = 0.02

    def __post_init__(self) -> None:
        _check_ranges({name: getattr(self, name) for name in PARAM_RANGES})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _check_ranges(values: dict) -> None:
    """Refuse nonsense (a margin of one range width around the sampling range), naming the quantity and unit."""
    for name, v in values.items():
        if name not in PARAM_RANGES:
            continue
        lo, hi = PARAM_RANGES[name]
        span = hi - lo
        if not (np.isfinite(v) and lo - span <= v <= hi + span):
            unit = unit_of(name)
            raise InputError(f"{name} must be within about [{lo - span:g}, {hi + span:g}] {unit} "
                             f"(typically {lo:g}-{hi:g} {unit}), got {v!r}")


def sample_hip_params(rng: np.random.Generator, **fixed) -> HipPhantomParams:
    """Draw every parameter uniformly from :data:`PARAM_RANGES`; ``fixed`` overrides.

    >>> p = sample_hip_params(np.random.default_rng(0), neck_width_mm=30.0)
    >>> p.neck_width_mm, 123 <= p.neck_shaft_angle_deg <= 135
    (30.0, True)
    """
    _check_ranges(fixed)  # a given value is refused under its own name, before others are derived from it
    vals: dict[str, Any] = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in PARAM_RANGES.items()}
    # neck width and head size are correlated in real femurs: the neck is
    # 0.55-0.8 of the head diameter, so draw the width within that band
    R = fixed.get("head_radius_mm", vals["head_radius_mm"])
    lo, hi = PARAM_RANGES["neck_width_mm"]
    lo, hi = max(lo, 1.1 * R), min(hi, 1.6 * R)
    vals["neck_width_mm"] = float(lo + (hi - lo) * rng.uniform()) if hi > lo else 0.5 * (lo + hi)
    vals.update(fixed)
    return HipPhantomParams(**vals)


@dataclass(frozen=True)
class HipPhantom:
    """A hip phantom: the calibrated image and its ground truth (see module doc)."""

    image: DXAImage
    truth: dict = field(repr=False)
    clean_bone_g_cm2: np.ndarray | None = field(repr=False, default=None)


def _pelvis_map(xx, yy, center, p: HipPhantomParams, rng) -> np.ndarray:
    """Pelvis + acetabular-wall aBMD (g/cm^2) around the head (canonical left hip)."""
    R = p.head_radius_mm
    ux, uy = xx - center[0], -(yy - center[1])  # u lateral (+x), v superior (-y)
    r = np.hypot(ux, uy)
    th = np.degrees(np.arctan2(uy, ux)) % 360.0  # 0 lateral, 90 superior, 180 medial
    th_rim, th_tear = p.rim_angle_deg, 230.0
    in_sector = (th >= th_rim) & (th <= th_tear)
    r_ac = R + p.joint_space_mm
    # pelvic bone beyond the joint space, fading away from the acetabulum
    fade = np.exp(-np.clip(r - r_ac, 0, None) / 60.0)
    pel = np.where(in_sector & (r >= r_ac), p.pelvis_abmd_g_cm2 * (0.6 + 0.4 * fade), 0.0)
    # the dense acetabular roof (sourcil)
    roof = in_sector & (th <= 140.0) & (r >= r_ac) & (r <= r_ac + 4.0)
    pel = pel + np.where(roof, 0.25, 0.0)
    # projected anterior/posterior walls over the head: the part of the
    # acetabulum disc beyond a chord whose normal points supero-medially
    a = math.radians(p.wall_angle_deg)
    proj = ux * math.cos(a) + uy * math.sin(a)
    wall = (r < r_ac) & (proj > p.wall_offset_fraction * R) & in_sector
    pel = pel + np.where(wall, p.wall_abmd_g_cm2, 0.0)
    # posterior wall line: an arc-shaped band across the head (centre medial of the head)
    qx = -0.6 * R
    rho = np.hypot(ux - qx, uy)
    r0 = 0.6 * R + p.posterior_wall_position * R
    band = (rho >= r0) & (rho <= r0 + p.posterior_wall_width_mm) & (r < r_ac) & (uy > -0.8 * R)
    pel = pel + np.where(band, p.posterior_wall_abmd_g_cm2, 0.0)
    # trabecular texture of the pelvis (low-frequency, +-15 %)
    tex = ndimage.gaussian_filter(rng.standard_normal(xx.shape), 6.0)
    tex = tex / (tex.std() + 1e-12)
    return pel * (1.0 + 0.15 * np.clip(tex, -2.5, 2.5))


def mask_to_rle(mask) -> dict:
    """Run-length encoding of a boolean mask (row-major, first run is False).

    >>> m = np.array([[0, 1, 1], [1, 0, 0]], bool)
    >>> mask_to_rle(m)
    {'shape': [2, 3], 'counts': [1, 3, 2]}
    >>> bool((rle_to_mask(mask_to_rle(m)) == m).all())
    True
    """
    flat = np.asarray(mask, bool).ravel()
    change = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    edges = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(edges).tolist()
    if flat.size and flat[0]:
        counts = [0] + counts
    return {"shape": list(np.shape(mask)), "counts": [int(c) for c in counts]}


def rle_to_mask(rle: dict) -> np.ndarray:
    """Inverse of :func:`mask_to_rle`."""
    counts = np.asarray(rle["counts"], int)
    vals = np.arange(len(counts)) % 2 == 1
    return np.repeat(vals, counts).reshape(rle["shape"])


def truth_for_json(truth: dict) -> dict:
    """The truth dict with the mask run-length encoded (``mask_rle``), ready for JSON."""
    out = {k: v for k, v in truth.items() if k != "mask"}
    if truth.get("mask") is not None:
        out["mask_rle"] = mask_to_rle(truth["mask"])
    return out


def make_hip_phantom(params: HipPhantomParams | None = None, *, side: str = "left", seed: int = 0,
                     spacing_mm: float = 0.5, size_mm: tuple[float, float] = (140.0, 165.0),
                     jitter_mm: float = 4.0) -> HipPhantom:
    """Generate a hip DXA phantom with ground truth.

    Parameters
    ----------
    params : HipPhantomParams, optional
        Anatomy and imaging; default: drawn by :func:`sample_hip_params`
        from ``seed``.
    side : {"left", "right"}
    seed : int
        Seeds the parameter draw (when ``params`` is None), the placement
        jitter, the texture and the noise.
    spacing_mm : float
        Pixel spacing in mm (0.5 mm keeps segmentation well under 1 s).
    size_mm : (width, height)
        Field of view in mm.
    jitter_mm : float
        Random shift of the femur in the field (uniform in +-jitter).

    Returns
    -------
    HipPhantom
        ``image`` (intensity ``"areal_bmd_g_cm2"``, scan type ``"hip"``) and ``truth``.
    """
    if side not in ("left", "right"):
        raise InputError(f"side must be 'left' or 'right', got {side!r}")
    if not (0.05 <= spacing_mm <= 5.0):
        raise InputError(f"spacing_mm must be within [0.05, 5] mm, got {spacing_mm!r}")
    rng = np.random.default_rng(seed)
    if params is None:
        params = sample_hip_params(rng)
    p = params
    w_mm, h_mm = size_mm
    cols, rows = int(round(w_mm / spacing_mm)), int(round(h_mm / spacing_mm))
    jit = rng.uniform(-jitter_mm, jitter_mm, size=2)
    p0 = np.array([0.58 * w_mm, 0.45 * h_mm]) + jit
    frame = FemurFrame(p0=tuple(p0), nsa_deg=p.neck_shaft_angle_deg, neck_length_mm=p.neck_length_mm,
                       rotation_deg=p.rotation_deg)
    solids = femur_solids(frame, p)
    yy, xx = np.mgrid[0:rows, 0:cols].astype(float) * spacing_mm
    outer, inner, f = chord_maps(solids, xx, yy, p.cortical_thickness_mm)
    tex = ndimage.gaussian_filter(rng.standard_normal(xx.shape), 1.5 / spacing_mm)
    tex = 1.0 + 0.08 * np.clip(tex / (tex.std() + 1e-12), -2.5, 2.5)
    bone = (p.cortical_density_g_cm3 * (outer - inner) + p.trabecular_density_g_cm3 * inner * tex) / 10.0
    c_head = frame.head_center
    pelvis = _pelvis_map(xx, yy, c_head, p, rng) if p.include_pelvis else np.zeros_like(xx)
    soft = ndimage.gaussian_filter(rng.standard_normal(xx.shape), 15.0 / spacing_mm)
    soft = p.soft_tissue_g_cm2 * soft / (np.abs(soft).max() + 1e-12)
    ideal = bone + pelvis + soft
    img = dxa_blur(ideal, fwhm_mm=p.blur_fwhm_mm, spacing_mm=spacing_mm)
    img = add_noise(img, sigma=p.noise_g_cm2, rng=rng)
    mask = f >= 0.0
    truth = _truth(frame, p, mask, bone, spacing_mm)
    truth["contour_px"] = _outline(f)
    if side == "right":
        img, bone, truth = img[:, ::-1], bone[:, ::-1], _mirror_truth(truth, cols)
    truth.update(side=side, spacing_mm=spacing_mm, params=p.to_dict(), seed=seed,
                 image_shape=[rows, cols])
    prov = Provenance(sha256="", format="array", spacing_source="phantom",
                      details={"generator": "hipfrac_core.phantoms.hip", "seed": int(seed)})
    image = DXAImage(pixels=np.ascontiguousarray(img), spacing_mm=spacing_mm, intensity="areal_bmd_g_cm2",
                     scan_type="hip", side=side, provenance=prov)
    return HipPhantom(image=image, truth=truth, clean_bone_g_cm2=np.ascontiguousarray(bone))


def _truth(frame: FemurFrame, p: HipPhantomParams, mask, bone, h) -> dict:
    c = frame.head_center
    d, n, s = frame.d, frame.n, frame.s
    p0 = np.asarray(frame.p0, float)
    t_n = waist_distance_mm(p)
    waist = c - t_n * d
    W = p.neck_width_mm
    sec = (waist + 0.5 * W * n, waist - 0.5 * W * n)
    rows, cols = mask.shape
    yy, xx = np.mgrid[0:rows, 0:cols].astype(float) * h
    along = (xx - waist[0]) * d[0] + (yy - waist[1]) * d[1]
    band = mask & (np.abs(along) <= NECK_ROI_HALF_WIDTH_FRACTION * W)
    # the band must stay in the neck: keep the part within one neck width of the axis
    perp = (xx - waist[0]) * n[0] + (yy - waist[1]) * n[1]
    band &= np.abs(perp) <= W
    px = lambda v: [float(v[0] / h), float(v[1] / h)]  # noqa: E731
    return {
        "mask": mask,
        "head_center_px": px(c),
        "head_radius_px": p.head_radius_mm / h,
        "head_center_mm": [float(c[0]), float(c[1])],
        "head_radius_mm": p.head_radius_mm,
        "axes_intersection_px": px(p0),
        "neck_axis_px": [px(c), px(p0)],
        "shaft_axis_px": [px(p0), px(p0 + 60.0 * s)],
        "neck_section_px": [px(sec[0]), px(sec[1])],
        "neck_width_mm": W,
        "neck_shaft_angle_deg": p.neck_shaft_angle_deg,
        "neck_abmd_g_cm2": float(bone[band].mean()) if band.any() else None,
        "lateral_direction": [float(frame.l[0]), float(frame.l[1])],
    }


def _outline(f) -> np.ndarray:
    """Exact femur outline: zero level of the implicit function (pixels, CCW in (x, y)).

    The shaft runs out of the image at the bottom; the outline closes there
    half a pixel below the last row.
    """
    from skimage import measure

    cs = measure.find_contours(np.pad(f, 1, constant_values=-1.0), 0.0)
    c = max(cs, key=len)[:, ::-1] - 1.0
    if np.allclose(c[0], c[-1]):
        c = c[:-1]
    x, y = c[:, 0], c[:, 1]
    if np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) < 0:
        c = c[::-1]
    return np.ascontiguousarray(c)


def _mirror_truth(truth: dict, cols: int) -> dict:
    """Mirror a canonical (left) truth to the right hip: x -> cols - 1 - x."""
    def mx(pt):
        return [float(cols - 1 - pt[0]), float(pt[1])]

    out = dict(truth)
    out["mask"] = truth["mask"][:, ::-1].copy()
    c = np.asarray(truth["contour_px"], float).copy()
    c[:, 0] = cols - 1 - c[:, 0]
    out["contour_px"] = np.ascontiguousarray(c[::-1])  # mirroring flips the orientation
    for k in ("head_center_px", "axes_intersection_px"):
        out[k] = mx(truth[k])
    for k in ("neck_axis_px", "shaft_axis_px", "neck_section_px"):
        out[k] = [mx(q) for q in truth[k]]
    h = truth["head_radius_mm"] / truth["head_radius_px"]
    out["head_center_mm"] = [out["head_center_px"][0] * h, out["head_center_px"][1] * h]
    lx, ly = truth["lateral_direction"]
    out["lateral_direction"] = [-lx, ly]
    return out
