"""The report's fall conditions (issue 19): listed in the PDF, the HTML and report.json, "standard" only for the thesis's defaults.

The demo patient assessed with the thesis's initial conditions (Section 4.2)
and with alpha = 15 deg: both reports list the conditions; only the first
calls its fall the standard one, and the second (its fall-ensemble section
included) says "standard fall" nowhere.
"""
import copy
import html as _html
import json
import re

import jsonschema
import pytest
from pypdf import PdfReader

import hipfrac_core.report as report
from hipfrac_core.assessment import AssessOptions, assess
from hipfrac_core.body.fall import THESIS_INITIAL_CONDITIONS, FallOptions
from hipfrac_core.body.level import BodyLevelOptions
from hipfrac_core.demo import demo_patient
from hipfrac_core.ensemble import run_case_ensemble
from hipfrac_core.report import content as C
from hipfrac_core.report.fall_conditions import (
    FALL_CONDITIONS_TITLE,
    fall_conditions,
    fall_conditions_record,
    is_standard_fall,
)

N = 16
#: Any way of calling a fall "standard" (the words of the thesis's default fall).
STANDARD_WORDS = re.compile(r"standard\s+(sideways\s+|single\s+)?fall|single\s+standard\s+fall", re.IGNORECASE)
ALPHA_15 = BodyLevelOptions(fall=FallOptions(alpha_deg=15.0))


def _pdf_text(path) -> str:
    return " ".join(" ".join(p.extract_text() for p in PdfReader(str(path)).pages).split())


def _html_text(path) -> str:
    raw = path.read_text()
    return " ".join(_html.unescape(re.sub(r"<[^>]+>", " ", re.sub(r'src="data:[^"]+"', "", raw))).split())


def _texts(files) -> dict:
    return {"pdf": _pdf_text(files["pdf"]), "html": _html_text(files["html"]),
            "json": json.loads(files["json"].read_text())}


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """Per fall ("thesis", "alpha15"): the report texts without and with a fall ensemble of N falls."""
    out = {}
    for name, bl in (("thesis", None), ("alpha15", ALPHA_15)):
        a = assess(demo_patient(), options=AssessOptions(body_level=bl, ensemble_n=N, ensemble_seed=0))
        assert a, a.reason
        ens = run_case_ensemble(a)
        out[name] = {"plain": _texts(report.write_report(a, tmp_path_factory.mktemp(f"{name}-plain"))),
                     "ensemble": _texts(report.write_report(a, tmp_path_factory.mktemp(f"{name}-ens"),
                                                            ensemble=ens))}
    return out


def test_thesis_defaults_are_listed_and_called_standard(reports):
    for kind in ("plain", "ensemble"):
        t = reports["thesis"][kind]
        fc = t["json"]["fall_conditions"]
        assert fc["standard"] is True
        rows = dict(fc["rows"])
        ic = THESIS_INITIAL_CONDITIONS
        assert rows["Initial angles α, β, γ"].startswith(f"{ic['alpha_deg']:g}, {ic['beta_deg']:g}, "
                                                         f"{ic['gamma_deg']:g} deg")
        assert rows["Fall from"] == "standing (Section 4.2)"
        for fmt in ("pdf", "html"):
            text = t[fmt]
            assert FALL_CONDITIONS_TITLE in text, fmt
            assert "The thesis's standard sideways fall" in text, fmt
            assert "9.78, 4.13, 12.7 deg" in text and "46.9, 23.5, 37.2 deg/s" in text, fmt
            for label, _ in fc["rows"]:
                assert label in text, (fmt, label)
    for fmt in ("pdf", "html"):
        text = reports["thesis"]["ensemble"][fmt]
        assert "one standard sideways fall (thesis Section 4.2)" in text, fmt
        assert "Standard fall: FRI" in text and "single standard fall of the FRI table" in text, fmt


def test_a_changed_alpha_is_listed_and_never_called_standard(reports):
    for kind in ("plain", "ensemble"):
        t = reports["alpha15"][kind]
        fc = t["json"]["fall_conditions"]
        assert fc["standard"] is False
        assert dict(fc["rows"])["Initial angles α, β, γ"].startswith("15, 4.13, 12.7 deg")
        for fmt in ("pdf", "html"):
            text = t[fmt]
            assert FALL_CONDITIONS_TITLE in text and "15, 4.13, 12.7 deg" in text, (kind, fmt)
            assert "Changed from the thesis's defaults" in text, (kind, fmt)
            m = STANDARD_WORDS.search(text)
            assert m is None, (kind, fmt, text[max(0, m.start() - 120): m.end() + 120])
        m = STANDARD_WORDS.search(json.dumps(t["json"], ensure_ascii=False))
        assert m is None, (kind, "json", m.group(0))


def test_the_ensemble_words_follow_the_fall(reports):
    for fmt in ("pdf", "html"):
        text = reports["alpha15"]["ensemble"][fmt]
        assert C.ENSEMBLE_TITLE.split(":")[0] in text, fmt
        assert "The FRI table above is for one sideways fall with the conditions listed under Fall conditions" in text
        assert "Single fall: FRI (-), percentile (%)" in text and "the single fall of the FRI table" in text, fmt
        assert "added to the single fall's" in text, fmt  # the prior's kappa / impact-angle ranges
    rep = reports["alpha15"]["ensemble"]["json"]
    assert C.ensemble_intro(rep) == C.ensemble_intro(rep, False)
    assert C.ensemble_rows(rep)[0][-1].startswith("Single fall")
    assert C.ensemble_rows(rep, True)[0][-1].startswith("Standard fall")  # the flag wins over the dict


def test_report_json_fall_conditions_follow_the_schema(reports):
    rep = reports["alpha15"]["plain"]["json"]
    report.validate_report(rep)
    missing = copy.deepcopy(rep)
    del missing["fall_conditions"]
    with pytest.raises(jsonschema.ValidationError):
        report.validate_report(missing)
    bad = copy.deepcopy(rep)
    bad["fall_conditions"]["rows"][0] = ["only a label"]
    with pytest.raises(jsonschema.ValidationError):
        report.validate_report(bad)
    assert rep["fall_conditions"] == fall_conditions_record(ALPHA_15)


def test_the_pdf_without_an_ensemble_stays_two_pages(tmp_path):
    files = report.write_report(assess(demo_patient(), options=AssessOptions(body_level=ALPHA_15)), tmp_path,
                                formats=("pdf",))
    assert len(PdfReader(str(files["pdf"])).pages) <= 2


@pytest.mark.parametrize("bl, label, words", [
    (BodyLevelOptions(fall=FallOptions(drop_height_m=0.2)), "Fall from",
     "a protected drop from 0.2 m hip height, released from rest (Section 4.4)"),
    (BodyLevelOptions(stiffness_n_per_m=50e3, damping_n_s_per_m=1.5e3), "Hip stiffness K, damping C",
     "given: 50 kN/m, 1.5 kN·s/m (Section 4.3.2)"),
    (BodyLevelOptions(kc_source="bmi"), "Hip stiffness K, damping C",
     "from the body mass index correlations (Section 4.3.2, Tables 4.1/4.2)"),
    (BodyLevelOptions(fall=FallOptions(kappa_deg=5.0)), "Trunk angle κ", "5 deg, constant during the fall (Section 4.2)"),
    (BodyLevelOptions(fall=FallOptions(torques="stiffness")), "Joint torques",
     "joint stiffness around the start posture (Section 4.2, Eq. 4.4)"),
    (BodyLevelOptions(fall=FallOptions(contact="angle")), "Impact instant",
     "when the leg angle α exceeds ε (Section 4.2)"),
    (BodyLevelOptions(fall=FallOptions(t_max_s=1.5)), "Other model settings",
     "changed from the defaults: longest simulated fall 1.5 s (Sections 4.2-4.3)"),
])
def test_every_change_is_listed_not_standard_and_cites_its_section(bl, label, words):
    standard, rows = fall_conditions(bl)
    assert standard is False and not is_standard_fall(bl)
    assert dict(rows)[label] == words
    assert all("Section" in w for _, w in rows), rows


def test_the_defaults_are_standard_and_cite_their_sections():
    for bl in (None, BodyLevelOptions(), BodyLevelOptions(fall=FallOptions(**THESIS_INITIAL_CONDITIONS))):
        standard, rows = fall_conditions(bl)
        assert standard is True
        assert [label for label, _ in rows] == ["Fall from", "Initial angles α, β, γ",
                                                "Initial rates dα/dt, dβ/dt, dγ/dt", "Trunk angle κ",
                                                "Joint torques", "Impact instant", "Hip stiffness K, damping C"]
        assert all("Section" in w for _, w in rows), rows


def test_a_recording_shows_its_file_name_only():
    bl = BodyLevelOptions(fall=FallOptions(torques="recorded", recording="/some/where/fall_03.csv"))
    rows = dict(fall_conditions(bl)[1])
    assert rows["Joint torques"] == "from a recording (fall_03.csv) (Section 4.2, Eq. 4.4)"
    assert rows["Initial angles and rates"] == "the recording's first instant (Section 4.2, Eqs. 4.5-4.7)"
    assert "/some/where" not in json.dumps(fall_conditions_record(bl))
    assert "(upload.csv)" in dict(fall_conditions(bl, recording_name="upload.csv")[1])["Joint torques"]


def test_the_gui_uses_the_cores_functions():
    import hipapp.fall_inputs
    import hipapp.state
    from hipfrac_core.report import fall_conditions as core

    for mod in (hipapp.fall_inputs, hipapp.state):
        assert mod.fall_conditions is core.fall_conditions and mod.is_standard_fall is core.is_standard_fall
