"""The neck-shaft angle's uncertainty on short fields and bent shafts (issue 24).

:func:`~hipfrac_core.femur.axes.axis_uncertainty` is checked against closed
forms (a circular arc: the chord's direction is the tangent at its middle;
a stretch too short to show the bend: the prior; a straight line with
noise: the least-squares slope error).  On phantoms (straight shafts) the
full field is confident and cropping keeps the angle.  Phantoms whose shaft
is bent into a circular arc below the lesser trochanter (the image warped:
ground truth known) and the CT femurs (bent, tapering shafts) cropped
shorter: every crop whose angle moved more than 2 deg from the full field's
raises the QA flag ``angle_uncertain``, and on the phantoms the reported
uncertainty covers the move (coverage factor 2).
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy import ndimage

from hipfrac_core.femur.axes import (
    REFERENCE_SPAN_MM,
    SHAFT_CURVATURE_PRIOR_PER_MM,
    UNCERTAIN_ANGLE_DEG,
    UNSEEN_CURVATURE_FRACTION,
    axis_uncertainty,
)
from hipfrac_core.femur.segmentation import segment_femur
from hipfrac_core.imaging.image import DXAImage
from hipfrac_core.phantoms.hip import make_hip_phantom, sample_hip_params
from hipfrac_core.qa.flags import flag_segmentation

#: Coverage factor of the stated (standard) uncertainty: an error within twice it is covered.
COVERAGE = 2.0


def _turn_deg(missing_mm, kappa_sq):
    """The bend term of :func:`axis_uncertainty` for a squared curvature (1/mm^2) and the missing stretch."""
    k_unseen = UNSEEN_CURVATURE_FRACTION * SHAFT_CURVATURE_PRIOR_PER_MM
    return np.degrees(0.5 * missing_mm * np.sqrt(kappa_sq + k_unseen**2))


@pytest.mark.parametrize("radius_mm, span_mm", [(300.0, 10.0), (500.0, 20.0), (1000.0, 30.0)])
def test_bend_term_is_the_tangent_turn_of_a_circular_arc(radius_mm, span_mm):
    """Midpoints on an arc of radius R, measured exactly: the axis turns by (L_ref - L) / (2 R) rad."""
    u = np.arange(0.0, span_mm + 1e-9, 1.0)
    d = radius_mm - np.sqrt(radius_mm**2 - (u - u.mean()) ** 2)  # noise-free arc, offsets from its chord
    expected = _turn_deg(REFERENCE_SPAN_MM - span_mm, 1.0 / radius_mm**2)
    assert axis_uncertainty(u, d, span_mm) == pytest.approx(expected, rel=0.05)


@pytest.mark.parametrize("span_mm", [2.0, 10.0])
def test_a_stretch_too_short_to_show_the_bend_reports_the_prior(span_mm):
    """Midpoints 1 mm apart whose precision hides any bend: the curvature is the prior's, whatever they show."""
    u = np.arange(0.0, span_mm + 1e-9, 1.0)
    got = axis_uncertainty(u, np.zeros_like(u), span_mm, precision_mm=50.0)
    bend = _turn_deg(REFERENCE_SPAN_MM - span_mm, SHAFT_CURVATURE_PRIOR_PER_MM**2)
    assert got >= bend * 0.95
    # no midpoints at all (sections moved off inpainted marks): still the prior's bend, never confident
    none = axis_uncertainty(np.zeros(0), np.zeros(0), span_mm, precision_mm=0.1)
    assert np.isfinite(none) and none >= _turn_deg(REFERENCE_SPAN_MM - span_mm, SHAFT_CURVATURE_PRIOR_PER_MM**2)
    # and a precise straight stretch as short shows no bend of its own: only the unseen part remains
    if len(u) >= 4:
        assert axis_uncertainty(u, np.zeros_like(u), span_mm, precision_mm=1e-6) == pytest.approx(
            _turn_deg(REFERENCE_SPAN_MM - span_mm, 0.0), rel=0.05)


def test_a_straight_noisy_shaft_gives_the_slope_error():
    rng = np.random.default_rng(3)
    u = np.arange(0.0, 41.0, 1.0)
    sigma = 0.2
    vals = [axis_uncertainty(u, 0.01 * u + sigma * rng.standard_normal(len(u)), 40.0) for _ in range(200)]
    expected = np.degrees(sigma / np.sqrt(np.sum((u - u.mean()) ** 2)))
    assert np.median(vals) == pytest.approx(expected, rel=0.2)
    # a straight shaft over the reference stretch, noise-free: no uncertainty
    assert axis_uncertainty(u, 0.01 * u, 40.0) == pytest.approx(0.0, abs=1e-6)
    # the outline's precision is a floor under the scatter
    floor = axis_uncertainty(u, 0.01 * u, 40.0, precision_mm=0.1)
    assert floor == pytest.approx(np.degrees(0.1 / np.sqrt(np.sum((u - u.mean()) ** 2))), rel=1e-6)


def _crop(pixels, h, keep):
    return DXAImage.from_array(pixels[:keep], spacing_mm=h, intensity="areal_bmd_g_cm2", scan_type="hip")


def _angle_flag(g):
    return next(f for f in flag_segmentation(g).flags if f.code == "angle_uncertain")


@pytest.mark.parametrize("seed, side", [(3001, "left"), (3002, "right"), (11, "left"), (12, "right"),
                                        (13, "left"), (14, "right")])
def test_clean_full_length_phantoms_are_confident_and_crops_keep_the_angle(seed, side):
    """A straight phantom shaft: the full field raises no flag; cropped, the angle stays within 2 deg of
    the truth and the uncertainty does not shrink."""
    rng = np.random.default_rng(seed)
    p = (sample_hip_params(rng, neck_width_mm=26.0, lt_distance_mm=30.0, lt_size_mm=7.5) if seed > 3000
         else sample_hip_params(rng))
    ph = make_hip_phantom(p, seed=seed, side=side)
    px, h = ph.image.pixels, ph.image.spacing_mm
    truth = ph.truth["neck_shaft_angle_deg"]
    unc = []
    for crop_mm in (0.0, 18.0):
        g = segment_femur(_crop(px, h, px.shape[0] - int(crop_mm / h)))
        assert g, (crop_mm, g.reason)
        assert abs(g.neck_shaft_angle_deg - truth) <= 2.0
        unc.append(g.neck_shaft_angle_uncertainty_deg)
        if crop_mm == 0.0:
            assert not _angle_flag(g).raised, g.neck_shaft_angle_uncertainty_deg
            assert not any("angle uncertain" in w for w in g.warnings)
    assert unc[0] < UNCERTAIN_ANGLE_DEG <= 2.0 * UNCERTAIN_ANGLE_DEG
    assert unc[0] <= unc[1]


def _bend(px, h, y0, radius_mm, sign):
    """The image warped so that the femur below row ``y0`` follows a circular arc of ``radius_mm`` (mm).

    A column shift of ``sign * dy^2 / (2 R)`` for ``dy`` mm below ``y0``: the parabola osculating the arc
    (curvature 1/R, tangent continuous at ``y0``; its slope stays under 0.25 over the field, where the two
    differ by under 3 %).
    """
    rows, cols = px.shape
    yy, xx = np.mgrid[0:rows, 0:cols].astype(float)
    dy = np.clip(yy - y0, 0.0, None) * h
    return ndimage.map_coordinates(px, [yy, xx - sign * dy**2 / (2.0 * radius_mm) / h], order=1, mode="nearest")


@functools.lru_cache(maxsize=None)
def _bent_phantom(seed, side, radius_mm, sign):
    """(bent image, spacing mm, the full field's angle deg): bent from 20 mm below the axes' intersection."""
    p = sample_hip_params(np.random.default_rng(seed), neck_width_mm=26.0, lt_distance_mm=30.0, lt_size_mm=7.5)
    ph = make_hip_phantom(p, seed=seed, side=side)
    px, h = ph.image.pixels, ph.image.spacing_mm
    ref = segment_femur(ph.image)
    y0 = float(np.asarray(ref.neck_axis_px)[1][1]) + 20.0 / h
    bent = _bend(px, h, y0, radius_mm, sign)
    full = segment_femur(_crop(bent, h, bent.shape[0]))
    assert full, full.reason
    return bent, h, full.neck_shaft_angle_deg


@pytest.mark.parametrize("crop_mm", [12.0, 18.0, 24.0, 30.0])
@pytest.mark.parametrize("radius_mm", [200.0, 300.0])
@pytest.mark.parametrize("sign", [1, -1], ids=["bent-right", "bent-left"])
@pytest.mark.parametrize("seed, side", [(3001, "left"), (3002, "right")])
def test_a_bent_phantom_shaft_cropped_reports_its_angle_as_uncertain(seed, side, sign, radius_mm, crop_mm):
    """The truth is the full field's angle (its axis rests on the whole straight shaft, 32-35 mm).  A crop
    of ``c`` mm turns the axis by about (c / 2) / R (1-4 deg): a move beyond 2 deg raises the flag (with
    the warning), and the stated uncertainty covers the move.  (Before the fix, 3001-left bent left at
    R = 300 mm cropped by 30 mm moved 3.1 deg with 0.6 deg stated and no flag.)"""
    bent, h, truth = _bent_phantom(seed, side, radius_mm, sign)
    g = segment_femur(_crop(bent, h, bent.shape[0] - int(crop_mm / h)))
    assert g, g.reason
    err = g.neck_shaft_angle_deg - truth
    unc = g.neck_shaft_angle_uncertainty_deg
    if abs(err) > 2.0:
        assert _angle_flag(g).raised, (err, unc)
        assert any("angle uncertain" in w for w in g.warnings)
    assert abs(err) <= COVERAGE * unc, (err, unc)
    # the angle does move: the arc's tangent turns by (half the crop) / R between the stretches' middles
    assert abs(err) >= 0.4 * np.degrees(0.5 * crop_mm / radius_mm)


BONES = __import__("pathlib").Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bones"
REAL = (("LHDL_CT_femur_r", "LHDL_CT_pelvis_no_sacrum"), ("VAKHUM_CT_femur_r", None))


@pytest.mark.slow
@pytest.mark.skipif(not BONES.is_dir(), reason="../shared/data/bones is absent")
@pytest.mark.parametrize("bone", ["VAKHUM_CT_femur_r", "LHDL_CT_femur_r"])
def test_a_short_field_on_a_bent_real_shaft_reports_the_angle_as_uncertain(bone):
    """The CT femurs' shafts bend and taper: a field 12-30 mm shorter tilts VAKHUM's axis by 1.5-3.6 deg.
    Every crop that moves the angle by more than 2 deg from the full field raises ``angle_uncertain``."""
    from hipfrac_core.phantoms.stl_projection import project_hip

    pr = project_hip(BONES / f"{bone}.stl")
    px, h = pr.pixels, pr.spacing_mm
    full = segment_femur(_crop(px, h, px.shape[0]))
    assert full, full.reason
    rows = []
    for crop_mm in np.arange(3.0, 31.0, 3.0):
        g = segment_femur(_crop(px, h, px.shape[0] - int(crop_mm / h)))
        assert g, (crop_mm, g.reason)
        rows.append((crop_mm, g.neck_shaft_angle_deg - full.neck_shaft_angle_deg,
                     g.neck_shaft_angle_uncertainty_deg, _angle_flag(g).raised))
    assert all(raised for _, err, _, raised in rows if abs(err) > 2.0), rows


@pytest.mark.slow
@pytest.mark.skipif(not BONES.is_dir(), reason="../shared/data/bones is absent")
@pytest.mark.parametrize("femur, pelvis", REAL)
@pytest.mark.parametrize("seed, extra_rotation_deg", [(0, 0.0), (1, 8.0), (2, -8.0)])
def test_full_length_real_fields_are_not_flagged(femur, pelvis, seed, extra_rotation_deg):
    """The CT femurs projected in full-length fields (clinical rotation and 8 deg either side): the angle is
    the field's own, no ``angle_uncertain`` (it fired on LHDL's 27 mm of straight shaft before)."""
    from hipfrac_core.phantoms.stl_projection import project_hip

    pel = BONES / f"{pelvis}.stl" if pelvis else None
    pr = project_hip(BONES / f"{femur}.stl", pel, seed=seed)
    if extra_rotation_deg:
        pr = project_hip(BONES / f"{femur}.stl", pel, seed=seed, internal_rotation_deg=pr.rotation_deg + extra_rotation_deg)
    g = segment_femur(_crop(pr.pixels, pr.spacing_mm, pr.pixels.shape[0]))
    assert g, g.reason
    assert not _angle_flag(g).raised, g.neck_shaft_angle_uncertainty_deg
