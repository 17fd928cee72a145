"""Narrowest neck, neck and shaft axes, critical sections (thesis Section 5.1).

* Narrowest neck: the shortest contour chord perpendicular to the neck axis
  whose centre lies in the neck region (a segment along the neck, found from
  the head circle or given by the user).
* Neck axis: through the head centre, orthogonal to the narrowest section.
* Shaft axis: the total-least-squares line through the midpoints of six
  shaft cross-sections, perpendicular to the shaft, spaced evenly from just
  above the distal cut to 3 mm below where the shaft starts to widen (width
  6 % above its distal value: the metaphysis and lesser trochanter, whose
  asymmetric flare would tilt the midpoints; on a shaft that tapers, also
  where its width grows faster than 0.1 mm/mm, a test the field's end does
  not move).  A field that ends a short way
  below the lesser trochanter leaves less straight shaft: then as many
  sections as fit 1.6 mm apart are used (at least two).
* Neck-shaft angle: between the neck axis (towards the head) and the shaft
  axis (distally).
* Intertrochanteric section: the chord through the axes' intersection along
  the bisector of the neck-shaft angle [thesis ref. 110].
* Subtrochanteric section: the chord perpendicular to the shaft axis, 1.5
  narrowest-neck widths distal to the axes' intersection [ref. 110].

Pixels throughout; ``s`` is the distal unit direction of the shaft.

>>> import numpy as np
>>> round(angle_deg(np.array([0.0, -1.0]), np.array([0.0, 1.0])), 1)
180.0
"""
from __future__ import annotations

import numpy as np

from hipfrac_core.femur.contour import chord_through

__all__ = [
    "narrowest_section",
    "neck_axis_from_section",
    "shaft_axis",
    "line_intersection",
    "angle_deg",
    "section_chord",
    "N_SHAFT_SECTIONS",
    "MIN_SECTION_SPACING_MM",
    "REFERENCE_SPAN_MM",
    "UNCERTAIN_ANGLE_DEG",
    "axis_uncertainty",
    "MIDPOINT_PRECISION_PX",
    "SHAFT_CURVATURE_PRIOR_PER_MM",
    "UNSEEN_CURVATURE_FRACTION",
]


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _rot(v, a):
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def angle_deg(u, v) -> float:
    """Angle between two vectors in degrees."""
    return float(np.degrees(np.arccos(np.clip(np.dot(_unit(u), _unit(v)), -1.0, 1.0))))


def narrowest_section(contour, head_center, p_start, p_end, *, step_px: float, iterations: int = 8,
                      head_radius: float | None = None):
    """Narrowest neck section: the shortest chord perpendicular to the neck axis.

    The neck axis passes through the head centre and is orthogonal to the
    narrowest section (geometry contract; thesis ref. 223).  Both are found
    together by iterating: chords perpendicular to the current axis, centred
    on it between the projections of ``p_start`` and ``p_end`` (the neck
    region), give the shortest chord; the axis is then re-aimed from the head
    centre through that chord's midpoint.  (A free search over chord tilts is
    ill-conditioned: a tilted chord is only W / cos(tilt) long, so noise would
    pick the tilt.)

    With ``head_radius`` (px), a chord with an end on or inside the head
    circle (within ``head_radius + 0.5`` px of the centre) is no neck
    section: the neck is the bone between the head and the trochanters
    (thesis Section 5.1), so the narrowest neck's ends lie on the neck's
    outline, outside the head.  Without this, a head circle smaller or off
    centre (a manual correction) puts chords inside the head whose end on
    the circle makes them shorter than the neck (a chord at distance t from
    the centre ends within sqrt(r^2 - t^2) of the axis).  For an outline
    built from the circle (its head is the union with the disc); a drawn
    outline's neck may meet the circle near the waist.

    Returns ``(chord (2, 2), width_px)`` or ``(None, None)``.
    """
    c = np.asarray(head_center, float)
    a, b = np.asarray(p_start, float), np.asarray(p_end, float)
    if np.linalg.norm(b - a) < 1e-6:
        return None, None
    d = _unit(0.5 * (a + b) - c) if np.linalg.norm(0.5 * (a + b) - c) > 1e-6 else _unit(b - a)
    best: tuple[np.ndarray | None, float | None] = (None, None)
    for _ in range(iterations):
        t0, t1 = sorted((float(np.dot(a - c, d)), float(np.dot(b - c, d))))
        t = np.arange(t0, t1 + 1e-9, step_px)
        if len(t) < 3:
            return None, None
        n = np.array([-d[1], d[0]])
        pts = c + t[:, None] * d
        ends = chord_through(pts, np.broadcast_to(n, pts.shape), contour)
        w = np.hypot(*(ends[:, 1] - ends[:, 0]).T)
        w = np.where(np.isfinite(w), w, np.inf)
        if head_radius is not None:
            inner = np.min(np.hypot(*(ends - c).transpose(2, 0, 1)), axis=1)  # (K,) nearer end's distance
            w = np.where(inner > head_radius + 0.5, w, np.inf)
        k = int(np.argmin(w))
        if not np.isfinite(w[k]):
            return None, None
        # The width is flat round the waist, so the sample minimum wanders with contour noise, and
        # so does the vertex of a parabola fitted where the width is within a hard tolerance of it
        # (one sample more or less in the window moved it by 1.7 mm on a phantom whose profile rises
        # steeply towards the head and slowly towards the trochanter).  The waist is the soft
        # minimum instead: the mean position weighted by exp(-(width - minimum) / 1 mm) over 8 mm
        # either side, a smooth function of the contour.
        near = np.flatnonzero(np.isfinite(w) & (np.abs(np.arange(len(t)) - k) <= 32))
        wt = np.exp(-(w[near] - w[k]) / (4.0 * step_px))
        tk = float(np.sum(t[near] * wt) / np.sum(wt))
        pk = c + tk * d
        ek = chord_through(pk[None], n[None], contour)[0]
        if not np.all(np.isfinite(ek)):
            ek = ends[k]
        best = (ek, float(np.hypot(*(ek[1] - ek[0]))))
        m = 0.5 * (ek[0] + ek[1])
        d_new = _unit(m - c)
        if np.dot(d_new, d) > np.cos(np.radians(0.0005)):
            break
        d = d_new
    return best


def neck_axis_from_section(chord, head_center):
    """Neck axis: (midpoint, unit direction towards the head), orthogonal to the chord."""
    p, q = np.asarray(chord[0], float), np.asarray(chord[1], float)
    mid = 0.5 * (p + q)
    e = _unit(q - p)
    d = np.array([-e[1], e[0]])
    if np.dot(d, np.asarray(head_center, float) - mid) < 0:
        d = -d
    return mid, d


def line_intersection(p, u, q, v):
    """Intersection of lines p + a u and q + b v (None if parallel)."""
    A = np.column_stack([u, -np.asarray(v, float)])
    if abs(np.linalg.det(A)) < 1e-9:
        return None
    ab = np.linalg.solve(A, np.asarray(q, float) - np.asarray(p, float))
    return np.asarray(p, float) + ab[0] * np.asarray(u, float)


def section_chord(contour, point, direction):
    """Chord of the contour through ``point`` along ``direction`` (or None)."""
    ends = chord_through(np.asarray(point, float)[None], _unit(direction)[None], contour)[0]
    return None if not np.all(np.isfinite(ends)) else ends


#: Nominal number of shaft sections and their smallest spacing (mm): six sections over the 8 mm
#: that the shortest accepted full straight shaft (14 mm above the cut, less 3 mm at each end) gives.
N_SHAFT_SECTIONS = 6
MIN_SECTION_SPACING_MM = 1.6
#: Straight shaft (mm) the axis is meant to rest on: a standard hip field shows 25-40 mm of straight
#: shaft below the lesser trochanter (the phantoms 32-39 mm, the CT femurs projected in a 170 mm field
#: 25-27 mm (LHDL) and 39-40 mm (VAKHUM)); 37 mm, so that neither CT femur's full field is reported
#: uncertain for lacking shaft it does not have (assumption, no thesis source).  A curved
#: shaft's axis over a shorter stretch points along its tangent higher up (see :func:`axis_uncertainty`).
REFERENCE_SPAN_MM = 37.0
#: The shaft's flare below the lesser trochanter: where its width grows faster than FLARE_SLOPE (mm per
#: mm along the shaft, over FLARE_WINDOW_MM), on a shaft whose straight stretch tapers by more than
#: TAPER_SLOPE.  Chosen between a diaphysis's taper (about 0.03 mm/mm on the VAKHUM CT femur's width
#: profile) and a metaphyseal flare (0.15-0.25 there; the phantoms' shafts do not taper and flare
#: sharply) -- a value read off one CT width profile, not fitted to its angles; no thesis source.
FLARE_SLOPE = 0.1
FLARE_WINDOW_MM = 6.0
TAPER_SLOPE = 0.01
#: A neck-shaft angle whose standard uncertainty exceeds this (deg; half the segmentation's 2 deg
#: acceptance tolerance) is reported as uncertain (a warning and the QA flag ``angle_uncertain``).
UNCERTAIN_ANGLE_DEG = 1.0
#: Smallest standard error of one shaft midpoint (pixels): each edge of the outline is known to a
#: pixel -- its staircase along the grid is uniform within one, standard deviation 1/sqrt(12) px
#: (assumption: the outline's sub-pixel interpolation gains nothing on a sampled edge) -- and the
#: midpoint averages two edges: 1/sqrt(24) px.
MIDPOINT_PRECISION_PX = 1.0 / np.sqrt(24.0)
#: Prior standard deviation of the shaft's curvature in the image (1/mm) below the lesser trochanter:
#: 1 / (250 mm).  Assumption, no thesis source: the CT femurs' shafts turn their axes by 0.06-0.12 deg
#: per mm of field lost (projected as the phantoms are), curvatures of 1/450-1/220 per mm.
SHAFT_CURVATURE_PRIOR_PER_MM = 1.0 / 250.0
#: The curvature of the shaft a short field loses (below its end) is not measured: it is the visible
#: stretch's plus an independent part of standard deviation UNSEEN_CURVATURE_FRACTION times the prior.
#: Assumption, no thesis source: on the VAKHUM CT femur the upper shaft a 20-30 mm shorter field keeps
#: looks straight (curvature under 1/1000 per mm) while the lower shaft it loses bends (1/250 per mm).
UNSEEN_CURVATURE_FRACTION = 0.5


def shaft_axis(contour, cut_point, s_dir, *, spacing_mm: float, n_sections: int = N_SHAFT_SECTIONS,
               inpainted: np.ndarray | None = None):
    """Shaft axis through the midpoints of up to ``n_sections`` shaft cross-sections.

    The sections are spread evenly from 3 mm above the distal cut to 3 mm
    below where the shaft starts to widen (or 60 mm above the cut).  When
    that straight stretch is shorter than ``(n_sections - 1) *``
    :data:`MIN_SECTION_SPACING_MM` -- a field that ends a short way below the
    lesser trochanter -- fewer sections are used, as many as fit at that
    spacing (at least two: a line needs two midpoints).

    Parameters
    ----------
    contour : (N, 2)
    cut_point : (2,)
        Centre of the distal cut.
    s_dir : (2,)
        Approximate distal direction.
    spacing_mm : float
    n_sections : int
    inpainted : (rows, cols) bool ndarray, optional
        Pixels filled by inpainting (burned-in marks): a section whose end
        lies within 1 mm of one is moved to the nearest millimetre step
        whose ends are measured pixels (within half the section spacing),
        or dropped when there is none -- an inpainted edge is interpolated,
        not the shaft's outline.

    Returns
    -------
    dict with ``point`` (a point on the axis), ``s`` (distal unit direction),
    ``midpoints`` (n, 2), ``sections`` (n, 2, 2), ``widths_px`` (n,),
    ``n_used`` (n; ``n_planned`` before sections on inpainted marks were dropped), ``span_mm`` (the
    sections' stretch), ``uncertainty_deg`` (:func:`axis_uncertainty`) and ``straight_px`` (length of straight shaft above the
    cut, pixels); or ``{"reason": ...}`` when not even two sections fit.
    """
    s = _unit(s_dir)
    q = np.asarray(cut_point, float)
    h = spacing_mm
    gap = MIN_SECTION_SPACING_MM / h
    for _ in range(2):
        l = np.array([-s[1], s[0]])  # noqa: E741
        u = np.arange(2.0 / h, 90.0 / h, 1.0 / h)
        pts = q - u[:, None] * s
        ends = chord_through(pts, np.broadcast_to(l, pts.shape), contour)
        w = np.hypot(*(ends[:, 1] - ends[:, 0]).T)
        w = np.where(np.isfinite(w), w, np.inf)
        base = np.median(w[:8][np.isfinite(w[:8])]) if np.isfinite(w[:8]).any() else np.inf
        if not np.isfinite(base):
            return {"reason": "no shaft cross-section found above the distal cut"}
        grow = np.flatnonzero(~(w < 1.06 * base))
        u_top = u[grow[0]] if len(grow) else u[-1]
        # The 6 % is relative to the width at the cut, so on a shaft that tapers distally a shorter field
        # (a wider shaft at its cut) moves that end up into the bend below the trochanters: the stretch
        # then slides whole and its axis tilts (2.7 deg for 15 mm less field on a CT femur) while its
        # length, and so the stated uncertainty, barely changes.  Where the shaft starts to flare is
        # also where its width starts to grow faster than FLARE_SLOPE mm per mm, a local test the
        # field's end does not move; the stretch ends at the first of the two.
        # (Only on a tapering shaft -- wider by more than TAPER_SLOPE mm per mm up its straight stretch --
        # does the 6 % move with the field; the phantoms' shafts do not taper, their flare is sharp.)
        k = int(round(FLARE_WINDOW_MM / h))
        with np.errstate(invalid="ignore"):  # inf - inf past the shaft's end: NaN, dropped by isfinite below
            rate = (w[k:] - w[:-k]) / (u[k:] - u[:-k]) if len(w) > k else np.zeros(0)
        straight = (u >= 3.0 / h) & (u <= u_top - 3.0 / h) & np.isfinite(w)
        taper = np.polyfit(u[straight], w[straight], 1)[0] if straight.sum() >= 6 else 0.0
        steep = np.flatnonzero(np.isfinite(rate) & (rate > FLARE_SLOPE) & (u[:len(rate)] >= 3.0 / h))
        if taper > TAPER_SLOPE and len(steep):
            u_top = min(u_top, u[steep[0]] + 0.5 * (u[k] - u[0]))
        lo, hi = 3.0 / h, min(u_top - 3.0 / h, 60.0 / h)
        n = min(n_sections, int(np.floor((hi - lo) / gap + 1e-9)) + 1) if hi > lo else 0
        if n < 2:
            return {"reason": f"the shaft below the lesser trochanter is only {u_top * h:.0f} mm long; "
                              f"expected at least {(6.0 + MIN_SECTION_SPACING_MM):.1f} mm of straight shaft "
                              "above the distal cut for two shaft sections"}
        us = np.linspace(lo, lo + (n - 1) * gap, n) if n < n_sections else np.linspace(lo, hi, n)
        clean = _measured_ends(ends, inpainted, 1.0 / h)
        if not clean.all():
            us = _move_off_inpainted(us, u, clean, 0.5 * (us[1] - us[0]) if len(us) > 1 else gap)
            if len(us) < 2:
                return {"reason": "fewer than two shaft cross-sections lie off the burned-in marks filled by "
                                  "inpainting"}
        pts = q - us[:, None] * s
        secs = chord_through(pts, np.broadcast_to(l, pts.shape), contour)
        if not np.all(np.isfinite(secs)):
            return {"reason": "a shaft cross-section does not cross the contour"}
        mids = secs.mean(axis=1)
        c = mids.mean(axis=0)
        _, _, vt = np.linalg.svd(mids - c)
        s_new = vt[0] if np.dot(vt[0], s) > 0 else -vt[0]
        s = _unit(s_new)
        q = c + np.dot(q - c, s) * s  # keep the cut centre on the new axis
    span = (us[-1] - us[0]) * h
    dense = (u >= lo) & (u <= us[-1]) & np.all(np.isfinite(ends), axis=(1, 2)) & clean
    unc = axis_uncertainty(u[dense] * h, (ends[dense].mean(axis=1) - q) @ l * h, span,
                           precision_mm=MIDPOINT_PRECISION_PX * h)
    return {"point": c, "s": s, "midpoints": mids, "sections": secs,
            "widths_px": np.hypot(*(secs[:, 1] - secs[:, 0]).T), "n_used": int(len(us)), "n_planned": int(n),
            "straight_px": float(u_top),
            "span_mm": float(span), "uncertainty_deg": unc}


def _measured_ends(ends, inpainted, near_px: float) -> np.ndarray:
    """Per chord (M, 2, 2): True when neither end lies within ``near_px`` of an inpainted pixel."""
    if inpainted is None or not np.any(inpainted):
        return np.ones(len(ends), bool)
    from scipy import ndimage

    far = ndimage.distance_transform_edt(~np.asarray(inpainted, bool)) > near_px
    rows, cols = far.shape
    ok = np.ones(len(ends), bool)
    for k in range(2):
        p = ends[:, k]
        fin = np.all(np.isfinite(p), axis=1)
        x = np.clip(np.round(np.where(fin, p[:, 0], 0)).astype(int), 0, cols - 1)
        y = np.clip(np.round(np.where(fin, p[:, 1], 0)).astype(int), 0, rows - 1)
        ok &= ~fin | far[y, x]
    return ok


def _move_off_inpainted(us, u, clean, reach):
    """Each section position in ``us`` moved to the nearest clean step of ``u`` within ``reach``, or dropped."""
    good = u[clean]
    out: list[float] = []
    for v in us:
        if len(good) == 0:
            break
        j = int(np.argmin(np.abs(good - v)))
        if abs(good[j] - v) <= reach and (not out or good[j] > out[-1]):
            out.append(float(good[j]))
    return np.asarray(out)


def axis_uncertainty(u_mm, offset_mm, span_mm: float, *, precision_mm: float = 0.0) -> float:
    """Standard uncertainty (deg) of the shaft axis's direction from the shaft midpoints it rests on.

    ``offset_mm`` are the midpoints' distances from the axis at ``u_mm``
    above the cut (every millimetre of the straight shaft); ``precision_mm``
    the smallest standard error of one midpoint (the outline's own
    precision, :data:`MIDPOINT_PRECISION_PX` pixels in :func:`shaft_axis`).
    Two parts, added in quadrature:

    * the line fit's own: the standard error of the slope of a straight
      line through the midpoints (least squares, ``sigma / sqrt(sum (u -
      mean u)^2)``, ``sigma`` the residuals' standard deviation but at least
      ``precision_mm``);
    * the shaft's bend, as a short field changes the axis: the field's end
      removes shaft from below while the stretch's top stays where the
      shaft starts to flare.  A line through the midpoints of an arc of
      curvature ``kappa`` points along the tangent at its middle, and losing
      ``L_ref - L`` mm below moves the middle by half of it: the axis turns
      by ``kappa (L_ref - L) / 2`` rad against one resting on
      :data:`REFERENCE_SPAN_MM` (small angles; thesis Section 5.1 defines the
      axis by the sections' midpoints, this is its geometry on an arc).
      ``kappa`` is twice the quadratic coefficient of a parabola through the
      midpoints, with its standard error from the same ``sigma`` (least
      squares); it is combined with a prior -- zero mean, standard deviation
      :data:`SHAFT_CURVATURE_PRIOR_PER_MM` -- by inverse-variance weighting
      (a normal prior and a normal measurement; assumption: a shaft's bend
      in the image is unknown until the midpoints resolve it), and the term
      is ``(L_ref - L) / 2 * sqrt(kappa_post^2 + var_post + (f kappa_0)^2)``:
      the expected turn and its spread, the last part for the lost shaft's
      own bend, which the visible stretch does not show
      (:data:`UNSEEN_CURVATURE_FRACTION` ``f`` of the prior ``kappa_0``).

    Why the prior and the floor: on a short stretch the bend's sagitta
    (``L^2 / (8 R)``: 0.04 mm over 10 mm of an R = 300 mm shaft) lies below
    the outline's precision, and the outline's error is systematic (a
    staircase along the pixel grid), so the midpoints' scatter about a line
    can be a few micrometres while the curvature read from them is a fifth of
    the truth.  The residuals alone then state a confident axis (0.6 deg for
    a 3.1 deg tilt).  With the floor, a stretch too short to resolve the bend
    falls back on the prior, and reports the bend a shaft may have.
    """
    u = np.asarray(u_mm, float)
    d = np.asarray(offset_mm, float)
    if len(u) < 2 or np.ptp(u) <= 0:
        # no stretch of midpoints (sections moved off inpainted marks): the two sections' own spread
        u, d = np.array([0.0, max(float(span_mm), 1.0)]), np.zeros(2)
    uc = u - u.mean()
    sxx = float(np.sum(uc**2))
    if len(u) >= 3:
        lin, res, *_ = np.polyfit(uc, d, 1, full=True)
        sigma = np.sqrt(float(res[0]) / (len(u) - 2)) if len(res) else 0.0
    else:
        sigma = 0.0
    se_slope = max(sigma, precision_mm) / np.sqrt(sxx)
    missing = max(REFERENCE_SPAN_MM - float(span_mm), 0.0)
    if missing <= 0.0:
        return float(np.degrees(se_slope))
    k0 = SHAFT_CURVATURE_PRIOR_PER_MM
    if len(u) >= 4:
        A = np.column_stack([np.ones_like(uc), uc, uc**2])
        coef, res2, *_ = np.linalg.lstsq(A, d, rcond=None)
        sig2 = np.sqrt(float(res2[0]) / (len(u) - 3)) if len(res2) and len(u) > 3 else 0.0
        sig2 = max(sig2 * _serial_inflation(d - A @ coef), precision_mm)
        kappa = 2.0 * float(coef[2])
        se_kappa = 2.0 * sig2 * float(np.sqrt(np.linalg.inv(A.T @ A)[2, 2]))
        if se_kappa > 0.0:
            w = k0**2 / (k0**2 + se_kappa**2)
            k_post, var_post = w * kappa, w * se_kappa**2
        else:
            k_post, var_post = kappa, 0.0
    else:
        k_post, var_post = 0.0, k0**2
    # the shaft lost below the field is not seen: its curvature may differ from the visible stretch's
    bend = 0.5 * missing * np.sqrt(k_post**2 + var_post + (UNSEEN_CURVATURE_FRACTION * k0) ** 2)
    return float(np.degrees(np.sqrt(se_slope**2 + bend**2)))


def _serial_inflation(r) -> float:
    """Factor on a standard error for residuals ``r`` correlated from one millimetre to the next.

    Lag-1 autocorrelation ``rho`` (clipped to 0-0.9): ``sqrt((1 + rho) / (1 - rho))``, the
    variance inflation of a mean of AR(1) errors (effective sample size ``n (1 - rho) / (1 + rho)``;
    e.g. Zwiers and von Storch, J. Climate 1995;8:336-351).  A shaft's midpoints err smoothly
    (the outline's staircase, a bone's ridges), not independently millimetre by millimetre.
    """
    r = np.asarray(r, float) - float(np.mean(r))
    den = float(np.sum(r**2))
    if len(r) < 4 or den <= 0.0:
        return 1.0
    rho = min(max(float(np.sum(r[1:] * r[:-1])) / den, 0.0), 0.9)
    return float(np.sqrt((1.0 + rho) / (1.0 - rho)))
