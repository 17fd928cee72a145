"""The App builds a step's view when its tab is first shown (issue 20: a served session's CPU), no browser."""

from __future__ import annotations

import pytest

from hipapp.app import TITLES, App
from hipapp.state import AppState

STEPS = list(TITLES)


def _show(app: App, name: str) -> None:
    app.tabs.active = STEPS.index(name)


def test_a_new_app_builds_only_the_patient_view_and_the_other_tabs_are_empty():
    app = App(state=AppState(), demo=False)
    assert set(app.views.built) == {"patient"}
    assert len(app._slots["patient"].objects) == 1  # the Patient view's layout
    for name in STEPS[1:]:
        assert app._slots[name].objects == []  # nothing for the browser to draw or the server to build
    assert list(app.views) == STEPS and len(app.views) == len(STEPS)  # still all six steps, by name


@pytest.mark.parametrize("name", ["contour", "fall", "animation", "stress", "report"])
def test_showing_a_tab_builds_its_view_once_into_that_tab(name):
    app = App(state=AppState(), demo=False)
    _show(app, name)
    view = app.views.built[name]
    (layout,) = app._slots[name].objects  # the view's layout, in its own tab
    _show(app, "patient")
    _show(app, name)
    assert app.views.built[name] is view and app._slots[name].objects == [layout]  # not built again
    assert set(app.views.built) == {"patient", name}  # the tabs never shown stay unbuilt


def test_only_the_shown_drawing_view_is_active_and_a_view_read_while_hidden_does_not_draw():
    app = App(state=AppState(), demo=False)
    stress = app.views["stress"]  # read by code (an export, a test) while the Patient tab is shown
    assert stress.active is False
    _show(app, "contour")
    contour = app.views.built["contour"]
    assert contour.active is True and stress.active is False
    _show(app, "stress")
    assert stress.active is True and contour.active is False
    _show(app, "animation")
    assert app.views.built["animation"].active is True and stress.active is False and contour.active is False


def test_a_view_built_after_the_demo_loaded_shows_the_demos_results():
    app = App(state=AppState(), demo=True)
    app.load_demo_now()
    s = app.state
    assert s.fe_result is not None and set(app.views.built) == {"patient"}
    _show(app, "stress")
    stress = app.views.built["stress"]
    for region, fri in s.fe_result.fri.items():  # the FRIs of the case loaded before the view existed
        assert f"{float(fri):.4f}" in stress.table.object and region in stress.table.object
    assert stress.plot.visible and not stress.needs.visible


def test_eager_views_builds_every_view_with_the_app(monkeypatch):
    monkeypatch.setattr(App, "eager_views", True)
    app = App(state=AppState(), demo=False)
    assert set(app.views.built) == set(STEPS)
    assert all(len(app._slots[k].objects) == 1 for k in STEPS)
    assert app.views.built["stress"].active is False and app.views.built["contour"].active is False
