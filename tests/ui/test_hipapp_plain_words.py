"""Plain words on every step, in Debian's chromium (issue 20).

Every tab is walked for the demo patient, for an uncalibrated hip image
(uploaded: relative pixel values, no typed aBMD) and after a whole-body
landmark drag and a head-circle drag.  The page's visible text (through
Panel's shadow roots) and the words drawn on the plots (the Bokeh label
sources) must hold no Python names, option keys, lists, assignments or
exception class names.
"""
from __future__ import annotations

import re
import time

import pytest
from test_hipapp_browser import tab, text_of, wait_demo

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TABS = ("1 Patient", "2 Contour", "3 Fall", "4 Animation", "5 Stress", "6 Report")
#: What shows once a step has drawn (its panes arrive one by one after the tab's click).
DRAWN = {"2 Contour": ".hipapp-contour-fri", "3 Fall": ".hipapp-peak-force", "5 Stress": ".hipapp-fri-table table:visible, .hipapp-stress-needs:visible"}

#: What the GUI never shows: (what it is, pattern).
FORBIDDEN = (
    ("a Python name", re.compile(r"\b[a-z]+_[a-z0-9_]+\b")),
    ("an assignment", re.compile(r"\b[a-z][A-Za-z0-9_.]*\s*=(?!=)")),
    ("a list", re.compile(r"\[")),
    ("an exception class", re.compile(r"\w+Error\b|\w+Exception\b|AssessmentFailed")),
    ("an option key", re.compile(r"\bp[12]\b|\bsubject_specific\b|\bfixed_head\b|'relative'|\bCLI\b|--[a-z]")),
)

# JS: the visible text of the page through the shadow roots (Panel renders into them), one chunk per text
# node, and the words drawn on the Bokeh plots (every "text" column of a data source).
_VISIBLE_TEXT = """() => {
  const parts = [];
  const walk = (n) => {
    if (n.nodeType === Node.TEXT_NODE) {
      const el = n.parentElement;
      if (el && el.checkVisibility({checkOpacity: true, checkVisibilityCSS: true}) && n.textContent.trim())
        parts.push(n.textContent);
      return;
    }
    if (n.tagName === 'STYLE' || n.tagName === 'SCRIPT') return;
    if (n.shadowRoot) walk(n.shadowRoot);
    for (const c of n.childNodes) walk(c);
  };
  walk(document.body);
  const drawn = [];
  for (const doc of Bokeh.documents)
    for (const m of doc.all_models)
      if (m.data && m.data.text) for (const t of m.data.text) drawn.push(String(t));
  return {text: parts, drawn: drawn};
}"""


SEEN: list[str] = []  # the text read so far (a check that the walk reads the page at all)


def leaks(page, where: str) -> list[str]:
    """Every forbidden piece of the visible text and drawn words, with its context."""
    got = page.evaluate(_VISIBLE_TEXT)
    SEEN.extend(got["text"])
    found = []
    for chunk in got["text"] + got["drawn"]:
        for what, pat in FORBIDDEN:
            for m in pat.finditer(chunk):
                ctx = chunk[max(0, m.start() - 60): m.end() + 40].replace("\n", " ")
                found.append(f"{where}: {what} {m.group(0)!r} in …{ctx}…")
    return found


def _settled_text(page, timeout=20.0):
    """The page's text once it holds still (a tab's panes arrive one by one after its click)."""
    last, deadline = None, time.time() + timeout
    while time.time() < deadline:
        time.sleep(0.8)
        now = page.evaluate(_VISIBLE_TEXT)
        if now == last:
            break
        last = now
    return last


def walk_tabs(page, where: str, settle=1.5) -> list[str]:
    found = []
    for title in TABS:
        tab(page, title)
        if title in DRAWN:
            page.locator(DRAWN[title]).first.wait_for(state="visible", timeout=60_000)
        time.sleep(settle)
        _settled_text(page)
        found += leaks(page, f"{where}, {title}")
    return found


def test_demo_patient_every_tab_in_plain_words(page, artifacts):
    wait_demo(page)
    tab(page, "5 Stress")
    page.wait_for_selector(".hipapp-fri-table >> text=Fracture Risk Index", timeout=90_000)
    SEEN.clear()
    found = walk_tabs(page, "demo patient")
    seen = " ".join(SEEN)
    for words in ("Neck-shaft angle", "Fracture Risk Index", "Load demo patient", "Peak impact force", "de-identified"):
        assert words in seen, (words, seen[:3000])
    page.screenshot(path=str(artifacts / "plain_words_demo.png"))
    assert not found, "\n".join(found)


@pytest.fixture(scope="module")
def uncalibrated_hip(tmp_path_factory):
    """The demo's hip scan with relative pixel values (uncalibrated), as a DICOM file."""
    from hipfrac_core.demo import demo_dir
    from hipfrac_core.imaging.image import DXAImage
    from hipfrac_core.imaging.loader import load_image
    from hipfrac_core.phantoms.io import write_dicom

    demo = load_image(demo_dir() / "hip.dcm")
    px = demo.pixels / max(float(demo.pixels.max()), 1e-9) * 1000.0
    img = DXAImage.from_array(px, spacing_mm=demo.spacing_mm, intensity="relative")
    return write_dicom(img, tmp_path_factory.mktemp("uncal") / "uncalibrated-hip.dcm")


def test_uncalibrated_hip_every_tab_in_plain_words(page, artifacts, uncalibrated_hip):
    wait_demo(page)
    page.locator(".hipapp-file-hip input[type=file]").first.set_input_files(str(uncalibrated_hip))
    page.wait_for_selector("text=Source: upload", timeout=60_000)
    page.wait_for_selector(".hipapp-step-contour >> text=✓", timeout=90_000)
    tab(page, "5 Stress")
    page.wait_for_selector("text=not calibrated", timeout=90_000)  # the refusal is shown, in words
    found = walk_tabs(page, "uncalibrated hip", settle=2.0)
    page.screenshot(path=str(artifacts / "plain_words_uncalibrated.png"))
    assert not found, "\n".join(found)


# JS: move the right knee's handle on the whole-body plot by (dx, dy) image px, as the PointDraw tool does at the
# end of a drag (new data in the handles' source; the mouse cannot reach the point reliably in a headless page).
_MOVE_LANDMARK = """([dx, dy]) => {
  for (const doc of Bokeh.documents) {
    const fig = doc.get_model_by_name('wb-landmarks');
    if (!fig) continue;
    for (const r of fig.renderers) {
      const src = r.data_source, d = src && src.data;
      if (!(d && d.name && d.x && d.x.length > 1)) continue;
      const k = Array.from(d.name).indexOf('right_knee');
      if (k < 0) return null;
      const data = {};
      for (const [key, v] of Object.entries(d)) data[key] = Array.from(v);
      data.x[k] += dx; data.y[k] += dy;
      src.data = data;
      return String(d.name[k]);
    }
  }
  return null;
}"""


def test_after_a_landmark_and_a_head_circle_drag_every_tab_in_plain_words(page, artifacts):
    from test_hipapp_qa_browser import drag_head_centre

    wait_demo(page)
    tab(page, "2 Contour")
    page.wait_for_selector(".hipapp-contour-summary >> text=Neck-shaft angle", timeout=90_000)
    drag_head_centre(page, 16, 10)
    page.get_by_text("Whole-body landmarks").first.click()  # open the card
    page.locator(".hipapp-wb-plot").first.scroll_into_view_if_needed()
    deadline = time.time() + 60
    while page.evaluate(_MOVE_LANDMARK, [12, 6]) is None and time.time() < deadline:
        time.sleep(0.5)
    page.wait_for_selector(".hipapp-corrections >> text=landmark", timeout=60_000)
    assert "knee" in text_of(page, ".hipapp-corrections")
    page.locator(".hipapp-contour-plot").first.scroll_into_view_if_needed()
    found = walk_tabs(page, "after drags")
    tab(page, "2 Contour")
    page.screenshot(path=str(artifacts / "plain_words_after_drags.png"))
    assert not found, "\n".join(found)
