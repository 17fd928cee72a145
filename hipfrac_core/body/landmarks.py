"""Body outline and joint landmarks in a supine whole-body DXA image (Section 4.1).

Everything works in pixel coordinates ``(x = column, y = row)``, head at the
top (the DXA convention).  Each finder is a small function; the orchestration
and the mass integrals live in :mod:`hipfrac_core.body.from_dxa`.

Landmark definitions (shared with the phantom's ground truth):

* ``head_top`` -- the vertex: the top of the body outline on the mid-line;
* ``sole`` -- the lowest point of the feet (the floor line when standing);
* ``<side>_knee`` -- the knee joint centre: on the leg's mechanical axis, at
  the joint space between the femoral condyles and the tibial plateau (a
  minimum of the bone signal along the axis);
* ``<side>_hip`` -- the hip joint centre: the centre of the femoral head,
  found as the strongest bright blob of the head's size on the leg's
  mechanical axis above the crotch;
* ``<side>_greater_trochanter`` / ``<side>_skin_at_trochanter`` -- the
  lateral bone edge and the skin at the trochanter level (the widest row of
  the hips below the hip joints), giving STT and the hip width.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = [
    "body_mask",
    "edge_crossing",
    "crotch_row",
    "leg_axis",
    "knee_on_axis",
    "hip_on_axis",
    "trochanter_level",
    "bone_edge_inward",
    "skin_edge_sqrt",
    "refine_femoral_head",
]


def body_mask(p: np.ndarray, *, level: float = 0.04) -> tuple[np.ndarray, float]:
    """Body outline: pixels above ``level`` x the body's 95th percentile, holes filled.

    Components smaller than 0.5 % of the largest are dropped (noise,
    markers).  Returns ``(mask, threshold)``.

    >>> a = np.zeros((40, 40)); a[10:30, 12:28] = 5.0
    >>> m, t = body_mask(a)  # the smoothing spreads the outline by about a pixel
    >>> bool(m[10:30, 12:28].all()), bool(m[:8].any())
    (True, False)
    """
    sm = ndimage.gaussian_filter(p, 1.0)
    hi = float(np.percentile(sm[sm > 0], 95)) if np.any(sm > 0) else 0.0
    thr = level * hi
    m = sm > thr
    lab, n = ndimage.label(m)
    if n == 0:
        return m, thr
    sizes = ndimage.sum(m, lab, index=np.arange(1, n + 1))
    keep = np.flatnonzero(sizes >= 0.005 * sizes.max()) + 1
    m = np.isin(lab, keep)
    return ndimage.binary_fill_holes(m), thr


def edge_crossing(profile: np.ndarray, thr: float, *, from_start: bool = True) -> float | None:
    """Sub-pixel index where a 1-D profile first crosses ``thr`` (linear interpolation).

    >>> round(edge_crossing(np.array([0.0, 0.0, 1.0, 2.0]), 0.5), 3)
    1.5
    >>> round(edge_crossing(np.array([2.0, 1.0, 0.0, 0.0]), 0.5, from_start=False), 3)
    1.5
    """
    v = np.asarray(profile, dtype=float)
    idx = np.arange(v.size, dtype=float)
    if not from_start:
        v, idx = v[::-1], idx[::-1]
    above = np.flatnonzero(v > thr)
    if above.size == 0 or above[0] == 0:
        return None if above.size == 0 else float(idx[0])
    k = above[0]
    f = (thr - v[k - 1]) / (v[k] - v[k - 1])
    return float(idx[k - 1] + f * (idx[k] - idx[k - 1]))


def crotch_row(mask: np.ndarray, x_mid: float, row_start: int) -> int | None:
    """Lowest row reached going down the mid-line from ``row_start`` inside the body.

    The first background pixel on the mid-line below the pelvis is the gap
    between the legs; the crotch is the row just above it.
    """
    c = int(round(x_mid))
    col = np.asarray(mask[:, max(c - 1, 0) : c + 2].all(axis=1))
    r = row_start
    if not col[r]:
        return None
    while r + 1 < mask.shape[0] and col[r + 1]:
        r += 1
    return r


def leg_axis(p: np.ndarray, leg: np.ndarray, rows: np.ndarray) -> tuple[float, float] | None:
    """Straight leg axis ``x = a + b * row`` through the intensity centroids of shank rows.

    The shank's section is nearly symmetric about the tibia, so row
    centroids of the lower leg trace the mechanical axis; a straight leg
    (hip, knee, ankle collinear) is assumed above it.
    """
    xs, ys, ws = [], [], []
    cols = np.arange(p.shape[1], dtype=float)
    for r in rows:
        w = np.where(leg[r], np.clip(p[r], 0, None), 0.0)
        s = w.sum()
        if s > 0:
            xs.append(float((w * cols).sum() / s))
            ys.append(float(r))
            ws.append(s)
    if len(xs) < 5:
        return None
    b, a = np.polyfit(ys, xs, 1, w=np.sqrt(ws))
    return float(a), float(b)


def _parabolic_min(v: np.ndarray, k: int) -> float:
    """Sub-pixel vertex of the parabola through v[k-1], v[k], v[k+1] (a minimum or a maximum)."""
    if 0 < k < v.size - 1:
        den = v[k - 1] - 2 * v[k] + v[k + 1]
        if den != 0:
            return float(k + 0.5 * (v[k - 1] - v[k + 1]) / den)
    return float(k)


def knee_on_axis(hp: np.ndarray, axis: tuple[float, float], row_lo: int, row_hi: int,
                 half_band_px: float, shoulder_px: float = 6.0) -> float | None:
    """Row of the knee joint space: the deepest dip of the bone signal along the axis.

    ``hp`` is the high-passed image (bone stands out from smooth soft
    tissue); the signal per row is its sum over ``|x - axis(row)| <=
    half_band_px``, lightly smoothed.  The joint space is the lowest point
    between the condyles above and the tibial plateau below.
    """
    a, b = axis
    rows = np.arange(max(row_lo, 0), min(row_hi, hp.shape[0]))
    if rows.size < 7:
        return None
    sig = np.empty(rows.size)
    cols = np.arange(hp.shape[1], dtype=float)
    for i, r in enumerate(rows):
        xc = a + b * r
        sig[i] = hp[r, np.abs(cols - xc) <= half_band_px].sum()
    sig = ndimage.gaussian_filter1d(sig, 0.7)
    # The joint space is a narrow dip with bone on both sides (condyles above,
    # plateau below): score a local minimum by its lower shoulder at about
    # +/- shoulder_px; broad dips (the plateau-shaft junction, high-pass
    # lobes) have a low shoulder on one side and lose.
    w = max(2, int(round(shoulder_px)))
    best, kbest = -np.inf, None
    for k in range(w, sig.size - w):
        depth = min(sig[k - w], sig[k + w]) - sig[k]
        if sig[k] <= sig[k - 1] and sig[k] <= sig[k + 1] and depth > best:
            best, kbest = depth, k
    if kbest is None or best <= 0:
        return None
    return float(rows[0] + _parabolic_min(sig, kbest))


def hip_on_axis(hp: np.ndarray, axis: tuple[float, float], row_lo: int, row_hi: int,
                radius_px: float, half_width_px: float) -> tuple[float, float] | None:
    """Centre of the femoral head: the strongest bright blob of radius ``radius_px`` near the axis.

    Uses the negative Laplacian of Gaussian at ``sigma = r / sqrt(2)`` (the
    scale at which a disc of radius r responds most) in a window of rows
    ``[row_lo, row_hi)`` and columns within ``half_width_px`` of the axis;
    the peak is refined to sub-pixel by a quadratic fit.
    """
    sig = max(radius_px / np.sqrt(2.0), 1.0)
    resp = -ndimage.gaussian_laplace(hp, sig) * sig**2
    a, b = axis
    r0, r1 = max(row_lo, 1), min(row_hi, hp.shape[0] - 1)
    best, arg = -np.inf, None
    for r in range(r0, r1):
        xc = a + b * r
        c0, c1 = int(max(np.floor(xc - half_width_px), 1)), int(min(np.ceil(xc + half_width_px), hp.shape[1] - 2))
        if c1 <= c0:
            continue
        seg = resp[r, c0 : c1 + 1]
        k = int(np.argmax(seg))
        if seg[k] > best:
            best, arg = seg[k], (r, c0 + k)
    if arg is None or best <= 0:
        return None
    r, c = arg
    dy = _parabolic_min(resp[r - 1 : r + 2, c], 1) - 1.0  # vertex of the parabola (max or min)
    dx = _parabolic_min(resp[r, c - 1 : c + 2], 1) - 1.0
    return float(c + dx), float(r + dy)


def trochanter_level(mask_rows: np.ndarray, widths: np.ndarray) -> int | None:
    """Index of the widest row (the trochanter level) in a band of rows."""
    if widths.size == 0 or not np.any(np.isfinite(widths)):
        return None
    return int(mask_rows[int(np.nanargmax(widths))])


def bone_edge_inward(profile: np.ndarray, skin: float, *, direction: int, min_offset_px: float = 1.5,
                     max_offset_px: float = 80.0) -> float | None:
    """Sub-pixel position of the bone edge met going inward from the skin along a row.

    Soft tissue over the trochanter has a convex section: its projected
    thickness ``P`` grows like ``sqrt(u)`` with depth ``u``, so ``P^2`` rises
    about linearly and the inward slope of ``P^2`` only falls slowly.  The
    cortical rim of the trochanter adds a rise, i.e. a peak of that slope
    above its running minimum from the skin.  The first such peak
    reaching 35 % of the largest within ``max_offset_px`` is the edge
    (refined to sub-pixel).
    ``direction`` is +1 when inward means increasing x.
    """
    v = np.asarray(profile, dtype=float)
    # Work on P^2: for a convex section P ~ sqrt(u) near the skin, so P^2 rises
    # linearly and its slope is nearly constant (slowly falling) -- a thin layer
    # of soft tissue then no longer hides the rim behind a steep skin slope.
    d = np.gradient(np.clip(v, 0.0, None) ** 2) * direction  # inward slope of P^2
    n = v.size
    k0 = int(np.ceil(skin + direction * min_offset_px)) if direction > 0 else int(np.floor(skin + direction * min_offset_px))
    k1 = int(round(skin + direction * max_offset_px))
    k1 = min(max(k1, 0), n - 1)
    if not 0 < k0 < n - 1:
        return None
    idx = np.arange(k0, k1 + direction, direction)
    if idx.size < 4:
        return None
    seq = d[idx]
    # only the stretch where the profile still rises inward: once it stops
    # rising we are past the lateral bone edge, among internal structures
    stop = np.flatnonzero(seq <= 0)
    if stop.size:
        idx, seq = idx[: stop[0]], seq[: stop[0]]
    if idx.size < 3:
        return None
    excess = seq - np.minimum.accumulate(seq)
    top = float(excess.max())
    if top <= 0:
        return None
    # the first clear peak going inward is the trochanter's rim; the neck and the
    # shaft further in give larger ones, so do not take the global maximum
    for j in range(1, idx.size - 1):
        if excess[j] >= 0.35 * top and excess[j] >= excess[j - 1] and excess[j] >= excess[j + 1]:
            return _parabolic_min(d, int(idx[j]))  # the parabola's vertex (a maximum here)
    return None


def skin_edge_sqrt(profile: np.ndarray, *, from_start: bool, levels=(0.15, 0.35),
                   half_width_px: float | None = None) -> float | None:
    """Sub-pixel skin edge of a convex body section, corrected for blur.

    Near the skin of a convex (elliptical) section the projected thickness
    grows like ``sqrt(u)`` with the depth ``u`` inside the edge, so
    ``u ~ P^2``.  The crossings ``x1, x2`` of two levels ``L1 < L2`` (fractions
    of the profile's maximum, high enough to be little affected by the PSF)
    extrapolate to ``P = 0``: ``x0 = x1 - (x2 - x1) L1^2 / (L2^2 - L1^2)``.
    For an elliptical section of half-width ``a`` (``half_width_px``, when
    given) ``P^2 ~ 2au - u^2`` and the chord's root lies
    ``u1 u2 / (2a - u1 - u2)`` outside the true edge (``u1, u2``: depths of
    the two crossings); that is added back.

    >>> u = np.clip(np.arange(40.0) - 10.3, 0, None)
    >>> round(skin_edge_sqrt(np.sqrt(u), from_start=True), 2)
    10.3
    """
    v = np.asarray(profile, dtype=float)
    top = float(v.max())
    if top <= 0:
        return None
    l1, l2 = levels
    x1 = edge_crossing(v, l1 * top, from_start=from_start)
    x2 = edge_crossing(v, l2 * top, from_start=from_start)
    if x1 is None or x2 is None:
        return None
    x0 = float(x1 - (x2 - x1) * l1**2 / (l2**2 - l1**2))
    if half_width_px:
        u1, u2 = abs(x1 - x0), abs(x2 - x0)
        corr = u1 * u2 / max(2.0 * half_width_px - u1 - u2, 1e-9)
        x0 += corr if from_start else -corr  # move inward: the chord's root lies outside
    return x0


def refine_femoral_head(p: np.ndarray, xy: tuple[float, float], radius_px: float,
                        lateral_sign: int) -> tuple[float, float, float] | None:
    """Least-squares fit of a projected sphere to the femoral head around ``xy``.

    Model: ``A sqrt(r^2 - (x-x0)^2 - (y-y0)^2)`` (the chord through a ball)
    on a quadratic background (the soft tissue), fitted to the image within
    1.7 r of the start, leaving out the inferolateral sector where the neck
    joins the head (it would pull the centre towards the neck).
    ``lateral_sign`` is +1 when lateral is increasing x.  Returns ``(x0, y0,
    r)`` in pixels, or ``None`` when the fit fails or wanders off (more than
    r/2 from the start, or a radius off by more than 40 %).
    """
    from scipy import optimize

    x0, y0 = float(xy[0]), float(xy[1])
    R = int(np.ceil(1.7 * radius_px))
    cy, cx = int(round(y0)), int(round(x0))
    if cy - R < 0 or cx - R < 0 or cy + R >= p.shape[0] or cx + R >= p.shape[1]:
        return None
    yy, xx = np.mgrid[cy - R: cy + R + 1, cx - R: cx + R + 1].astype(float)
    v = p[cy - R: cy + R + 1, cx - R: cx + R + 1]
    dx, dy = xx - x0, yy - y0
    dist = np.hypot(dx, dy)
    sel = dist <= 1.7 * radius_px
    lat = np.array([lateral_sign, 1.0]) / np.sqrt(2.0)  # inferolateral (y grows downward)
    cosang = (dx * lat[0] + dy * lat[1]) / np.maximum(dist, 1e-9)
    sel &= ~((cosang > np.cos(np.radians(55.0))) & (dist > 0.5 * radius_px))
    X, Y, V = xx[sel], yy[sel], v[sel]
    B = np.column_stack([np.ones_like(X), X - x0, Y - y0, (X - x0) ** 2, (Y - y0) ** 2, (X - x0) * (Y - y0)])

    def resid(q):
        a, b, r, amp = q
        s = amp * np.sqrt(np.clip(r * r - (X - a) ** 2 - (Y - b) ** 2, 0.0, None))
        coef, *_ = np.linalg.lstsq(B, V - s, rcond=None)  # background solved linearly
        return s + B @ coef - V

    amp0 = max(float(V.max() - np.median(V)) / radius_px, 1e-12)
    try:
        out = optimize.least_squares(resid, [x0, y0, radius_px, amp0], x_scale=[1.0, 1.0, 1.0, amp0])
    except (ValueError, np.linalg.LinAlgError):
        return None
    a, b, r, amp = out.x
    if not out.success or amp <= 0 or np.hypot(a - x0, b - y0) > 0.5 * radius_px or abs(r / radius_px - 1) > 0.4:
        return None
    return float(a), float(b), float(r)
