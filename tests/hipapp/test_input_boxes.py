"""The Patient and Fall forms in the browser's terms, without a browser (issue 20).

A number box's Bokeh model is what the page shows: a value that is not given
must reach it as ``null`` (an empty box with its placeholder), never as NaN
(which Bokeh's spinner prints as the text "NaN").
"""
from __future__ import annotations

import math

import panel as pn
import pytest
from bokeh.document import Document
from bokeh.models import Spinner

from hipapp.app import _ensure_extension
from hipapp.state import AppState
from hipapp.views.fall import FallView
from hipapp.views.patient import PatientView
from hipfrac_core.phantoms import io


def _boxes(root):
    """label -> the Bokeh value of every number box of a rendered view."""
    return {m.title: m.value for m in root.select({"type": Spinner})}


def _nan_boxes(*roots):
    return [label for root in roots for label, v in _boxes(root).items()
            if isinstance(v, float) and math.isnan(v)]


@pytest.fixture
def form():
    _ensure_extension()  # hv.extension('bokeh'): the Fall view renders its plot
    s = AppState(include_ensemble=False)
    patient, fall = PatientView(state=s), FallView(state=s)
    doc = Document()
    roots = pn.panel(patient).get_root(doc), pn.panel(fall).get_root(doc)
    return s, patient, fall, roots


def test_a_new_patient_shows_an_empty_abmd_box_not_nan(form, phantom):
    s, patient, fall, roots = form
    s.load_demo()  # the demo has a typed neck aBMD
    abmd = patient.numbers["neck_abmd_g_cm2"]
    assert abmd.widget.value == pytest.approx(s.neck_abmd_g_cm2)
    s.load_upload("hip", io.dicom_bytes(phantom.image, patient_id="B-2"), "b.dcm")  # a new patient: not given
    assert s.neck_abmd_g_cm2 is None and abmd.widget.value is None
    assert not _nan_boxes(*roots), _boxes(roots[0])
    shown = _boxes(roots[0])
    assert shown[abmd.widget.name] is None  # null: an empty box
    assert abmd.widget.placeholder == "not given"  # ... saying what empty means


def test_thesis_defaults_after_a_refused_k_and_c_show_empty_boxes_not_nan(form):
    s, patient, fall, roots = form
    s.load_demo()
    fall.stiffness.widget.value = 5000.0  # outside 1-1000 kN/m: refused, not used
    fall.damping.widget.value = 500.0  # outside 0-100 kN s/m
    assert fall.stiffness.message.visible and s.stiffness_kn_per_m is None
    s.reset_fall_defaults()
    assert fall.stiffness.widget.value is None and fall.damping.widget.value is None
    assert not _nan_boxes(*roots), _boxes(roots[1])
    assert fall.stiffness.widget.placeholder == "from the correlation"


def test_an_emptied_box_reads_back_as_not_given(form):
    s, patient, fall, roots = form
    s.load_demo()
    abmd = patient.numbers["neck_abmd_g_cm2"]
    model = next(m for m in roots[0].select({"type": Spinner}) if m.title == abmd.widget.name)
    abmd.widget._process_events({"value": None})  # the browser's null for an emptied box
    assert s.neck_abmd_g_cm2 is None and model.value is None
