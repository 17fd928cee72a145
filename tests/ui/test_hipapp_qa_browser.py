"""The review mode (issue 14) in Debian's chromium: three queued phantom scans reviewed with the keyboard.

``hipapp --qa manifest.csv --db db.sqlite --reviewer alice`` queues the
manifest's scans, then serves the review page.  With the keyboard the test
accepts the first scan, corrects the second by dragging its head-circle
centre and accepting it, rejects the third with a typed reason, undoes that
and rejects again; it checks the audit rows in the store, that the page
made no request to another host, and that ``hipfrac cohort --db`` assessed
the second patient with the correction and did not assess the third.  The
queue screenshot is the README's: with ``HIPAPP_DOC_SCREENSHOTS=1`` it is
written to docs/img/hipapp_qa_queue.png (phantom data only), otherwise to
tests/ui/artifacts/ (each run's store has its own patient keys, so the
picture differs a little every time).
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_hipapp_browser import _TO_SCREEN, mouse_drag, text_of
from test_hipapp_clinic import page_text

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.store import Store

pytestmark = [pytest.mark.browser, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
DOC_SHOT = REPO / "docs" / "img" / "hipapp_qa_queue.png"

# JS: the head-centre handle (x, y) the plot with the given name shows now.
_HANDLE = """(name) => {
  for (const doc of Bokeh.documents) {
    const fig = doc.get_model_by_name(name);
    if (!fig) continue;
    for (const r of fig.renderers) {
      const d = r.data_source && r.data_source.data;
      if (d && d.color && d.x && d.x.length && !d.image) return [d.x[0], d.y[0]];  // the drag handles
    }
  }
  return null;
}"""


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    d = tmp_path_factory.mktemp("qa_browser")
    assert hipfrac(["phantom", "cohort", "--n", "3", "--out", str(d / "cohort"), "--seed", "3", "--json"]) == 0
    return d


@pytest.fixture(scope="module")
def app_server(cohort, app_server_class):
    """Overrides the demo server of conftest.py for this module: the review mode over the phantom cohort."""
    server = app_server_class(cohort, demo=False, timeout=180, extra_args=[
        "--qa", cohort / "cohort" / "manifest.csv", "--db", cohort / "db.sqlite", "--reviewer", "alice"])
    yield server
    server.stop()


def wait_text(page, selector, pattern, timeout=60.0):
    """Wait until the text of ``selector`` matches ``pattern``; return the match."""
    deadline = time.time() + timeout
    while True:
        txt = text_of(page, selector)
        m = re.search(pattern, txt)
        if m or time.time() > deadline:
            assert m, (pattern, txt)
            return m
        time.sleep(0.2)


def head_inputs(page):
    return tuple(float(page.locator(f"{c} input").first.input_value())
                 for c in (".hipapp-hx", ".hipapp-hy", ".hipapp-radius"))


def wait_handle_at(page, x, y, timeout=30.0):
    """Wait until the plot's head-centre handle is at (x, y) (the new scan's plot has arrived)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        pos = page.evaluate(_HANDLE, "hip-contour")
        if pos and abs(pos[0] - x) < 0.05 and abs(pos[1] - y) < 0.05:
            return
        time.sleep(0.2)
    raise AssertionError(f"the head-centre handle did not move to ({x}, {y}): {pos}")


def drag_head_centre(page, dx_px=14, dy_px=10, timeout=60.0, hold_s=0.0):
    """Drag the head centre by (dx_px, dy_px) screen px (after holding still ``hold_s`` s on it); wait until
    the boxes and the corrections list show it.

    Returns the head circle the boxes show (two decimals; the corrections list has one).
    """
    hx, hy, hr = head_inputs(page)
    wait_handle_at(page, hx, hy)
    sx, sy, px_per_unit = page.evaluate(_TO_SCREEN, ["hip-contour", hx, hy])
    mouse_drag(page, sx, sy, dx_px, dy_px, hold_s=hold_s)
    deadline = time.time() + timeout
    want = (hx + dx_px / px_per_unit, hy + dy_px / px_per_unit)

    def arrived(v) -> bool:
        return abs(v[0] - want[0]) <= 1.5 and abs(v[1] - want[1]) <= 1.5

    # The three boxes change one by one, and on a busy server two reads 0.3 s apart can agree before the
    # last has changed: wait for the drag's end position first, then for the boxes to hold still; if it
    # never arrives, the assertions below say how far it got.
    shown = head_inputs(page)
    while not arrived(shown) and time.time() < deadline:
        time.sleep(0.2)
        shown = head_inputs(page)
    while time.time() < deadline:
        time.sleep(0.3)
        again, shown = shown, head_inputs(page)
        if again == shown:
            break
    nx, ny, nr = shown
    assert nx - hx == pytest.approx(dx_px / px_per_unit, abs=1.5), (shown, (hx, hy, hr))
    assert ny - hy == pytest.approx(dy_px / px_per_unit, abs=1.5), (shown, (hx, hy, hr))
    assert nr == pytest.approx(hr, abs=0.01)
    while True:  # the corrections list (one decimal) names the dragged circle
        m = re.search(r"Femoral-head circle set by hand: centre at ([-0-9.]+), ([-0-9.]+) px, radius ([-0-9.]+) px",
                      text_of(page, ".hipapp-corrections"))
        listed = tuple(map(float, m.groups())) if m else None
        if listed is not None and listed == pytest.approx(shown, abs=0.051):
            return shown
        assert time.time() < deadline, (listed, shown)
        time.sleep(0.2)


def reject_by_keyboard(page, reason):
    page.keyboard.press("r")  # the reason box takes the focus, its text selected
    page.keyboard.type(reason)
    page.keyboard.press("Enter")


def audit(db, item_id):
    with Store(db) as s:
        return [(a.who, a.what) for a in s.audit_log(review_item_id=item_id)]


def test_review_three_scans_with_the_keyboard(page, cohort, artifacts):
    db, manifest = cohort / "db.sqlite", cohort / "cohort" / "manifest.csv"
    with Store(db) as s:
        items = s.queue(status=None)
        by_key = {s.patient_key(p): p for p in ("S001", "S002", "S003")}
    assert len(items) == 3
    first, second, third = items
    patient = {i.id: by_key[i.patient_key] for i in items}

    page.wait_for_selector(".hipapp-qa-row", timeout=90_000)
    header = text_of(page, ".hipapp-qa-header")
    assert "Reviewer: alice" in header and "Store: db.sqlite" in header
    assert "0 reviewed, 3 left, 3 in the queue" in header
    page.wait_for_selector(".hipapp-qa-row img >> nth=2", timeout=60_000)  # thumbnails follow the rows
    assert len(page.locator(".hipapp-qa-row img").all()) == 3  # a QA overlay thumbnail per scan
    wait_text(page, ".hipapp-qa-item", rf"Scan 1 of 3: review item {first.id}\b")
    wait_text(page, ".hipapp-contour-fri", r"neck")
    page.screenshot(path=str(artifacts / "qa_1_start.png"))

    # 1. accept
    page.locator("body").click(position={"x": 5, "y": 5})  # the page has the focus, not a box
    page.keyboard.press("a")
    wait_text(page, ".hipapp-qa-message", rf"review item {first.id} accepted")
    wait_text(page, ".hipapp-qa-item", rf"Scan 2 of 3: review item {second.id}\b")
    # 2. a correction by drag, then accept: saved as corrected
    hc = drag_head_centre(page)
    page.keyboard.press("a")
    wait_text(page, ".hipapp-qa-message", rf"review item {second.id} saved with your corrections")
    wait_text(page, ".hipapp-qa-item", rf"Scan 3 of 3: review item {third.id}\b")
    wait_text(page, ".hipapp-qa-header", r"2 reviewed, 1 left")
    time.sleep(1.0)
    page.screenshot(path=str(artifacts / "qa_2_after_correction.png"))
    shot = DOC_SHOT if os.environ.get("HIPAPP_DOC_SCREENSHOTS") == "1" else artifacts / DOC_SHOT.name
    page.screenshot(path=str(shot), clip={"x": 0, "y": 0, "width": 1400, "height": 760})
    # 3. reject with a typed reason
    reject_by_keyboard(page, "femoral head cut off by the field edge")
    wait_text(page, ".hipapp-qa-message", rf"review item {third.id} rejected")
    wait_text(page, ".hipapp-qa-header", r"3 reviewed, 0 left")

    assert audit(db, first.id) == [("alice", "review saved: accepted")]
    assert audit(db, second.id) == [("alice", "review saved: corrected")]
    assert audit(db, third.id) == [("alice", "review saved: rejected")]
    with Store(db) as s:
        saved = s.open_review(second.id)
        assert list(saved.value) == ["head_circle"] and saved.value["head_circle"] == pytest.approx(hc, abs=1e-6)
        assert s.open_review(third.id).comment == "femoral head cut off by the field edge"
        assert s.open_review(first.id).value is None

    # undo the rejection (an audit row of its own), then decide again
    page.keyboard.press("u")
    wait_text(page, ".hipapp-qa-message", rf"undone: review item {third.id} is to review again")
    assert audit(db, third.id)[-1] == ("alice", "undo: open")
    reject_by_keyboard(page, "femoral head cut off by the field edge")
    wait_text(page, ".hipapp-qa-message", rf"review item {third.id} rejected")
    assert [w for _, w in audit(db, third.id)] == ["review saved: rejected", "undo: open", "review saved: rejected"]
    # previous / next by the arrow keys: back to the corrected scan, its correction in the editor
    page.keyboard.press("ArrowLeft")
    wait_text(page, ".hipapp-qa-item", rf"Scan 2 of 3: review item {second.id}\b.*corrected by alice")
    assert head_inputs(page) == pytest.approx(hc, abs=0.01)
    page.screenshot(path=str(artifacts / "qa_3_reviewed.png"))
    # the status filter: only the rejected scan, then all again
    page.locator(".hipapp-qa-status-filter select").first.select_option(label="Rejected")
    wait_text(page, ".hipapp-qa-item", rf"Scan 1 of 1: review item {third.id}\b.*rejected by alice at .* UTC: femoral head cut")
    assert len(page.locator(".hipapp-qa-row").all()) == 1
    page.locator(".hipapp-qa-status-filter select").first.select_option(label="All")
    wait_text(page, ".hipapp-qa-item", r"Scan \d of 3")
    # a click on a queue row opens that scan
    page.locator(".hipapp-qa-row").first.click()
    wait_text(page, ".hipapp-qa-item", rf"Scan 1 of 3: review item {first.id}\b.*accepted by alice")

    words = page_text(page)
    assert not re.search(r"\b\w+(Error|Exception)\b", words)
    assert not re.search(r"\bNone\b", words)
    assert not any(p in words for p in ("S001", "S002", "S003"))  # patients by their pseudonymous key only
    assert page.external_requests == []  # offline in every interaction
    unknown = [e for e in page.console_errors if "isn't known" in e or "reference" in e.lower()]
    assert not unknown, unknown
    assert page.app_errors == [], page.app_errors  # no error thrown in the page (issue 20: none is excused)

    # the cohort run uses the decisions: patient 2 with the correction, patient 3 not assessed
    out = cohort / "out"
    res = subprocess.run([sys.executable, "-m", "hipfrac_core.cli", "cohort", str(manifest), "--db", str(db),
                          "--out", str(out), "--workers", "0", "--json", "--no-progress"],
                         cwd=REPO, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads(res.stdout)
    assert summary["n_rejected"] == 1
    rec2 = json.loads((out / "patients" / f"{patient[second.id]}.json").read_text())
    assert rec2["status"] == "ok"
    assert rec2["qa_review"]["status"] == "corrected" and rec2["qa_review"]["reviewer"] == "alice"
    assert rec2["qa_review"]["item"] == second.id
    corrections = rec2["record"]["corrections"]
    head = [c for c in corrections if c["kind"] == "head_circle"]
    assert head and list(head[0]["value"]) == pytest.approx(list(hc), abs=1e-6)
    rec3 = json.loads((out / "patients" / f"{patient[third.id]}.json").read_text())
    assert rec3["status"] == "rejected" and "femoral head cut off" in json.dumps(rec3)
    rec1 = json.loads((out / "patients" / f"{patient[first.id]}.json").read_text())
    assert rec1["status"] == "ok" and not [c for c in rec1["record"]["corrections"] if c["kind"] == "head_circle"]
