"""The test tiers of ``tests/conftest.py``: what makes a test ``slow``, and that ``-m "not slow"`` leaves it out.

* every marker the conftest can add is registered in ``pyproject.toml``
  (``--strict-markers`` would refuse the run otherwise);
* every path, fixture and measured node id it names still exists (a renamed
  test would silently move back into the fast tier);
* :func:`slow_reasons` on stand-in items: by path, by fixture, by the
  ``db`` parameter, by a Dask cluster in the test's source, and nothing for
  an ordinary test;
* in a child ``pytest --collect-only -m "not slow"``, the marks are there
  before pytest deselects (a slow item is not collected into the fast tier).
"""
from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path
from types import SimpleNamespace

import pytest

from tests import conftest as tiers

ROOT = Path(__file__).resolve().parents[1]


def _registered_markers() -> set[str]:
    ini = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert "--strict-markers" in ini["addopts"].split()
    return {m.split(":", 1)[0].strip() for m in ini["markers"]}


def test_every_marker_the_conftest_adds_is_registered():
    added = {"slow", "notebook", "dask", *tiers.SLOW_PATHS.values(), *tiers.SLOW_FIXTURES.values(),
             *tiers.SLOW_PARAMS.values(), *tiers.SLOW_NODE_IDS.values()}
    assert added <= _registered_markers(), added - _registered_markers()


def test_the_slow_paths_exist():
    for p in tiers.SLOW_PATHS:
        assert (ROOT / p).exists(), p


def _defined_fixtures() -> set[str]:
    names = set()
    for f in (ROOT / "tests").rglob("*.py"):
        with warnings.catch_warnings():  # a test file's own invalid escape sequences are not this test's
            warnings.simplefilter("ignore")
            tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and any("fixture" in ast.unparse(d) for d in node.decorator_list):
                names.add(node.name)
    return names


def test_the_slow_fixtures_exist():
    plugin = {"browser", "page"}  # pytest-playwright's
    assert set(tiers.SLOW_FIXTURES) - plugin <= _defined_fixtures()
    assert {k for k, _ in tiers.SLOW_PARAMS} <= _defined_fixtures()


def _test_functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name.startswith("test")}


def test_every_measured_slow_id_names_a_test_that_exists():
    """Each SLOW_NODE_IDS key is ``path::test_name`` of a test in that file (a rename would drop it silently)."""
    assert tiers.SLOW_NODE_IDS
    for key in tiers.SLOW_NODE_IDS:
        m = re.fullmatch(r"(tests/[\w/]+\.py)::(\w+)", key)
        assert m, f"{key!r}: write it as tests/PATH.py::test_name"
        path, name = ROOT / m[1], m[2]
        assert path.is_file(), key
        assert name in _test_functions(path), f"{key!r}: no {name} in {m[1]}"


def _item(path: str, *, fixtures=(), params=None, function=None, nodeid=None):
    return SimpleNamespace(path=ROOT / path, fixturenames=list(fixtures), nodeid=nodeid or f"{path}::test_x",
                           callspec=SimpleNamespace(params=params) if params is not None else None,
                           function=function)


def _ordinary():
    x = 1
    return x


def _starts_a_cluster(tmp_path):
    from hipfrac_core.cohort import run_cohort

    return run_cohort([], tmp_path, workers=2, processes=False)


def _no_cluster(tmp_path):
    from hipfrac_core.cohort import run_cohort

    return run_cohort([], tmp_path, workers=0)


@pytest.mark.parametrize(("item", "reasons"), [
    (_item("tests/ui/test_hipapp_browser.py"), ["browser"]),
    (_item("tests/test_notebooks.py"), ["notebook"]),
    (_item("tests/reliability/test_resource_limits.py"), ["catalogue"]),
    (_item("tests/store/test_store.py", fixtures=["db", "pg_url"]), ["postgres"]),
    (_item("tests/store/test_store.py", fixtures=["db"], params={"db": "postgresql"}), ["postgres"]),
    (_item("tests/store/test_store.py", fixtures=["db"], params={"db": "sqlite"}), []),
    (_item("tests/cohort/test_cohort_runner.py", function=_starts_a_cluster), ["dask"]),
    (_item("tests/cohort/test_cohort_runner.py", function=_no_cluster), []),
    (_item("tests/femur/test_overlay.py", function=_ordinary), []),
], ids=["ui", "notebook", "catalogue", "pg_url", "db-postgresql", "db-sqlite", "dask", "workers=0", "ordinary"])
def test_slow_reasons(item, reasons):
    assert tiers.slow_reasons(item) == reasons


@pytest.mark.parametrize("suffix", ["", "[thread]", "[0-sqlite]"])
def test_a_measured_id_is_slow_in_every_parametrisation(suffix):
    key, why = next(iter(tiers.SLOW_NODE_IDS.items()))
    path, name = key.split("::")
    item = _item(path, nodeid=f"{key}{suffix}", function=_ordinary)
    assert tiers.slow_reasons(item) == [why]
    longer = _item(path, nodeid=f"{path}::{name}_and_more{suffix}", function=_ordinary)  # not a prefix match
    assert tiers.slow_reasons(longer) == []


def _collected(*args: str) -> list[str]:
    p = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                        "-p", "no:randomly", *args], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode in (0, 5), p.stdout + p.stderr  # 5: every item deselected
    return [line for line in p.stdout.splitlines() if "::" in line]


def test_not_slow_deselects_before_the_run():
    """The conftest marks at collection, before ``-m`` deselects: slow items never reach the fast tier."""
    files = ["tests/reliability/test_resource_limits.py", "tests/store/test_store.py"]
    every, fast = _collected(*files), _collected("-m", "not slow", *files)
    assert any("test_resource_limits" in i for i in every) and any("postgresql" in i for i in every)
    assert fast and not any("test_resource_limits" in i or "postgresql" in i for i in fast), fast
    assert set(fast) < set(every)
    assert _collected("-m", "postgres", *files) == [i for i in every if "postgresql" in i]
