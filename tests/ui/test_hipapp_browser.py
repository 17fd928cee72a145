"""hipapp in Debian's chromium: demo patient, contour drag, fall, 3-D view, stress, report.

Each test opens its own browser session (the server loads the demo patient
into every new session), so the tests are independent under pytest-xdist.
Screenshots go to tests/ui/artifacts/ for a person to look at.
"""
from __future__ import annotations

import io
import os
import re
import time

import pytest
from playwright.sync_api import Error as PlaywrightError

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def wait_demo(page):
    page.wait_for_selector("text=Source: demo", timeout=90_000)
    page.wait_for_selector(".hipapp-step-report >> text=✓", timeout=90_000)


def tab(page, title):
    page.locator(".bk-tab", has_text=title).click()
    time.sleep(0.5)


_DEEP_TEXT = """(el) => {
  const parts = [];
  const walk = (n) => {
    if (n.nodeType === Node.TEXT_NODE) { parts.push(n.textContent); return; }
    if (n.nodeType === Node.ELEMENT_NODE && ['STYLE', 'SCRIPT'].includes(n.tagName)) return;  // not read by anyone
    if (n.shadowRoot) walk(n.shadowRoot);
    for (const c of n.childNodes) walk(c);
    if (n.nodeType === Node.ELEMENT_NODE && ['TD', 'TH', 'LI', 'P', 'TR', 'DIV'].includes(n.tagName)) parts.push(' ');
  };
  walk(el);
  return parts.join('').replace(/\\s+/g, ' ');
}"""


def text_of(page, selector):
    """Text of an element including its shadow DOM (Panel renders into shadow roots), without style sheets
    (a view built after the page loaded carries its stylesheets as ``<style>`` elements in its shadow root)."""
    return page.locator(selector).first.evaluate(_DEEP_TEXT)


def fri_values(page, scope):
    txt = text_of(page, scope)
    return {m.group(1): float(m.group(2)) for m in re.finditer(r"(neck|intertrochanter|subtrochanter|whole)\s+([0-9.]+)", txt)}


# JS: screen position of a data point (x, y) of the Bokeh plot with the given name.
_TO_SCREEN = """([name, x, y]) => {
  for (const doc of Bokeh.documents) {
    const model = doc.get_model_by_name(name);
    if (!model) continue;
    for (const view of Bokeh.index.find(model)) {
      const r = view.canvas_view.el.getBoundingClientRect();
      return [r.left + view.frame.x_scale.compute(x), r.top + view.frame.y_scale.compute(y),
              view.frame.x_scale.compute(x + 1) - view.frame.x_scale.compute(x)];
    }
  }
  return null;
}"""


def mouse_drag(page, sx, sy, dx_px, dy_px, steps=10, hold_s=0.0):
    """Press at (sx, sy) screen px, hold still ``hold_s`` s, move by (dx_px, dy_px) in ``steps`` moves (as a
    hand does), release."""
    page.mouse.move(sx, sy)
    page.mouse.down()
    time.sleep(hold_s)
    for k in range(1, steps + 1):
        page.mouse.move(sx + dx_px * k / steps, sy + dy_px * k / steps)
        time.sleep(0.03)
    page.mouse.up()


def test_demo_patient_and_contour_overlay(page, artifacts):
    wait_demo(page)
    hip = text_of(page, ".hipapp-image-hip")
    assert re.search(r"Hip DXA: demo patient; hip scan; \d+ × \d+ px; 0\.5 mm per pixel", hip), hip
    info = text_of(page, ".hipapp-patient-info")
    assert re.search(r"STT used by the fall model \d+\.\d mm", info) and re.search(r"Case [0-9a-f]{12}", info), info
    page.screenshot(path=str(artifacts / "1_patient.png"))
    tab(page, "2 Contour")
    page.wait_for_selector(".hipapp-contour-summary >> text=Neck-shaft angle")
    assert page.evaluate("() => Bokeh.documents.some(d => d.get_model_by_name('hip-contour') !== null)")
    page.screenshot(path=str(artifacts / "2_contour.png"))
    assert not page.app_errors


def test_drag_head_circle_records_correction_and_changes_fri(page, artifacts):
    wait_demo(page)
    tab(page, "2 Contour")
    page.wait_for_selector(".hipapp-contour-fri >> text=neck")
    fri0 = fri_values(page, ".hipapp-contour-fri")
    hx, hy, hr = (float(page.locator(f"{c} input").first.input_value()) for c in (".hipapp-hx", ".hipapp-hy", ".hipapp-radius"))
    # the hip plot goes into its slot when the step is first shown with a hip scan (no empty frame before),
    # so it may be drawn a moment after the FRI text: wait for its view
    deadline = time.time() + 60
    pos = page.evaluate(_TO_SCREEN, ["hip-contour", hx, hy])
    while pos is None and time.time() < deadline:
        time.sleep(0.2)
        pos = page.evaluate(_TO_SCREEN, ["hip-contour", hx, hy])
    assert pos is not None, "contour plot view not found"
    sx, sy, px_per_unit = pos
    dx_px, dy_px = 30, 20  # screen pixels
    mouse_drag(page, sx, sy, dx_px, dy_px)
    page.wait_for_selector(".hipapp-corrections >> text=Head circle", timeout=30_000)
    corr = text_of(page, ".hipapp-corrections")
    m = re.search(r"Femoral-head circle set by hand: centre at ([-0-9.]+), ([-0-9.]+) px, radius ([-0-9.]+) px", corr)
    assert m, corr
    nx, ny, nr = map(float, m.groups())
    assert nx - hx == pytest.approx(dx_px / px_per_unit, abs=1.5)
    assert ny - hy == pytest.approx(dy_px / px_per_unit, abs=1.5)  # y axis points down, like the screen
    assert nr == pytest.approx(hr, abs=0.01)
    deadline = time.time() + 30
    while time.time() < deadline and fri_values(page, ".hipapp-contour-fri") == fri0:
        time.sleep(0.2)
    fri1 = fri_values(page, ".hipapp-contour-fri")
    assert fri1 != fri0 and set(fri1) == {"neck", "intertrochanter", "subtrochanter", "whole"}
    page.screenshot(path=str(artifacts / "2_contour_corrected.png"))
    # reset returns to the automatic result
    page.locator(".hipapp-reset button").click()
    page.wait_for_selector(".hipapp-corrections >> text=none (automatic result)", timeout=30_000)


def test_change_initial_angle_changes_peak_force(page, artifacts):
    wait_demo(page)
    tab(page, "3 Fall")
    page.wait_for_selector(".hipapp-peak-force")
    f0 = float(text_of(page, ".hipapp-peak-force"))
    box = page.locator(".hipapp-alpha_deg input").first
    box.fill("20")
    box.press("Enter")
    deadline = time.time() + 30
    while time.time() < deadline and float(text_of(page, ".hipapp-peak-force")) == f0:
        time.sleep(0.2)
    f1 = float(text_of(page, ".hipapp-peak-force"))
    assert f1 != f0 and f1 > 0
    page.screenshot(path=str(artifacts / "3_fall.png"))


def test_meshcat_scene_has_three_links_and_ground(page, artifacts):
    wait_demo(page)
    tab(page, "4 Animation")
    page.wait_for_selector(".hipapp-meshcat iframe", timeout=60_000)
    frame = None
    deadline = time.time() + 60
    while frame is None and time.time() < deadline:
        for f in page.frames:
            if f.url.startswith("about:srcdoc"):
                try:
                    if f.evaluate("() => typeof viewer !== 'undefined'"):
                        frame = f
                except PlaywrightError:  # a frame navigating away while we ask it
                    pass
        time.sleep(0.3)
    assert frame is not None, "meshcat iframe did not load"
    scene = frame.evaluate("""() => {
      const fall = viewer.scene_tree.children['meshcat'].children['fall'];
      const out = {};
      for (const [k, node] of Object.entries(fall.children)) {
        const obj = node.children['<object>'];
        out[k] = obj ? obj.object.geometry.type : null;
      }
      return {children: out, duration: viewer.animator.duration};
    }""")
    kids = scene["children"]
    for name in ("shank", "thigh", "trunk"):
        assert kids.get(name) and "Cylinder" in kids[name]
    assert kids.get("ground") and "Box" in kids["ground"]
    assert "hip_contact" in kids and "impact_marker" in kids
    assert scene["duration"] > 0
    time.sleep(1)
    page.screenshot(path=str(artifacts / "4_animation.png"))


def test_stress_heatmap_and_fri_table(page, artifacts):
    wait_demo(page)
    tab(page, "5 Stress")
    page.wait_for_selector(".hipapp-fri-table >> text=Fracture Risk Index")
    fri = fri_values(page, ".hipapp-fri-table")
    assert set(fri) == {"neck", "intertrochanter", "subtrochanter", "whole"} and all(v > 0 for v in fri.values())
    assert page.evaluate("() => Bokeh.documents.some(d => d.get_model_by_name('stress-heatmap') !== null)")
    page.screenshot(path=str(artifacts / "5_stress.png"))


def test_report_download_pdf(page, artifacts, tmp_path):
    from pypdf import PdfReader

    wait_demo(page)
    tab(page, "5 Stress")
    page.wait_for_selector(".hipapp-fri-table >> text=neck")
    neck = fri_values(page, ".hipapp-fri-table")["neck"]
    tab(page, "6 Report")
    with page.expect_download(timeout=120_000) as dl:
        page.locator(".hipapp-download-pdf").locator("button, a").first.click()
    path = tmp_path / "report.pdf"
    dl.value.save_as(path)
    text = "\n".join(p.extract_text() or "" for p in PdfReader(io.BytesIO(path.read_bytes())).pages)
    assert "Fracture Risk Index" in text
    # the page shows 4 decimals, the PDF 3 significant digits: either rounding of the shown value
    shown = {f"{neck + d:.3f}" for d in (-5e-5, 0.0, 5e-5)} | {f"{neck:.2f}"}
    assert any(v in text for v in shown), (shown, text[:2000])
    assert "PHANTOM" not in text  # de-identified by default
    page.screenshot(path=str(artifacts / "6_report.png"))


def test_upload_hip_dicom_through_the_browser(page, artifacts):
    from hipfrac_core.demo import demo_dir

    wait_demo(page)
    case0 = re.search(r"Case ([0-9a-f]{12})", text_of(page, ".hipapp-patient-info")).group(1)
    hip = demo_dir() / "hip.dcm"
    page.locator(".hipapp-file-hip input[type=file]").first.set_input_files(str(hip))
    page.wait_for_selector("text=Source: upload", timeout=60_000)
    info = text_of(page, ".hipapp-image-hip")
    assert re.search(r"Hip DXA: uploaded file hip\.dcm; hip scan; \d+ × \d+ px; 0\.5 mm per pixel", info), info
    # a new patient: the demo's whole-body scan is not kept, and the case is another
    assert "Whole-body DXA: not loaded" in text_of(page, ".hipapp-image-whole_body")
    case1 = re.search(r"Case ([0-9a-f]{12})", text_of(page, ".hipapp-patient-info")).group(1)
    assert case1 != case0
    page.screenshot(path=str(artifacts / "1_patient_upload.png"))


def test_same_patient_upload_keeps_the_whole_body_scan(page, artifacts):
    from hipfrac_core.demo import demo_dir

    wait_demo(page)
    page.locator(".hipapp-same-patient input[type=checkbox]").first.check()
    page.locator(".hipapp-file-hip input[type=file]").first.set_input_files(str(demo_dir() / "hip.dcm"))
    page.wait_for_selector("text=Source: demo + upload", timeout=60_000)
    assert "Whole-body DXA: demo patient" in text_of(page, ".hipapp-image-whole_body")
    # removing the whole-body scan leaves the hip scan and the de Leva body
    page.locator(".hipapp-remove-whole_body button").first.click()
    page.wait_for_selector("text=Whole-body DXA: not loaded", timeout=60_000)
    assert "uploaded file hip.dcm" in text_of(page, ".hipapp-image-hip")
    assert "de Leva" in text_of(page, ".hipapp-patient-info")
    page.screenshot(path=str(artifacts / "1_patient_same_patient.png"))


def test_drag_right_after_the_page_loads_is_recorded(page, app_server, artifacts):
    """Issue 20: the Contour step opened at once (its plot built before the demo patient has loaded, with a
    placeholder handle) and the head centre dragged as soon as it shows: the drag is a correction, and
    neither the page nor the server (a Bokeh document changed outside its lock) reports an error."""
    from test_hipapp_qa_browser import drag_head_centre

    log_start = _log_size(app_server)
    tab(page, "2 Contour")
    page.wait_for_selector(".hipapp-step-contour >> text=✓", timeout=90_000)
    page.wait_for_selector(".hipapp-contour-summary >> text=Neck-shaft angle", timeout=90_000)
    hc = drag_head_centre(page, 20, 14)
    hc2 = drag_head_centre(page, -10, 8)  # and the next one
    assert hc2 != pytest.approx(hc, abs=0.5)
    page.screenshot(path=str(artifacts / "2_contour_first_drag.png"))
    assert page.app_errors == [], page.app_errors
    log = _log_since(app_server, log_start)
    # no drag failed on the server: Bokeh's lock error, or any error in HoloViews' stream callback
    assert "_pending_writes" not in log and "process_on_change" not in log, log[-5000:]


def test_a_drag_after_a_pause_on_the_handle_is_recorded(page, app_server, artifacts):
    """Issue 20: pressing on the head centre, holding still to aim (1 s), then dragging, is a correction.

    BokehJS takes a pointer held still for 300 ms for a press and ignores its moves (see
    hipapp.views.handles); before the page raised that threshold this drag moved nothing, every time, and
    a loaded machine did the same to quick drags whose first 5 px took longer than 300 ms.
    """
    from test_hipapp_qa_browser import drag_head_centre

    tab(page, "2 Contour")
    page.wait_for_selector(".hipapp-contour-summary >> text=Neck-shaft angle", timeout=90_000)
    first = drag_head_centre(page, 18, 0, hold_s=1.0)
    second = drag_head_centre(page, 0, 15, hold_s=1.0)  # the next one too
    assert second != pytest.approx(first, abs=0.5)
    assert page.app_errors == [], page.app_errors


def _log_size(server) -> int:
    server.log.flush()
    return os.path.getsize(server.log.name)


def _log_since(server, start: int) -> str:
    server.log.flush()
    with open(server.log.name) as f:
        f.seek(start)
        return f.read()
