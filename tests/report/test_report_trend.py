"""The report's "Trend over visits" section: data handed in (a Trend), never read from a store; no section with one visit."""
import json

import pytest
from pypdf import PdfReader

import hipfrac_core.report as report
from hipfrac_core.assessment import assess
from hipfrac_core.demo import demo_patient
from hipfrac_core.report.figures import trend_png
from hipfrac_core.report.trend import TREND_TITLE, Trend, Visit, trend_rows


@pytest.fixture(scope="module")
def demo():
    return assess(demo_patient())


def _row(a, *, date, abmd=None, case_hash=None, rid=1):
    """A ``Store.history``-shaped row of assessment ``a`` (plus the T-score ``visit_rows`` adds)."""
    rec = a.record
    return {"id": rid, "visit_date": date, "case_hash": case_hash or a.case_hash,
            "fri": {c: dict(v["fri"]) for c, v in rec["fe"].items()}, "loads": rec["loads"],
            "neck_abmd_g_cm2": rec["bmd"]["neck_abmd_g_cm2"] if abmd is None else abmd,
            "t_score": rec["bmd"]["t_score"]["value"], "software_version": "test"}


def _earlier(a, date="2024-03-05", abmd=0.81):
    return _row(a, date=date, abmd=abmd, case_hash="0" * 64, rid=1)


def _text(path):
    return "\n".join(p.extract_text() for p in PdfReader(str(path)).pages)


def test_two_visits_give_the_section_in_all_three_files(demo, tmp_path):
    trend = Trend.from_history([_earlier(demo), _row(demo, date="2026-11-30", rid=2)],
                               current_case_hash=demo.case_hash)
    files = report.write_report(demo, tmp_path / "r", trend=trend)
    rep = json.loads(files["json"].read_text())
    report.validate_report(rep)
    visits = rep["trend"]["visits"]
    assert [v["visit_date"] for v in visits] == ["2024-03-05", "2026-11-30"]
    assert [v["current"] for v in visits] == [False, True]
    assert visits[1]["neck_fri"] == demo.fri()["neck"]
    assert rep["trend"]["units"]["neck_abmd_g_cm2"] == "g/cm^2" and rep["trend"]["units"]["impact_force_N"] == "N"
    html = files["html"].read_text()
    for text in (_text(files["pdf"]), html):
        assert TREND_TITLE in text
        assert "2024-03-05" in text and "2026-11-30" in text
        for unit in ("Neck aBMD (g/cm^2)", "T-score (SD)", "Neck FRI (-)", "Impact force (N)"):
            assert unit in text
        assert "0.810" in text  # the earlier visit's aBMD as handed in
    assert 'alt="neck aBMD and neck FRI over the visits" src="data:image/png' in html


def test_one_visit_or_none_is_no_section(demo, tmp_path):
    for i, trend in enumerate((None, Trend.from_history([_row(demo, date="2026-11-30")],
                                                        current_case_hash=demo.case_hash))):
        files = report.write_report(demo, tmp_path / f"r{i}", trend=trend)
        assert "trend" not in json.loads(files["json"].read_text())
        assert TREND_TITLE not in _text(files["pdf"]) and TREND_TITLE not in files["html"].read_text()


def test_the_same_case_again_is_one_visit(demo):
    rows = [_row(demo, date="2026-11-30", rid=1), _row(demo, date="2026-11-30", rid=2)]
    assert not Trend.from_history(rows, current_case_hash=demo.case_hash).shown


def test_a_trend_without_this_visit_is_refused(demo):
    trend = Trend.from_history([_earlier(demo), _earlier(demo, date="2025-01-01")])
    with pytest.raises(ValueError, match="does not include this assessment"):
        report.build_report_dict(demo, trend=trend)


def test_visits_without_dates_still_plot_and_say_so():
    visits = (Visit(None, 0.8, -0.5, 0.6, 2600.0), Visit("2026-01-02", 0.78, -0.7, 0.65, 2650.0, current=True))
    rec = {"trend": Trend(visits).to_dict()}
    assert trend_png(rec)[:8] == b"\x89PNG\r\n\x1a\n"
    rows = trend_rows(rec)
    assert rows[1][0] == "no date" and rows[2][-1] == "this visit"
    assert trend_png({"trend": Trend(visits[:1]).to_dict()}) is None


def test_missing_numbers_are_not_a_number():
    v = Visit.from_row({"visit_date": "2026-01-02", "neck_abmd_g_cm2": None, "fri": None, "loads": {}})
    assert (v.neck_abmd_g_cm2, v.t_score, v.neck_fri, v.impact_force_N) == (None, None, None, None)
    rows = trend_rows({"trend": Trend((v, v)).to_dict()})
    assert rows[1][1:5] == ["n/a"] * 4
