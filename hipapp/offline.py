"""Keep a served hipapp offline: every Panel stylesheet from the app's own server.

Panel points a component's stylesheets (``loading.css``, ``alerts.css``, the
theme's ``default.css``/``native.css``) at its CDN whenever the Bokeh model
is built or updated outside a served document: a pane updated while its tab
is not shown (``Tabs(dynamic=True)`` detaches hidden tabs), a plot replaced
after a re-upload, a view rendered for the warm-up.  Panel decides that in
one function, ``panel.io.resources.patch_stylesheet(stylesheet, dist_url)``,
called with ``dist_url = CDN_DIST`` when the model has no served document.

:func:`serve_locally` makes that fallback the server's own static folder
(``static/extensions/panel/``, which ``pn.serve`` always serves), so no
interaction makes the browser ask another host.  It is installed by the
``hipapp`` command and by ``hipapp/serve.py`` before serving.

In Jupyter there is no server of Panel's to point at (issue 20): Panel's
notebook output loads BokehJS and Panel's JavaScript from the CDN unless
``pn.config.inline`` is set, and even then the stylesheets of components
built or updated after the first render (a tab switch with
``Tabs(dynamic=True)``, a new patient, the loading spinner) keep their CDN
URLs.  :func:`inline_notebook` (called by ``hipapp.App`` when it runs in a
Jupyter kernel, before ``pn.extension``) sets ``pn.config.inline`` and makes
that same fallback a ``data:`` URL holding the stylesheet itself (its own
relative ``url(...)`` references, the spinners' SVGs, inlined too), so the
browser asks no host at all for them; Panel's own replacement at the first
render (``InlineStyleSheet``) gets the same inlined text.  The served app is
not touched by it: a model of a served document is patched as before.
"""
from __future__ import annotations

import base64
import mimetypes
import re
from functools import lru_cache
from pathlib import Path

__all__ = ["serve_locally", "installed", "inline_notebook", "notebook_installed", "in_notebook", "inline_css"]

_MARK = "_hipapp_local"
_NB_MARK = "_hipapp_inline"
_CSS_URL = re.compile(r"""url\(\s*(['"]?)([^'")]+)\1\s*\)""")


def installed() -> bool:
    import panel.io.resources as resources

    return bool(getattr(resources.patch_stylesheet, _MARK, False))


def serve_locally() -> None:
    """Make Panel's CDN fallback for component stylesheets the local static path (idempotent)."""
    import panel.io.resources as resources
    import panel.reactive as reactive

    if installed():
        return
    original = resources.patch_stylesheet

    def patch_stylesheet(stylesheet, dist_url):
        if dist_url == resources.CDN_DIST:
            dist_url = resources.get_dist_path(cdn=False)
        return original(stylesheet, dist_url)

    setattr(patch_stylesheet, _MARK, True)
    patch_stylesheet.__wrapped__ = original
    # reactive imported the function by name; theme.base imports it from
    # resources at call time (so the module attribute covers it)
    resources.patch_stylesheet = patch_stylesheet
    reactive.patch_stylesheet = patch_stylesheet


def in_notebook() -> bool:
    """True when running in a Jupyter kernel (an IPython shell with a kernel), not under a server."""
    import sys

    if "IPython" not in sys.modules:
        return False
    try:
        ip = sys.modules["IPython"].get_ipython()
    except AttributeError:  # an IPython too old or too stubbed to have get_ipython: not a kernel
        return False
    return ip is not None and getattr(ip, "kernel", None) is not None


def notebook_installed() -> bool:
    import panel.io.resources as resources

    return bool(getattr(resources.patch_stylesheet, _NB_MARK, False))


def _data_url(path: Path) -> str:
    mime = mimetypes.guess_type(path.name)[0] or ("image/svg+xml" if path.suffix == ".svg" else "text/plain")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


@lru_cache(maxsize=None)
def inline_css(path: str) -> str:
    """The stylesheet at ``path`` with every relative ``url(...)`` in it replaced by a ``data:`` URL of the file."""
    css_path = Path(path)
    css = css_path.read_text(encoding="utf-8")

    def sub(m):
        ref = m.group(2).strip()
        if ref.startswith(("data:", "http:", "https:", "//", "#")):
            return m.group(0)
        target = (css_path.parent / ref.split("?")[0].split("#")[0]).resolve()
        if not target.is_file():
            return m.group(0)
        if target.suffix == ".css":
            body = inline_css(str(target))
            return f"url('data:text/css;base64,{base64.b64encode(body.encode('utf-8')).decode('ascii')}')"
        return f"url('{_data_url(target)}')"

    return _CSS_URL.sub(sub, css)


def _dist_file(url: str) -> Path | None:
    """Panel's own file behind a CDN or local-static stylesheet URL, or None."""
    import panel.io.resources as resources

    path = url.split("?")[0]
    for prefix in (resources.CDN_DIST, resources.LOCAL_DIST):
        if prefix in path:
            rel = path.split(prefix, 1)[1]
            f = (resources.DIST_DIR / rel).resolve()
            if f.is_file() and resources.DIST_DIR.resolve() in f.parents:
                return f
    return None


def _css_data_url(url: str) -> str | None:
    f = _dist_file(url)
    if f is None:
        return None
    return "data:text/css;base64," + base64.b64encode(inline_css(str(f)).encode("utf-8")).decode("ascii")


def inline_notebook() -> None:
    """In a Jupyter kernel: every Panel resource inline, now and for the components built later (idempotent).

    Sets ``pn.config.inline`` (BokehJS, Panel's JS and the first render's
    stylesheets in the output), and turns the CDN fallback of later
    stylesheets into ``data:`` URLs of Panel's own files.  A model of a
    served document (``dist_url`` other than the CDN's) is left to Panel.
    """
    import panel as pn
    import panel.io.notebook as notebook
    import panel.io.resources as resources
    import panel.reactive as reactive
    from bokeh.models import InlineStyleSheet

    pn.config.inline = True
    if notebook_installed():
        return
    original = resources.patch_stylesheet

    def patch_stylesheet(stylesheet, dist_url):
        if dist_url == resources.CDN_DIST:
            try:
                url = stylesheet.url
            except AttributeError:  # a stylesheet without a url (inline text): nothing to fetch, leave it to Panel
                url = None
            data = _css_data_url(url) if isinstance(url, str) else None
            if data is not None:
                try:
                    stylesheet.url = data
                except (AttributeError, ValueError):  # a read-only or validating model refuses a data: URL
                    return original(stylesheet, dist_url)
                return
        return original(stylesheet, dist_url)

    setattr(patch_stylesheet, _NB_MARK, True)
    patch_stylesheet.__wrapped__ = original
    resources.patch_stylesheet = patch_stylesheet
    reactive.patch_stylesheet = patch_stylesheet

    original_replace = notebook.replace_inline_css

    def replace_inline_css(stylesheet):
        f = _dist_file(str(stylesheet.url))
        if f is None:
            return original_replace(stylesheet)
        return InlineStyleSheet(css=inline_css(str(f)))

    replace_inline_css.__wrapped__ = original_replace  # type: ignore[attr-defined]
    notebook.replace_inline_css = replace_inline_css
