"""The whole-body phantom: its ground truth is what its density map says, and it behaves like a body."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hipfrac_core.body.link_moments import link_parameters
from hipfrac_core.imaging import load_image
from hipfrac_core.phantoms.io import write_dicom, write_png, write_truth_json
from hipfrac_core.phantoms.whole_body import (
    _LINK_MEMBERS,
    DE_LEVA_MASS_FRACTIONS,
    _link_truth,
    make_whole_body_phantom,
)


@pytest.fixture(scope="module")
def ph():
    return make_whole_body_phantom(sex="female", height_m=1.60, mass_kg=62.0, seed=1)


def test_truth_is_exact_sums_of_the_density_map(ph):
    sp = ph.truth["spacing_mm"] * 1e-3
    mass_px = ph.density_kg_m2 * sp * sp
    assert mass_px.sum() == pytest.approx(62.0, rel=1e-12)
    names = ph.truth["label_names"]
    for link, members in _LINK_MEMBERS.items():
        sel = np.isin(ph.labels, [names.index(n) for n in members])
        assert ph.truth["links"][link]["mass_kg"] == pytest.approx(mass_px[sel].sum(), rel=1e-12)
    assert sum(d["mass_kg"] for d in ph.truth["segments"].values()) == pytest.approx(62.0, rel=1e-12)
    # every body pixel belongs to exactly one segment; background is empty
    assert np.all(ph.density_kg_m2[ph.labels == 0] == 0)


def test_segment_masses_follow_de_leva(ph):
    seg = ph.truth["segments"]
    # the joint-continuity ramp moves at most a few per cent between neighbours
    for name, (f_female, _) in DE_LEVA_MASS_FRACTIONS.items():
        got = sum(d["mass_kg"] for k, d in seg.items() if k == name or k.rsplit("_", 1)[0] == name)
        n_sides = 1 if name in ("head", "trunk") else 2
        assert got / 62.0 == pytest.approx(n_sides * f_female, rel=0.08), name


def test_links_are_physical(ph):
    H = 1.60
    links = ph.truth["links"]
    assert sum(links[k]["length_m"] for k in links) == pytest.approx(H, abs=0.01)  # Table 6.1: lengths add to height
    for name, d in links.items():
        assert 0 < d["com_m"] < d["length_m"], name
        k = math.sqrt(d["inertia_kg_m2"] / d["mass_kg"]) / d["length_m"]
        assert 0.15 < k < 0.6, (name, k)  # radius of gyration / length
        # parallel-axis theorem between the centroidal and the distal-end moments
        r2 = d["com_m"] ** 2 + d["com_offset_m"] ** 2
        assert d["inertia_distal_kg_m2"] == pytest.approx(d["inertia_kg_m2"] + d["mass_kg"] * r2, rel=1e-9)
    # Table 6.1 orders of magnitude for a 62 kg woman
    assert 6 < links["shank"]["mass_kg"] < 9 and 15 < links["thigh"]["mass_kg"] < 21
    assert 33 < links["trunk"]["mass_kg"] < 40


def test_image_signal_is_proportional_to_mass():
    a = make_whole_body_phantom(sex="male", height_m=1.75, mass_kg=70, seed=2, noise=0.0)
    b = make_whole_body_phantom(sex="male", height_m=1.75, mass_kg=91, seed=2, noise=0.0)
    # the blur conserves mass (zero border), so summed intensity / mass is a scanner constant
    ra = a.image.pixels.sum() / 70
    rb = b.image.pixels.sum() / 91
    assert ra == pytest.approx(rb, rel=1e-6)


def test_body_fat_thickens_trochanteric_soft_tissue_and_widens_hips():
    lean = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, body_fat=0.25, seed=0)
    fat = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, body_fat=0.45, seed=0)
    assert fat.truth["stt_m"] > lean.truth["stt_m"] + 0.01
    assert fat.truth["hip_width_m"] - lean.truth["hip_width_m"] == pytest.approx(
        2 * (fat.truth["stt_m"] - lean.truth["stt_m"]), rel=1e-9)
    heavy = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=100, seed=0)
    assert heavy.truth["stt_m"] > make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=45, seed=0).truth["stt_m"]


def test_men_have_thinner_trochanteric_soft_tissue_at_the_same_build():
    f = make_whole_body_phantom(sex="female", height_m=1.7, mass_kg=70, body_fat=0.3, seed=0)
    m = make_whole_body_phantom(sex="male", height_m=1.7, mass_kg=70, body_fat=0.3, seed=0)
    assert m.truth["stt_m"] < f.truth["stt_m"]


def test_seed_determinism_and_variation():
    a = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, seed=5, spacing_mm=4.0)
    b = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, seed=5, spacing_mm=4.0)
    c = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, seed=6, spacing_mm=4.0)
    assert np.array_equal(a.image.pixels, b.image.pixels)
    assert a.truth["links"]["thigh"]["length_m"] != c.truth["links"]["thigh"]["length_m"]


def test_truth_moments_are_the_closed_forms_of_a_rod_and_a_plate():
    # the phantom's own truth arithmetic (not the estimator's) against textbook moments
    n = 5000
    z = (np.arange(n) + 0.5) / n * 0.5
    d = _link_truth(np.full(n, 2.0 / n), np.zeros(n), z, (0.0, 0.0), (0.0, 0.5))
    assert d["mass_kg"] == pytest.approx(2.0) and d["com_m"] == pytest.approx(0.25)
    assert d["inertia_kg_m2"] == pytest.approx(2.0 * 0.25 / 12, rel=1e-6)  # m L^2 / 12 about the CoM
    assert d["inertia_distal_kg_m2"] == pytest.approx(2.0 * 0.25 / 3, rel=1e-6)  # m L^2 / 3 about the end
    assert d["inertia_across_axis_part_kg_m2"] < 1e-12
    # a square plate (side a) about its centre, normal to its plane: m a^2 / 6; a tilted link axis
    g = (np.arange(200) + 0.5) / 200 * 0.3
    X, Z = np.meshgrid(g, g)
    d = _link_truth(np.full(X.size, 1.0 / X.size), X.ravel(), Z.ravel(), (0.0, 0.0), (0.3, 0.3))
    assert d["inertia_kg_m2"] == pytest.approx(0.3**2 / 6, rel=1e-4)
    assert d["com_m"] == pytest.approx(0.15 * math.sqrt(2)) and d["com_offset_m"] < 1e-12


def test_truth_agrees_with_the_estimators_formula_on_the_true_pixels(ph):
    # two implementations of the same definitions (Eq. 4.3 per errata) agree on the phantom itself
    sp = ph.truth["spacing_mm"] * 1e-3
    rows, cols = ph.labels.shape
    jj, ii = np.meshgrid(np.arange(cols, dtype=float), np.arange(rows, dtype=float))
    names = ph.truth["label_names"]
    lm = ph.truth["landmarks_px"]
    to_m = lambda pt: (pt[0] * sp, -pt[1] * sp)  # noqa: E731
    sole = (0.5 * (lm["left_ankle"][0] + lm["right_ankle"][0]), lm["sole"][1])
    ends = {"shank": (sole, lm["knee"]), "thigh": (lm["knee"], lm["hip"]), "trunk": (lm["hip"], lm["head_top"])}
    for link, members in _LINK_MEMBERS.items():
        sel = np.isin(ph.labels, [names.index(n) for n in members])
        d = link_parameters(ph.density_kg_m2[sel] * sp * sp, jj[sel] * sp, -ii[sel] * sp,
                            to_m(ends[link][0]), to_m(ends[link][1]))
        t = ph.truth["links"][link]
        for key in ("mass_kg", "length_m", "com_m", "inertia_kg_m2", "inertia_distal_kg_m2",
                    "inertia_along_axis_part_kg_m2", "inertia_across_axis_part_kg_m2"):
            assert d[key] == pytest.approx(t[key], rel=1e-9, abs=1e-12), (link, key)


def test_truth_does_not_follow_a_wrong_estimator_formula(monkeypatch):
    # the printed Eq. (4.3) (moment about the distal end) used as the centroidal moment: the
    # estimate must then miss the truth, i.e. the truth is not computed by the estimator's code
    from hipfrac_core.body import from_dxa, link_moments

    right_formula = link_moments.link_parameters

    def distal_as_centroidal(*a):
        d = right_formula(*a)
        return {**d, "inertia_kg_m2": d["inertia_distal_kg_m2"]}

    ph = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, seed=2, spacing_mm=3.0)
    right = from_dxa.body_from_whole_body(ph.image, sex="female", height_m=1.6, mass_kg=62)
    monkeypatch.setattr(link_moments, "link_parameters", distal_as_centroidal)
    monkeypatch.setattr(from_dxa, "link_parameters", distal_as_centroidal)
    again = make_whole_body_phantom(sex="female", height_m=1.6, mass_kg=62, seed=2, spacing_mm=3.0)
    wrong = from_dxa.body_from_whole_body(ph.image, sex="female", height_m=1.6, mass_kg=62)
    for link in ("shank", "thigh", "trunk"):
        t = again.truth["links"][link]["inertia_kg_m2"]
        assert t == ph.truth["links"][link]["inertia_kg_m2"]
        assert right.segment_table[link]["inertia_kg_m2"] == pytest.approx(t, rel=0.10)
        assert abs(wrong.segment_table[link]["inertia_kg_m2"] / t - 1) > 0.5, link


def test_dicom_png_and_truth_round_trip(ph, tmp_path):
    p = write_dicom(ph.image, tmp_path / "wb.dcm", spacing_tag="ExposedArea", modality="CR")
    img = load_image(p)
    assert img.scan_type == "whole_body" and img.provenance.spacing_source == "ExposedArea"
    assert img.spacing_mm == pytest.approx(ph.image.spacing_mm, rel=2e-3)
    png = load_image(write_png(ph.image, tmp_path / "wb.png"))
    assert png.spacing_mm == ph.image.spacing_mm and png.scan_type == "whole_body"
    t = json.loads(write_truth_json(ph.truth, tmp_path / "t.json").read_text())
    assert t["links"]["thigh"]["mass_kg"] == pytest.approx(ph.truth["links"]["thigh"]["mass_kg"])
    assert set(t["landmarks_px"]) >= {"head_top", "left_knee", "right_hip", "left_greater_trochanter"}


def test_cli_phantom_whole_body(tmp_path, capsys):
    from hipfrac_core.cli import main

    out = tmp_path / "wb.dcm"
    rc = main(["phantom", "whole-body", "--sex", "female", "--height", "1.60", "--weight", "62", "--out", str(out),
               "--seed", "3", "--png", str(tmp_path / "wb.png"), "--truth", str(tmp_path / "t.json"), "--json",
               "--spacing-mm", "4"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["ok"] and out.is_file() and (tmp_path / "wb.png").is_file()
    assert d["truth"]["mass_kg"] == 62 and d["truth"]["seed"] == 3


def test_bad_parameters():
    with pytest.raises(ValueError, match="sex must be 'female' or 'male', got 'x'"):
        make_whole_body_phantom(sex="x", height_m=1.6, mass_kg=60)
    with pytest.raises(ValueError, match="height_m must be within 1.2-2.2 m"):
        make_whole_body_phantom(sex="male", height_m=3.0, mass_kg=60)
    with pytest.raises(ValueError, match="body_fat must be a fraction within 0.03-0.7"):
        make_whole_body_phantom(sex="male", height_m=1.7, mass_kg=60, body_fat=30)


def test_mass_variation_scatters_fractions_but_keeps_body_mass():
    a = make_whole_body_phantom(sex="male", height_m=1.8, mass_kg=80, seed=9, spacing_mm=4.0)
    b = make_whole_body_phantom(sex="male", height_m=1.8, mass_kg=80, seed=9, spacing_mm=4.0, mass_variation=0.08)
    ma = {k: v["mass_kg"] for k, v in a.truth["links"].items()}
    mb = {k: v["mass_kg"] for k, v in b.truth["links"].items()}
    assert sum(mb.values()) == pytest.approx(80.0, rel=1e-12)
    assert max(abs(mb[k] / ma[k] - 1) for k in ma) > 0.01
    # geometry (landmarks) is untouched: only the mass distribution changes
    assert a.truth["landmarks_px"] == b.truth["landmarks_px"]
