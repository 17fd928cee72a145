"""hipapp for the clinic and the classroom (issue 13), in Debian's chromium.

* offline in every interaction: no request to any host but the app's own while
  every control that creates components is driven (load case, element order,
  torque model, drop height, defaults, re-upload, reset);
* no silent inputs: every number typed out of range shows a message beside its
  widget naming the valid range and unit, and the results do not change;
* plain words: no exception class names, ``None``, raw option keys or internal
  words on any step;
* the animation has hipapp's own player, plays once on opening and shows the
  impact disc only from the impact frame on;
* the Contour step has no sideways scroll at 1024 px; the Report step shows
  the FRIs and loads before export.

Screenshots go to tests/ui/artifacts/.
"""
from __future__ import annotations

import re
import time

import pytest
from playwright.sync_api import Error as PlaywrightError
from test_hipapp_browser import _DEEP_TEXT, fri_values, tab, text_of, wait_demo

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TABS = ("1 Patient", "2 Contour", "3 Fall", "4 Animation", "5 Stress", "6 Report")


_VISIBLE_TEXT = """(el) => {
  const parts = [];
  const walk = (n) => {
    if (n.nodeType === Node.TEXT_NODE) { parts.push(n.textContent); return; }
    if (n.nodeType === Node.ELEMENT_NODE && ['STYLE', 'SCRIPT', 'TEMPLATE', 'NOSCRIPT'].includes(n.tagName)) return;
    if (n.shadowRoot) walk(n.shadowRoot);
    for (const c of n.childNodes) walk(c);
    if (n.nodeType === Node.ELEMENT_NODE) parts.push(' ');
  };
  walk(el);
  return parts.join('').replace(/\s+/g, ' ');
}"""


def page_text(page):
    """Every text on the page a user can read (shadow roots included; style and script text left out)."""
    return page.locator("body").evaluate(_VISIBLE_TEXT)


def settle(page, seconds=1.0):
    """Let the server's updates reach the page (there is no 'idle' event for a Bokeh session)."""
    time.sleep(seconds)


def click_button(page, scope, label):
    page.locator(f"{scope} button", has_text=label).first.click()


def assert_offline(page):
    assert not page.external_requests, f"requests to other hosts: {page.external_requests}"
    unknown = [e for e in page.console_errors if "isn't known" in e or "reference" in e.lower()]
    assert not unknown, unknown
    assert not page.app_errors, page.app_errors


def test_offline_in_every_interaction(page, artifacts):
    from hipfrac_core.demo import demo_dir

    wait_demo(page)
    for t in TABS:
        tab(page, t)
        settle(page, 1.5)
    tab(page, "5 Stress")
    page.wait_for_selector(".hipapp-fri-table >> text=Fracture Risk Index")
    click_button(page, ".hipapp-case", "Head fixed")
    page.wait_for_selector(".hipapp-fri-table >> text=femoral head is fixed", timeout=60_000)
    click_button(page, ".hipapp-element", "6-node")
    settle(page, 8)
    click_button(page, ".hipapp-element", "3-node")
    click_button(page, ".hipapp-case", "Fall model")
    settle(page, 3)
    tab(page, "3 Fall")
    page.locator(".hipapp-torques select").first.select_option(label="Joint stiffness")
    settle(page, 3)
    click_button(page, ".hipapp-fall_from", "Drop")
    settle(page, 2)
    box = page.locator(".hipapp-drop_height_m input").first
    box.fill("0.3")
    box.press("Enter")
    settle(page, 3)
    page.locator(".hipapp-fall-defaults button").first.click()
    settle(page, 3)
    tab(page, "4 Animation")
    page.wait_for_selector(".hipapp-meshcat iframe", timeout=60_000)
    settle(page, 2)
    tab(page, "1 Patient")
    page.locator(".hipapp-file-hip input[type=file]").first.set_input_files(str(demo_dir() / "hip.dcm"))
    page.wait_for_selector("text=Source: upload", timeout=60_000)
    settle(page, 2)
    for t in ("2 Contour", "5 Stress", "3 Fall", "6 Report"):
        tab(page, t)
        settle(page, 2)
    tab(page, "2 Contour")
    page.locator(".hipapp-reset button").first.click()
    settle(page, 3)
    page.screenshot(path=str(artifacts / "2_contour_after_reupload.png"))
    assert_offline(page)


# (tab, css name, out-of-range value, unit shown, results pane)
OUT_OF_RANGE = [
    ("1 Patient", "height_m", "3.1", "m", ".hipapp-patient-info"),
    ("1 Patient", "mass_kg", "500", "kg", ".hipapp-patient-info"),
    ("1 Patient", "age_years", "131", "years", ".hipapp-patient-info"),  # the core allows 0-130
    ("1 Patient", "stt_mm", "200", "mm", ".hipapp-patient-info"),
    ("1 Patient", "neck_abmd_g_cm2", "4", "g/cm²", ".hipapp-patient-info"),
    ("1 Patient", "spacing_mm", "9", "mm", ".hipapp-patient-info"),
    ("3 Fall", "alpha_deg", "60", "deg", ".hipapp-fall-results"),
    ("3 Fall", "beta_deg", "-50", "deg", ".hipapp-fall-results"),
    ("3 Fall", "gamma_deg", "80", "deg", ".hipapp-fall-results"),
    ("3 Fall", "alpha_rate_deg_s", "400", "deg/s", ".hipapp-fall-results"),
    ("3 Fall", "beta_rate_deg_s", "-400", "deg/s", ".hipapp-fall-results"),
    ("3 Fall", "gamma_rate_deg_s", "999", "deg/s", ".hipapp-fall-results"),
    ("3 Fall", "kappa_deg", "75", "deg", ".hipapp-fall-results"),
    ("3 Fall", "stiffness_kn_per_m", "5000", "kN/m", ".hipapp-fall-results"),
    ("3 Fall", "damping_kn_s_per_m", "500", "kN·s/m", ".hipapp-fall-results"),
    ("3 Fall", "drop_height_m", "0.5", "m", ".hipapp-fall-results"),
]


def test_out_of_range_numbers_are_refused_beside_the_widget(page, artifacts):
    wait_demo(page)
    current = None
    for tab_name, name, value, unit, results in OUT_OF_RANGE:
        if tab_name != current:
            tab(page, tab_name)
            current = tab_name
            if tab_name == "3 Fall":
                page.wait_for_selector(".hipapp-peak-force")
        if name == "drop_height_m":  # the drop height is used (and editable) for a drop only
            click_button(page, ".hipapp-fall_from", "Drop")
            settle(page, 3)
        before = text_of(page, results)
        box = page.locator(f".hipapp-{name} input").first
        box.fill(value)
        box.press("Enter")
        msg = page.locator(f".hipapp-range-msg-{name}").first
        msg.wait_for(state="visible", timeout=20_000)
        words = msg.evaluate(_DEEP_TEXT)
        assert "outside the valid range" in words and unit in words and "not used" in words, (name, words)
        assert re.search(r"-?\d+(\.\d+)? to -?\d+(\.\d+)? " + re.escape(unit), words), (name, words)
        settle(page, 1.0)
        assert text_of(page, results) == before, f"{name}: the results changed after a refused value"
        if name == "alpha_deg":
            page.screenshot(path=str(artifacts / "3_fall_out_of_range.png"))
    # the head circle (Contour step): refused with its range in px, the FRIs unchanged
    tab(page, "2 Contour")
    page.wait_for_selector(".hipapp-contour-fri >> text=neck")
    fri0 = fri_values(page, ".hipapp-contour-fri")
    for css, value in ((".hipapp-radius", "500"), (".hipapp-hx", "-40")):
        box = page.locator(f"{css} input").first
        box.fill(value)
        box.press("Enter")
        err = page.locator(".hipapp-contour-error").first
        err.wait_for(state="visible", timeout=20_000)
        words = err.evaluate(_DEEP_TEXT)
        assert "px" in words and ("valid range" in words or "outside the image" in words) and "Not used" in words, words
        settle(page, 1.0)
        assert fri_values(page, ".hipapp-contour-fri") == fri0
    page.screenshot(path=str(artifacts / "2_contour_out_of_range.png"))


RAW_KEYS = re.compile(r"\b(stt|bw|bh|bmi|kroonenberg|yoshikawa|p1|p2|fixed-head|"
                      r"whole_body|head_top|scan_type|areal_bmd_g_cm2)\b")
INTERNAL = ("(cached)", "cached body level", "FE time", "Clipped elements", "empty: default", "corners+apex",
            "Warning", "unknown reason", "Open Controls")


def test_plain_words_on_every_step(page, artifacts):
    wait_demo(page)
    for t in TABS:
        tab(page, t)
        settle(page, 2.5 if t in ("4 Animation", "5 Stress") else 1.5)
        words = page_text(page)
        assert not re.search(r"\b\w+(Error|Exception)\b", words), (t, re.search(r".{60}\b\w+(Error|Exception)\b.{60}", words))
        assert not re.search(r"\bNone\b", words), t
        m = RAW_KEYS.search(words)
        assert m is None, (t, words[max(0, m.start() - 80): m.end() + 80])
        assert not re.search(r"\b[a-z]+_[a-z_]+=", words), t  # Python keyword arguments
        for w in INTERNAL:
            assert w not in words, (t, w)
    tab(page, "1 Patient")
    assert page_text(page).count("Hip DXA") == 1


def _meshcat_frame(page):
    last = None
    deadline = time.time() + 60
    while time.time() < deadline:
        for f in page.frames:
            if f.url.startswith("about:srcdoc"):
                try:
                    if f.evaluate("() => typeof viewer !== 'undefined' && !!window.hipapp_player"):
                        return f
                except PlaywrightError as exc:  # a frame navigating away while we ask it
                    last = str(exc)
        time.sleep(0.3)
    raise AssertionError(f"meshcat iframe with hipapp's player did not load: {[f.url[:20] for f in page.frames]} {last}")


def test_animation_player_plays_once_and_marks_the_impact_from_its_frame(page, artifacts):
    wait_demo(page)
    tab(page, "4 Animation")
    try:
        page.wait_for_selector(".hipapp-meshcat iframe", timeout=60_000)
    except PlaywrightError:  # a timeout: show what the page says instead
        raise AssertionError(page_text(page)[:3000])
    frame = _meshcat_frame(page)
    for sel in ("#hipapp-play", "#hipapp-pause", "#hipapp-replay", "#hipapp-slider"):
        assert frame.locator(sel).is_visible(), sel
    assert not frame.locator("text=Open Controls").is_visible()
    # plays once on opening, then holds the impact pose
    frame.wait_for_function("() => window.hipapp_player.plays >= 1", timeout=30_000)
    frame.wait_for_function("() => window.hipapp_player.state === 'ended'", timeout=60_000)
    time.sleep(1.0)
    p = frame.evaluate("() => window.hipapp_player")
    assert p["plays"] == 1 and p["state"] == "ended"
    page.screenshot(path=str(artifacts / "4_animation.png"))
    marker = """(tau) => { window.hipapp_player.seek(tau);
        return viewer.scene_tree.find(['meshcat', 'fall', 'impact_marker']).object.visible; }"""
    tau = p["tauImpact"]
    assert tau and tau > 0
    assert frame.evaluate(marker, 0.0) is False
    assert frame.evaluate(marker, tau * 0.5) is False
    assert frame.evaluate(marker, tau - 0.01) is False
    assert frame.evaluate(marker, tau + 0.001) is True
    assert frame.evaluate(marker, p["time"]) is True
    # the player's buttons work: replay plays again
    frame.locator("#hipapp-replay").click()
    frame.wait_for_function("() => window.hipapp_player.plays === 2 && window.hipapp_player.state === 'playing'")
    frame.evaluate(marker, tau * 0.3)
    time.sleep(0.3)
    page.screenshot(path=str(artifacts / "4_animation_mid_fall.png"))


def test_contour_fits_1024_px_and_report_shows_fris_and_loads(page, artifacts):
    wait_demo(page)
    page.set_viewport_size({"width": 1024, "height": 900})
    tab(page, "2 Contour")
    page.wait_for_selector(".hipapp-contour-summary >> text=Neck-shaft angle")
    settle(page, 1.5)
    overflow = page.evaluate("() => document.documentElement.scrollWidth - window.innerWidth")
    assert overflow <= 0, f"the Contour step scrolls sideways by {overflow} px at 1024 px"
    legend = text_of(page, ".hipapp-contour-legend")
    for words in ("bone contour", "femoral head circle", "neck axis", "shaft axis", "sections", "neck region"):
        assert words in legend
    page.screenshot(path=str(artifacts / "2_contour_1024.png"))
    page.set_viewport_size({"width": 1400, "height": 1000})
    tab(page, "5 Stress")
    page.wait_for_selector(".hipapp-fri-table >> text=neck")
    neck = fri_values(page, ".hipapp-fri-table")["neck"]
    caption = text_of(page, ".hipapp-heatmap-caption")
    assert "99th percentile" in caption and "maximum" in caption
    page.screenshot(path=str(artifacts / "5_stress.png"))
    tab(page, "6 Report")
    page.wait_for_selector(".hipapp-report-summary >> text=neck", timeout=60_000)
    summary = text_of(page, ".hipapp-report-summary")
    assert f"{neck:.4f}" in summary and "Peak impact force" in summary and " N" in summary
    page.screenshot(path=str(artifacts / "6_report.png"))
