"""Root conftest: the test tiers.

``pytest -m "not slow"`` is the fast tier for development; the README's
``pytest -n 2`` runs everything (the CI tier).  A test is ``slow`` when it
drives a browser, executes the notebooks, runs the subprocess bad-input
catalogue, starts a Dask cluster or a PostgreSQL server, or was measured to
take more than a few seconds (``--durations``; the default ``addopts`` print
the 15 slowest of every run).

The marks are added here, at collection, by path, by fixture and by node id,
so that a test file need not be edited to be put in the right tier (and a new
test in a slow folder, or one that asks for a slow fixture, is slow without
anyone remembering to mark it).  An explicit ``@pytest.mark.slow`` in a test
file still works.  Every reason a test is slow is also a marker of its own
(``browser``, ``notebook``, ``catalogue``, ``dask``, ``postgres``), so
``-m "not browser"`` etc. select by cause; all are registered in
``pyproject.toml`` (``--strict-markers``).

It also spreads the README's ``pytest -n 2`` over its two workers (issue 25):
``--dist loadgroup`` (``pyproject.toml``) hands out one test at a time to
whichever worker is free, except the tests of :data:`XDIST_GROUPS`, which
share one expensive server (a hipapp in another mode, JupyterLab) and go to
one worker together, so that it is started once, not once per worker; and
the items are ordered longest first (:func:`start_first_rank`: the grouped
servers, the browser tests, the notebooks, then the other slow tests, then
the fast ones), whole modules kept together so that module fixtures are
built once, so that no long test starts last while the other worker idles.

It also keeps the tests' case-store keys out of the user's home: every store
a test creates writes its pseudonymisation key file into one temporary key
folder (``HIPFRAC_KEY_DIR``, set for the whole session so that the CLI and
notebook subprocesses inherit it), and a ``HIPFRAC_KEY_FILE`` of the
developer's environment is ignored.
"""

from __future__ import annotations

import inspect
import os
import re
from pathlib import Path

import pytest

from hipfrac_core.report import _jsonschema
from hipfrac_core.store.keys import KEY_DIR_ENV, KEY_FILE_ENV

ROOT = Path(__file__).resolve().parents[1]

# jsonschema as the CLI imports it (hipfrac_core.report._jsonschema: without its optional format-checker
# plugins), before any test module imports it: rfc3987_syntax, one of those plugins, builds a Lark grammar on
# import, which every pytest process paid (the controller, each xdist worker, the child runs of
# tests/test_tiers.py).  nbmake, whose plugin imports nbformat and with it jsonschema when pytest starts, is
# off for the same reason (``-p no:nbmake`` in pyproject.toml's addopts; ``pytest -p nbmake --nbmake
# notebooks/`` turns it back on).  Together: 6.0-6.6 s -> 3.5-3.9 s of CPU for a pytest --collect-only of
# three test files (2026-12-22, 2 cores at load 20-40, two runs each).
_jsonschema()

# --------------------------------------------------------------------------- by path (relative to the repository)
SLOW_PATHS: dict[str, str] = {
    "tests/ui/": "browser",  # playwright + Debian's chromium against a hipapp server
    "tests/test_notebooks.py": "notebook",  # executes every notebook in a kernel
    "tests/reliability/test_bad_input_catalogue.py": "catalogue",  # ~100 runs of the CLI, 25 of them subprocesses
    "tests/reliability/test_resource_limits.py": "catalogue",  # subprocesses under RLIMIT_AS
    "notebooks/": "notebook",  # nbmake's items, when run with --nbmake
}

# --------------------------------------------------------------------------- by fixture
SLOW_FIXTURES: dict[str, str] = {
    "browser": "browser",
    "page": "browser",
    "app_server": "browser",  # a hipapp (Panel) server in a subprocess
    "app_server_class": "browser",
    "app_server_no_demo": "browser",  # the same, without the demo patient (one per session)
    "pg_server": "postgres",  # starts a throwaway PostgreSQL cluster (initdb + pg_ctl)
    "pg_url": "postgres",
}

# ``db`` is parametrised over the engines; its "postgresql" case asks for pg_url at run time
# (request.getfixturevalue), so it is found by its parameter, not by its fixture names.
SLOW_PARAMS: dict[tuple[str, str], str] = {
    ("db", "postgresql"): "postgres",
}

# --------------------------------------------------------------------------- by node id (measured)
# Tests measured to take more than 5 s of their own (the call, not a module fixture they share with fast
# tests), with ``pytest -n 1 -m "not slow" --durations=0`` per folder on 2 cores shared with another run
# (2026-12-21: the fast tier's folders summed to about 420 s before these were moved out).  A key is
# ``path::test_name`` and covers every parametrisation of the test; ``tests/test_tiers.py`` checks that
# each names a test that exists.  Keep each with its reason and its measured time.
SLOW_NODE_IDS: dict[str, str] = {
    # a whole demo assessment, then the background ensemble to its end (21.7 s thread, 19.3 s process)
    "tests/hipapp/test_hipapp_ensemble.py::test_background_ensemble_runs_after_the_change_not_inside_it": "slow",
    "tests/hipapp/test_hipapp_ensemble.py::test_ensemble_summary_for_the_demo_and_after_a_head_circle_correction": "slow",  # 5.6 s
    # GUI exports filed as visits: two or more assessments and reports each (17.3 s, 16.0 s, 7.9 s, 7.8 s)
    "tests/hipapp/test_history.py::test_two_exports_make_a_history_and_the_second_report_has_the_trend": "slow",
    "tests/hipapp/test_history.py::test_the_report_step_exports_into_the_record_and_the_patient_step_relists": "slow",
    "tests/hipapp/test_history.py::test_an_export_that_cannot_be_written_files_no_visit": "slow",
    "tests/hipapp/test_history.py::test_a_scan_without_a_patient_id_has_no_history": "slow",
    "tests/hipapp/test_hipapp_app.py::test_report_written_into_the_chosen_folder_only": "slow",  # 10.0 s
    "tests/store/test_assess_history.py::test_two_visits_make_a_history_under_a_keyed_hash": "slow",  # 7.3 s
    # one assessment and one qa add, filed under a --key-file (9.0 s)
    "tests/store/test_store_keys_cli.py::test_assess_history_and_qa_use_the_key_file_they_are_given": "slow",
    # Sobol sensitivity ensembles: through the CLI (16.8 s; 14.6 s of CPU at load 15 with 5 + 4 measurement draws,
    # 2026-12-22), and with the case's FE options (6.4 s)
    "tests/test_ensemble_cli.py::test_sensitivity_gives_sobol_indices_and_measurement_uncertainty": "slow",
    "tests/ensemble/test_normal_ensemble.py::test_variants_and_sobol_run_with_the_case_fe_options": "slow",
    # the executed python blocks of a docs page: docs/model.md runs the benchmark and validation functions
    # (79.8 s of CPU at load 25-34, 2026-12-22); until then marked "browser" by its parameter's name, page
    "tests/test_docs_examples.py::test_python_examples_run": "slow",
    # starts a 2-worker LocalCluster through a helper (_queue(..., 2, ...)), which _starts_dask does not read
    "tests/qa/test_qa_cli.py::test_queue_a_manifest_on_two_dask_workers": "dask",
}


def _measured_slow(rel: str, nodeid: str) -> list[str]:
    """SLOW_NODE_IDS' reason for the test ``nodeid`` in the file ``rel`` (whatever the rootdir), if listed."""
    name = nodeid.split("::", 1)[-1].split("[", 1)[0]  # every parametrisation of a listed test
    key = f"{rel}::{name}"
    return [SLOW_NODE_IDS[key]] if key in SLOW_NODE_IDS else []


# --------------------------------------------------------------------------- by source: a Dask cluster
# A test whose own source starts a Dask LocalCluster (directly, or through run_cohort / the cohort
# command with workers > 0) is slow, wherever it is.  Helpers called by the test are not read: those
# tests are in SLOW_NODE_IDS.
_DASK_SOURCE = re.compile(r"LocalCluster\(|\bworkers=[1-9]\d*\s*[,)]|[\"']--workers[\"'],\s*[\"'][1-9]")


def _starts_dask(item) -> bool:
    fn = getattr(item, "function", None)
    if fn is None:
        return False
    try:
        src = inspect.getsource(fn)
    except (OSError, TypeError):
        return False
    body = src.split(":\n", 1)[-1] if src.lstrip().startswith("@") else src  # not the decorators' arguments
    return bool(_DASK_SOURCE.search(body))


def _relpath(item) -> str:
    try:
        return Path(str(item.path)).resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return Path(str(item.path)).as_posix()


def slow_reasons(item) -> list[str]:
    """Why ``item`` is slow (marker names), empty when it belongs to the fast tier."""
    why: list[str] = []
    rel = _relpath(item)
    why += [m for p, m in SLOW_PATHS.items() if rel == p or (p.endswith("/") and rel.startswith(p))]
    names = set(getattr(item, "fixturenames", ()))
    why += [m for f, m in SLOW_FIXTURES.items() if f in names]
    params = getattr(getattr(item, "callspec", None), "params", {})
    why += [m for (k, v), m in SLOW_PARAMS.items() if params.get(k) == v]
    why += _measured_slow(rel, item.nodeid)
    if rel.endswith(".ipynb"):
        why.append("notebook")
    if _starts_dask(item):
        why.append("dask")
    return list(dict.fromkeys(why))


# --------------------------------------------------------------------------- spreading over xdist workers
# Modules whose tests share one server of their own (a module fixture overriding ``app_server``, or a session
# one shared by modules): one xdist group each, so under ``--dist loadgroup`` one worker runs them all and the
# server starts once.  Modules that share a server share a group.  (The demo server of tests/ui/conftest.py is
# left to both workers: its tests are too many to serialise on one.)
XDIST_GROUPS: dict[str, str] = {
    "tests/ui/test_hipapp_contour_first_drag.py": "hipapp-no-demo",  # tests/ui/conftest.py: app_server_no_demo
    "tests/ui/test_hipapp_no_fri_browser.py": "hipapp-no-demo",
    "tests/ui/test_hipapp_qa_browser.py": "hipapp-review-three-scans",
    "tests/ui/test_hipapp_qa_first_drag.py": "hipapp-review-two-scans",
    "tests/ui/test_jupyter_offline.py": "jupyterlab",
    "tests/pacs/": "orthanc",  # a folder (trailing /): tests/pacs/conftest.py's Orthanc starts once per worker
}


def xdist_group_of(rel: str) -> str | None:
    """The xdist group of the module at ``rel`` (an exact path or a folder prefix of XDIST_GROUPS), if any."""
    if rel in XDIST_GROUPS:
        return XDIST_GROUPS[rel]
    return next((g for p, g in XDIST_GROUPS.items() if p.endswith("/") and rel.startswith(p)), None)


# Longest first: the kinds of slow test in the order their modules start (a lower rank starts earlier).
_START_ORDER = ("browser", "notebook", "dask", "postgres", "catalogue", "slow")


def start_first_rank(item) -> int:
    """Where ``item``'s module goes in the run: 0 grouped servers, 1 browser, 2 notebooks ... last the fast tier."""
    if xdist_group_of(_relpath(item)) is not None:
        return 0
    marks = {m.name for m in item.iter_markers()}
    return next((1 + i for i, kind in enumerate(_START_ORDER) if kind in marks), 1 + len(_START_ORDER))


@pytest.hookimpl(tryfirst=True)  # before the -m deselection of pytest's mark plugin
def pytest_collection_modifyitems(config, items):
    for item in items:
        for why in slow_reasons(item):
            if why != "slow":
                item.add_marker(getattr(pytest.mark, why))
            item.add_marker(pytest.mark.slow)
        group = xdist_group_of(_relpath(item))
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


class _LongestFirst:
    """Orders the run (a plugin object: a conftest has one ``pytest_collection_modifyitems`` of its own)."""

    @pytest.hookimpl(trylast=True)  # after the -m deselection and pytest's own (fixture-scope) reordering
    def pytest_collection_modifyitems(self, items):
        """Modules in :func:`start_first_rank` order; a module's items keep their order and stay together."""
        rel = {id(it): _relpath(it) for it in items}
        module_rank: dict[str, int] = {}
        first_seen: dict[str, int] = {}
        for i, item in enumerate(items):
            key = rel[id(item)]
            module_rank[key] = min(module_rank.get(key, 99), start_first_rank(item))
            first_seen.setdefault(key, i)
        items[:] = sorted(items, key=lambda it: (module_rank[rel[id(it)]], first_seen[rel[id(it)]]))


def pytest_configure(config):
    config.pluginmanager.register(_LongestFirst(), "hipfrac-longest-first")


@pytest.fixture(scope="session", autouse=True)
def private_key_folder(tmp_path_factory):
    """The key folder of every store the tests make: a temporary one, never ``~/.config/hipfrac/keys``.

    Session-scoped and set in ``os.environ`` itself (not ``monkeypatch``):
    module fixtures that create stores run after it, and subprocesses inherit it.
    """
    folder = tmp_path_factory.mktemp("hipfrac-keys")
    saved = {k: os.environ.get(k) for k in (KEY_DIR_ENV, KEY_FILE_ENV)}
    os.environ[KEY_DIR_ENV] = str(folder)
    os.environ.pop(KEY_FILE_ENV, None)
    try:
        yield folder
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# --------------------------------------------------------------------------- the one browser of a worker
#: Debian's chromium (``.ci/run`` installs it; never a downloaded browser).
CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="session")
def browser():
    """One headless chromium per test process, shared by every browser test (tests/ui/, tests/pacs/).

    Here rather than in tests/ui/conftest.py because playwright's sync API runs one event loop per
    process: a second ``sync_playwright()`` while this one lives fails ("using Playwright Sync API
    inside the asyncio loop") and leaves that loop marked as running for every later test. Tests
    that need sessions of their own open contexts on it (``browser.new_context()``).
    """
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=CHROMIUM,
            headless=True,
            args=["--no-sandbox", "--disable-background-networking", "--disable-gpu"],
        )
        yield b
        b.close()
