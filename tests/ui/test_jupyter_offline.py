"""``import hipapp; hipapp.App()`` in a real JupyterLab, offline (issue 20).

A JupyterLab server (the venv's ``jupyter lab``) runs on 127.0.0.1 on a free
port with a token, in a temporary root folder, with its config, data, runtime
and IPython folders in ``tmp`` (nothing of the developer's own Jupyter set-up is
read) and a kernel spec that is this venv's python with the worktree on
``sys.path``.  Debian's chromium (playwright) opens a notebook holding only
``import hipapp; hipapp.App()`` and runs it; then

* the app renders: the six tabs and the demo patient's FRIs on the Contour tab;
* a head-circle drag on the Contour tab changes the FRI (the comm round trip
  from the browser to the kernel and back works);
* no request of the page leaves loopback: every request is recorded and every
  one to another host is refused by a route (and fails the test), including
  the stylesheets of the components Panel builds after a tab switch;
* nothing is thrown in the page.

JupyterLab's own calls out (news/announcements, the update check, the
extension manager's PyPI listing) are switched off on its command line; the
page check would see the front end's, and the server's are never started.

The classic-notebook interface (Notebook 7, when ``notebook`` is installed)
gets the same page check on the same server: it renders and every tab is
built, without the demo patient (the JupyterLab test computes it).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlparse

import pytest
from conftest import REPO, free_port
from test_hipapp_browser import _TO_SCREEN, fri_values, mouse_drag

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TABS = ["1 Patient", "2 Contour", "3 Fall", "4 Animation", "5 Stress", "6 Report"]
KERNEL = "hipfrac-test-kernel"
LOOPBACK = {"127.0.0.1", "localhost", "[::1]", "::1"}


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


class JupyterLab:
    """``python -m jupyterlab`` on a free loopback port, in a temporary world; stopped by its pid."""

    def __init__(self, tmp: Path, timeout=90):
        self.port = free_port()
        self.token = "hipfrac-test-token"
        self.root = tmp / "root"
        self.root.mkdir()
        home = tmp / "jupyter"
        env = dict(os.environ)
        for var, sub in (("JUPYTER_CONFIG_DIR", "config"), ("JUPYTER_DATA_DIR", "data"),
                         ("JUPYTER_RUNTIME_DIR", "runtime"), ("IPYTHONDIR", "ipython")):
            (home / sub).mkdir(parents=True)
            env[var] = str(home / sub)
        env.pop("BOKEH_RESOURCES", None)
        env.pop("PANEL_INLINE", None)  # the fix must not need it
        env["JUPYTER_PLATFORM_DIRS"] = "1"
        env["PYTHONUNBUFFERED"] = "1"
        # the kernel: this python, the worktree first on sys.path (as tests/test_notebooks.py's kernel)
        kdir = home / "data" / "kernels" / KERNEL
        kdir.mkdir(parents=True)
        kenv = {"PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]),
                "HIPAPP_OUTPUT": str(tmp / "reports")}
        (kdir / "kernel.json").write_text(json.dumps({
            "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "hipfrac test", "language": "python", "env": kenv,
        }))
        self.url = f"http://127.0.0.1:{self.port}"
        # no call out of JupyterLab: news/announcements, update check, the extension manager (PyPI)
        (home / "config" / "jupyter_server_config.json").write_text(json.dumps({
            "ServerApp": {"root_dir": str(self.root), "open_browser": False, "allow_remote_access": False,
                          "port_retries": 0, "allow_root": os.geteuid() == 0},
            "IdentityProvider": {"token": self.token},
            "LabApp": {"news_url": None, "check_for_updates_class": "jupyterlab.NeverCheckForUpdate",
                       "extension_manager": "readonly", "workspaces_dir": str(home / "workspaces"),
                       "expose_app_in_browser": True},
            "JupyterNotebookApp": {"expose_app_in_browser": True},
            "KernelSpecManager": {"allowed_kernelspecs": [KERNEL]},
            "MappingKernelManager": {"default_kernel_name": KERNEL},
        }))
        # and the front end's news toast (it would only ask, but it is noise in the screenshots)
        (home / "config" / "labconfig").mkdir()
        (home / "config" / "labconfig" / "page_config.json").write_text(json.dumps(
            {"disabledExtensions": {"@jupyterlab/apputils-extension:announcements": True}}))
        args = [sys.executable, "-m", "jupyterlab", "--no-browser", "--ip=127.0.0.1", f"--port={self.port}"]
        self.log = open(tmp / "jupyter.log", "w+")
        self.proc = subprocess.Popen(args, cwd=self.root, env=env, stdout=self.log, stderr=subprocess.STDOUT)
        t0 = time.time()
        while time.time() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"jupyter lab exited with {self.proc.returncode}:\n{self.output()}")
            try:
                with urllib.request.urlopen(f"{self.url}/api/status?token={self.token}", timeout=5) as r:
                    if r.status == 200:
                        return
            except OSError:
                time.sleep(0.3)
        raise RuntimeError(f"jupyter lab did not answer within {timeout} s:\n{self.output()}")

    def write_notebook(self, name: str, source: str) -> str:
        nb = {
            "cells": [{"cell_type": "code", "execution_count": None, "id": "hipapp-cell", "metadata": {},
                       "outputs": [], "source": source}],
            "metadata": {"kernelspec": {"name": KERNEL, "display_name": "hipfrac test", "language": "python"},
                         "language_info": {"name": "python"}},
            "nbformat": 4, "nbformat_minor": 5,
        }
        (self.root / name).write_text(json.dumps(nb))
        return name

    def output(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()[-5000:]

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def jupyter(tmp_path_factory):
    if not _have("jupyterlab"):
        pytest.skip("jupyterlab is not installed (it is in the test extras: pip install -e '.[test]')")
    server = JupyterLab(tmp_path_factory.mktemp("jupyter"))
    yield server
    server.stop()


@pytest.fixture
def offline_page(browser):
    """A page whose requests are all recorded; any to a host other than loopback is refused (and reported)."""
    ctx = browser.new_context(viewport={"width": 1400, "height": 1400})
    external, requests, errors = [], [], []

    def route(r):
        u = urlparse(r.request.url)
        if u.scheme in ("http", "https", "ws", "wss") and u.hostname not in LOOPBACK:
            external.append(r.request.url)
            r.abort()
        else:
            r.continue_()

    ctx.route("**/*", route)
    pg = ctx.new_page()
    pg.set_default_timeout(60_000)
    pg.on("request", lambda req: requests.append(req.url))
    pg.websockets = []
    pg.on("websocket", lambda ws: (pg.websockets.append(ws.url), requests.append(ws.url)))
    pg.stacks = []
    pg.on("pageerror", lambda exc: (errors.append(str(exc)), pg.stacks.append(exc.stack or "")))
    pg.external, pg.requests, pg.errors = external, requests, errors
    yield pg
    ctx.close()


def _external(page) -> list[str]:
    seen = [u for u in page.requests
            if urlparse(u).scheme in ("http", "https", "ws", "wss") and urlparse(u).hostname not in LOOPBACK]
    return sorted(set(page.external) | set(seen))


_KERNEL_STATUS = """() => {
  const w = window.jupyterapp && window.jupyterapp.shell.currentWidget;
  const k = w && w.sessionContext && w.sessionContext.session && w.sessionContext.session.kernel;
  return k ? k.status : null;
}"""


def _wait_kernel_idle(page, quiet_s=1.0, timeout_s=60.0):
    """Until the notebook's kernel has been idle for ``quiet_s`` (it answers the browser at once then)."""
    deadline, since = time.time() + timeout_s, None
    while time.time() < deadline:
        if page.evaluate(_KERNEL_STATUS) == "idle":
            since = since or time.time()
            if time.time() - since >= quiet_s:
                return
        else:
            since = None
        time.sleep(0.1)
    raise AssertionError(f"the kernel was not idle within {timeout_s} s")


def _open_and_run(page, url: str):
    page.goto(url)
    page.wait_for_selector(".jp-Notebook .jp-Cell", timeout=60_000)
    _wait_kernel_idle(page, quiet_s=0.2)  # the kernel has started
    page.errors_before_run = len(page.errors)
    page.evaluate("() => window.jupyterapp.commands.execute('notebook:run-all-cells')")


# JS: the head-centre handle's x in the browser's copy of the plot data (the first PointDraw renderer's)
_HANDLE_X = """() => {
  for (const doc of Bokeh.documents)
    for (const m of doc.all_models)
      if (m.type === 'PointDrawTool' && m.renderers.length) return m.renderers[0].data_source.data.x[0];
  return null;
}"""


def _tab(page, title):
    page.locator(".bk-tab", has_text=title).first.click()
    time.sleep(0.5)


def _wait_demo(page):
    page.wait_for_selector(".hipapp-step-report >> text=✓", timeout=90_000)


def test_hipapp_in_jupyterlab_renders_drags_and_stays_offline(jupyter, offline_page, artifacts):
    page = offline_page
    nb = jupyter.write_notebook("hipapp_lab.ipynb", "import hipapp\nhipapp.App()")
    _open_and_run(page, f"{jupyter.url}/lab/tree/{nb}?token={jupyter.token}")
    try:
        for title in TABS:
            page.locator(".bk-tab", has_text=title).first.wait_for(state="visible", timeout=90_000)
        _wait_demo(page)
        _tab(page, "2 Contour")
        page.wait_for_selector(".hipapp-contour-fri >> text=neck", timeout=60_000)
        fri0 = fri_values(page, ".hipapp-contour-fri")
        assert set(fri0) == {"neck", "intertrochanter", "subtrochanter", "whole"}, fri0
        hx, hy = (float(page.locator(f"{c} input").first.input_value()) for c in (".hipapp-hx", ".hipapp-hy"))
        page.locator(".hipapp-hx").first.scroll_into_view_if_needed()
        page.wait_for_function("() => Bokeh.documents.some(d => d.get_model_by_name('hip-contour') !== null)")
        pos = page.evaluate(_TO_SCREEN, ["hip-contour", hx, hy])
        assert pos is not None, "contour plot view not found"
        sx, sy, _ = pos
        _wait_kernel_idle(page)  # the tab switch's redraw has been sent
        if not (0 < sy < page.viewport_size["height"]):
            page.mouse.wheel(0, sy - page.viewport_size["height"] / 2)
            time.sleep(0.5)
            sx, sy, _ = page.evaluate(_TO_SCREEN, ["hip-contour", hx, hy])
        mouse_drag(page, sx, sy, 30, 20)
        if page.evaluate(_HANDLE_X) == pytest.approx(hx, abs=1e-6):
            # JupyterLab takes the first press on an output's canvas for itself (BokehJS never sees that
            # gesture: the handle has not moved in the browser); a person drags again, so does the test
            time.sleep(0.5)
            mouse_drag(page, sx, sy, 30, 20)
        page.wait_for_selector(".hipapp-corrections >> text=Head circle", timeout=30_000)
        deadline = time.time() + 30
        while time.time() < deadline and fri_values(page, ".hipapp-contour-fri") == fri0:
            time.sleep(0.2)
        fri1 = fri_values(page, ".hipapp-contour-fri")
        assert fri1 != fri0 and set(fri1) == set(fri0), (fri0, fri1)
        # more components built after the first render: the other tabs
        for title in ("3 Fall", "5 Stress", "6 Report", "1 Patient"):
            _tab(page, title)
        time.sleep(1.0)
    finally:
        page.screenshot(path=str(artifacts / "jupyterlab_hipapp.png"))
    assert _external(page) == [], f"requests left loopback: {_external(page)}"
    assert page.errors == [], f"errors thrown in the page: {page.errors}"
    assert any("/api/kernels/" in u for u in page.websockets), page.websockets  # the kernel's, on loopback


@pytest.mark.skipif(not _have("notebook"), reason="the notebook package (Notebook 7) is not installed")
def test_hipapp_in_the_classic_notebook_interface_renders_offline(jupyter, offline_page, artifacts):
    """Notebook 7's interface (``/notebooks/...``) on the same server: renders, builds every tab, stays offline.

    Without the demo patient (its assessment is the JupyterLab test's): this is about the page's resources.
    """
    page = offline_page
    nb = jupyter.write_notebook("hipapp_nb.ipynb", "import hipapp\nhipapp.App(demo=False)")
    _open_and_run(page, f"{jupyter.url}/notebooks/{nb}?token={jupyter.token}")
    try:
        for title in TABS:
            page.locator(".bk-tab", has_text=title).first.wait_for(state="visible", timeout=90_000)
        page.wait_for_selector(".hipapp-header >> text=hipfrac", timeout=60_000)
        for title in TABS[1:] + TABS[:1]:  # each tab's components are built when it is first shown
            _tab(page, title)
        _wait_kernel_idle(page)
        time.sleep(1.0)
    finally:
        page.screenshot(path=str(artifacts / "notebook7_hipapp.png"))
    assert _external(page) == [], f"requests left loopback: {_external(page)}"
    # Notebook 7.7's own page throws "Cannot read properties of undefined (reading 'schema')" while it loads,
    # before any cell has run (a notebook holding only "1+1" does too): that one is its own, from its bundle
    n = page.errors_before_run
    theirs = [e for e, st in zip(page.errors[:n], page.stacks[:n]) if "/static/notebook/" not in st]
    assert theirs == [], f"errors thrown in the page while it loaded: {theirs}"
    assert page.errors[n:] == [], f"errors thrown in the page after the cell ran: {page.errors[n:]}"
