"""The fall ensemble in hipapp's model (issue 15): computed for the demo, redone after a correction,
off the caller's thread, and in the exported report with the case's hash."""
from __future__ import annotations

import json
import threading

import pytest

import hipapp.state as st
from hipapp.state import ENSEMBLE_PREVIEW_N, AppState
from hipfrac_core.ensemble import run_case_ensemble

N = 64  # small: the numbers, not the statistics, are under test


@pytest.fixture
def demo():
    s = AppState(ensemble_n=N)
    s.load_demo()
    return s


def _neck(status):
    return status.record["load_cases"]["subject_specific"]["neck"]


def test_ensemble_summary_for_the_demo_and_after_a_head_circle_correction(demo):
    s0 = demo.compute_ensemble()
    assert s0.phase == "done" and s0.n_shown == N
    assert s0.case_hash == demo.case_hash() == s0.record["case_hash"]
    assert set(s0.record["load_cases"]) == {"subject_specific", "fixed_head"}
    neck = _neck(s0)
    assert set(neck["fri_quantiles"]) == {"5", "25", "50", "75", "95"}
    assert 0.0 <= neck["p_fri_gt_1"] <= 1.0 and neck["p_fri_gt_1_se"] >= 0.0
    assert neck["single_fall_fri"] == pytest.approx(demo.fe_result.fri["neck"], rel=1e-9)
    assert s0.drivers and all(-1.0 <= v <= 1.0 for v in s0.drivers.values() if v == v)
    # the very object run_case_ensemble gives for this case's assessment
    assert json.dumps(run_case_ensemble(demo.assessment()), sort_keys=True) == json.dumps(s0.record, sort_keys=True)

    x, y, r = demo.current_head_circle()
    demo.set_head_circle(x + 3.0, y, r)
    s1 = demo.compute_ensemble()
    assert s1.case_hash == demo.case_hash() != s0.case_hash
    assert _neck(s1)["single_fall_fri"] == pytest.approx(demo.fe_result.fri["neck"], rel=1e-9)
    assert _neck(s1)["fri_quantiles"] != neck["fri_quantiles"]


@pytest.mark.parametrize("in_process", [False, True], ids=["thread", "process"])
def test_background_ensemble_runs_after_the_change_not_inside_it(in_process, monkeypatch):
    # each session has its own stage graph, so this one really computes (nothing is shared between sessions)
    s = AppState(ensemble_n=4 * ENSEMBLE_PREVIEW_N, ensemble_auto=True, ensemble_in_process=in_process)
    seen = []
    s.add_ensemble_listener(lambda status: seen.append((status.phase, status.n_shown,
                                                        threading.current_thread() is threading.main_thread())))
    s.load_demo()
    # the caller's thread only marks the case's ensemble as waiting; every computed status comes from elsewhere
    assert all(p == "waiting" for p, _, main in seen if main)
    done = s.wait_ensemble(120)
    assert done.phase == "done" and done.n_shown == 4 * ENSEMBLE_PREVIEW_N and done.case_hash == s.case_hash()
    phases = [p for p, _, _ in seen]
    assert phases.index("preview") < phases.index("done")  # the quick picture first
    assert (("preview", ENSEMBLE_PREVIEW_N, False)) in seen
    assert all(p == "waiting" for p, _, main in seen if main)
    # a correction: the old result is marked as not current, then the new one comes
    x, y, r = s.current_head_circle()
    s.set_head_circle(x - 2.0, y, r)
    again = s.wait_ensemble(120)
    assert again.phase == "done" and again.case_hash == s.case_hash() != done.case_hash
    assert any(p == "waiting" for p, _, _ in seen[len(phases):])


def test_exported_report_has_the_ensemble_of_the_case(demo, tmp_path, monkeypatch):
    status = demo.compute_ensemble()
    import hipfrac_core.use_case as use_case

    calls = []
    real = use_case.case_ensemble

    def spy(*args, **kwargs):
        calls.append("computed again")
        return real(*args, **kwargs)

    monkeypatch.setattr(use_case, "case_ensemble", spy)
    paths = demo.export_report(str(tmp_path / "r"))
    rep = json.loads(paths["json"].read_text())
    assert rep["ensemble"]["case_hash"] == rep["case_hash"] == demo.case_hash()
    assert rep["ensemble"]["n"] == N and "NOT the probability" in rep["report"]["ensemble_meaning"]
    assert calls == []  # the computed ensemble reused: its case hash matched
    assert json.dumps(rep["ensemble"], sort_keys=True) == json.dumps(status.record, sort_keys=True)
    # not wanted: no ensemble, and a case hash without its options
    demo.include_ensemble = False
    rep2 = json.loads(demo.report_bytes()["json"])
    assert "ensemble" not in rep2 and rep2["case_hash"] == demo.case_hash() != rep["case_hash"]


def test_export_computes_the_ensemble_when_none_was_computed(demo, tmp_path):
    rep = json.loads(demo.report_bytes()["json"])
    assert rep["ensemble"]["case_hash"] == rep["case_hash"] == demo.case_hash()


def test_no_ensemble_without_fris(phantom):
    s = AppState()
    with pytest.raises(st.InputError, match="no fall ensemble yet"):
        s.compute_ensemble()
