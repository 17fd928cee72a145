"""Run hipapp's doctests (the project's testpaths collect doctests of hipfrac_core only)."""
from __future__ import annotations

import doctest

import pytest

import hipapp.app
import hipapp.state
import hipapp.viewer3d
import hipapp.views.ensemble
import hipapp.words


@pytest.mark.parametrize("mod", [hipapp.state, hipapp.words, hipapp.viewer3d, hipapp.app, hipapp.views.ensemble], ids=lambda m: m.__name__)
def test_doctests(mod):
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0
