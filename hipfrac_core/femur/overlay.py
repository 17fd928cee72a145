"""QA overlay of a femur segmentation: contour, head circle, axes, sections, ROIs.

The picture a reviewer checks before trusting the FE model: the grey image
(windowed to its 1st-99.5th percentiles) with

* ROIs filled translucently (neck blue, intertrochanter orange,
  subtrochanter violet) and their bounding chords dashed-looking thin lines;
* the contour (yellow), the head circle and centre (red);
* the neck axis (cyan) and shaft axis (green), the three critical sections
  (magenta);
* the load surfaces drawn thick (trochanter red, head orange, distal white);
* for a failed segmentation, whatever was found plus the failed step and
  reason written on the image.

Drawn with OpenCV (anti-aliased, sub-pixel); ``scale`` enlarges the picture.

>>> import numpy as np
>>> from hipfrac_core.imaging.image import DXAImage
>>> from hipfrac_core.femur.geometry import FemurGeometry
>>> img = DXAImage.from_array(np.zeros((40, 30)), spacing_mm=0.5)
>>> render_overlay(img, FemurGeometry(ok=False, side=None, spacing_mm=0.5, image_shape=(40, 30))).shape
(40, 30, 3)
"""
from __future__ import annotations

import cv2
import numpy as np

from hipfrac_core.femur.geometry import FemurGeometry
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.io_utils import atomic_write_bytes

__all__ = ["render_overlay", "write_overlay", "COLORS", "LEGEND"]

#: RGB colours of the overlay elements.
COLORS = {
    "contour": (255, 230, 0),
    "head": (255, 40, 40),
    "neck_axis": (0, 230, 255),
    "shaft_axis": (40, 220, 60),
    "section": (255, 0, 255),
    "neck": (60, 120, 255),
    "intertrochanter": (255, 150, 0),
    "subtrochanter": (170, 80, 255),
    "trochanter": (255, 0, 0),
    "head_surface": (255, 140, 0),
    "distal": (255, 255, 255),
}
#: What each colour of the overlay shows, in a reader's words (the report's legend), in drawing order.
LEGEND = {
    "contour": "femur outline",
    "head": "femoral-head circle and centre",
    "neck_axis": "neck axis",
    "shaft_axis": "shaft axis",
    "section": "neck, intertrochanteric and subtrochanteric sections",
    "neck": "neck region",
    "intertrochanter": "intertrochanteric region",
    "subtrochanter": "subtrochanteric region",
    "trochanter": "impact surface (greater trochanter)",
    "head_surface": "joint-force surface (femoral head)",
    "distal": "fixed distal cut of the shaft",
}
_SHIFT = 4  # sub-pixel bits for cv2 drawing


def _pts(xy, scale):
    p = (np.asarray(xy, float) * scale + (scale - 1) / 2.0) * (1 << _SHIFT)
    return np.round(p).astype(np.int32).reshape(-1, 1, 2)


def _grey(pixels) -> np.ndarray:
    a = np.asarray(pixels, float)
    lo, hi = np.percentile(a, [1, 99.5])
    g = np.clip((a - lo) / max(hi - lo, 1e-12), 0, 1)
    return (g * 255).astype(np.uint8)


def render_overlay(image: DXAImage, geometry: FemurGeometry, *, scale: int = 1) -> np.ndarray:
    """Draw the segmentation on the image.

    Parameters
    ----------
    image : DXAImage
    geometry : FemurGeometry
        Successful or failed; whatever fields exist are drawn.
    scale : int
        Integer enlargement factor.

    Returns
    -------
    ndarray, shape (rows * scale, cols * scale, 3), uint8, RGB
    """
    g = _grey(image.pixels)
    if scale != 1:
        g = cv2.resize(g, (g.shape[1] * scale, g.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    rgb = np.repeat(g[..., None], 3, axis=2)
    lw = max(1, scale)
    aa = cv2.LINE_AA
    if geometry.roi_polygons_px:
        fill = rgb.copy()
        for name in ("neck", "intertrochanter", "subtrochanter"):
            if name in geometry.roi_polygons_px:
                cv2.fillPoly(fill, [_pts(geometry.roi_polygons_px[name], scale)], COLORS[name], aa, _SHIFT)
        rgb = cv2.addWeighted(fill, 0.35, rgb, 0.65, 0)
    if geometry.roi_chords_px:
        for name, chords in geometry.roi_chords_px.items():
            for c in chords:
                cv2.polylines(rgb, [_pts(c, scale)], False, COLORS[name], lw, aa, _SHIFT)
    if geometry.contour_px is not None:
        cv2.polylines(rgb, [_pts(geometry.contour_px, scale)], True, COLORS["contour"], lw, aa, _SHIFT)
    for key, col in (("neck_axis_px", "neck_axis"), ("shaft_axis_px", "shaft_axis"),
                     ("neck_section_px", "section"), ("intertrochanter_section_px", "section"),
                     ("subtrochanter_section_px", "section")):
        c = getattr(geometry, key)
        if c is not None:
            cv2.polylines(rgb, [_pts(c, scale)], False, COLORS[col], lw, aa, _SHIFT)
    if geometry.head_center_px is not None and geometry.head_radius_px is not None:
        cen = tuple(int(v) for v in _pts(geometry.head_center_px, scale).ravel())
        rad = int(round(geometry.head_radius_px * scale * (1 << _SHIFT)))
        cv2.circle(rgb, cen, rad, COLORS["head"], lw, aa, _SHIFT)
        cv2.circle(rgb, cen, 2 << _SHIFT, COLORS["head"], -1, aa, _SHIFT)
    if geometry.load_surfaces and geometry.contour_px is not None:
        contour = np.asarray(geometry.contour_px)
        for name, idx in geometry.load_surfaces.items():
            if len(idx) > 1:
                colour = COLORS["head_surface" if name == "head" else name]
                cv2.polylines(rgb, [_pts(contour[np.asarray(idx)], scale)], False, colour, 3 * lw, aa, _SHIFT)
    if not geometry:
        text = f"FAILED {geometry.failed_step}: {geometry.reason or ''}"
        size = 0.35 * max(scale, 1)
        y = int(14 * max(scale, 1))
        for k in range(0, len(text), 60):
            cv2.putText(rgb, text[k:k + 60], (4, y), cv2.FONT_HERSHEY_SIMPLEX, size, (255, 60, 60), 1, aa)
            y += int(14 * max(scale, 1))
    return rgb


def write_overlay(image: DXAImage, geometry: FemurGeometry, path, *, scale: int = 2):
    """Write the overlay as a PNG atomically; returns the path."""
    rgb = render_overlay(image, geometry, scale=scale)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV failure
        raise OSError("could not encode the overlay as PNG")
    return atomic_write_bytes(path, buf.tobytes())
