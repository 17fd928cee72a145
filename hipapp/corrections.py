"""The manual corrections of a case: the femoral-head circle, the neck region, whole-body landmarks.

:class:`CorrectionInputs` is a :class:`param.Parameterized` model (no
panel).  Values are image pixels; each setter checks the value against the
loaded image and refuses it in words (:class:`~hipfrac_core.errors.InputError`).
:meth:`CorrectionInputs.core_corrections` gives them as the core's
:class:`~hipfrac_core.femur.geometry.Correction` objects, the ones the case
hash and the report record.
"""
from __future__ import annotations

import math
from typing import Any

import param

from hipfrac_core.body.from_dxa import LANDMARK_NAMES
from hipfrac_core.errors import InputError
from hipfrac_core.femur.geometry import Correction

__all__ = ["CorrectionInputs", "CORRECTIONS"]

#: The correction inputs, by the image they are made on.
CORRECTIONS = {"hip": ("head_circle", "neck_region"), "whole_body": ("landmarks",)}


class CorrectionInputs(param.Parameterized):
    """Manual corrections (pixels); ``hip_image``, ``whole_body_image`` and ``auto_geometry`` come from the case."""

    head_circle = param.Parameter(default=None, doc="Manual head circle (x_px, y_px, r_px), or None (automatic).")
    neck_region = param.Parameter(default=None, doc="Manual neck region ((x0, y0), (x1, y1)) px, or None.")
    landmarks = param.Dict(default={}, doc="Manual whole-body landmarks name -> (x_px, y_px).")

    def corrections_state(self) -> dict[str, Any]:
        return {"head_circle": self.head_circle, "neck_region": self.neck_region, "landmarks": dict(self.landmarks)}

    def set_head_circle(self, x_px: float, y_px: float, r_px: float) -> None:
        """Manual head circle in image pixels (x = column, y = row).

        Raises InputError if there is no hip image or the circle is not
        inside it with a radius between 2 px and half the smaller side.
        """
        if self.hip_image is None:
            raise InputError("load a hip image before correcting the head circle")
        rows, cols = self.hip_image.shape
        vals = [float(x_px), float(y_px), float(r_px)]
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"head circle must be finite numbers, got {tuple(vals)}")
        x, y, r = vals
        if not (0 <= x <= cols - 1 and 0 <= y <= rows - 1):
            raise InputError(
                f"head centre ({x:.1f}, {y:.1f}) px is outside the image (0..{cols - 1}, 0..{rows - 1})"
            )
        rmax = min(rows, cols) / 2
        if not (2.0 <= r <= rmax):
            raise InputError(f"head radius {r:.1f} px is outside the valid range [2, {rmax:.0f}] px")
        self.head_circle = (round(x, 2), round(y, 2), round(r, 2))

    def move_head_centre(self, x_px: float, y_px: float) -> None:
        """Drag the centre, keeping the current radius."""
        r = self.current_head_circle()
        if r is None:
            raise InputError("there is no head circle to move yet; set one with its radius")
        self.set_head_circle(x_px, y_px, r[2])

    def set_head_radius(self, r_px: float) -> None:
        c = self.current_head_circle()
        if c is None:
            raise InputError("there is no head circle yet; place its centre first")
        self.set_head_circle(c[0], c[1], r_px)

    def set_neck_region(self, ends) -> None:
        """Manual neck region: the two ends (x_px, y_px) of the segment along
        which segmentation searches the narrowest neck."""
        if self.hip_image is None:
            raise InputError("load a hip image before moving the neck region")
        try:
            (x0, y0), (x1, y1) = [(float(p[0]), float(p[1])) for p in ends]
        except (TypeError, ValueError, IndexError):
            raise InputError(f"neck region must be two (x, y) points in pixels, got {ends!r}") from None
        rows, cols = self.hip_image.shape
        for x, y in ((x0, y0), (x1, y1)):
            if not (math.isfinite(x) and math.isfinite(y) and 0 <= x <= cols - 1 and 0 <= y <= rows - 1):
                raise InputError(f"neck region end ({x:.1f}, {y:.1f}) px is outside the image (0..{cols - 1}, 0..{rows - 1})")
        if math.hypot(x1 - x0, y1 - y0) < 2.0:
            raise InputError("the neck region's two ends must be at least 2 px apart")
        self.neck_region = ((round(x0, 2), round(y0, 2)), (round(x1, 2), round(y1, 2)))

    def set_landmark(self, name: str, x_px: float, y_px: float) -> None:
        if self.whole_body_image is None:
            raise InputError("load a whole-body image before moving its landmarks")
        names = self.landmark_names()
        if name not in names:
            raise InputError(f"unknown landmark {name!r}; expected one of {', '.join(names)}")
        rows, cols = self.whole_body_image.shape
        if not (0 <= x_px <= cols - 1 and 0 <= y_px <= rows - 1):
            raise InputError(f"landmark {name!r} at ({x_px:.1f}, {y_px:.1f}) px is outside the whole-body image")
        lm = dict(self.landmarks)
        lm[name] = (round(float(x_px), 2), round(float(y_px), 2))
        self.landmarks = lm

    @staticmethod
    def landmark_names() -> tuple[str, ...]:
        """Whole-body landmarks a user may move (the core's LANDMARK_NAMES)."""
        return tuple(LANDMARK_NAMES)

    def reset_corrections(self, kind: str | None = None) -> None:
        """Drop manual corrections (all, or one of "head_circle", "neck_region", "landmarks")."""
        if kind not in (None, "head_circle", "neck_region", "landmarks"):
            raise InputError(f"unknown correction kind {kind!r}; expected head_circle, neck_region or landmarks")
        names = ("head_circle", "neck_region", "landmarks") if kind is None else (kind,)
        self.param.update(**{n: ({} if n == "landmarks" else None) for n in names})

    def current_head_circle(self):
        """(x, y, r) px in use: the manual one, else the automatic one of this case, else None."""
        if self.head_circle is not None:
            return tuple(self.head_circle)
        g = self.auto_geometry
        if g is not None and g.head_center_px is not None and g.head_radius_px is not None:
            return (float(g.head_center_px[0]), float(g.head_center_px[1]), float(g.head_radius_px))
        return None

    def correction_records(self) -> list[dict[str, Any]]:
        """The manual corrections in use, as the reviewer sees them: kind, value, automatic value.

        Built from the inputs (so never stale); the automatic value is the
        segmentation's record of it when there is one.
        """
        g = self.geometry
        core = {c.kind: c.to_dict() for c in (g.corrections if g is not None else ())}
        auto = self.auto_geometry
        out = []
        if self.head_circle is not None:
            prev = None
            if auto is not None and auto.head_center_px is not None:
                prev = [float(auto.head_center_px[0]), float(auto.head_center_px[1]), float(auto.head_radius_px)]
            out.append({"kind": "head_circle", "value": list(self.head_circle), "previous": prev})
        if self.neck_region is not None:
            prev = core.get("neck_region", {}).get("previous")
            out.append({"kind": "neck_region", "value": self.neck_region, "previous": prev})
        return out + [{"kind": "landmark", "value": {k: list(v)}, "previous": None} for k, v in self.landmarks.items()]

    def core_corrections(self) -> tuple:
        """The manual corrections as hipfrac_core Correction objects (pixels), as the case hash takes them."""
        out = []
        if self.head_circle is not None:
            out.append(Correction("head_circle", tuple(float(v) for v in self.head_circle)))
        if self.neck_region is not None:
            out.append(Correction("neck_region", tuple(tuple(float(v) for v in p) for p in self.neck_region)))
        lm = {k: tuple(v) for k, v in self.landmarks.items()}
        if lm:
            out.append(Correction("whole_body_landmarks", lm))
        return tuple(out)
