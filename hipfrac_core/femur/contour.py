"""Femur isolation and contour (thesis Section 5.1, first paragraph).

"In a DXA image after thresholding, the femur bone has positive pixel
intensities whereas the background has negative ones ... where the signs of
neighbouring pixels change is the boundary of the femur."  Here the
thresholded image ``phi = I_smooth - T`` is that signed image; the femur is
the connected bone region that leaves the image through its distal (bottom)
border; the pelvis, which touches the femur only across the femoral head, is
cut off with the head circle; and the contour is the sub-pixel zero level of
``phi`` (marching squares), closed by a straight distal cut across the shaft.

All coordinates are pixels ``(x, y) = (column, row)``.

>>> import numpy as np
>>> poly = np.array([[0., 0.], [4., 0.], [4., 2.], [0., 2.]])
>>> chord_through(np.array([[2., 1.]]), np.array([[0., 1.]]), poly)[0].round(3).tolist()
[[2.0, 0.0], [2.0, 2.0]]
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage
from skimage import filters, measure

__all__ = [
    "smooth_image",
    "bone_threshold",
    "femur_component",
    "femur_mask_with_head",
    "separate_femur",
    "CUT_GROWTH",
    "extract_contour",
    "clip_polygon_halfplane",
    "signed_area",
    "chord_through",
    "resample_closed",
]


def smooth_image(pixels, spacing_mm: float, sigma_mm: float = 0.4) -> np.ndarray:
    """Gaussian-smoothed image (noise suppression before thresholding)."""
    return ndimage.gaussian_filter(np.asarray(pixels, float), max(sigma_mm / spacing_mm, 0.5))


def bone_threshold(smoothed, fraction: float = 0.6) -> float | None:
    """Bone/background threshold: ``fraction`` of the way from the background to Otsu's threshold.

    Otsu splits background from bone (femur and pelvis); a fraction of it
    sits near the half-height of the blurred cortical edge, i.e. on the bone
    surface, whatever the calibration.  Returns None for a constant image.
    """
    a = np.asarray(smoothed, float)
    lo, hi = np.percentile(a, [1, 99.5])
    if not np.isfinite(hi - lo) or hi - lo <= 1e-9 * max(abs(hi), 1.0):
        return None
    t = filters.threshold_otsu(np.clip(a, lo, hi))
    return float(lo + fraction * (t - lo))


def femur_component(bone: np.ndarray, min_border_px: int):
    """Label of the bone component with the longest contact with the bottom border.

    Returns ``(mask, contact_cols)`` or ``(None, None)`` when no component
    touches the bottom rows over at least ``min_border_px`` columns.
    """
    lab, n = ndimage.label(bone)
    if n == 0:
        return None, None
    bottom = lab[-1]
    counts = np.bincount(bottom[bottom > 0], minlength=n + 1)
    k = int(np.argmax(counts))
    if k == 0 or counts[k] < min_border_px:
        return None, None
    return lab == k, np.flatnonzero(bottom == k)


#: Widenings of the pelvis cut beyond the head circle (fractions of its radius), tried in turn until the
#: pelvis comes off: a manual circle 10 % too small or 8 px off centre (about 0.2 radii) leaves a strip
#: of the imaged head, overlapped by the acetabulum, outside a cut of the circle's own size.
CUT_GROWTH = (0.0, 0.05, 0.10, 0.15, 0.20, 0.25, 0.30)
#: The pelvis "as seen from far off": bone of the shaft's component (``femur0``) beyond this many head
#: radii of the centre that is not connected to the shaft there.  It must lie beyond the widest cut.
FAR_PELVIS_RADII = 1.6


def _shaft_outside(femur0: np.ndarray, r2: np.ndarray, cut_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(bone outside the cut disc, its component with the longest contact with the bottom border)."""
    outside = femur0 & (r2 > cut_px**2)
    lab, n = ndimage.label(outside)
    if n == 0:
        return outside, np.zeros_like(outside)
    bottom = lab[-1]
    counts = np.bincount(bottom[bottom > 0], minlength=n + 1)
    k = int(np.argmax(counts))
    return outside, (lab == k if counts[k] > 0 else np.zeros_like(outside))


def _assemble(bone, shaft, outside, r2, radius, cut_px, margin_px, nearest_side: bool) -> np.ndarray:
    """Shaft + head disc + the bone between disc and cut that belongs to the femur."""
    disc = r2 <= radius**2
    big = r2 <= cut_px**2
    d_shaft = ndimage.distance_transform_edt(~shaft)
    # Euclidean (not city-block) neighbourhood, or the head-neck corners get notched
    near = d_shaft <= (cut_px - radius) + 1.5
    other = outside & ~shaft
    if nearest_side and other.any():
        # a cut wider than the margin: its ring holds pelvis too; each ring pixel goes with the nearer side
        near &= d_shaft <= ndimage.distance_transform_edt(~other)
    f = shaft | disc | (bone & big & ~disc & near)
    f = ndimage.binary_fill_holes(f)
    lab, n = ndimage.label(f)
    if n > 1:
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        f = lab == int(np.argmax(sizes))
    return f


def femur_mask_with_head(bone: np.ndarray, femur0: np.ndarray, center, radius: float,
                         margin_px: float) -> np.ndarray:
    """Femur pixels: the bone connected to the shaft outside the head, plus the head disc.

    The pelvis touches the femur across the femoral head only (thesis
    Section 5.1, Figure 5.1); removing a disc slightly larger than the head
    separates them, the shaft's component is kept, and the head disc and
    the ring pixels next to the femur are added back.  (No check that the
    pelvis came off: :func:`separate_femur` makes it.)
    """
    rows, cols = bone.shape
    yy, xx = np.ogrid[0:rows, 0:cols]
    r2 = (xx - center[0]) ** 2 + (yy - center[1]) ** 2
    outside, shaft = _shaft_outside(femur0, r2, radius + margin_px)
    if not outside.any():
        return r2 <= radius**2
    return _assemble(bone, shaft, outside, r2, radius, radius + margin_px, margin_px, nearest_side=False)


def separate_femur(bone: np.ndarray, femur0: np.ndarray, center, radius: float,
                   margin_px: float) -> tuple[np.ndarray | None, float | None]:
    """Femur pixels cut from the pelvis with the head circle, the cut widened until the pelvis comes off.

    As :func:`femur_mask_with_head`, but the cut (a disc of ``radius *
    (1 + g) + margin_px`` round ``center``, g in :data:`CUT_GROWTH`) is
    widened while the shaft's component still holds pelvis -- bone that,
    beyond :data:`FAR_PELVIS_RADII` radii, is not connected to the shaft.
    An automatic circle fitted to the head separates at g = 0 (the result
    is then :func:`femur_mask_with_head`'s); a manual circle a little too
    small or off centre needs a wider cut, whose ring pixels go with the
    nearer side (femur or pelvis).  The head disc itself is always the
    given circle's.

    Parameters
    ----------
    bone, femur0 : (rows, cols) bool ndarray
        Thresholded bone; its component leaving the image at the bottom.
    center : (x_px, y_px); radius : float (px)
        The head circle.
    margin_px : float
        Gap between the head circle and the (unwidened) cut, px.

    Returns
    -------
    (mask (rows, cols) bool, cut radius px), or (None, None) when no cut up
    to ``(1 + max(CUT_GROWTH)) * radius + margin_px`` separates the pelvis.
    """
    rows, cols = bone.shape
    yy, xx = np.ogrid[0:rows, 0:cols]
    r2 = (xx - center[0]) ** 2 + (yy - center[1]) ** 2
    far = max(FAR_PELVIS_RADII * radius, (1.0 + max(CUT_GROWTH)) * radius + margin_px + 2.0)
    far_outside, far_shaft = _shaft_outside(femur0, r2, far)
    pelvis = far_outside & ~far_shaft
    for g in CUT_GROWTH:
        cut_px = radius * (1.0 + g) + margin_px
        outside, shaft = _shaft_outside(femur0, r2, cut_px)
        if not outside.any():
            return r2 <= radius**2, cut_px
        if not (shaft & pelvis).any():
            return _assemble(bone, shaft, outside, r2, radius, cut_px, margin_px, nearest_side=g > 0), cut_px
    return None, None


def extract_contour(phi_intensity, femur: np.ndarray, bone: np.ndarray, head, cut) -> np.ndarray | None:
    """Sub-pixel femur outline as the zero level of a combined signed field.

    ``phi_intensity`` is the thresholded image (I - T), scaled so that it is
    about a signed distance in pixels near the edge.  Outside the femur's
    neighbourhood (and on pelvis pixels) it is set negative; the head disc
    contributes ``r - |x - c|`` (union), and the distal cut ``cut = (q, s)``
    (a point and the distal unit direction) contributes the signed distance
    to the cut line (intersection), which makes the cut an exact straight run.

    Returns the largest closed contour as (N, 2) (x, y), or None.
    """
    rows, cols = femur.shape
    near = ndimage.binary_dilation(femur, iterations=2)
    phi = np.where(near & ~(bone & ~femur), np.clip(phi_intensity, -2, 2), -2.0)
    phi = np.where(femur | ~bone, phi, -2.0)
    yy, xx = np.mgrid[0:rows, 0:cols].astype(float)
    if head is not None:
        cx, cy, r = head
        phi = np.maximum(phi, np.clip(r - np.hypot(xx - cx, yy - cy), -2, 2))
    if cut is not None:
        q, s = cut
        phi = np.minimum(phi, np.clip(-((xx - q[0]) * s[0] + (yy - q[1]) * s[1]), -2, 2))
    phi = np.pad(phi, 1, constant_values=-2.0)
    cs = measure.find_contours(phi, 0.0)
    if not cs:
        return None
    best = max(cs, key=lambda c: abs(signed_area(c[:, ::-1])))
    xy = best[:, ::-1] - 1.0  # (row, col) -> (x, y), undo the padding
    if np.allclose(xy[0], xy[-1]):
        xy = xy[:-1]
    return xy


def signed_area(poly) -> float:
    """Shoelace area, positive when counter-clockwise in (x, y) coordinates.

    >>> signed_area([(0, 0), (1, 0), (1, 1), (0, 1)])
    1.0
    """
    p = np.asarray(poly, float)
    x, y = p[:, 0], p[:, 1]
    return float((np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)


def clip_polygon_halfplane(poly, q, s) -> np.ndarray:
    """Keep the part of a polygon where ``(p - q) . s <= 0`` (Sutherland-Hodgman)."""
    p = np.asarray(poly, float)
    d = (p - q) @ np.asarray(s, float)
    out = []
    for i in range(len(p)):
        a, b = p[i], p[(i + 1) % len(p)]
        da, db = d[i], d[(i + 1) % len(p)]
        if da <= 0:
            out.append(a)
        if (da < 0 < db) or (db < 0 < da):
            out.append(a + (b - a) * (da / (da - db)))
    return np.asarray(out)


def resample_closed(poly, step: float) -> np.ndarray:
    """Resample a closed polyline at (about) uniform arc length ``step``."""
    p = np.asarray(poly, float)
    q = np.vstack([p, p[:1]])
    seg = np.hypot(*np.diff(q, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(round(cum[-1] / step)), 8)
    t = np.linspace(0.0, cum[-1], n, endpoint=False)
    return np.column_stack([np.interp(t, cum, q[:, 0]), np.interp(t, cum, q[:, 1])])


def line_hits(points, dirs, poly):
    """Parameters ``s`` where lines ``p + s e`` cross the polygon's edges.

    Returns an (M, N) array (NaN where line m misses edge n).
    """
    p = np.asarray(points, float)[:, None, :]
    e = np.asarray(dirs, float)[:, None, :]
    a = np.asarray(poly, float)[None]
    b = np.roll(a, -1, axis=1)
    ab = b - a
    den = e[..., 0] * ab[..., 1] - e[..., 1] * ab[..., 0]
    ap = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (ap[..., 0] * ab[..., 1] - ap[..., 1] * ab[..., 0]) / den
        u = (ap[..., 0] * e[..., 1] - ap[..., 1] * e[..., 0]) / den
    ok = (np.abs(den) > 1e-12) & (u >= 0) & (u < 1)
    return np.where(ok, s, np.nan)


def chord_through(points, dirs, poly):
    """Endpoints of the chord of each line through ``points`` inside the polygon.

    The chord is the run of the line that contains the point, between the
    nearest contour crossings on either side.

    Returns
    -------
    ends : (M, 2, 2) ndarray
        ``ends[m] = [[x0, y0], [x1, y1]]`` (NaN where the point lies
        outside the polygon).
    """
    s = line_hits(points, dirs, poly)
    neg = np.where(s < 0, s, -np.inf).max(axis=1)
    pos = np.where(s >= 0, s, np.inf).min(axis=1)
    # a point inside the polygon has an odd number of crossings on each side
    odd = (np.sum(s < 0, axis=1) % 2) == 1
    bad = ~np.isfinite(neg) | ~np.isfinite(pos) | ~odd
    p = np.asarray(points, float)
    e = np.asarray(dirs, float)
    ends = np.stack([p + neg[:, None] * e, p + pos[:, None] * e], axis=1)
    ends[bad] = np.nan
    return ends
