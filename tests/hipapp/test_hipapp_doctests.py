"""Run hipapp's doctests (the project's testpaths collect doctests of hipfrac_core only)."""
from __future__ import annotations

import doctest

import pytest

import hipapp.app
import hipapp.state
import hipapp.viewer3d
import hipapp.views._common
import hipapp.views.ensemble
import hipapp.views.handles
import hipapp.views.qa
import hipapp.words


@pytest.mark.parametrize("mod", [hipapp.state, hipapp.words, hipapp.viewer3d, hipapp.app, hipapp.views.ensemble,
                                 hipapp.views.handles, hipapp.views.qa, hipapp.views._common], ids=lambda m: m.__name__)
def test_doctests(mod):
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0
