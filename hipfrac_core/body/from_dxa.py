"""Subject-specific segment parameters from a whole-body DXA image (thesis Section 4.1).

Pipeline: background removal and body outline; landmarks
(:mod:`hipfrac_core.body.landmarks`, each overridable); the correlation
constant ``CC = W / sum_i P_i`` over the body (Eq. 4.1); pixel masses
``rho_i = CC P_i`` (Eq. 4.2); per link ``m_k = sum rho_i``, ``r_k = sum
rho_i r_i / m_k`` and the inertia (Eq. 4.3) -- about the link's own centre
of mass, not the distal end as printed (errata: Table 6.1's inertias are
centroidal, which the Lagrangian of Appendix A needs); the distal-end moment
is reported too.

Which moment a 2-D image gives: in a sideways fall the three links rotate in
the coronal plane, i.e. about antero-posterior axes.  In a supine AP scan the
AP direction is the beam direction, perpendicular to the image, and the
moment about an AP axis, ``sum rho_i (dx_i^2 + dz_i^2)`` with ``dx, dz`` the
in-plane offsets from the CoM, does not involve depth at all -- so the
projection yields it exactly.  (It includes the lateral spread of the two
legs, which rotate together in the model.)

Links: shank = sole (floor, below the mid-ankle) to mid-knee, both shanks and
both feet; thigh = mid-knee to mid-hip, both thighs; trunk (HAT) = mid-hip to
the top of the head: everything above the hip line plus the arms and hands
lying beside the legs.  Lengths therefore add up to the height, as in
Table 6.1.  The mass estimate is independent of the intensity scale (CC
absorbs it, Section 6.1).

Known limits (measured on the phantoms, ``benchmarks/bench_body_from_dxa.py``):
the femoral-head centre comes out about 1 mm towards the feet (the neck and
trochanter below it), which moves about 0.7 % of the thigh mass to HAT; the
image must show the whole body supine, head at the top, legs apart below the
crotch and hands clear of the thighs (standard total-body positioning);
validated for BMI 16-40.  Intensity must be proportional to areal mass
(Eq. 4.2's assumption); real scanners' displayed images only approximate it.

Examples
--------
>>> from hipfrac_core.phantoms.whole_body import make_whole_body_phantom
>>> ph = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, spacing_mm=3.0)
>>> est = body_from_whole_body(ph.image, sex="female", height_m=1.6, mass_kg=62)
>>> bool(est.ok), est.body.source
(True, 'whole-body DXA')
>>> abs(est.body.thigh.mass_kg / ph.truth["links"]["thigh"]["mass_kg"] - 1) < 0.05
True
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy import ndimage

from hipfrac_core.body import landmarks as lmk
from hipfrac_core.body.link_moments import link_parameters
from hipfrac_core.body.segments import BodySegments, Segment
from hipfrac_core.errors import BodyParameterError, ImageError
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.limits import RANGES

__all__ = ["WholeBodyEstimate", "body_from_whole_body", "LANDMARK_NAMES", "correlation_constant"]

#: Landmarks found (and overridable), pixel (x, y).
LANDMARK_NAMES = (
    "head_top", "sole",
    "left_ankle", "right_ankle", "left_knee", "right_knee", "left_hip", "right_hip",
    "left_greater_trochanter", "right_greater_trochanter",
    "left_skin_at_trochanter", "right_skin_at_trochanter",
)


def correlation_constant(mass_kg: float, intensities: np.ndarray) -> float:
    """Eq. (4.1): ``CC = W / sum_i P_i`` in kg per intensity unit (W: body mass in kg).

    >>> correlation_constant(60.0, np.array([1.0, 2.0, 3.0]))
    10.0
    """
    s = float(np.sum(intensities))
    if not s > 0:
        raise ImageError("the body's pixel intensities sum to zero or less; cannot scale them to a mass")
    return float(mass_kg) / s


@dataclass(frozen=True)
class WholeBodyEstimate:
    """Result of :func:`body_from_whole_body` (falsy when it failed).

    Attributes
    ----------
    body : BodySegments or None
        The 3-link body (SI units), ``source="whole-body DXA"``.
    landmarks_px : mapping name -> (x, y)
        Pixel coordinates of :data:`LANDMARK_NAMES` plus ``ankle``, ``knee``
        and ``hip`` (mid-points of left and right).
    segment_table : dict
        Table 6.1 rows: ``length_m``, ``mass_kg``, ``com_m`` (l' from the
        distal end), ``inertia_kg_m2`` (about the CoM), ``inertia_distal_kg_m2``
        per link, plus ``body_height_m`` and ``body_mass_kg``.
    warnings : tuple of str
    ok : bool
    reason : str
        Why it failed ("" when ok).
    details : dict
        CC (kg per intensity unit), which landmarks were overridden, per-side STT (m) ...
    """

    body: BodySegments | None
    landmarks_px: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    segment_table: Mapping[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    ok: bool = True
    reason: str = ""
    details: Mapping[str, Any] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.ok)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON: ok, reason, segment table, landmarks (px), body, warnings, details."""
        return {
            "ok": self.ok,
            "reason": self.reason,
            "segment_table": dict(self.segment_table),
            "landmarks_px": {k: [float(v[0]), float(v[1])] for k, v in self.landmarks_px.items()},
            "body": self.body.to_dict() if self.body is not None else None,
            "warnings": list(self.warnings),
            "details": dict(self.details),
        }


def _fail(reason: str, lm=None, warnings=()) -> WholeBodyEstimate:
    return WholeBodyEstimate(body=None, landmarks_px=dict(lm or {}), ok=False, reason=reason,
                             warnings=tuple(warnings))


def _xy(v) -> tuple[float, float]:
    a = np.asarray(v, dtype=float).ravel()
    if a.size != 2 or not np.all(np.isfinite(a)):
        raise BodyParameterError(f"a landmark must be an (x, y) pixel pair, got {v!r}")
    return float(a[0]), float(a[1])


def _partition(mask, legs, lm, x_mid, crotch):
    """Pixel weights of the three links: cut at the hip line and at each knee.

    Leg pixels are those below the line through both hip joint centres that
    connect to the feet (hands lying beside the thighs stay in HAT).  A pixel
    a cut crosses is shared by area (about 0.5 + its signed distance in px):
    one row of pixels at the hip holds about 1 % of the thigh mass at 2.4 mm,
    so all-or-nothing assignment would add that error.
    """
    rows, cols = mask.shape
    yy, xx = np.mgrid[0:rows, 0:cols].astype(float)
    hl, hr = np.array(lm["left_hip"]), np.array(lm["right_hip"])
    t = hl - hr
    nrm = np.array([-t[1], t[0]]) / np.hypot(*t)
    if nrm[1] < 0:  # normal pointing down (towards the feet)
        nrm = -nrm
    d_hip = (xx - hr[0]) * nrm[0] + (yy - hr[1]) * nrm[1]  # px below the hip line
    region = ndimage.binary_dilation(mask, iterations=2)  # keep the blurred rim's mass
    leg_any = ndimage.binary_dilation(legs["left"] | legs["right"], iterations=2)
    lab2, _ = ndimage.label(region & (d_hip > -0.5))
    ids = np.unique(lab2[leg_any & (lab2 > 0) & (yy > crotch)])
    leg_region = np.isin(lab2, ids[ids > 0]) & (d_hip > -0.5)
    w_leg = leg_region * np.clip(0.5 + d_hip, 0.0, 1.0)
    w_shank = np.zeros_like(w_leg)
    for side, sgn in (("left", 1), ("right", -1)):
        k = np.array(lm[f"{side}_knee"])
        h = np.array(lm[f"{side}_hip"])
        u = (h - k) / np.hypot(*(h - k))
        side_px = (xx - x_mid) * sgn > 0
        d_knee = -((xx - k[0]) * u[0] + (yy - k[1]) * u[1])  # px below the knee cut
        w_shank = np.where(side_px, np.clip(0.5 + d_knee, 0.0, 1.0), w_shank)
    weights = {"shank": w_leg * w_shank, "thigh": w_leg * (1.0 - w_shank), "trunk": region * (1.0 - w_leg)}
    return weights, leg_region, region


def _hip_width_and_stt(p, sm, thr, leg_region, lm, over, crotch, Hp, sp):
    """Trochanter level (widest row of the legs' region between hip line and crotch),
    skin edges there (blur-corrected) and the lateral bone edges.

    Returns ``(landmark updates, hip_width_m, stt_left_m, stt_right_m, row)`` or a
    failure reason (str).
    """
    top = int(np.ceil(max(lm["left_hip"][1], lm["right_hip"][1]))) + 1
    band_rows = np.arange(top, crotch + 1)
    widths = np.full(band_rows.size, np.nan)
    edges = {}
    for i, r in enumerate(band_rows):
        prof = sm[max(r - 1, 0): r + 2].mean(axis=0) * leg_region[r]
        xl = lmk.edge_crossing(prof, thr, from_start=False)  # subject's left = image right
        xr = lmk.edge_crossing(prof, thr, from_start=True)
        if xl is not None and xr is not None:
            widths[i] = xl - xr
            edges[r] = (xl, xr)
    r_gt = lmk.trochanter_level(band_rows, widths)
    if r_gt is None:
        return "could not measure the hip width at the trochanters"
    # skin edges on the trochanter row itself (+/- 1 row): averaging more rows of a
    # curved outline would narrow the hips; levels well above the PSF's reach
    xl0, xr0 = edges[r_gt]
    body_row = p[max(r_gt - 1, 0): r_gt + 2].mean(axis=0) * leg_region[r_gt]
    half = 0.5 * (xl0 - xr0)
    xl = lmk.skin_edge_sqrt(body_row, from_start=False, levels=(0.25, 0.5), half_width_px=half)
    xr = lmk.skin_edge_sqrt(body_row, from_start=True, levels=(0.25, 0.5), half_width_px=half)
    if xl is None or xr is None:
        xl, xr = xl0, xr0
    # the bone edge is sought on a profile averaged over +/-7 mm of rows and smoothed
    # by 2.4 mm: fixed physical scales, so finer pixels do not mean noisier slopes
    k = max(3, int(round(7.0e-3 / sp)))
    prof = ndimage.gaussian_filter1d(p[max(r_gt - k, 0): r_gt + k + 1].mean(axis=0), max(1.0, 2.4e-3 / sp))
    new, stt = {}, {}
    for side, skin, direction in (("left", xl, -1), ("right", xr, 1)):
        key_s, key_b = f"{side}_skin_at_trochanter", f"{side}_greater_trochanter"
        new[key_s] = over.get(key_s, (skin, float(r_gt)))
        if key_b in over:
            new[key_b] = over[key_b]
        else:
            bx = lmk.bone_edge_inward(prof, new[key_s][0], direction=direction, max_offset_px=0.08 * Hp,
                                      min_offset_px=max(1.5, 3.6e-3 / sp))
            if bx is None:
                return f"could not find the {side} greater trochanter's lateral edge"
            new[key_b] = (bx, float(r_gt))
        stt[side] = abs(new[key_s][0] - new[key_b][0]) * sp
    hip_width = abs(new["left_skin_at_trochanter"][0] - new["right_skin_at_trochanter"][0]) * sp
    return new, hip_width, stt["left"], stt["right"], int(r_gt)


def body_from_whole_body(
    image: DXAImage,
    *,
    sex: str,
    height_m: float,
    mass_kg: float,
    landmarks: Mapping[str, Any] | None = None,
) -> WholeBodyEstimate:
    """Estimate the 3-link body model from a supine whole-body DXA image.

    Parameters
    ----------
    image : DXAImage
        Whole-body scan, head at the top; any intensity scale.
    sex : {"female", "male"}
    height_m : float
        Body height, m (used for search windows and stored in the body),
        within ``RANGES["height_m"]`` of :mod:`hipfrac_core.limits`.
    mass_kg : float
        Body mass W, kg (Eq. 4.1), within ``RANGES["mass_kg"]``.
    landmarks : mapping, optional
        Overrides for any of :data:`LANDMARK_NAMES`, pixel ``(x, y)``.

    Returns
    -------
    WholeBodyEstimate
        Falsy with ``reason`` when the outline or a landmark cannot be found.
    """
    if sex not in ("female", "male"):
        raise BodyParameterError(f"sex must be 'female' or 'male', got {sex!r}")
    rh, rm = RANGES["height_m"], RANGES["mass_kg"]  # the one range table: what Patient accepts, this accepts
    if not (rh.contains(height_m) and rm.contains(mass_kg)):
        raise BodyParameterError(f"height_m must be in [{rh.lo:g}, {rh.hi:g}] {rh.unit} and mass_kg in "
                                 f"[{rm.lo:g}, {rm.hi:g}] {rm.unit}, got {height_m!r}, {mass_kg!r}")
    over = {}
    for k, v in (landmarks or {}).items():
        if k not in LANDMARK_NAMES:
            raise BodyParameterError(f"unknown landmark {k!r}; expected one of {', '.join(LANDMARK_NAMES)}")
        over[k] = _xy(v)
    warns: list[str] = []
    if image.scan_type == "hip":
        return _fail("expected a whole-body scan, got an image marked as a hip scan (scan_type='hip')")
    if image.provenance.details.get("file_scan_type") == "hip":
        return _fail("expected a whole-body scan, but the file says it is a hip scan (DICOM Protocol Name/Body "
                     "Part); were the hip and whole-body images swapped?")
    sp = image.spacing_mm * 1e-3
    p = np.asarray(image.pixels, dtype=float)
    rows, cols = p.shape
    # background: the median of the image border (table + air)
    border = np.concatenate([p[:3].ravel(), p[-3:].ravel(), p[:, :3].ravel(), p[:, -3:].ravel()])
    p = p - float(np.median(border))
    mask, thr = lmk.body_mask(p)
    if mask.sum() < 500:
        return _fail("no body outline found (the image is almost empty)")
    rr, cc = np.nonzero(mask)
    body_len_px = rr.max() - rr.min()
    H_px = height_m / sp
    if not 0.7 * H_px < body_len_px < 1.3 * H_px:
        warns.append(f"the outline is {body_len_px * sp:.2f} m long but the height is {height_m:.2f} m; "
                     "check the pixel spacing and that the whole body is in the image")
    H_px = body_len_px  # search windows scale with the body in the image
    w = np.clip(p, 0, None) * mask
    x_mid = float((w * np.arange(cols)).sum() / w.sum())
    y_com = float((w * np.arange(rows)[:, None]).sum() / w.sum())
    if y_com > 0.5 * (rr.min() + rr.max()):  # the body's CoM is above mid-height when supine head-up
        return _fail("the head seems to be at the bottom of the image; flip it so the head is at the top")
    sm = ndimage.gaussian_filter(p, 0.8)
    lm: dict[str, tuple[float, float]] = {}

    # -- vertex and sole (threshold crossings of the outline) --------------------------------
    c_mid = int(round(x_mid))
    if "head_top" in over:
        lm["head_top"] = over["head_top"]
    else:
        col = sm[:, max(c_mid - 1, 0): c_mid + 2].mean(axis=1)
        top = lmk.edge_crossing(col, thr)
        if top is None:
            return _fail("could not find the top of the head")
        # refine on the head alone (a convex vertex: sqrt edge model, corrected for blur)
        r0 = max(int(top) - 4, 0)
        ref = lmk.skin_edge_sqrt(col[r0: r0 + int(0.08 * H_px)], from_start=True)
        lm["head_top"] = (x_mid, r0 + ref if ref is not None and abs(r0 + ref - top) < 4 else top)
    if "sole" in over:
        lm["sole"] = over["sole"]
    else:
        low = rr.max()
        band = mask[max(low - int(0.03 * H_px), 0): low + 1].any(axis=0)
        prof = sm[:, band].max(axis=1)
        bot = lmk.edge_crossing(prof, thr, from_start=False)
        bot = float(bot if bot is not None else low)
        r1 = min(int(np.ceil(bot)) + 4, rows)
        r0 = max(r1 - int(0.05 * H_px), 0)
        ref = lmk.skin_edge_sqrt(prof[r0:r1], from_start=False)  # rounded heels: sqrt edge model
        lm["sole"] = (x_mid, r0 + ref if ref is not None and abs(r0 + ref - bot) < 4 else bot)
    y_top, y_sole = lm["head_top"][1], lm["sole"][1]
    Hp = y_sole - y_top

    def row_at(frac):  # image row at a fraction of the stature above the sole
        return int(round(y_sole - frac * Hp))

    # -- crotch and legs -------------------------------------------------------------------------
    crotch = lmk.crotch_row(mask, x_mid, row_at(0.60))
    if crotch is None or not row_at(0.56) < crotch < row_at(0.30):
        return _fail("could not find the gap between the legs (crotch); are the legs apart?", lm, warns)
    below = mask.copy()
    below[: crotch + 1] = False
    lab, n = ndimage.label(below)
    legs = {}
    colsf = np.arange(cols, dtype=float)
    for side, sgn in (("left", 1), ("right", -1)):  # image right = subject's left
        half = (colsf - x_mid) * sgn > 0
        foot_rows = slice(row_at(0.03), int(y_sole) + 1)
        cand = lab[foot_rows][:, half]
        ids, counts = np.unique(cand[cand > 0], return_counts=True)
        if ids.size == 0:
            return _fail(f"could not find the {side} foot", lm, warns)
        legs[side] = (lab == ids[np.argmax(counts)]) & half[None, :]

    # -- leg axes, knees, hips ---------------------------------------------------------------------
    hp = p - ndimage.gaussian_filter(p, 0.025 / sp)
    axes = {}
    for side in ("left", "right"):
        shank_rows = np.arange(row_at(0.22), row_at(0.09))
        ax = lmk.leg_axis(p, legs[side], shank_rows)
        if ax is None:
            return _fail(f"could not trace the {side} leg axis", lm, warns)
        axes[side] = ax
        a, b = ax
        key = f"{side}_knee"
        if key in over:
            lm[key] = over[key]
        else:
            ky = lmk.knee_on_axis(hp, ax, row_at(0.36), row_at(0.21), 0.018 * Hp, shoulder_px=0.01 * Hp)
            if ky is None:
                return _fail(f"could not find the {side} knee joint space", lm, warns)
            lm[key] = (a + b * ky, ky)
        key = f"{side}_hip"
        if key in over:
            lm[key] = over[key]
        else:
            # the femoral head lies several cm above the perineum; stopping the search
            # 1.5 % of the stature above the crotch keeps the crotch's own bright
            # apex (a blob-like corner of the high-passed image) out of it
            hip = lmk.hip_on_axis(hp, ax, crotch - int(0.10 * Hp), crotch - int(0.015 * Hp),
                                  0.0138 * Hp, 0.03 * Hp)
            if hip is None:
                return _fail(f"could not find the {side} femoral head", lm, warns)
            fit = lmk.refine_femoral_head(p, hip, 0.0138 * Hp, 1 if side == "left" else -1)
            if fit is None:
                warns.append(f"the {side} femoral head could not be fitted; using the blob centre")
            lm[key] = hip if fit is None else (fit[0], fit[1])
        key = f"{side}_ankle"
        lm[key] = over.get(key, (a + b * row_at(0.039), float(row_at(0.039))))
    for j in ("ankle", "knee", "hip"):
        lm[j] = tuple(0.5 * (np.array(lm[f"left_{j}"]) + np.array(lm[f"right_{j}"])))

    # -- partition: hip line, knee cuts ------------------------------------------------------------
    if np.hypot(*np.subtract(lm["left_hip"], lm["right_hip"])) < 1.0:
        return _fail("the left and right hip joint centres coincide; cannot draw the hip line", lm, warns)
    weights, leg_region, region = _partition(mask, legs, lm, x_mid, crotch)
    yy, xx = np.mgrid[0:rows, 0:cols].astype(float)

    # -- Eqs. 4.1-4.3 ----------------------------------------------------------------------------
    cc_val = correlation_constant(mass_kg, p[region])
    rho = cc_val * p  # Eq. 4.2, kg per pixel
    X, Z = xx * sp, -yy * sp  # m, z up

    def to_m(pt):
        return np.array([pt[0] * sp, -pt[1] * sp])

    sole_pt = to_m((0.5 * (lm["left_ankle"][0] + lm["right_ankle"][0]), y_sole))
    ends = {
        "shank": (sole_pt, to_m(lm["knee"])),
        "thigh": (to_m(lm["knee"]), to_m(lm["hip"])),
        "trunk": (to_m(lm["hip"]), to_m(lm["head_top"])),
    }
    table: dict[str, Any] = {}
    segs = {}
    for name, wgt in weights.items():
        sel = wgt > 0
        d = link_parameters(rho[sel] * wgt[sel], X[sel], Z[sel], *ends[name])
        d.pop("com_xz_m")
        table[name] = d
        if not 0 < d["com_m"] < d["length_m"]:
            return _fail(f"the {name} centre of mass falls outside the segment; check the landmarks", lm, warns)
        segs[name] = Segment(length_m=d["length_m"], mass_kg=d["mass_kg"], com_m=d["com_m"],
                             inertia_kg_m2=d["inertia_kg_m2"], name=name)

    # -- trochanter level, hip width and STT -------------------------------------------------------
    res = _hip_width_and_stt(p, sm, thr, leg_region, lm, over, crotch, Hp, sp)
    if isinstance(res, str):
        return _fail(res, lm, warns)
    new_lm, hip_width, stt_l, stt_r, r_gt = res
    lm.update(new_lm)
    stt = 0.5 * (stt_l + stt_r)

    table["body_height_m"] = float(height_m)
    table["body_mass_kg"] = float(mass_kg)
    table["hip_width_m"] = hip_width
    table["stt_m"] = stt
    table["image_height_m"] = Hp * sp
    if abs(Hp * sp - height_m) > 0.05 * height_m:
        warns.append(f"vertex-to-sole distance in the image is {Hp * sp:.3f} m but height_m = {height_m:.3f} m")
    try:
        body = BodySegments(shank=segs["shank"], thigh=segs["thigh"], trunk=segs["trunk"], height_m=float(height_m),
                            mass_kg=float(mass_kg), sex=sex, hip_width_m=hip_width, stt_m=stt,
                            source="whole-body DXA",
                            notes=("segment parameters from the whole-body DXA image (Section 4.1, Eqs. 4.1-4.3)",
                                   "inertias about each link's CoM, about the AP axis (errata to Eq. 4.3)"))
    except ValueError as e:
        return _fail(f"estimated body parameters are implausible: {e}", lm, warns)
    details = {
        "cc_kg_per_unit": cc_val,
        "overridden_landmarks": sorted(over),
        "stt_left_m": stt_l,
        "stt_right_m": stt_r,
        "crotch_row_px": int(crotch),
        "trochanter_row_px": int(r_gt),
        "spacing_mm": image.spacing_mm,
        "spacing_source": image.provenance.spacing_source,
    }
    return WholeBodyEstimate(body=body, landmarks_px=lm, segment_table=table, warnings=tuple(warns), ok=True,
                             details=details)
