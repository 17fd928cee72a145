"""Measurement uncertainty of the ensemble median."""
import numpy as np
import pytest

from hipfrac_core.ensemble.uncertainty import ABMD_CV, measurement_uncertainty
from hipfrac_core.errors import InputError


@pytest.fixture(scope="module")
def unc(demo_assessment):
    return measurement_uncertainty(demo_assessment, n=16, seed=0, factors=("stt", "abmd"))


def test_abmd_error_scales_the_fri_by_the_modulus_law(unc, demo_assessment):
    # aBMD x (1 + e) scales E and the yield stress (eps_y E) by (1 + e)^1.49 everywhere; with force loads
    # the stresses do not change, so every member's FRI, and the median, scales by (1 + e)^-1.49 (Eq. 5.8).
    # The demo's hip image is calibrated, so the variant is the image itself scaled (a reported aBMD does
    # not rescale a calibrated image) and is segmented again: its sub-pixel edge fits and the mesh built
    # on them move the FRIs (measured up to 1.2e-3 relative with the 2026-12 library versions, 1e-4
    # before), so the tolerance is set by what the test must tell apart, not by that noise: the law's
    # effect is 2.2 % at 1.5 % CV and an exponent of 1 instead of 1.49 would miss by 0.7 %, so 2e-3
    # (under a third of that gap) still fails a wrong exponent.
    assert demo_assessment.fe["subject_specific"].clipped_elements == 0
    for side, sgn in (("minus", -1), ("plus", 1)):
        for case, by_roi in unc.medians["abmd"][side].items():
            for roi, m in by_roi.items():
                assert m == pytest.approx(unc.baseline[case][roi] * (1 + sgn * ABMD_CV) ** -1.49, rel=2e-3)


def test_thinner_soft_tissue_raises_the_fri(unc):
    # Tables 4.1/4.2: K falls with STT, so a thinner STT gives a stiffer hip and a larger peak force
    for case in unc.baseline:
        assert unc.medians["stt"]["minus"][case]["neck"] > unc.baseline[case]["neck"] > \
            unc.medians["stt"]["plus"][case]["neck"]
    d = unc.to_dict()
    assert d["errors"]["stt_m"] == 0.003  # whole-body DXA STT of the demo patient
    assert d["factors"]["stt"]["minus"]["subject_specific"]["neck"]["delta"] > 0


def test_unknown_factor_is_refused(demo_assessment):
    with pytest.raises(InputError, match="unknown uncertainty factors"):
        measurement_uncertainty(demo_assessment, n=8, factors=("wind",))


@pytest.mark.slow
def test_geometry_factors_run(demo_assessment):
    u = measurement_uncertainty(demo_assessment, n=16, seed=0, factors=("head_circle", "pixel_spacing"))
    for f in ("head_circle", "pixel_spacing"):
        for side in ("minus", "plus"):
            m = u.medians[f][side]["subject_specific"]["neck"]
            assert np.isfinite(m) and m != u.baseline["subject_specific"]["neck"]
