"""Issue 3 acceptance: body_from_whole_body against the phantom's exact ground truth."""
from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from hipfrac_core.body.from_dxa import body_from_whole_body, correlation_constant
from hipfrac_core.imaging import load_image
from hipfrac_core.phantoms.whole_body import make_whole_body_phantom

# BMI about 16-40, both sexes, a spread of heights; modest size (2.4 mm total-body pixels)
CASES = [
    ("female", 1.55, 38.5, 11),   # BMI 16.0
    ("female", 1.62, 62.0, 12),   # 23.6
    ("female", 1.58, 99.0, 13),   # 39.7
    ("male", 1.85, 56.0, 14),     # 16.4
    ("male", 1.75, 80.0, 15),     # 26.1
    ("male", 1.70, 115.0, 16),    # 39.8
]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}-{c[1]}m-{c[2]}kg")
def case(request):
    sex, h, w, seed = request.param
    # segment mass fractions scattered around de Leva's (SD 8 %): proportions alone cannot pass
    ph = make_whole_body_phantom(sex=sex, height_m=h, mass_kg=w, seed=seed, mass_variation=0.08)
    est = body_from_whole_body(ph.image, sex=sex, height_m=h, mass_kg=w)
    return ph, est


def test_estimate_succeeds(case):
    ph, est = case
    assert est, est.reason
    assert est.body.source == "whole-body DXA" and est.body.sex == ph.truth["sex"]


@pytest.mark.parametrize("link", ["shank", "thigh", "trunk"])
def test_masses_within_3_percent(case, link):
    ph, est = case
    assert est.segment_table[link]["mass_kg"] == pytest.approx(ph.truth["links"][link]["mass_kg"], rel=0.03)
    assert getattr(est.body, link).mass_kg == est.segment_table[link]["mass_kg"]


@pytest.mark.parametrize("link", ["shank", "thigh", "trunk"])
def test_centres_of_mass_within_10_mm(case, link):
    ph, est = case
    assert est.segment_table[link]["com_m"] == pytest.approx(ph.truth["links"][link]["com_m"], abs=0.010)


@pytest.mark.parametrize("link", ["shank", "thigh", "trunk"])
def test_inertias_within_10_percent(case, link):
    ph, est = case
    t, e = ph.truth["links"][link], est.segment_table[link]
    assert e["inertia_kg_m2"] == pytest.approx(t["inertia_kg_m2"], rel=0.10)
    assert e["inertia_distal_kg_m2"] == pytest.approx(t["inertia_distal_kg_m2"], rel=0.10)


def test_lengths_within_1_cm(case):
    ph, est = case
    for link in ("shank", "thigh", "trunk"):
        assert est.segment_table[link]["length_m"] == pytest.approx(ph.truth["links"][link]["length_m"], abs=0.01)


def test_stt_within_3_mm_and_hip_width_within_5_mm(case):
    ph, est = case
    assert est.body.stt_m == pytest.approx(ph.truth["stt_m"], abs=0.003)
    assert est.body.hip_width_m == pytest.approx(ph.truth["hip_width_m"], abs=0.005)


def test_joint_landmarks_near_truth(case):
    ph, est = case
    sp = ph.image.spacing_mm
    for k in ("left_knee", "right_knee", "left_hip", "right_hip", "head_top", "sole"):
        err_mm = np.hypot(*np.subtract(est.landmarks_px[k], ph.truth["landmarks_px"][k])) * sp
        assert err_mm < 6.0, (k, err_mm)


def test_phantom_masses_are_not_de_leva_proportions():
    # the acceptance cases would catch an estimator that ignored the image
    from hipfrac_core.phantoms.whole_body import DE_LEVA_MASS_FRACTIONS as F

    off = []
    for sex, h, w, seed in CASES:
        ph = make_whole_body_phantom(sex=sex, height_m=h, mass_kg=w, seed=seed, mass_variation=0.08, spacing_mm=4.0)
        si = int(sex == "male")
        de_leva_thigh = 2 * F["thigh"][si] * w
        de_leva_shank = 2 * (F["shank"][si] + F["foot"][si]) * w
        off.append(max(abs(ph.truth["links"]["thigh"]["mass_kg"] / de_leva_thigh - 1),
                       abs(ph.truth["links"]["shank"]["mass_kg"] / de_leva_shank - 1)))
    assert sum(o > 0.03 for o in off) >= 3, off


def test_mass_is_independent_of_intensity_scale():
    ph = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=70, seed=21)
    a = body_from_whole_body(ph.image, sex="female", height_m=1.6, mass_kg=70)
    b = body_from_whole_body(ph.image.replace(pixels=ph.image.pixels * 123.4), sex="female", height_m=1.6, mass_kg=70)
    # 8-bit JPEG export, as clinics often provide (Section 6.1)
    p = ph.image.pixels
    a8 = np.clip(np.rint(p / p.max() * 255), 0, 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(a8).save(buf, format="JPEG", quality=90)
    c = body_from_whole_body(load_image(buf.getvalue(), filename="wb.jpg", spacing_mm=ph.image.spacing_mm),
                             sex="female", height_m=1.6, mass_kg=70)
    assert a and b and c
    for link in ("shank", "thigh", "trunk"):
        m = a.segment_table[link]["mass_kg"]
        assert b.segment_table[link]["mass_kg"] == pytest.approx(m, rel=1e-9)
        assert c.segment_table[link]["mass_kg"] == pytest.approx(m, rel=0.01)


def test_correlation_constant_eq_4_1():
    p = np.array([[0.0, 2.0], [3.0, 5.0]])
    cc = correlation_constant(50.0, p)
    assert cc == 5.0 and (cc * p).sum() == pytest.approx(50.0)  # Eq. 4.2 pixel masses add up to W
    with pytest.raises(ValueError, match="sum to zero"):
        correlation_constant(50.0, np.zeros(3))


def test_landmark_overrides_move_the_cuts():
    ph = make_whole_body_phantom(sex="male", height_m=1.75, mass_kg=75, seed=31)
    auto = body_from_whole_body(ph.image, sex="male", height_m=1.75, mass_kg=75)
    true_lm = {k: ph.truth["landmarks_px"][k] for k in ("left_hip", "right_hip", "left_knee", "right_knee")}
    given = body_from_whole_body(ph.image, sex="male", height_m=1.75, mass_kg=75, landmarks=true_lm)
    assert given.details["overridden_landmarks"] == sorted(true_lm)
    for k, v in true_lm.items():
        assert given.landmarks_px[k] == pytest.approx(tuple(v))
    # with the true joint centres the thigh mass is at least as good as the automatic one
    t = ph.truth["links"]["thigh"]["mass_kg"]
    assert abs(given.body.thigh.mass_kg - t) <= abs(auto.body.thigh.mass_kg - t) + 0.02
    # moving both knees 2 cm towards the feet moves leg mass from shank to thigh
    lower = {k: (v[0], v[1] + 20.0 / ph.image.spacing_mm) for k, v in true_lm.items() if "knee" in k}
    moved = body_from_whole_body(ph.image, sex="male", height_m=1.75, mass_kg=75, landmarks={**true_lm, **lower})
    assert moved.body.thigh.mass_kg > given.body.thigh.mass_kg
    assert moved.body.shank.mass_kg < given.body.shank.mass_kg
    assert moved.body.thigh.mass_kg + moved.body.shank.mass_kg == pytest.approx(
        given.body.thigh.mass_kg + given.body.shank.mass_kg, rel=1e-9)


def test_bad_override_name():
    ph = make_whole_body_phantom(sex="male", height_m=1.75, mass_kg=75, seed=31, spacing_mm=4.0)
    with pytest.raises(ValueError, match="unknown landmark 'elbow'"):
        body_from_whole_body(ph.image, sex="male", height_m=1.75, mass_kg=75, landmarks={"elbow": (1, 2)})


def test_failure_is_falsy_with_reason():
    from hipfrac_core.imaging import DXAImage

    blank = DXAImage.from_array(np.zeros((400, 150)), spacing_mm=2.4, scan_type="whole_body")
    est = body_from_whole_body(blank, sex="female", height_m=1.6, mass_kg=60)
    assert not est and "no body outline" in est.reason and est.body is None
    # a hip scan is not a whole body: a blob without legs
    yy, xx = np.mgrid[0:400, 0:150]
    blob = DXAImage.from_array(np.exp(-((xx - 75) ** 2 + (yy - 200) ** 2) / 2000.0) * 100, spacing_mm=2.4)
    est = body_from_whole_body(blob, sex="female", height_m=1.6, mass_kg=60)
    assert not est and est.reason and est.to_dict()["ok"] is False


def test_height_and_mass_ranges_are_the_patients():
    # closed intervals of hipfrac_core.limits.RANGES: the bounds pass the check, the next float does not
    import math

    from hipfrac_core.errors import BodyParameterError
    from hipfrac_core.imaging import DXAImage
    from hipfrac_core.limits import RANGES

    blank = DXAImage.from_array(np.zeros((400, 150)), spacing_mm=2.4, scan_type="whole_body")
    for key in ("height_m", "mass_kg"):
        r = RANGES[key]
        for v in (r.lo, r.hi):
            est = body_from_whole_body(blank, sex="female", **{"height_m": 1.6, "mass_kg": 60.0, key: v})
            assert not est and "no body outline" in est.reason  # got past the range check
        for v in (math.nextafter(r.lo, -math.inf), math.nextafter(r.hi, math.inf), True, "60"):
            h, m = RANGES["height_m"], RANGES["mass_kg"]
            with pytest.raises(BodyParameterError, match=rf"height_m must be in \[{h.lo:g}, {h.hi:g}\] m and "
                                                         rf"mass_kg in \[{m.lo:g}, {m.hi:g}\] kg"):
                body_from_whole_body(blank, sex="female", **{"height_m": 1.6, "mass_kg": 60.0, key: v})


def test_upside_down_and_hip_scans_are_refused():
    ph = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=60, seed=3, spacing_mm=4.0)
    est = body_from_whole_body(ph.image.replace(pixels=ph.image.pixels[::-1]), sex="female", height_m=1.6,
                               mass_kg=60)
    assert not est and "head seems to be at the bottom" in est.reason
    est = body_from_whole_body(ph.image.replace(scan_type="hip"), sex="female", height_m=1.6, mass_kg=60)
    assert not est and "expected a whole-body scan" in est.reason


def test_mirror_image_swaps_sides_only():
    ph = make_whole_body_phantom(sex="male", height_m=1.8, mass_kg=85, seed=8)
    a = body_from_whole_body(ph.image, sex="male", height_m=1.8, mass_kg=85)
    b = body_from_whole_body(ph.image.replace(pixels=ph.image.pixels[:, ::-1]), sex="male", height_m=1.8, mass_kg=85)
    assert a and b
    for link in ("shank", "thigh", "trunk"):
        assert b.segment_table[link]["mass_kg"] == pytest.approx(a.segment_table[link]["mass_kg"], rel=0.01)
    assert b.body.stt_m == pytest.approx(a.body.stt_m, abs=0.002)


@pytest.mark.parametrize("spacing_mm", [1.6, 3.6])
def test_other_pixel_spacings(spacing_mm):
    # Hologic-like finer and coarser total-body pixels: same acceptance bounds
    ph = make_whole_body_phantom(sex="female", height_m=1.66, mass_kg=72, seed=41, spacing_mm=spacing_mm)
    est = body_from_whole_body(ph.image, sex="female", height_m=1.66, mass_kg=72)
    assert est, est.reason
    for link in ("shank", "thigh", "trunk"):
        t, e = ph.truth["links"][link], est.segment_table[link]
        assert e["mass_kg"] == pytest.approx(t["mass_kg"], rel=0.03)
        assert e["com_m"] == pytest.approx(t["com_m"], abs=0.010)
        assert e["inertia_kg_m2"] == pytest.approx(t["inertia_kg_m2"], rel=0.10)
    assert est.body.stt_m == pytest.approx(ph.truth["stt_m"], abs=0.003)
    assert est.body.hip_width_m == pytest.approx(ph.truth["hip_width_m"], abs=0.005)


@pytest.mark.parametrize("sex, h, w", [("male", 1.82, 115.0), ("female", 1.52, 41.0)])
def test_three_times_the_noise(sex, h, w):
    ph = make_whole_body_phantom(sex=sex, height_m=h, mass_kg=w, seed=51, noise=0.03, mass_variation=0.08,
                                 spacing_mm=3.0)
    est = body_from_whole_body(ph.image, sex=sex, height_m=h, mass_kg=w)
    assert est, est.reason
    for link in ("shank", "thigh", "trunk"):
        assert est.segment_table[link]["mass_kg"] == pytest.approx(ph.truth["links"][link]["mass_kg"], rel=0.03)
    assert est.body.stt_m == pytest.approx(ph.truth["stt_m"], abs=0.003)
    assert est.body.hip_width_m == pytest.approx(ph.truth["hip_width_m"], abs=0.005)
