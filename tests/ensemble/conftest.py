"""Shared fixtures: the demo patient's assessment and its ensemble context (built once per worker)."""
import pytest


@pytest.fixture(scope="session")
def demo_assessment():
    from hipfrac_core.assessment import assess
    from hipfrac_core.demo import demo_patient

    a = assess(demo_patient())
    assert a.ok
    return a


@pytest.fixture(scope="session")
def demo_context(demo_assessment):
    from hipfrac_core.ensemble import EnsembleContext

    return EnsembleContext(demo_assessment)


@pytest.fixture(scope="session")
def demo_assessment_normal():
    """The demo patient assessed with the normal-pressure load model (``--load-model normal``)."""
    from hipfrac_core.assessment import assess
    from hipfrac_core.demo import demo_patient
    from hipfrac_core.options import AssessOptions, FEOptions

    a = assess(demo_patient(), options=AssessOptions(fe=FEOptions(load_model="normal")))
    assert a.ok and a.fe["subject_specific"].loads.load_model == "normal"
    return a


@pytest.fixture(scope="session")
def demo_context_normal(demo_assessment_normal):
    from hipfrac_core.ensemble import EnsembleContext

    return EnsembleContext(demo_assessment_normal)
