"""Material assignment (Section 5.3) and calibration of the aBMD map."""
from __future__ import annotations

import functools
import os
import re
import sys

import numpy as np
import pytest

from hipfrac_core.femur import material
from hipfrac_core.femur.calibration import CalibrationError, abmd_map, calibrate, neck_pixels
from hipfrac_core.imaging.image import DXAImage

sys.path.insert(0, os.path.dirname(__file__))
from fe_fixtures import femur_like  # noqa: E402


@functools.lru_cache(maxsize=None)
def fixture(calibrated=True):
    return femur_like(calibrated=calibrated)


def test_morgan_modulus_eq_5_8():
    rho = np.array([0.1, 0.5, 1.0, 1.8])
    E = material.youngs_modulus_pa(rho)
    np.testing.assert_allclose(E, 6850e6 * rho**1.49)
    # power law: doubling density multiplies E by 2^1.49
    assert material.youngs_modulus_pa(0.6) / material.youngs_modulus_pa(0.3) == pytest.approx(2**1.49)


def test_yield_laws_are_named_sourced_and_swappable():
    rho = np.array([0.2, 0.4])
    strain_law = material.get_yield_law("morgan-yield-strain")
    np.testing.assert_allclose(strain_law.sigma_y_pa(rho), 0.0085 * material.youngs_modulus_pa(rho))
    power = material.get_yield_law("keller-power")
    np.testing.assert_allclose(power.sigma_y_pa(rho), 137e6 * rho**1.88)
    custom = material.PowerLawYield("mine", "test", a_mpa=50.0, b=2.0)
    assert material.get_yield_law(custom) is custom
    for law in material.YIELD_LAWS.values():
        assert "19" in law.source or "20" in law.source  # a dated citation
    with pytest.raises(ValueError, match="unknown yield law 'x'"):
        material.get_yield_law("x")


def test_thickness_rules():
    assert material.femur_thickness_m(0.03) == pytest.approx(np.pi / 4 * 0.03)
    assert material.femur_thickness_m(0.03, "neck-width") == pytest.approx(0.03)
    with pytest.raises(ValueError, match="positive length"):
        material.femur_thickness_m(-1.0)


def test_element_abmd_is_exact_mean_of_a_linear_map_and_floors_bad_values():
    yy, xx = np.mgrid[0:50, 0:60].astype(float)
    values = 0.2 + 0.01 * xx + 0.005 * yy
    s = 0.5  # mm per pixel
    nodes = np.array([[3, 4], [20, 6], [9, 30], [40, 40], [45, 42], [41, 47]], float) * s * 1e-3
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    a, n = material.element_abmd(values, nodes, tris, spacing_mm=s)
    cpx = nodes[tris].mean(1) * 1e3 / s
    np.testing.assert_allclose(a, 0.2 + 0.01 * cpx[:, 0] + 0.005 * cpx[:, 1], rtol=1e-12)
    assert n == 0
    bad = values.copy()
    bad[35:50, 35:50] = -0.3
    bad[0:10, 0:10] = np.nan
    a, n = material.element_abmd(bad, nodes, tris, spacing_mm=s)
    assert n == 2 and np.all(a == material.ABMD_FLOOR_G_CM2)


def test_calibrated_image_needs_nothing():
    img, g = fixture()
    cal = calibrate(img, g)
    assert cal.method == "calibrated-image" and cal.slope == 1.0
    np.testing.assert_array_equal(abmd_map(img, g).values_g_cm2, img.pixels)


def test_uncalibrated_image_is_refused_with_what_to_provide():
    img, g = fixture(calibrated=False)
    with pytest.raises(CalibrationError, match=r"not calibrated .*neck aBMD.*linear calibration") as e:
        calibrate(img, g)
    # in words: no Python names, assignments or command-line flags (the CLI adds its own, see test_cli_errors)
    assert not re.search(r"\w_\w|=|--|\(slope, intercept\)|'relative'", str(e.value))


def test_neck_abmd_scaling_reproduces_the_reported_neck_value():
    img, g = fixture(calibrated=False)
    m = abmd_map(img, g, neck_abmd_g_cm2=0.65)
    assert m.calibration.method == "neck-abmd" and "0.65" in m.calibration.description
    assert m.values_g_cm2[neck_pixels(g)].mean() == pytest.approx(0.65, rel=1e-12)
    # and it recovers the true calibration of the fixture (pixels = 1000 aBMD)
    true_img, _ = fixture()
    m2 = abmd_map(img, g, neck_abmd_g_cm2=float(true_img.pixels[neck_pixels(g)].mean()))
    np.testing.assert_allclose(m2.values_g_cm2, true_img.pixels, rtol=1e-9, atol=1e-12)


def test_linear_calibration_and_conflicts():
    img, g = fixture(calibrated=False)
    m = abmd_map(img, g, calibration=(0.001, 0.0))
    np.testing.assert_allclose(m.values_g_cm2, fixture()[0].pixels, atol=1e-12)
    assert m.calibration.method == "linear"
    with pytest.raises(CalibrationError, match="not both"):
        calibrate(img, g, calibration=(1.0, 0.0), neck_abmd_g_cm2=0.7)
    with pytest.raises(CalibrationError, match="slope must be positive"):
        calibrate(img, g, calibration=(-1.0, 0.0))
    with pytest.raises(CalibrationError, match=r"\(slope, intercept\)"):
        calibrate(img, g, calibration="abc")
    with pytest.raises(CalibrationError, match="between 0.05 and 3"):
        calibrate(img, g, neck_abmd_g_cm2=70.0)


def test_explicit_choice_overrides_calibrated_image():
    img, g = fixture()
    doubled = DXAImage.from_array(img.pixels * 2, spacing_mm=img.spacing_mm, intensity="areal_bmd_g_cm2")
    m = abmd_map(doubled, g, neck_abmd_g_cm2=g.neck_abmd_g_cm2)
    np.testing.assert_allclose(m.values_g_cm2, img.pixels, rtol=1e-9, atol=1e-12)


def test_boundary_errors_name_units():
    with pytest.raises(ValueError, match=r"non-negative vBMD in g/cm\^3; got 1 value\(s\) negative or NaN, e.g. -0.5"):
        material.youngs_modulus_pa(np.array([0.3, -0.5]))
    from hipfrac_core.femur.analysis import run_femur_fe

    img, g = femur_like()
    with pytest.raises(ValueError, match="thickness_m must be a femur thickness in m between 0.005 and 0.1, got 25"):
        run_femur_fe(img, g, impact_force_n=3000.0, case="fixed-head", thickness_m=25)
