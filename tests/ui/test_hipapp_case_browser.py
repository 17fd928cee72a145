"""The case owns its results (issue 19), in Debian's chromium: patient A, then patient B.

The demo (A: hip + whole body, the fall ensemble on) is assessed, its
ensemble finished and its report written to a folder.  Then B's hip scan is
uploaded.  While B computes, and after, the page never shows A's ensemble
share, A's "Written" box or A's case hash; B's report is refused in A's
folder with words naming both cases.
"""
from __future__ import annotations

import re
import time

import pytest
from test_hipapp_browser import tab, text_of, wait_demo
from test_hipapp_clinic import assert_offline, click_button
from test_hipapp_ensemble_browser import neck_share, wait_full

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture
def phantom_hip_dicom(tmp_path):
    """Patient B's hip scan: a phantom hip as a DICOM file (another patient than the demo)."""
    from hipfrac_core.phantoms import io
    from hipfrac_core.phantoms.hip import make_hip_phantom

    path = tmp_path / "patient_b_hip.dcm"
    path.write_bytes(io.dicom_bytes(make_hip_phantom(side="left", seed=3).image, patient_id="B-2"))
    return path


def _case(page, selector=".hipapp-patient-info"):
    m = re.search(r"Case ([0-9a-f]{12})", text_of(page, selector))
    return None if m is None else m.group(1)


def _write_to(page, folder):
    box = page.locator(".hipapp-output-folder input").first
    box.fill(str(folder))
    box.press("Enter")
    time.sleep(0.5)
    click_button(page, ".hipapp-write", "Write report")


def test_patient_b_never_shows_patient_a(page, artifacts, tmp_path, phantom_hip_dicom):
    wait_demo(page)
    a = _case(page)
    tab(page, "5 Stress")
    page.wait_for_selector(".hipapp-ensemble-neck-share", timeout=90_000)
    wait_full(page, timeout=120)
    a_share = neck_share(page)
    a_table = text_of(page, ".hipapp-ensemble-share")
    assert a and a_share
    tab(page, "6 Report")
    shared = tmp_path / "shared"
    _write_to(page, shared)
    page.wait_for_selector(f".hipapp-report-result >> text={a}", timeout=120_000)
    assert (shared / "report.json").is_file()

    tab(page, "1 Patient")
    page.locator(".hipapp-file-hip input[type=file]").first.set_input_files(str(phantom_hip_dicom))
    page.wait_for_selector("text=Source: upload", timeout=60_000)
    b = _case(page)
    assert b and b != a
    tab(page, "5 Stress")
    deadline = time.time() + 60
    seen_b = False
    while time.time() < deadline:  # while B computes and once it is done: nothing of A
        status = text_of(page, ".hipapp-ensemble-status")
        share = neck_share(page)
        table = text_of(page, ".hipapp-ensemble-share")
        assert a_share is None or share != a_share or table != a_table, (status, share)
        if share and re.search(r"^\s*\d+ simulated falls \(", status):
            seen_b = True
            break
        time.sleep(0.2)
    assert seen_b, "B's ensemble did not finish"
    page.screenshot(path=str(artifacts / "19_patient_b_stress.png"), full_page=True)
    tab(page, "6 Report")
    assert a not in text_of(page, ".hipapp-report-case") and b in text_of(page, ".hipapp-report-case")
    assert not page.locator(".hipapp-report-result").first.is_visible() or a not in text_of(
        page, ".hipapp-report-result")
    _write_to(page, shared)
    page.wait_for_selector(".hipapp-report-result >> text=holds the report of another case", timeout=120_000)
    words = text_of(page, ".hipapp-report-result")
    assert a in words and b in words, words
    page.screenshot(path=str(artifacts / "19_patient_b_refused.png"), full_page=True)
    assert_offline(page)
