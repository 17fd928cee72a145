"""Body constructors: thesis subjects (Table 6.1), de Leva 1996, JSON; parameter errors."""
import json

import pytest

from hipfrac_core.body.segments import (
    REFERENCE_SUBJECTS,
    BodyParameterError,
    BodySegments,
    Segment,
    default_stt_m,
    from_de_leva,
    thesis_subject,
)


def test_thesis_subjects_table_6_1():
    b = thesis_subject("thesis-2")
    assert (b.shank.length_m, b.thigh.mass_kg, b.trunk.com_m, b.trunk.inertia_kg_m2) == (0.427708, 18.90323, 0.365823, 2.194685)
    for name in REFERENCE_SUBJECTS:
        s = thesis_subject(name)
        # the thesis's links add up to body height within 2 cm (ankle at floor level)
        assert s.shank.length_m + s.thigh.length_m + s.trunk.length_m == pytest.approx(s.height_m, abs=0.021)
        assert any("assumed" in n for n in s.notes)
    assert thesis_subject("thesis-1", stt_m=0.03, hip_width_m=0.35).stt_m == 0.03


def test_json_roundtrip(tmp_path):
    b = thesis_subject("thesis-3")
    p = tmp_path / "b.json"
    p.write_text(json.dumps(b.to_dict()))
    b2 = BodySegments.from_json(p)
    assert b2.to_dict() == b.to_dict()


@pytest.mark.parametrize("sex,hat", [("male", 0.6028), ("female", 0.5823)])
def test_de_leva_mass_fractions(sex, hat):
    b = from_de_leva(sex=sex, height_m=1.70, mass_kg=70.0)
    assert b.trunk.mass_kg / 70.0 == pytest.approx(hat, abs=1e-4)  # errata: HAT ~60.3 % / 58.2 %
    thigh = 0.1416 if sex == "male" else 0.1478
    assert b.thigh.mass_kg == pytest.approx(2 * thigh * 70.0)
    assert b.shank.length_m + b.thigh.length_m + b.trunk.length_m == pytest.approx(1.70)
    # distal convention: de Leva's CoM from the knee (0.4459 male) -> l' from the ankle
    c = 0.4459 if sex == "male" else 0.4416
    assert b.shank.com_m == pytest.approx((1 - c) * b.shank.length_m)
    # HAT centre of mass and radius of gyration in the range of Table 6.1 (0.41-0.42 l3, 0.25-0.27 l3)
    assert 0.38 < b.trunk.com_ratio < 0.48
    assert 0.2 < b.trunk.radius_of_gyration_m / b.trunk.length_m < 0.33


def test_de_leva_scales_with_mass_and_height():
    a = from_de_leva(sex="female", height_m=1.6, mass_kg=60.0)
    b = from_de_leva(sex="female", height_m=1.6, mass_kg=90.0)
    assert b.trunk.inertia_kg_m2 / a.trunk.inertia_kg_m2 == pytest.approx(1.5)
    c = from_de_leva(sex="female", height_m=1.8, mass_kg=60.0)
    assert c.thigh.inertia_kg_m2 / a.thigh.inertia_kg_m2 == pytest.approx((1.8 / 1.6) ** 2)


def test_default_stt_follows_thesis_group_means():
    # Tables 6.4/6.5: STT grows with BMI, women thicker at the same BMI in the normal range
    thin = default_stt_m(sex="female", mass_kg=45.0, height_m=1.6)
    obese = default_stt_m(sex="female", mass_kg=95.0, height_m=1.6)
    assert 0.015 < thin < 0.035 and 0.06 < obese < 0.09


def test_bad_parameters_name_value_and_range():
    with pytest.raises(BodyParameterError, match=r"thigh.mass_kg = -2.0 is outside the valid range \(0, 500\)"):
        Segment(length_m=0.4, mass_kg=-2.0, com_m=0.2, inertia_kg_m2=0.3, name="thigh")
    with pytest.raises(BodyParameterError, match=r"shank.com_m = 0.5 is outside the valid range \(0, 0.43\)"):
        Segment(length_m=0.43, mass_kg=8.0, com_m=0.5, inertia_kg_m2=0.1, name="shank")
    with pytest.raises(BodyParameterError, match="sex = 'other' is not one of 'female', 'male'"):
        from_de_leva(sex="other", height_m=1.7, mass_kg=70)
    with pytest.raises(BodyParameterError, match=r"height_m = 3.1 is outside the valid range \[0.5, 2.5\]"):
        from_de_leva(sex="male", height_m=3.1, mass_kg=70)
    with pytest.raises(BodyParameterError, match="subject = 'thesis-9' is not one of"):
        thesis_subject("thesis-9")


@pytest.mark.parametrize("key", ["height_m", "mass_kg"])
def test_body_level_accepts_exactly_what_patient_accepts(key):
    # one range table (hipfrac_core.limits): closed intervals, the same at the patient and the body level
    import math

    from hipfrac_core.errors import InputError
    from hipfrac_core.limits import RANGES
    from hipfrac_core.patient import Patient

    r = RANGES[key]
    base = {"height_m": 1.6, "mass_kg": 62.0}
    for v in (r.lo, r.hi):
        Patient(hip=None, sex="female", **{**base, key: v})
        b = from_de_leva(sex="female", **{**base, key: v})
        assert getattr(b, key) == v
        BodySegments(shank=b.shank, thigh=b.thigh, trunk=b.trunk, sex="female", hip_width_m=b.hip_width_m,
                     stt_m=b.stt_m, **{**base, key: v})
    for v in (math.nextafter(r.lo, -math.inf), math.nextafter(r.hi, math.inf)):
        with pytest.raises(InputError):
            Patient(hip=None, sex="female", **{**base, key: v})
        with pytest.raises(BodyParameterError, match=rf"{key} = .* is outside the valid range \[{r.lo:g}, {r.hi:g}\]"):
            from_de_leva(sex="female", **{**base, key: v})
