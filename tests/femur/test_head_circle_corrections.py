"""A plausible manual head circle is honoured; one that makes a step impossible is refused as a correction (issue 20).

The grid is a radius of 0.88, 0.9 and 1.1 times the automatic one and the centre
moved 8 px (4 mm at 0.5 mm pixels) in eight directions, on cohort-generator
subjects (S002 and S004 of ``generate_subjects(seed=0)``, written and read
back as the cohort does: both failed before, S002 at a radius of 0.85 r,
S004 at several shifts) and on a right-hip phantom.  Every corrected run
must segment, keep the user's circle, and find a neck close to the
automatic one:

* narrowest-neck width within 5 % of the automatic one (measured: at most
  4.6 % over 20 cohort subjects; radius changes alone, below 1.5 %): the
  neck axis runs through the head centre and is orthogonal to the narrowest
  section (thesis Section 5.1), so a centre moved 4 mm tilts the axis by
  several degrees and the section with it;
* the neck axis through the corrected centre (within 0.5 mm);
* the section's midpoint within 5 mm of the automatic one, and both its
  ends outside the corrected circle (a neck chord, not a head chord).
"""
from __future__ import annotations

import numpy as np
import pytest

from hipfrac_core.cohort.synthetic import generate_subjects
from hipfrac_core.cohort.synthetic_images import make_subject_images
from hipfrac_core.errors import AssessmentFailed, CorrectionRefused
from hipfrac_core.femur.segmentation import segment_femur
from hipfrac_core.imaging import load_image
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.phantoms.hip import make_hip_phantom

SHIFT_PX = 8.0
#: (name, radius factor, direction of the 8 px shift); 0.88 r is issue 20's S002 (40 px for 45.6 px)
GRID = ([("r x 0.88", 0.88, 0.0), ("r x 0.9", 0.9, 0.0), ("r x 1.1", 1.1, 0.0)]
        + [(f"moved {a} deg", 1.0, a) for a in range(0, 360, 45)])
WIDTH_TOLERANCE = 0.05  # relative


@pytest.fixture(scope="module", params=["S002", "S004", "phantom-32-right"])
def case(request, tmp_path_factory):
    """(image, automatic geometry) of one hip."""
    if request.param.startswith("S"):
        subject = next(s for s in generate_subjects(4, seed=0) if s.patient_id == request.param)
        paths = make_subject_images(subject, tmp_path_factory.mktemp(request.param))
        image = load_image(paths["hip"], scan_type="hip", include_identifiers=False)
    else:
        image = make_hip_phantom(seed=32, side="right").image
    auto = segment_femur(image)
    assert auto, auto.reason
    return image, auto


def _corrected(auto, scale, angle_deg):
    (cx, cy), r = auto.head_center_px, auto.head_radius_px
    if scale != 1.0:
        return (cx, cy, scale * r)
    t = np.radians(angle_deg)
    return (cx + SHIFT_PX * np.cos(t), cy + SHIFT_PX * np.sin(t), r)


def _distance_to_line(p, chord) -> float:
    a, b = (np.asarray(q, float) for q in chord)
    e = (b - a) / np.linalg.norm(b - a)
    v = np.asarray(p, float) - a
    return float(abs(v[0] * e[1] - v[1] * e[0]))


@pytest.mark.parametrize("name, scale, angle", GRID, ids=[g[0] for g in GRID])
def test_plausible_correction_segments_near_the_automatic_neck(case, name, scale, angle):
    image, auto = case
    h = image.spacing_mm
    hc = _corrected(auto, scale, angle)
    g = segment_femur(image, head_circle=hc)
    assert g, f"{name}: {g.failed_step}: {g.reason}"
    assert g.refused_correction is None
    assert g.head_center_px == pytest.approx(hc[:2]) and g.head_radius_px == pytest.approx(hc[2])  # honoured
    assert abs(g.neck_width_mm / auto.neck_width_mm - 1) < WIDTH_TOLERANCE, (g.neck_width_mm, auto.neck_width_mm)
    assert _distance_to_line(hc[:2], g.neck_axis_px) * h < 0.5
    mid, mid_auto = np.mean(g.neck_section_px, axis=0), np.mean(auto.neck_section_px, axis=0)
    assert np.hypot(*(mid - mid_auto)) * h < 5.0
    ends = np.asarray(g.neck_section_px)
    assert np.all(np.hypot(*(ends - hc[:2]).T) > hc[2])
    assert len(g.load_surfaces["head"]) >= 2


def test_a_circle_off_the_head_is_refused_as_the_correction(case):
    image, auto = case
    (cx, cy), r = auto.head_center_px, auto.head_radius_px
    g = segment_femur(image, head_circle=(cx, cy + 1.5 * r, r))  # below the head, on soft tissue and neck
    assert not g and g.failed_step == "head" and g.refused_correction == "head_circle"
    assert g.reason.startswith("with the manual head circle (") and "move it onto the head" in g.reason
    assert "cut off" not in g.reason and "border" not in g.reason
    assert g.head_center_px == pytest.approx((cx, cy + 1.5 * r))  # the circle is kept, to be dragged
    err = CorrectionRefused.from_geometry(g)
    assert isinstance(err, CorrectionRefused) and isinstance(err, AssessmentFailed)
    assert err.kind == "head_circle" and err.step == "head" and str(err).startswith("head-circle correction refused")
    assert "\n" not in str(err)


def test_a_far_too_small_circle_says_the_pelvis_stays_joined(case):
    image, auto = case
    (cx, cy), r = auto.head_center_px, auto.head_radius_px
    g = segment_femur(image, head_circle=(cx, cy, 0.5 * r))
    assert not g and g.refused_correction == "head_circle"
    assert f"radius {0.5 * r:.1f} px" in g.reason and "make it larger or move it onto the head" in g.reason
    assert "cut off" not in g.reason


def test_a_circle_reaching_outside_the_image_is_refused_as_the_correction(case):
    image, auto = case
    cx, r = auto.head_center_px[0], auto.head_radius_px
    g = segment_femur(image, head_circle=(cx, 0.5 * r, r))  # its top half a radius above the image
    assert not g and g.failed_step == "head" and g.refused_correction == "head_circle"
    assert "reaches outside" in g.reason and "cut off" not in g.reason


def test_automatic_failures_blame_no_correction():
    g = segment_femur(DXAImage.from_array(np.zeros((50, 50)), spacing_mm=0.5))
    assert not g and g.refused_correction is None and CorrectionRefused.from_geometry(g) is None


def test_border_test_fires_only_when_the_femur_touches_the_border():
    """The greater trochanter cut by the image's side: "cut off", with or without a (good) manual circle,
    and not blamed on the circle -- the automatic circle fails there too."""
    ph = make_hip_phantom(seed=21, side="left")
    t = ph.truth
    lateral_end = int(np.max(np.asarray(t["contour_px"])[:, 0]))
    cropped = DXAImage.from_array(ph.image.pixels[:, : lateral_end - 10], spacing_mm=0.5,
                                  intensity="areal_bmd_g_cm2", scan_type="hip")
    auto = segment_femur(cropped)
    assert not auto and auto.failed_step == "contour" and "cut off by the image's right border" in auto.reason
    manual = segment_femur(cropped, head_circle=(*t["head_center_px"], t["head_radius_px"]))
    assert not manual and "cut off by the image's right border" in manual.reason
    assert manual.refused_correction is None
    # the whole image: the pelvis reaches the top border, the femur does not
    assert segment_femur(ph.image)
