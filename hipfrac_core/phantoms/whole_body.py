"""A supine whole-body DXA phantom with exactly known segment parameters.

The body is a partition of the image into anatomical segments (head+neck,
trunk, upper arms, forearms, hands, thighs, shanks, feet).  Each segment has
an areal-density map (kg/m^2, the projected mass per area an AP beam sees):
a soft-tissue part whose projected thickness follows an elliptical (limbs) or
flatter super-elliptical (trunk) cross-section, scaled so that the segment
mass equals de Leva's (1996, Table 4) fraction of body mass, plus bone
(femur with head, neck, greater trochanter and condyles; tibia; pelvis;
spine; skull) as excess areal density.  The image is the sum of the maps,
blurred by a Gaussian PSF and with Gaussian noise; its intensity is
proportional to areal density (the thesis's assumption behind Eqs. 4.1-4.2),
on an arbitrary scale (``intensity="relative"``).

Geometry (all scaled by height; sex-specific de Leva lengths; per-seed
random proportions of +/-2.5 % so estimators must find landmarks in the
image, not from proportions):

* image rows run head (top) to feet (bottom); image x to the right is the
  subject's left (radiological convention);
* segment boundaries are the cuts the 3-link model uses: a horizontal line
  through both hip joint centres (thigh | trunk), lines through the knee
  centres perpendicular to each (straight) leg axis (shank | thigh);
* the body-fat fraction widens all soft tissue and sets the trochanteric
  soft-tissue thickness STT (skin to the lateral edge of the greater
  trochanter at the trochanter's level) and so the hip width (skin to skin
  at that level) = bony bitrochanteric width + 2 STT.

* soft tissue is continuous across the cuts: after scaling each segment to
  its de Leva mass, the distal side of each cut is ramped over 4 % of the
  height to meet the proximal side (otherwise an intensity step would mark
  every joint line for free); the whole map is then rescaled to the body
  mass, so segment masses stay within a few per cent of de Leva's;
* bone contrast is mass contrast (intensity is proportional to areal mass,
  as Eq. 4.2 assumes), so bone is only 10-20 % above the surrounding soft
  tissue: joint spaces, the femoral heads and the trochanters' cortical rims
  are what an estimator can use;
* default spacing 2.4 mm (a typical total-body scan, errata) with a 4 mm
  FWHM PSF and noise of 1 % of the median body signal; finer spacings
  (e.g. 1.0-1.5 mm) are supported.

Ground truth (``WholeBodyPhantom.truth``) is computed from the noise-free,
unblurred per-segment maps by exact sums, with the true landmarks, using the
definitions :func:`hipfrac_core.body.from_dxa.body_from_whole_body` uses
(those of :func:`hipfrac_core.body.link_moments.link_parameters`) but an
implementation of its own (:func:`_link_truth`): the truth does not call the
estimator's code, so a wrong formula there shows up as estimator error.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hipfrac_core.errors import InputError
from hipfrac_core.imaging.image import DXAImage, Provenance
from hipfrac_core.phantoms.common import add_noise, dxa_blur, ellipse_profile, tapered_capsule

__all__ = [
    "WholeBodyPhantom",
    "make_whole_body_phantom",
    "DE_LEVA_MASS_FRACTIONS",
    "default_body_fat",
]

#: de Leva (1996) Table 4 mass fractions of body mass (female, male), per segment (one side).
DE_LEVA_MASS_FRACTIONS = {
    "head": (0.0668, 0.0694),
    "trunk": (0.4257, 0.4346),
    "upper_arm": (0.0255, 0.0271),
    "forearm": (0.0138, 0.0162),
    "hand": (0.0056, 0.0061),
    "thigh": (0.1478, 0.1416),
    "shank": (0.0481, 0.0433),
    "foot": (0.0129, 0.0137),
}
# de Leva (1996) Table 1 segment lengths (mm) of the reference subjects (female 1735 mm, male 1741 mm).
_DE_LEVA_LENGTHS_MM = {
    "female": {"head": 243.7, "trunk": 614.8, "thigh": 368.5, "shank": 432.3, "upper_arm": 275.1, "forearm": 264.3},
    "male": {"head": 242.9, "trunk": 603.3, "thigh": 422.2, "shank": 434.0, "upper_arm": 281.7, "forearm": 268.9},
}
_REF_HEIGHT_MM = {"female": 1735.0, "male": 1741.0}
_ANKLE_HEIGHT = 0.039  # lateral malleolus height / stature (Drillis & Contini 1966)
#: Pixel value per kg/m^2 of areal density (arbitrary scanner scale; the estimator must not care).
COUNTS_PER_KG_M2 = 37.0
LINKS = ("shank", "thigh", "trunk")
_LINK_MEMBERS = {
    "shank": ("shank_l", "shank_r", "foot_l", "foot_r"),
    "thigh": ("thigh_l", "thigh_r"),
    "trunk": ("head", "trunk", "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r", "hand_l", "hand_r"),
}


def default_body_fat(*, sex: str, bmi: float, age_years: float = 60.0) -> float:
    """Body-fat fraction from BMI (Deurenberg et al. 1991), clipped to 0.05-0.60.

    >>> round(default_body_fat(sex="female", bmi=24.2), 3)
    0.374
    """
    pct = 1.2 * bmi + 0.23 * age_years - 10.8 * (sex == "male") - 5.4
    return float(np.clip(pct / 100.0, 0.05, 0.60))


@dataclass(frozen=True)
class WholeBodyPhantom:
    """A phantom image and its ground truth.

    Attributes
    ----------
    image : DXAImage
        ``scan_type="whole_body"``, ``intensity="relative"``.
    truth : dict
        JSON-ready: ``links`` (shank/thigh/trunk: mass_kg, length_m, com_m
        from the distal end, inertia_kg_m2 about the CoM, inertia_distal_kg_m2),
        ``segments`` (per anatomical segment mass_kg and com_px), ``landmarks_px``,
        ``hip_width_m``, ``stt_m``, ``spacing_mm`` and the generating parameters.
    density_kg_m2 : ndarray, shape (rows, cols)
        The noise-free, unblurred areal-density map.
    labels : ndarray of int, shape (rows, cols)
        Segment index per pixel (0 = background); names in ``truth["label_names"]``.
    """

    image: DXAImage
    truth: dict
    density_kg_m2: np.ndarray
    labels: np.ndarray


def _pw(z, zs, vs):
    """Piecewise-linear function of z through control points (zs increasing)."""
    return np.interp(z, zs, vs)


def _link_truth(mass_px_kg: np.ndarray, x_m: np.ndarray, z_m: np.ndarray, distal_m, proximal_m) -> dict:
    """Ground truth of one link by integrating the phantom's density over its pixels.

    Written independently of the estimator's
    :func:`hipfrac_core.body.link_moments.link_parameters` (same definitions,
    different arithmetic), so that the phantom tests can catch a wrong
    formula there: the moments are taken about the distal end first,
    ``J = sum m (r - d)(r - d)^T`` (the printed Eq. 4.3 is its trace), and
    the centroidal tensor follows from the parallel-axis theorem,
    ``J_c = J - M (c - d)(c - d)^T``; its trace is the moment about the
    antero-posterior axis through the CoM (errata to Eq. 4.3), its
    projections on the link axis u and its normal n the along- and
    across-axis parts.  Same keys as ``link_parameters`` (SI units).
    """
    m = np.asarray(mass_px_kg, dtype=float)
    r = np.stack([np.asarray(x_m, dtype=float), np.asarray(z_m, dtype=float)], axis=1)
    d = np.asarray(distal_m, dtype=float)
    axis = np.asarray(proximal_m, dtype=float) - d
    length = math.sqrt(float(axis @ axis))
    u = axis / length
    n = np.array([u[1], -u[0]])
    M = float(m.sum())
    rd = r - d
    c_rel = (m @ rd) / M  # CoM relative to the distal end
    J = np.einsum("i,ij,ik->jk", m, rd, rd)  # second moments about the distal end
    Jc = J - M * np.outer(c_rel, c_rel)  # parallel-axis theorem
    c = d + c_rel
    return {
        "mass_kg": M,
        "length_m": length,
        "com_m": float(c_rel @ u),
        "com_offset_m": abs(float(c_rel @ n)),
        "com_xz_m": (float(c[0]), float(c[1])),
        "inertia_kg_m2": float(np.trace(Jc)),
        "inertia_distal_kg_m2": float(np.trace(J)),
        "inertia_along_axis_part_kg_m2": float(u @ Jc @ u),
        "inertia_across_axis_part_kg_m2": float(n @ Jc @ n),
    }


def make_whole_body_phantom(
    *,
    sex: str,
    height_m: float,
    mass_kg: float,
    body_fat: float | None = None,
    seed: int = 0,
    spacing_mm: float = 2.4,
    fwhm_mm: float = 4.0,
    noise: float = 0.01,
    vary_proportions: bool = True,
    mass_variation: float = 0.0,
) -> WholeBodyPhantom:
    """Generate a supine whole-body DXA phantom with ground truth.

    Parameters
    ----------
    sex : {"female", "male"}
    height_m : float
        Stature, m (1.2-2.2).
    mass_kg : float
        Body mass, kg (25-250).
    body_fat : float, optional
        Fat fraction 0.05-0.6; default from BMI (:func:`default_body_fat`).
        Widens soft tissue and sets STT and hip width.
    seed : int
        Seeds the proportion variation, leg abduction and noise.
    spacing_mm : float
        Pixel spacing, mm (default 2.4, a typical total-body scan).
    fwhm_mm : float
        PSF full width at half maximum, mm.
    noise : float
        Noise standard deviation as a fraction of the median body intensity.
    vary_proportions : bool
        Randomise segment proportions by about 2.5 % (seeded).
    mass_variation : float
        Relative SD of each segment's mass fraction around de Leva's (seeded,
        clipped at 2 SD, renormalised to the body mass).  0 keeps de Leva's
        fractions; tests use about 0.08 so that an estimator that merely
        returned de Leva's proportions would fail them.

    Returns
    -------
    WholeBodyPhantom

    Examples
    --------
    >>> ph = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, spacing_mm=4.0)
    >>> round(sum(l["mass_kg"] for l in ph.truth["links"].values()), 6)
    62.0
    >>> ph.image.scan_type, ph.image.provenance.spacing_source
    ('whole_body', 'phantom')
    """
    if sex not in ("female", "male"):
        raise InputError(f"sex must be 'female' or 'male', got {sex!r}")
    if not 1.2 <= height_m <= 2.2:
        raise InputError(f"height_m must be within 1.2-2.2 m, got {height_m!r}")
    if not 25.0 <= mass_kg <= 250.0:
        raise InputError(f"mass_kg must be within 25-250 kg, got {mass_kg!r}")
    H, W = float(height_m), float(mass_kg)
    bmi = W / H**2
    bf = default_body_fat(sex=sex, bmi=bmi) if body_fat is None else float(body_fat)
    if not 0.03 <= bf <= 0.7:
        raise InputError(f"body_fat must be a fraction within 0.03-0.7, got {body_fat!r}")
    rng = np.random.default_rng(seed)
    male = sex == "male"
    si = 1 if male else 0

    # -- lengths along the standing body (z up from the sole), m ---------------------------
    lens = {k: v / _REF_HEIGHT_MM[sex] for k, v in _DE_LEVA_LENGTHS_MM[sex].items()}
    if vary_proportions:
        for seg in lens:
            lens[seg] *= 1.0 + 0.025 * float(np.clip(rng.standard_normal(), -2, 2))
    chain = lens["shank"] + lens["thigh"] + lens["trunk"] + lens["head"]
    scale = (1.0 - _ANKLE_HEIGHT) * H / chain
    L = {k: v * scale for k, v in lens.items()}
    z_ank = _ANKLE_HEIGHT * H
    z_knee = z_ank + L["shank"]
    z_hip = z_knee + L["thigh"]
    z_cerv = z_hip + L["trunk"]
    z_top = H

    # -- widths (half-widths, m); girth grows with BMI and fat -------------------------------
    g = math.sqrt(bmi / 22.5) * (1.0 + 0.6 * (bf - 0.3))
    hx = (0.050 if male else 0.054) * H * (1 + 0.03 * rng.standard_normal())  # hip joint centre offset
    gt_hw = (0.0925 if male else 0.0975) * H  # bony half bitrochanteric width
    stt = H * (0.006 + 0.07 * bf) * math.sqrt(bmi / 24.0) * (0.8 if male else 1.0)
    hip_hw = gt_hw + stt
    z_gt = z_hip - 0.012 * H
    theta = math.radians(2.0 + 1.0 * float(np.clip(rng.standard_normal(), -1.5, 1.5)))  # leg abduction
    knee_hw = 0.031 * H * g**0.6
    calf_hw = 0.034 * H * g**0.8
    ankle_hw = 0.017 * H * g**0.3
    foot_hw = 0.028 * H
    crotch_drop = 0.035 * H + 0.6 * stt
    z_crotch = z_hip - crotch_drop
    tan_t = math.tan(theta)

    def leg_x(z, s):
        return s * (hx + (z_hip - z) * tan_t)

    # keep the legs apart below the knee (positioning: feet apart, straps)
    min_knee_x = knee_hw + 0.012 * H
    if hx + (z_hip - z_knee) * tan_t < min_knee_x:
        tan_t = (min_knee_x - hx) / (z_hip - z_knee)
        theta = math.atan(tan_t)

    trunk_z = [z_hip, z_hip + 0.07 * H, z_hip + 0.11 * H, z_cerv - 0.12 * H, z_cerv - 0.035 * H, z_cerv]
    sh = (0.100 if male else 0.093) * H * g**0.5
    trunk_hw = [0.985 * hip_hw, 0.92 * hip_hw, (0.082 if male else 0.078) * H * g, (0.094 if male else 0.088) * H * g,
                sh, 0.035 * H * g**0.5]
    neck_hw = 0.033 * H * g**0.5
    head_a, head_b = 0.045 * H, 0.062 * H
    z_head_c = z_top - head_b

    # -- pixel grid -------------------------------------------------------------------------
    sp = spacing_mm * 1e-3
    arm_gap = 0.03 * H
    up_hw, el_hw, wr_hw, hand_hw = 0.026 * H * g, 0.020 * H * g**0.8, 0.0145 * H * g**0.5, 0.024 * H
    x_wrist = max(hip_hw, (0.094 if male else 0.088) * H * g) + arm_gap + wr_hw
    x_hand = hip_hw + arm_gap + hand_hw
    half_w = max(x_hand + hand_hw, x_wrist + wr_hw, sh + 2 * up_hw) + 0.06
    margin = 0.06
    cols = int(math.ceil(2 * half_w / sp)) | 1
    rows = int(math.ceil((H + 2 * margin) / sp))
    xc_px = (cols - 1) / 2.0
    row0 = margin / sp  # row of z = H (vertex)
    jj, ii = np.meshgrid(np.arange(cols, dtype=float), np.arange(rows, dtype=float))
    X = (jj - xc_px) * sp  # m, + = subject's left
    Z = H - (ii - row0) * sp  # m, up from the sole

    def to_px(x, z):
        return (x / sp + xc_px, (H - z) / sp + row0)

    names = ["background", "head", "trunk", "thigh_l", "thigh_r", "shank_l", "shank_r", "foot_l", "foot_r",
             "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r", "hand_l", "hand_r"]
    code = {n: i for i, n in enumerate(names)}
    labels = np.zeros((rows, cols), dtype=np.int16)
    soft = np.zeros((rows, cols))
    bone = np.zeros((rows, cols))

    def paint(name, mask, dens):
        labels[mask] = code[name]
        soft[mask] = dens[mask] if np.ndim(dens) else dens

    # trunk: z_hip <= z < z_cerv, |x| <= hw(z), boxy section
    hw_t = _pw(Z, trunk_z, trunk_hw)
    m = (Z >= z_hip) & (Z < z_cerv) & (np.abs(X) <= hw_t)
    # denser towards the pelvis (abdomen and pelvic organs), as in a real scan
    w_t = 1.0 + 1.2 * np.clip((z_cerv - Z) / (z_cerv - z_hip), 0.0, 1.0) ** 2
    paint("trunk", m, w_t * hw_t * ellipse_profile(X / hw_t, exponent=3.0))
    # head (ellipsoid) and neck (cylinder), one segment (de Leva's head+neck)
    rho2 = (X / head_a) ** 2 + ((Z - z_head_c) / head_b) ** 2
    mh = rho2 <= 1.0
    z_chin = z_head_c - 0.8 * head_b
    mn = (Z >= z_cerv) & (Z < z_chin + 0.2 * head_b) & (np.abs(X) <= neck_hw) & ~mh
    dh = np.where(mh, head_a * np.sqrt(np.clip(1 - rho2, 0, None)) * 1.6, neck_hw * ellipse_profile(X / neck_hw))
    paint("head", mh | mn, dh)
    bone[mh] += 8.0 * ellipse_profile(np.sqrt(rho2[mh]))  # skull
    # legs
    for s, side in ((1, "l"), (-1, "r")):
        u = np.array([-s * tan_t, 1.0]) / math.hypot(tan_t, 1.0)  # knee -> hip direction (x, z)
        kx, kz = leg_x(z_knee, s), z_knee
        along_k = (X - kx) * u[0] + (Z - kz) * u[1]  # signed distance above the knee cut, m
        ax_, az_ = leg_x(z_ank, s), z_ank
        along_a = (X - ax_) * u[0] + (Z - az_) * u[1]
        xc = leg_x(Z, s)
        # thigh: lateral edge through the hip and knee; medial edge from the crotch
        lat = _pw(Z, [z_knee, z_gt - 0.08 * H, z_gt, z_hip], [s * kx + knee_hw, hip_hw - 0.35 * stt, hip_hw, 0.985 * hip_hw])
        med = np.where(Z >= z_crotch, 0.0, _pw(Z, [z_knee, z_crotch], [s * kx - knee_hw, 0.0]))
        med = np.maximum(med, 0.0)
        sx = s * X
        mt = (Z < z_hip) & (along_k >= 0) & (sx >= med) & (sx <= lat)
        # above the crotch the thighs join the perineum: let the section run past the
        # mid-line (no dark seam) by moving the profile's medial edge outward
        k_med = np.clip((Z - z_crotch) / (z_hip - z_crotch), 0.0, 1.0)
        med_p = med - 0.6 * k_med * lat
        c, hw = 0.5 * (lat + med_p), 0.5 * (lat - med_p)
        paint(f"thigh_{side}", mt, hw * ellipse_profile((sx - c) / np.maximum(hw, 1e-6)))
        # shank
        zz = [z_ank, z_ank + 0.7 * L["shank"], z_knee]
        hw_s = _pw(Z, zz, [ankle_hw, calf_hw, knee_hw])
        ms = (along_k < 0) & (along_a >= 0) & (np.abs(X - xc) <= hw_s)
        paint(f"shank_{side}", ms, hw_s * ellipse_profile((X - xc) / hw_s))
        # foot: below the ankle cut down to the sole, seen end-on (toes up): thick
        hw_f = _pw(Z, [0.0, 0.5 * z_ank, z_ank], [0.7 * foot_hw, foot_hw, ankle_hw])
        mf = (along_a < 0) & (Z >= 0.0) & (np.abs(X - xc) <= hw_f)
        heel = ellipse_profile(np.clip((0.5 * z_ank - Z) / (0.5 * z_ank), 0.0, None))  # rounded heel
        paint(f"foot_{side}", mf, 2.5 * hw_f * heel * ellipse_profile((X - xc) / hw_f))
        # bone: femur (head, neck, trochanter, shaft, condyles), tibia
        hjc = np.array([s * hx, z_hip])
        r_head = (0.0135 if not male else 0.0145) * H
        gap = 0.004 * H
        shaft_top = np.array([s * (hx + 0.028 * H), z_gt - 0.015 * H])
        knee_c = np.array([kx, kz])
        uvec = np.array([u[0], u[1]])
        cond_top = knee_c + uvec * (gap / 2 + 0.035 * H)
        for p0, p1, r0, r1, amp, tube in (
            (shaft_top, knee_c + uvec * (gap / 2 + 0.03 * H), 0.0085 * H, 0.0085 * H, 30.0, True),
            (cond_top, knee_c + uvec * gap / 2, 0.012 * H, 0.026 * H, 22.0, False),
            (knee_c - uvec * gap / 2, knee_c - uvec * (gap / 2 + 0.03 * H), 0.025 * H, 0.011 * H, 22.0, False),
            (knee_c - uvec * (gap / 2 + 0.03 * H), np.array([ax_, az_]) + uvec * 0.01 * H, 0.008 * H, 0.0075 * H, 30.0, True),
            (hjc, shaft_top, 0.0085 * H, 0.0095 * H, 25.0, True),
        ):
            a0, a1 = to_px(*p0), to_px(*p1)
            mb, _, t = tapered_capsule((rows, cols), a0, a1, r0 / sp, r1 / sp)
            prof = ellipse_profile(t) - (0.55 * ellipse_profile(t / 0.55) if tube else 0.0)
            bone[mb] += amp * prof[mb]
        rr = np.hypot(X - hjc[0], Z - hjc[1]) / r_head
        bone += np.where(rr <= 1, 40.0 * ellipse_profile(rr), 0.0)
        gt_c = np.array([s * (gt_hw - 0.013 * H), z_gt])
        rg = np.hypot((X - gt_c[0]) / (0.013 * H), (Z - gt_c[1]) / (0.022 * H))
        # trabecular core plus a cortical shell: the shell seen edge-on is the bright
        # lateral rim of the trochanter that marks the bone edge in a scan
        bone += np.where(rg <= 1, 15.0 * ellipse_profile(rg) + 45.0 * (ellipse_profile(rg) - 0.8 * ellipse_profile(rg / 0.8)), 0.0)
        # pelvis: iliac wing (kept clear of the femoral head so the head stays visible)
        rp = np.hypot((X - s * 0.075 * H) / (0.05 * H), (Z - (z_hip + 0.075 * H)) / (0.035 * H))
        bone += np.where(rp <= 1, 15.0 * ellipse_profile(rp), 0.0)
    # spine
    msp = (Z > z_hip + 0.03 * H) & (Z < z_cerv) & (np.abs(X) < 0.018 * H)
    bone[msp] += 20.0 * ellipse_profile(X[msp] / (0.018 * H))
    # arms (painted over the trunk's shoulder), tapered capsules
    for s, side in ((1, "l"), (-1, "r")):
        sh_pt = np.array([s * (sh - 0.6 * up_hw), z_cerv - 0.045 * H])
        wr_pt = np.array([s * x_wrist, 0.0])
        el_x = s * max(abs(sh_pt[0]), 0.5 * (abs(sh_pt[0]) + x_wrist))
        el_z = sh_pt[1] - math.sqrt(max(L["upper_arm"] ** 2 - (el_x - sh_pt[0]) ** 2, (0.8 * L["upper_arm"]) ** 2))
        el_pt = np.array([el_x, el_z])
        wr_pt[1] = el_z - math.sqrt(max(L["forearm"] ** 2 - (wr_pt[0] - el_x) ** 2, (0.8 * L["forearm"]) ** 2))
        tip = np.array([s * x_hand, wr_pt[1] - 0.105 * H])
        for name, p0, p1, r0, r1, k in (
            (f"upper_arm_{side}", sh_pt, el_pt, up_hw, el_hw, 1.0),
            (f"forearm_{side}", el_pt, wr_pt, el_hw, wr_hw, 1.0),
            (f"hand_{side}", wr_pt, tip, wr_hw * 1.3, hand_hw, 0.45),
        ):
            mb, sa, t = tapered_capsule((rows, cols), to_px(*p0), to_px(*p1), r0 / sp, r1 / sp)
            if name.startswith("upper_arm"):  # round the shoulder
                rr = np.hypot(X - p0[0], Z - p0[1]) / r0
                mb = mb | (rr <= 1)
                t = np.where(rr <= 1, np.minimum(np.abs(t), rr), t)
            hwl = (r0 + (r1 - r0) * np.clip(sa, 0, 1))
            mb = mb & (labels != code["head"])
            paint(name, mb, k * hwl * ellipse_profile(t))

    # -- scale each segment to its de Leva mass ---------------------------------------------
    area = sp * sp
    frac = DE_LEVA_MASS_FRACTIONS
    targets = {}
    # a separate stream, so mass_variation=0 leaves every other draw unchanged
    rng_m = np.random.default_rng([int(seed), 7])
    mvar = {b: 1.0 + mass_variation * float(np.clip(rng_m.standard_normal(), -2, 2)) for b in frac}
    for n in names[1:]:
        base = n.rsplit("_", 1)[0] if n[-2:] in ("_l", "_r") else n
        targets[n] = frac[base][si] * mvar[base] * W
    total_frac = sum(targets.values()) / W
    dens = np.zeros((rows, cols))
    bone = bone * (labels > 0)
    for n in names[1:]:
        msk = labels == code[n]
        tgt = targets[n] / total_frac  # de Leva's fractions sum to ~1; make the body weigh W exactly
        b_mass = float(bone[msk].sum()) * area
        s_sum = float(soft[msk].sum()) * area
        k = (tgt - b_mass) / s_sum
        if k <= 0:
            raise RuntimeError(f"phantom segment {n} has more bone than mass; check geometry")
        dens[msk] = k * soft[msk]
    # Soft tissue is continuous across joints in a body; scaling segments separately
    # leaves a step at each cut that would mark the joint line for free.  Ramp the
    # distal side's soft tissue over a band so the map is continuous, then rescale.
    band = 0.04 * H
    cuts: list[tuple[str, tuple[str, ...], np.ndarray]] = [("trunk", ("thigh_l", "thigh_r"), z_hip - Z)]
    for s, side in ((1, "l"), (-1, "r")):
        u = np.array([-s * tan_t, 1.0]) / math.hypot(tan_t, 1.0)
        kx = leg_x(z_knee, s)
        cuts.append((f"thigh_{side}", (f"shank_{side}",), -((X - kx) * u[0] + (Z - z_knee) * u[1])))
    for prox, dist, dd in cuts:
        pm = labels == code[prox]
        dm = np.isin(labels, [code[n] for n in dist])
        near_p = pm & (dd > -1.5 * sp) & (dd <= 0)
        near_d = dm & (dd >= 0) & (dd < 1.5 * sp)
        cnt_p, cnt_d = near_p.sum(axis=0), near_d.sum(axis=0)
        mean_p = np.where(cnt_p > 0, (dens * near_p).sum(axis=0) / np.maximum(cnt_p, 1), 0.0)
        mean_d = np.where(cnt_d > 0, (dens * near_d).sum(axis=0) / np.maximum(cnt_d, 1), 0.0)
        q = np.where((cnt_p > 0) & (cnt_d > 0) & (mean_d > 0), mean_p / np.maximum(mean_d, 1e-12), 1.0)
        ramp = np.clip(1.0 - dd / band, 0.0, 1.0)
        fac = 1.0 + (q[None, :] - 1.0) * ramp
        sel = dm & (dd >= 0)
        dens[sel] *= fac[sel]
    dens += bone
    dens *= W / (float(dens.sum()) * area)

    # -- truth -------------------------------------------------------------------------------
    mass_px = dens * area
    seg_truth = {}
    for n in names[1:]:
        msk = labels == code[n]
        mk = float(mass_px[msk].sum())
        seg_truth[n] = {
            "mass_kg": mk,
            "com_px": (float((mass_px[msk] * jj[msk]).sum() / mk), float((mass_px[msk] * ii[msk]).sum() / mk)),
        }
    mid = lambda z: np.array([0.5 * (leg_x(z, 1) + leg_x(z, -1)), z])  # noqa: E731
    ends = {
        "shank": (np.array([0.0, 0.0]), mid(z_knee)),
        "thigh": (mid(z_knee), mid(z_hip)),
        "trunk": (mid(z_hip), np.array([0.0, z_top])),
    }
    links = {}
    for ln in LINKS:
        msk = np.isin(labels, [code[n] for n in _LINK_MEMBERS[ln]])
        d = _link_truth(mass_px[msk], X[msk], Z[msk], *ends[ln])
        d["com_px"] = to_px(*d.pop("com_xz_m"))
        links[ln] = d
    lm = {"head_top": to_px(0.0, z_top), "sole": to_px(0.0, 0.0)}
    for s, side in ((1, "left"), (-1, "right")):
        lm[f"{side}_ankle"] = to_px(leg_x(z_ank, s), z_ank)
        lm[f"{side}_knee"] = to_px(leg_x(z_knee, s), z_knee)
        lm[f"{side}_hip"] = to_px(s * hx, z_hip)
        lm[f"{side}_greater_trochanter"] = to_px(s * gt_hw, z_gt)
        lm[f"{side}_skin_at_trochanter"] = to_px(s * hip_hw, z_gt)
    for j in ("ankle", "knee", "hip"):
        lm[j] = tuple(0.5 * (np.array(lm[f"left_{j}"]) + np.array(lm[f"right_{j}"])))

    # -- image formation -----------------------------------------------------------------------
    blurred = dxa_blur(dens * COUNTS_PER_KG_M2, fwhm_mm=fwhm_mm, spacing_mm=spacing_mm, mode="constant")
    median = float(np.median(blurred[labels > 0]))
    img = add_noise(blurred, sigma=noise * median, rng=rng)
    img = np.clip(img, 0.0, None)  # detectors do not report negative attenuation
    truth = {
        "kind": "whole_body_phantom",
        "sex": sex,
        "height_m": H,
        "mass_kg": W,
        "bmi_kg_m2": bmi,
        "body_fat": bf,
        "seed": int(seed),
        "spacing_mm": float(spacing_mm),
        "fwhm_mm": float(fwhm_mm),
        "noise_fraction": float(noise),
        "mass_variation": float(mass_variation),
        "leg_abduction_deg": math.degrees(theta),
        "hip_width_m": 2.0 * hip_hw,
        "stt_m": stt,
        "bitrochanteric_bone_width_m": 2.0 * gt_hw,
        "femur": {  # analytic dimensions of the phantom's femur (for realism checks)
            "head_radius_m": (0.0145 if male else 0.0135) * H,
            "length_m": (z_hip - z_knee) / math.cos(theta) + (0.0145 if male else 0.0135) * H + 0.002 * H,
            "proximal_width_m": gt_hw - hx + (0.0145 if male else 0.0135) * H,
            "condyle_width_m": 2 * 0.026 * H,
        },
        "links": links,
        "segments": seg_truth,
        "landmarks_px": lm,
        "label_names": names,
        "definitions": {
            "frame": "x = column, y = row in pixels; image right = subject's left",
            "links": "shank: sole (floor, below the mid-ankle) to mid-knee, includes the feet; thigh: mid-knee to "
                     "mid-hip; trunk (head-arms-trunk): mid-hip to head top; lengths sum to the height (Table 6.1)",
            "com_m": "CoM projected on the link axis, from the distal end (thesis l')",
            "inertia_kg_m2": "sum of pixel mass x in-plane squared distance to the link CoM (AP axis; Eq. 4.3 per errata)",
            "stt_m": "skin to lateral edge of the greater trochanter at the trochanter's level",
            "hip_width_m": "skin to skin at the level of the greater trochanters (arms excluded)",
        },
    }
    prov = Provenance(
        sha256="", format="array", spacing_source="phantom",
        details={"generator": "hipfrac_core.phantoms.whole_body", "seed": int(seed)},
    )
    image = DXAImage(pixels=img, spacing_mm=spacing_mm, intensity="relative", scan_type="whole_body",
                     side=None, provenance=prov)
    import hashlib

    image = image.replace(provenance=Provenance(
        sha256=hashlib.sha256(image.pixels.tobytes()).hexdigest(), format="array", spacing_source="phantom",
        details=prov.details))
    return WholeBodyPhantom(image=image, truth=truth, density_kg_m2=dens, labels=labels)
