"""A manual head circle (issue 20): the checks only it can fail, and whether a later failure is its doing.

A user's head circle replaces the automatic one and every later step runs
from it (:mod:`hipfrac_core.femur.pipeline`).  When a step cannot, the
user must learn that the correction is the cause and what to change -- not
that "the automatic segmentation failed" or that the femur is "cut off by
the border".  :func:`check_manual_circle` refuses a circle that is outside
the image or off the bone; :func:`blame_circle` decides whether a later
failure is the circle's (the automatic circle gets past that step) and
words it.  Pixels throughout; circles are ``(cx, cy, r)``.

>>> circle_words((10.0, 20.0, 5.0), None)
'with the manual head circle (x 10.0, y 20.0, radius 5.0 px)'
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from hipfrac_core.femur.pipeline import Failure

__all__ = ["MIN_HEAD_BONE_FRACTION", "STEPS", "circle_words", "check_manual_circle", "blame_circle"]

#: A manual head circle must lie on bone over at least this fraction of its disc: the head is bone
#: throughout (thesis Section 5.1, the head circle fitted to the femoral head), and a circle 10 % too
#: large or 8 px off centre still covers bone over 85 % or more (the rest joint space and pelvis) on
#: the phantoms and CT femurs of the tests.
MIN_HEAD_BONE_FRACTION = 0.6

#: The steps in the order :func:`~hipfrac_core.femur.segmentation.segment_femur` runs them.
STEPS = ("input", "threshold", "femur", "side", "head", "contour", "shaft", "neck", "sections", "rois")


def circle_words(head, auto_head) -> str:
    """"with the manual head circle (x ..., y ..., radius ... px; automatic: ...)", to begin a refusal."""
    def words(c):
        return f"x {c[0]:.1f}, y {c[1]:.1f}, radius {c[2]:.1f} px"

    auto = "" if auto_head is None else f"; automatic: {words(auto_head)}"
    return f"with the manual head circle ({words(head)}{auto})"


def check_manual_circle(head, auto_head, bone: np.ndarray, disc: np.ndarray) -> None:
    """Refuse (``Failure("head", correction="head_circle")``) a circle outside the image or off the bone.

    Parameters
    ----------
    head, auto_head : (x_px, y_px, r_px); auto_head may be None
    bone : (rows, cols) bool ndarray
        Thresholded bone.
    disc : (rows, cols) bool ndarray
        The circle's pixels.
    """
    rows, cols = bone.shape
    cx, cy, r = head
    if cx - r < -1 or cy - r < -1 or cx + r > cols or cy + r > rows:
        raise Failure("head", f"{circle_words(head, auto_head)} reaches outside the {cols} x {rows} px image; "
                              "make it smaller or move it inside the image", correction="head_circle")
    covered = float(bone[disc].mean()) if disc.any() else 0.0
    if covered < MIN_HEAD_BONE_FRACTION:
        raise Failure("head", f"{circle_words(head, auto_head)} lies off the femoral head: only {100 * covered:.0f} % "
                              f"of it covers bone (expected at least {100 * MIN_HEAD_BONE_FRACTION:.0f} %); move it "
                              "onto the head", correction="head_circle")


def blame_circle(f: Failure, head, auto_head, rerun: Callable[[], None] | None) -> Failure:
    """The failure ``f`` of a step after a manual head circle, blamed on the circle when it is the cause.

    ``rerun`` runs the same steps from the automatic circle (None: there is
    none).  When they fail there too (at that step or earlier), the image is
    the cause and ``f`` is returned as it was.  Otherwise a check that only
    the circle can fail (``f.if_manual``) says so in its own words, and any
    other step is said to fail with the circle where the automatic one
    passes.  Without an automatic circle only ``if_manual`` checks are
    blamed on it.
    """
    if rerun is not None:
        try:
            rerun()
        except Failure as g:
            if STEPS.index(g.step) <= STEPS.index(f.step):
                return f  # the automatic circle fails there too: not the correction's doing
    words = circle_words(head, auto_head)
    if f.if_manual:
        return Failure(f.step, f"{words} {f.if_manual}", correction="head_circle")
    if rerun is None:
        return f
    return Failure(f.step, f"{words} the {f.step} step fails ({f.reason}), which the automatic circle passes; "
                           "move the circle onto the femoral head, or reset it", correction="head_circle")
