"""The Patient and Fall forms in Debian's chromium (issue 20): no "NaN" in any box, checkbox labels
that tick their box, and a visible message for an upload over a limit.

Every test also checks the offline rule of the ``page`` fixture: no request
leaves the app's own host.
"""
from __future__ import annotations

import json
import re
import time

import pytest
from test_hipapp_browser import tab, text_of, wait_demo

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# JS: the page's text and every text box's value, through the shadow roots (Panel renders into them)
_PAGE_TEXT = """() => {
  const parts = [];
  const walk = (n) => {
    if (n.nodeType === Node.TEXT_NODE) { parts.push(n.textContent); return; }
    if (n.shadowRoot) walk(n.shadowRoot);
    if (n.tagName === 'INPUT' && !['file', 'checkbox', 'radio'].includes(n.type)) parts.push(' ' + n.value + ' ');
    for (const c of n.childNodes) walk(c);
  };
  walk(document.body);
  return parts.join('');
}"""


def page_text(page) -> str:
    return page.evaluate(_PAGE_TEXT)


def box(page, pname):
    return page.locator(f".hipapp-{pname} input").first


def _offline(page):
    assert not page.external_requests, page.external_requests
    assert not page.app_errors, page.app_errors


def test_no_nan_in_any_box_after_load_reset_and_a_new_patient(page, artifacts):
    from hipfrac_core.demo import demo_dir

    wait_demo(page)
    assert "NaN" not in page_text(page)
    tab(page, "3 Fall")
    page.wait_for_selector(".hipapp-peak-force")
    for pname, refused in (("stiffness_kn_per_m", "5000"), ("damping_kn_s_per_m", "500")):
        box(page, pname).fill(refused)  # out of range: a red note, not used
        box(page, pname).press("Enter")
    page.wait_for_selector(".hipapp-range-msg-damping_kn_s_per_m >> text=outside the valid range")
    page.locator(".hipapp-fall-defaults button").click()
    deadline = time.time() + 20
    while time.time() < deadline and box(page, "stiffness_kn_per_m").input_value() != "":
        time.sleep(0.2)
    for pname in ("stiffness_kn_per_m", "damping_kn_s_per_m"):
        assert box(page, pname).input_value() == ""
        assert box(page, pname).get_attribute("placeholder") == "from the correlation"
    txt = page_text(page)
    assert "NaN" not in txt, re.findall(r".{60}NaN.{20}", txt)
    tab(page, "1 Patient")
    assert box(page, "neck_abmd_g_cm2").input_value() not in ("", "NaN")  # the demo's typed aBMD
    page.locator(".hipapp-file-hip input[type=file]").first.set_input_files(str(demo_dir() / "hip.dcm"))
    page.wait_for_selector("text=Source: upload", timeout=60_000)
    deadline = time.time() + 20
    while time.time() < deadline and box(page, "neck_abmd_g_cm2").input_value() != "":
        time.sleep(0.2)
    assert box(page, "neck_abmd_g_cm2").input_value() == ""
    assert box(page, "neck_abmd_g_cm2").get_attribute("placeholder") == "not given"
    txt = page_text(page)
    assert "NaN" not in txt, re.findall(r".{60}NaN.{20}", txt)
    page.screenshot(path=str(artifacts / "1_patient_new_patient_no_nan.png"))
    _offline(page)


def _checkbox(page, css_class):
    return page.locator(f".{css_class} input[type=checkbox]").first


def test_clicking_same_patients_words_ticks_it_and_a_whole_body_upload_keeps_the_hip(page, artifacts):
    from hipfrac_core.demo import demo_dir

    wait_demo(page)
    assert not _checkbox(page, "hipapp-same-patient").is_checked()
    page.locator(".hipapp-same-patient").get_by_text("Same patient (keep the other scan").click()
    assert _checkbox(page, "hipapp-same-patient").is_checked()
    time.sleep(0.5)  # the tick reaches the server before the file does
    # the model's value: a whole-body upload keeps the demo's hip scan (off, it would clear it)
    page.locator(".hipapp-file-whole_body input[type=file]").first.set_input_files(str(demo_dir() / "whole_body.dcm"))
    page.wait_for_selector("text=Source: demo + upload", timeout=60_000)
    assert "Hip DXA: demo patient" in text_of(page, ".hipapp-image-hip")
    assert "uploaded file whole_body.dcm" in text_of(page, ".hipapp-image-whole_body")
    # the words untick it too
    page.locator(".hipapp-same-patient").get_by_text("Same patient (keep the other scan").click()
    assert not _checkbox(page, "hipapp-same-patient").is_checked()
    page.screenshot(path=str(artifacts / "1_patient_same_patient_label.png"))
    _offline(page)


def test_clicking_include_identifiers_words_ticks_it_and_the_report_has_them(page, artifacts, tmp_path):
    wait_demo(page)
    tab(page, "6 Report")
    words = page.locator(".hipapp-include-identifiers").get_by_text("Include patient identifiers from DICOM")
    words.wait_for()
    assert not _checkbox(page, "hipapp-include-identifiers").is_checked()
    words.click()
    assert _checkbox(page, "hipapp-include-identifiers").is_checked()
    time.sleep(1.0)
    with page.expect_download(timeout=120_000) as dl:
        page.locator(".hipapp-download-json").locator("button, a").first.click()
    path = tmp_path / "report.json"
    dl.value.save_as(path)
    rep = json.loads(path.read_text())
    assert rep["report"]["include_identifiers"] is True, rep["report"]  # the model's value is on
    assert "DEMO-0001" in path.read_text()  # ... and the report has the demo DICOM's Patient ID
    _offline(page)


def _sized_file(path, n_bytes):
    """A file of ``n_bytes`` (sparse: no disk is used for its zeros); the caller removes it."""
    with open(path, "wb") as f:
        f.truncate(n_bytes)
    return path


def _error_after(page, selector, since=""):
    deadline = time.time() + 30
    while time.time() < deadline:
        loc = page.locator(selector).first
        if loc.is_visible():
            txt = text_of(page, selector)
            if txt.strip() and txt != since:
                return txt
        time.sleep(0.2)
    raise AssertionError(f"no visible message in {selector}")


_SIZES = re.compile(r"is (\d+\.\d+) MiB; the limit is (\d+\.\d+) MiB")


def test_an_upload_over_the_limit_or_the_websockets_says_so_and_the_page_lives_on(page, artifacts, tmp_path):
    from hipfrac_core.demo import demo_dir

    wait_demo(page)
    hip = page.locator(".hipapp-file-hip input[type=file]").first
    seen = ""
    # just over the 64 MiB limit, and over the websocket's message limit (base64: 4/3 of the file)
    for n_bytes, shown in ((64 * 2**20 + 100 * 2**10, "64.1"), (100 * 2**20, "100.0")):
        path = _sized_file(tmp_path / f"big{n_bytes}.dcm", n_bytes)
        try:
            hip.set_input_files(str(path))
            seen = _error_after(page, ".hipapp-error", since=seen)
        finally:
            path.unlink()
        m = _SIZES.search(seen)
        assert m and m.groups() == (shown, "64.0"), seen
        assert f"big{n_bytes}.dcm" in seen and "Hip DXA" in seen
    # the connection lives on: the demo is still loaded, and a real file is read
    assert "Source: demo" in text_of(page, ".hipapp-patient-info")
    hip.set_input_files(str(demo_dir() / "hip.dcm"))
    page.wait_for_selector("text=Source: upload", timeout=60_000)
    page.screenshot(path=str(artifacts / "1_patient_upload_too_large.png"))
    # a recording over its 8 MiB limit, in the same unit
    tab(page, "3 Fall")
    path = _sized_file(tmp_path / "big.csv", 9 * 2**20)
    try:
        page.locator(".hipapp-recording-file input[type=file]").first.set_input_files(str(path))
        txt = _error_after(page, ".hipapp-recording-error")
    finally:
        path.unlink()
    m = _SIZES.search(txt)
    assert m and m.groups() == ("9.0", "8.0"), txt
    _offline(page)
