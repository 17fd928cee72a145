"""What a review decision implies: the automatic segmentation's quantities, or those under its corrections."""
from __future__ import annotations

import pytest

from hipfrac_core.errors import HipfracError, InputError
from hipfrac_core.phantoms.hip import make_hip_phantom
from hipfrac_core.pipeline import segment_stage
from hipfrac_core.qa.measure import QUANTITIES, REFERENCE_LOAD, reference_load_dict, review_measurements


@pytest.fixture(scope="module")
def hip():
    return make_hip_phantom(seed=22, spacing_mm=0.5).image


def test_accept_measures_the_automatic_segmentation(hip):
    geo = segment_stage(hip)
    got = review_measurements(hip)
    assert tuple(got) == QUANTITIES
    assert got["head_center_x_mm"] == pytest.approx(geo.head_center_mm[0])
    assert got["head_center_y_mm"] == pytest.approx(geo.head_center_mm[1])
    assert got["head_radius_mm"] == pytest.approx(geo.head_radius_mm)
    assert got["neck_width_mm"] == pytest.approx(geo.neck_width_mm)
    assert got["neck_shaft_angle_deg"] == pytest.approx(geo.neck_shaft_angle_deg)
    assert 0 < got["neck_fri"] < 5
    assert review_measurements(hip, None) == got  # deterministic: two accepts agree exactly


def test_a_head_circle_correction_moves_the_head_and_changes_the_fri(hip):
    auto = review_measurements(hip)
    x, y = auto["head_center_x_mm"] / 0.5, auto["head_center_y_mm"] / 0.5
    r = auto["head_radius_mm"] / 0.5
    moved = review_measurements(hip, {"head_circle": [x + 4.0, y, r + 3.0]})
    assert moved["head_center_x_mm"] == pytest.approx(auto["head_center_x_mm"] + 2.0)
    assert moved["head_center_y_mm"] == pytest.approx(auto["head_center_y_mm"])
    assert moved["head_radius_mm"] == pytest.approx(auto["head_radius_mm"] + 1.5)
    assert moved["neck_fri"] != pytest.approx(auto["neck_fri"], rel=1e-6)


def test_a_path_is_read_like_the_image(hip, tmp_path):
    from hipfrac_core.phantoms.io import write_dicom

    path = write_dicom(hip, tmp_path / "hip.dcm", patient_id="MEASURE-1")
    geo = segment_stage(hip)
    circle = {"head_circle": [*(v + 2.0 for v in geo.head_center_px), geo.head_radius_px + 1.0]}
    assert review_measurements(path, circle) == pytest.approx(review_measurements(hip, circle), rel=1e-3)  # DICOM stores 16-bit pixels


def test_an_uncalibrated_image_has_no_fri_unless_an_abmd_is_given(hip):
    raw = hip.replace(intensity="relative")
    assert "neck_fri" not in review_measurements(raw)
    assert review_measurements(raw, neck_abmd_g_cm2=0.7)["neck_fri"] > 0


def test_the_reference_load_is_one_stated_fixed_head_load():
    d = reference_load_dict()
    assert d["case"] == "fixed-head" and d["joint_force_N"] is None
    assert d["impact_force_N"] == pytest.approx(REFERENCE_LOAD.impact_force_n) and 3000 < d["impact_force_N"] < 6000
    assert "70 kg" in d["source"] and d["reference_body"] == {"mass_kg": 70.0, "height_m": 1.60}


@pytest.mark.parametrize("bad", [[1, 2, 3], {"head_circel": [1, 2, 3]}])
def test_values_that_are_not_corrections_are_refused(hip, bad):
    with pytest.raises(InputError):
        review_measurements(hip, bad)


def test_a_correction_that_breaks_the_segmentation_is_a_refusal(hip):
    with pytest.raises(HipfracError):
        review_measurements(hip, {"head_circle": [2.0, 2.0, 1.0]})
