"""The whole-body landmarks' names on the Contour step never overlap (issue 20).

For the demo patient (six landmarks on one row at hip level) the boxes of the
names, from their placed positions and an estimate of the font's width, are
measured on the plot's frame: no two share any area, each stays inside the
frame, and each name is in words.
"""
from __future__ import annotations

import itertools

import pytest

from hipapp.views.landmark_labels import overlaps, place_labels


@pytest.fixture(scope="module")
def demo_view():
    from hipapp.state import AppState
    from hipapp.views.contour import ContourView

    s = AppState()
    s.load_demo()
    return ContourView(state=s)


def test_demo_landmark_names_do_not_overlap(demo_view):
    placed = demo_view.landmark_label_layout()
    names = {p.name for p in placed}
    assert {"left_hip", "right_hip", "left_greater_trochanter", "right_greater_trochanter",
            "left_skin_at_trochanter", "right_skin_at_trochanter"} <= names
    clashes = [(a.text, b.text) for a, b in itertools.combinations(placed, 2) if overlaps(a.box_px, b.box_px)]
    assert not clashes
    w, h = demo_view.WB_FRAME
    for p in placed:
        x0, y0, x1, y1 = p.box_px
        assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h, (p.text, p.box_px)
        assert "_" not in p.text
    assert "right greater trochanter" in {p.text for p in placed}


def test_a_crowded_column_is_spread_within_the_frame():
    pts = {f"left_point_{k}": (60.0 + k, 195.0) for k in range(8)}
    placed = place_labels(pts, xlim=(0, 100), ylim=(0, 200), frame_px=(400, 400))
    assert not any(overlaps(a.box_px, b.box_px) for a, b in itertools.combinations(placed, 2))
    assert all(0 <= p.box_px[1] and p.box_px[3] <= 400 for p in placed)
