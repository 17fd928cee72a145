"""Review mode, issue 20: a head-circle drag on the *first* scan shown, before any navigation, is a correction.

The page opens on the queue's first scan; the test drags its head centre
right away (no N, no P), then again, accepts with A and checks the store:
the item is saved "corrected" with the dragged circle, not "accepted" with
the automatic one.  The next scan's drag is recorded too.  Any error thrown
in the page, and any "_pending_writes" error in the server's log (a Bokeh
document changed outside its lock, which loses the drag), fails the test.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from test_hipapp_qa_browser import audit, drag_head_centre, head_inputs, wait_text

from hipfrac_core.cli import main as hipfrac
from hipfrac_core.store import Store

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    d = tmp_path_factory.mktemp("qa_first_drag")
    assert hipfrac(["phantom", "cohort", "--n", "2", "--out", str(d / "cohort"), "--seed", "5", "--json"]) == 0
    return d


@pytest.fixture(scope="module")
def app_server(cohort, app_server_class):
    """The review mode over a fresh two-scan queue (overrides conftest.py's demo server)."""
    server = app_server_class(cohort, demo=False, timeout=180, extra_args=[
        "--qa", cohort / "cohort" / "manifest.csv", "--db", cohort / "db.sqlite", "--reviewer", "bob"])
    yield server
    server.stop()


def server_log(server) -> str:
    server.log.flush()
    return Path(server.log.name).read_text()


def test_drag_on_the_first_scan_before_any_navigation_is_saved(page, cohort, app_server, artifacts):
    db = cohort / "db.sqlite"
    with Store(db) as s:
        first, second = s.queue(status=None)
        auto = s.automatic_value(first.segmentation_id)

    page.wait_for_selector(".hipapp-qa-row", timeout=90_000)
    wait_text(page, ".hipapp-qa-item", rf"Scan 1 of 2: review item {first.id}\b")
    wait_text(page, ".hipapp-corrections", r"none \(automatic result\)")
    x0, y0, r0 = head_inputs(page)

    # straight away: the first scan's head centre, dragged twice (no N or P pressed)
    hc1 = drag_head_centre(page, 14, 10)
    assert (hc1[0], hc1[1]) != pytest.approx((x0, y0), abs=1.0)
    hc = drag_head_centre(page, -8, 12)
    assert "none (automatic result)" not in page.locator(".hipapp-corrections").first.inner_text()
    page.screenshot(path=str(artifacts / "qa_first_drag.png"))
    page.locator("body").click(position={"x": 5, "y": 5})  # the page has the focus, not a box
    page.keyboard.press("a")
    wait_text(page, ".hipapp-qa-message", rf"review item {first.id} saved with your corrections")
    wait_text(page, ".hipapp-qa-item", rf"Scan 2 of 2: review item {second.id}\b")

    with Store(db) as s:
        saved = s.open_review(first.id)
    assert saved.status == "corrected"
    assert list(saved.value) == ["head_circle"] and saved.value["head_circle"] == pytest.approx(hc, abs=1e-6)
    # the automatic circle is where the boxes started, and the saved one is the dragged one, away from it
    assert list(auto["head_center_px"]) == pytest.approx([x0, y0], abs=0.01)
    assert auto["head_radius_px"] == pytest.approx(r0, abs=0.01)
    assert saved.value["head_circle"][:2] != pytest.approx([x0, y0], abs=1.0)
    assert audit(db, first.id) == [("bob", "review saved: corrected")]

    # the next scan's drag is recorded as well
    hc2 = drag_head_centre(page, 10, -12)
    page.keyboard.press("a")
    wait_text(page, ".hipapp-qa-message", rf"review item {second.id} saved with your corrections")
    with Store(db) as s:
        saved2 = s.open_review(second.id)
    assert saved2.status == "corrected" and saved2.value["head_circle"] == pytest.approx(hc2, abs=1e-6)

    assert page.app_errors == [], page.app_errors
    assert page.external_requests == []
    log = server_log(app_server)
    # no drag failed on the server: Bokeh's lock error, or any error in HoloViews' stream callback
    assert "_pending_writes" not in log and "process_on_change" not in log, log[-5000:]
