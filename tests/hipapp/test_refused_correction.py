"""A head circle the segmentation cannot use (issue 20): the GUI's model names the correction, keeps the
circle to be dragged, and the review mode saves nothing (no browser)."""
from __future__ import annotations

import pytest

from hipapp.state import AppState


@pytest.fixture
def refused(phantom):
    s = AppState()
    s.param.update(hip_image=phantom.image)
    x, y, r = s.current_head_circle()
    s.set_head_circle(x, y + 1.5 * r, r)  # below the head, inside the image
    return s, (x, y, r)


def test_the_contour_step_says_the_correction_is_the_cause(refused):
    s, (x, y, r) = refused
    g = s.geometry
    assert g is not None and not g and g.refused_correction == "head_circle"
    msg = s.message("contour")
    assert msg.startswith("head-circle correction refused: with the manual head circle")
    assert "automatic segmentation" not in msg and "cut off" not in msg


def test_the_circle_stays_on_screen_and_draggable(refused):
    s, (x, y, r) = refused
    # the overlay and the drag handle are drawn from current_head_circle(): the user's circle
    assert s.current_head_circle() == pytest.approx((x, y + 1.5 * r, r), abs=0.01)
    assert s.geometry.head_center_px == pytest.approx((x, y + 1.5 * r), abs=0.01)
    s.move_head_centre(x, y)  # dragged back onto the head
    assert s.geometry and s.message("contour") is None


def test_the_review_mode_saves_no_refused_correction(phantom, tmp_path):
    from hipapp.qa_state import ReviewSession
    from hipfrac_core.case import file_sha256
    from hipfrac_core.cohort.manifest import read_manifest
    from hipfrac_core.phantoms.io import write_dicom
    from hipfrac_core.qa.queue import queue_manifest
    from hipfrac_core.store import Store

    write_dicom(phantom.image, tmp_path / "hip.dcm", patient_id="REFUSED-1")
    (tmp_path / "manifest.csv").write_text("patient_id,hip,sex,height_m,mass_kg\nREFUSED-1,hip.dcm,female,1.6,60\n")
    with Store(tmp_path / "db.sqlite") as store:
        queue_manifest(tmp_path / "manifest.csv", store, workers=0)
        files = {(store.patient_key(r.patient_id), file_sha256(r.hip)): r.hip
                 for r in read_manifest(tmp_path / "manifest.csv")}
        session = ReviewSession(store, reviewer="alice", image_root=str(tmp_path), store_name="db.sqlite",
                                scan_files=files)
        session.state.auto_compute = True
        item = session.item
        x, y, r = session.state.current_head_circle()
        session.state.set_head_circle(x, y + 1.5 * r, r)
        audit = len(store.audit_log())
        assert not session.accept()
        now = store.open_review(item.id)
        assert (now.version, now.status) == (item.version, "open") and len(store.audit_log()) == audit
        assert "nothing was saved" in session.message and "head-circle correction refused" in session.message
        assert session.state.current_head_circle() == pytest.approx((x, y + 1.5 * r, r), abs=0.01)
