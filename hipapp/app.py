"""The hipapp application: six steps in tabs over one AppState, and the `hipapp` command.

Three ways to run it:

* ``hipapp`` -- serves on http://127.0.0.1:5006 and opens a browser
  (``--port``, ``--no-browser``, ``--address`` (warns when not loopback),
  ``--no-demo`` to start empty; ``--pacs URL --db DB``: "Open from PACS" on
  the Patient step and "Send to PACS" on the Report step, docs/pacs.md);
* ``panel serve hipapp/serve.py``;
* in Jupyter: ``import hipapp; hipapp.App()`` as the last line of a cell.

The review mode (issue 14), ``hipapp --qa MANIFEST_OR_DB --db DB --reviewer
NAME``, serves :class:`hipapp.views.QAView` instead: a manifest (``.csv``) is
first segmented, flagged and queued into ``--db``; a store is opened as is.
"""

from __future__ import annotations

import argparse
import html
import ipaddress
import socket
import sys
import threading
import types
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import panel as pn
import param
from sqlalchemy.exc import SQLAlchemyError

from hipfrac_core.errors import HipfracError, InputError

from .offline import in_notebook, inline_notebook, serve_locally
from .qa_state import ReviewSession, store_label
from .sessions import (
    CHECK_UNUSED_SESSIONS_MS,
    UNUSED_SESSION_LIFETIME_MS,
    install_stop_signals,
    on_session_end,
    sessions_endpoint,
    stop_workers,
)
from .state import MAX_UPLOAD_BYTES, STEPS, AppState, internal_error, refusal_text, start_ensemble_process
from .views import AnimationView, ContourView, FallView, PatientView, QAView, ReportView, StressView

__all__ = [
    "App",
    "create_app",
    "create_page",
    "create_qa_app",
    "open_review_store",
    "main",
    "is_loopback",
    "address_warning",
    "warm_up",
]

TITLES = {
    "patient": "1 Patient",
    "contour": "2 Contour",
    "fall": "3 Fall",
    "animation": "4 Animation",
    "stress": "5 Stress",
    "report": "6 Report",
}

_NAME = {ContourView: "contour", AnimationView: "animation", StressView: "stress"}

_ext_loaded = False


class LazyViews(Mapping):
    """The App's step views by name, each built on first access (issue 20).

    Building all six views was most of a served session's server CPU, for tabs the user may never open (the
    Stress step's ensemble figures alone about a fifth); a session now builds the Patient view and the header
    only, and each other view when its tab is first shown or when code reads it (``app.views["stress"]``:
    export, tests).  Measured 2026-12-22 (App, its Bokeh models, the demo load and the document's JSON, 8
    sessions after a warm-up, load 20-30 on 2 CPUs): 0.71 s median per session before, 0.43-0.52 s after.  ``on_build(name, view)``
    is called once per view, right after it is built (the App puts it into its tab there).
    """

    def __init__(
        self, factories: Mapping[str, Callable[[], Any]], on_build: Callable[[str, Any], None] | None = None
    ) -> None:
        self._factories = dict(factories)
        self._on_build = on_build
        self.built: dict[str, Any] = {}
        self._lock = threading.RLock()  # --threads: a tab click and a reader must not build a view twice

    def __getitem__(self, name: str) -> Any:
        view = self.built.get(name)
        if view is not None:
            return view
        with self._lock:
            if name not in self.built:
                view = self._factories[name]()  # KeyError for an unknown step, as a dict
                self.built[name] = view
                if self._on_build is not None:
                    self._on_build(name, view)
            return self.built[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._factories)

    def __len__(self) -> int:
        return len(self._factories)


def _ensure_extension():
    global _ext_loaded
    if not _ext_loaded:
        nb = in_notebook()
        if nb:
            inline_notebook()  # Jupyter: every JS and CSS resource in the output, none from a CDN (issue 20)
        pn.extension(sizing_mode="stretch_width", notifications=False)
        import holoviews as hv

        hv.extension("bokeh", logo=False, **({"inline": True} if nb else {}))
        _ext_loaded = True


class App(pn.viewable.Viewer):
    """The whole GUI: a header with the step status and one tab per step.

    Parameters
    ----------
    state : AppState, optional
        The model (a fresh one by default).
    demo : bool
        Load the bundled demo patient when first shown (default True).
    db : str, optional
        The case store (a SQLite path or a PostgreSQL URL) given with ``--db``, or None.
    """

    state = param.ClassSelector(class_=AppState)
    demo = param.Boolean(default=True)
    db = param.String(default=None, allow_None=True, doc="The case store (--db), or None.")
    pacs = param.Parameter(default=None, doc="(URL, config file or None) of --pacs, or None.")

    #: ``hipapp --eager-views`` (measurement only): every step's view built with the App, as before issue 20's fix.
    eager_views = False

    def __init__(self, **params):
        if params.get("state") is None:
            # the fall ensemble after every change, in a process of its own (never in a drag's way)
            params["state"] = AppState(ensemble_auto=True, ensemble_in_process=True)
        super().__init__(**params)
        _ensure_extension()
        s = self.state
        from .pacs_link import PacsLink  # --pacs: Open from / Send to PACS (issue 23)

        self.pacs_link = None if self.pacs is None else PacsLink(url=self.pacs[0], config_file=self.pacs[1], db=self.db)
        self._slots = {k: pn.Column(sizing_mode="stretch_width") for k in TITLES}  # a tab's view goes in on first show
        self.views = LazyViews(self._view_factories(), on_build=self._place_view)
        self.tabs = pn.Tabs(
            *[(TITLES[k], slot) for k, slot in self._slots.items()],
            sizing_mode="stretch_width",
            css_classes=["hipapp-tabs"],
        )
        self.tabs.param.watch(self._on_tab, "active")
        self._on_tab(types.SimpleNamespace(new=self.tabs.active))
        if self.eager_views:
            for _ in self.views.values():  # --eager-views (measurement only): every view built now
                pass
        self.header = pn.pane.HTML(css_classes=["hipapp-header"], sizing_mode="stretch_width")
        s.param.watch(lambda e: self._refresh_header(), ["revision"])
        self._demo_started = False
        if not s.outcomes:
            s.recompute()
        self._refresh_header()

    def _view_factories(self) -> dict[str, Callable[[], Any]]:
        """Each step's view, built by :class:`LazyViews` when its tab is first shown (or first read)."""
        s = self.state

        # views that draw only while shown: built shown or hidden, never drawn hidden
        def drawn(cls: type) -> Callable[[], Any]:
            return lambda: cls(state=s, active=self._shown() == _NAME[cls])

        return {
            "patient": lambda: PatientView(state=s, db=self.db, pacs=self.pacs_link),  # with a store: visits, exports
            "contour": drawn(ContourView),
            "fall": lambda: FallView(state=s),
            "animation": drawn(AnimationView),
            "stress": drawn(StressView),
            "report": lambda: ReportView(state=s, db=self.db, pacs=self.pacs_link),
        }

    def _shown(self) -> str:
        return list(TITLES)[self.tabs.active] if hasattr(self, "tabs") else "patient"

    def _place_view(self, name: str, view: Any) -> None:
        self._slots[name].objects = [view]

    def _on_tab(self, event: Any) -> None:
        shown = list(TITLES)[event.new]
        self.views[shown]  # built (and put into its tab) on first show
        for name in ("animation", "contour", "stress"):  # views that draw only while shown
            view = self.views.built.get(name)
            if view is not None:
                view.active = shown == name

    def _refresh_header(self):
        s = self.state
        bits = []
        for step in STEPS:
            o = s.outcomes.get(step)
            mark = "·" if o is None else ("✓" if o.message is None else "–")
            tip = html.escape((o.message or "") if o else "", quote=True)
            bits.append(f'<span class="hipapp-step-{step}" title="{tip}">{mark} {TITLES[step]}</span>')
        self.header.object = (
            "<div style='display:flex;gap:18px;align-items:baseline'>"
            "<b style='font-size:1.3em'>hipfrac</b>"
            "<span>two-level hip fracture risk in a sideways fall (research software)</span></div>"
            f"<div style='display:flex;gap:14px;font-size:0.9em'>{''.join(bits)}</div>"
        )

    def load_demo_now(self):
        """Load the demo patient (once); problems are shown on the Patient tab."""
        if self._demo_started:
            return
        self._demo_started = True
        self.views["patient"]._load_demo()

    def schedule_demo(self):
        """Served: load the demo once the browser has connected and drawn the page (first paint stays fast).

        Only then: a plain GET that no browser follows (a crawler, a reload
        storm) must cost the server nothing but the page's objects
        (:mod:`hipapp.sessions`).
        """
        if self.demo and not self._demo_started:
            self._demo_scheduled = True
            pn.state.onload(self.load_demo_now)

    def close(self):
        """The session has ended: drop its cached stages and its queued ensemble (see :mod:`hipapp.sessions`)."""
        self._demo_started = True  # an onload still pending must not load the demo into a closed session
        self.state.close()
        if self.pacs_link is not None:
            self.pacs_link.close()  # the opened study's scans

    def __panel__(self):
        layout = pn.Column(self.header, self.tabs, sizing_mode="stretch_width")
        if self.demo and not self._demo_started and not getattr(self, "_demo_scheduled", False):
            self.load_demo_now()  # Jupyter / scripts: load right away
        return layout


def create_app(*, demo: bool = True, db: str | None = None, pacs=None) -> App:
    """A new App for one browser session (the demo patient loads after the first paint)."""
    app = App(demo=demo, db=None if db is None else str(db), pacs=pacs)
    if pn.state.curdoc is not None:
        app.schedule_demo()
        on_session_end(app.close)
    return app


#: What a served page shows until its App is built (the browser has connected).
LOADING_HTML = (
    "<div style='display:flex;gap:18px;align-items:baseline'><b style='font-size:1.3em'>hipfrac</b>"
    "<span>two-level hip fracture risk in a sideways fall (research software)</span></div>"
    "<div class='hipapp-loading' style='font-size:0.9em'>starting the session ...</div>"
)


def create_page(*, demo: bool = True, db: str | None = None, pacs=None) -> pn.Column:
    """A served page: a light shell at once, the App built once the browser has connected.

    A plain GET (no browser follows: a crawler, a health check, a reload storm) then costs the server a few
    Bokeh models and nothing else (issue 20).  When the browser's ``onload`` arrives, the App is built, put
    into the page, and the demo patient is loaded on the next tick (the App's page is drawn first).
    Outside a served session this is just the App in a Column.
    """
    _ensure_extension()
    shell = pn.Column(
        pn.pane.HTML(LOADING_HTML, css_classes=["hipapp-header"], sizing_mode="stretch_width"),
        sizing_mode="stretch_width",
        css_classes=["hipapp-page"],
    )
    doc = pn.state.curdoc
    if doc is None or doc.session_context is None:
        shell.objects = [create_app(demo=demo, db=db, pacs=pacs)]
        return shell
    built: dict[str, App] = {}
    closed = []

    def close() -> None:
        closed.append(True)
        app = built.pop("app", None)
        if app is not None:
            app.close()

    def build() -> None:
        if closed or built:
            return
        app = built["app"] = App(demo=demo, db=None if db is None else str(db), pacs=pacs)
        app._demo_scheduled = True  # loaded below, not by __panel__
        shell.objects = [app.header, app.tabs]
        if demo:  # on the next tick (the App's page is sent first), or on a thread of --threads
            pn.state.execute(app.load_demo_now, schedule="thread" if pn.config.nthreads else True)

    on_session_end(close)
    pn.state.onload(build)
    return shell


def create_qa_app(
    store,
    *,
    reviewer: str,
    store_name: str,
    image_root: str,
    patient_data: dict | None = None,
    scan_files: dict | None = None,
) -> QAView:
    """A new review page for one browser session (its own place in the shared store's queue)."""
    _ensure_extension()
    session = ReviewSession(
        store,
        reviewer=reviewer,
        store_name=store_name,
        image_root=str(image_root),
        patient_data=patient_data,
        scan_files=scan_files,
    )
    return QAView(session=session)


def _patient_data(row) -> dict:
    """A manifest row's patient data as AppState inputs (the Contour step's FRI preview is then that patient's)."""
    d = {"sex": row.sex, "height_m": float(row.height_m), "mass_kg": float(row.mass_kg)}
    if row.age_years is not None:
        d["age_years"] = float(row.age_years)
    if row.stt_m is not None:
        d["stt_mm"] = float(row.stt_m) * 1e3
    if row.neck_abmd_g_cm2 is not None:
        d["neck_abmd_g_cm2"] = float(row.neck_abmd_g_cm2)
    return d


def open_review_store(qa: str, *, db: str | None, image_root: str | None = None, workers: int = 0, say=None):
    """The store, its label, the image root, the manifest's patient data and scan files for ``--qa``.

    ``qa`` is a manifest (``.csv``: its scans are queued into ``db`` first,
    default ``./hipfrac.sqlite``; ``say`` gets the progress lines) or a store
    (a SQLite file that must exist, or a PostgreSQL URL).  Raises
    HipfracError / OSError for bad input, in words.
    """
    from pathlib import Path

    from hipfrac_core.store import Store

    say = say or (lambda line: None)
    text = str(qa)
    is_manifest = text.lower().endswith(".csv")
    if is_manifest:
        manifest = Path(text)
        if not manifest.is_file():
            raise InputError(f"the manifest {text!r} does not exist")
        target = db or "./hipfrac.sqlite"
    else:
        if db is not None and str(db) != text:
            from hipfrac_core.store.engine import safe_name  # a URL is shown without its password

            raise InputError(
                f"--qa names the store {safe_name(text)!r} and --db another ({safe_name(str(db))!r}); "
                "give the store once"
            )
        target = text
        if "://" not in target and not Path(target).is_file():
            raise InputError(
                f"the store {target!r} does not exist; give a manifest (.csv) to queue scans into a new one"
            )
    label = store_label(target)
    try:
        store = Store(target)
    except SQLAlchemyError as exc:  # not a database, a server that refuses ...: one line
        raise InputError(f"cannot open the store {label!r}: {_sql_words(exc)}") from None
    try:
        patient_data, scan_files = {}, {}
        if is_manifest:
            from hipfrac_core.cohort.manifest import read_manifest
            from hipfrac_core.qa.queue import queue_manifest

            rows = read_manifest(manifest)
            say(
                f"hipapp: queueing the hip scans of {len(rows)} patient(s) from {manifest.name} into {label} "
                "(segmenting and flagging the new ones) ..."
            )
            run = queue_manifest(manifest, store, workers=workers, progress=say)  # no paths stored: see below
            say(
                f"hipapp: queued {len(run.added)} scan(s), {len(run.skipped)} already in the store, "
                f"{len(run.refused)} refused"
            )
            patient_data = {store.patient_key(r.patient_id): _patient_data(r) for r in rows}
            # the review finds each scan by the manifest (the store keeps no path unless asked to), by the
            # hashes the queue computed
            scan_files = {(key, sha): path for key, sha, path in run.scan_files}
            root = image_root or str(manifest.resolve().parent)
        else:
            sqlite = "://" not in target
            root = image_root or (str(Path(target).resolve().parent) if sqlite else ".")
        if not Path(root).is_dir():
            raise InputError(f"the image root {str(root)!r} is not a folder")
    except BaseException:  # whatever stops the setup: the store's connections are released, then re-raised
        store.close()
        raise
    return store, label, root, patient_data, scan_files


def _sql_words(exc) -> str:
    orig = getattr(exc, "orig", None)
    return str(orig if orig is not None else exc).splitlines()[0]


def warm_up(*, demo: bool = True) -> float:
    """Compute the demo patient and render every view once (the core's and HoloViews/Bokeh's lazy imports,
    the segmentation's pixel-keyed prefix cache), and start the ensemble process, so the first browser
    session is fast.  Its results stay in the process's shared stage results (:mod:`hipapp.state_cache`),
    so a session of the same demo case takes them from there.  Returns the seconds spent; never raises."""
    import time

    from bokeh.document import Document

    t0 = time.perf_counter()
    try:
        start_ensemble_process()  # spawns and imports while the demo is computed here
        app = App(state=AppState(), demo=False)  # a throw-away session: its graph goes with it
        if demo:
            app.load_demo_now()
        for view in app.views.values():
            if view is app.views["animation"]:
                continue
            pane = pn.panel(view)
            root = pane.get_root(Document())
            # outside a served session nothing cleans up after a root: without this, panel's registry of
            # rendered views (``pn.state._views``) would keep this throw-away App for the server's lifetime
            pane._cleanup(root)
        app.close()
    except Exception as exc:  # warm-up is an optimisation only; a failure in it is still a bug, logged as one
        print(f"hipapp: warm-up skipped: {internal_error(exc, during='warming up')}", file=sys.stderr)
    return time.perf_counter() - t0


def is_loopback(address: str) -> bool:
    """True for 127.0.0.0/8, ::1 and 'localhost'.

    >>> is_loopback("127.0.0.1"), is_loopback("localhost"), is_loopback("0.0.0.0")
    (True, True, False)
    """
    if address == "localhost":
        return True
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        try:
            return ipaddress.ip_address(socket.gethostbyname(address)).is_loopback
        except OSError:
            return False


def address_warning(address: str) -> str | None:
    """The warning printed when the server binds a non-loopback address (else None).

    >>> address_warning("127.0.0.1") is None
    True
    >>> address_warning("0.0.0.0").startswith("warning: hipapp is binding 0.0.0.0")
    True
    """
    if is_loopback(address):
        return None
    return (
        f"warning: hipapp is binding {address}, so other computers can reach it; patient images "
        "and reports are then visible on the network. Use the default 127.0.0.1 unless you mean it."
    )


def _parser():
    p = argparse.ArgumentParser(prog="hipapp", description="hipfrac GUI: contour, correct, fall, stress, report.")
    p.add_argument("--port", type=int, default=5006, help="port to serve on (default 5006; 0 picks a free one)")
    p.add_argument(
        "--address", default="127.0.0.1", help="address to bind (default 127.0.0.1: only this computer can connect)"
    )
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.add_argument(
        "--demo", dest="demo", action="store_true", default=True, help="load the demo patient at start (default)"
    )
    p.add_argument("--no-demo", dest="demo", action="store_false", help="start without a patient")
    p.add_argument(
        "--no-warmup",
        dest="warmup",
        action="store_false",
        default=True,
        help="skip computing the demo patient and rendering the views once before serving",
    )
    p.add_argument(
        "--db",
        default=None,
        metavar="PATH|URL",
        help="the case store: a SQLite file or a postgresql:// URL; the Patient step lists earlier visits "
        "and a report export is filed there (with --qa: default ./hipfrac.sqlite)",
    )
    p.add_argument(
        "--pacs",
        default=None,
        metavar="URL",
        help="a PACS (DICOMweb root or dicom://host:port; needs "
        "--db for its outbox): Open from PACS on the Patient step, Send to PACS on the Report step",
    )
    p.add_argument(
        "--pacs-config",
        default=None,
        metavar="FILE",
        help="JSON file with the PACS credentials (default $HIPFRAC_PACS_CONFIG; see docs/pacs.md)",
    )
    s = p.add_argument_group("serving many sessions (see benchmarks/bench_app_sessions.py)")
    s.add_argument(
        "--threads",
        type=int,
        default=0,
        metavar="N",
        help="run the sessions' callbacks on N threads (default 0: on the server's event loop)",
    )
    s.add_argument(
        "--eager-views",
        action="store_true",
        help="build every step's view when the session starts, not when its tab is first shown (measurement only)",
    )
    s.add_argument(
        "--no-shared-results",
        dest="shared_results",
        action="store_false",
        default=True,
        help="compute every session's results itself, even for identical inputs (measurement only)",
    )
    q = p.add_argument_group("review mode (segmentation QA)")
    q.add_argument(
        "--qa",
        default=None,
        metavar="MANIFEST_OR_DB",
        help="review segmentations: a manifest (.csv, queued into --db first) or a store",
    )
    q.add_argument(
        "--reviewer", default=None, metavar="NAME", help="your name, recorded with every decision (required with --qa)"
    )
    q.add_argument(
        "--image-root",
        default=None,
        metavar="DIR",
        help="folder the queued scan paths are relative to (default: the manifest's folder, else the "
        "store file's folder)",
    )
    q.add_argument(
        "--workers",
        type=int,
        default=0,
        metavar="N",
        help="with a manifest: segment on N Dask worker processes (default 0: in this process)",
    )
    return p


def _single_patient_pages(args):
    """The page factory of the single-patient app (a plain function: Panel serves functions, not partials)."""

    def pages():
        return create_page(demo=args.demo, db=args.db, pacs=getattr(args, "pacs_link", None))

    return pages


def _qa_pages(args):
    """The review page factory of ``--qa`` (the store opened, a manifest queued), or an exit code."""
    if args.reviewer is None or not args.reviewer.strip():
        print("hipapp: --qa needs --reviewer NAME (the name recorded with every decision)", file=sys.stderr)
        return 2
    if args.workers < 0:
        print(f"hipapp: --workers must be 0 or more, got {args.workers}", file=sys.stderr)
        return 2
    try:
        store, label, root, patients, files = open_review_store(
            args.qa,
            db=args.db,
            image_root=args.image_root,
            workers=args.workers,
            say=lambda line: print(line, file=sys.stderr, flush=True),
        )
    except (HipfracError, OSError) as exc:
        print(f"hipapp: {refusal_text(exc)}", file=sys.stderr)
        return 2
    reviewer = args.reviewer.strip()
    return lambda: create_qa_app(
        store, reviewer=reviewer, store_name=label, image_root=root, patient_data=patients, scan_files=files
    )


def _check_pacs(args) -> bool:
    """``--pacs``: refused in one line (True) without --db, in review mode, or with a URL the core refuses."""
    from hipfrac_core.pacs.config import load_config

    why = (
        "--pacs needs --db DB: what the PACS has not taken waits in the case store's outbox"
        if args.db is None
        else "--pacs belongs to the single-patient app, not to the review mode (--qa)"
        if args.qa is not None
        else None
    )
    if why is None:
        try:
            load_config(args.pacs, args.pacs_config)
        except HipfracError as exc:
            why = refusal_text(exc)
    if why is not None:
        print(f"hipapp: {why}", file=sys.stderr)
        return True
    args.pacs_link = (args.pacs, args.pacs_config)
    return False


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.qa is None and (args.reviewer is not None or args.image_root is not None):
        print("hipapp: --reviewer and --image-root belong to the review mode: add --qa MANIFEST_OR_DB", file=sys.stderr)
        return 2
    if args.pacs is not None and _check_pacs(args):
        return 2
    pages = None
    if args.qa is not None:
        pages = _qa_pages(args)
        if isinstance(pages, int):
            return pages
    warning = address_warning(args.address)
    if warning:
        print(warning, file=sys.stderr)
    port = args.port
    if port == 0:
        with socket.socket() as sk:
            sk.bind((args.address, 0))
            port = sk.getsockname()[1]
    serve_locally()  # every stylesheet from this server, in every interaction
    if args.threads < 0:
        print(f"hipapp: --threads must be 0 or more, got {args.threads}", file=sys.stderr)
        return 2
    if args.threads:
        pn.config.nthreads = args.threads
    if args.eager_views:
        App.eager_views = True
    if not args.shared_results:
        from .state_cache import SHARED

        SHARED.max_entries = 0  # nothing kept: every session computes its own
    if args.warmup and pages is None:
        warm_up(demo=args.demo)
    if pages is None:
        pages = _single_patient_pages(args)
    origins = [f"{args.address}:{port}", f"localhost:{port}", f"127.0.0.1:{port}"]
    print(f"hipapp: serving on http://{args.address}:{port}/ (Ctrl+C to stop)", file=sys.stderr, flush=True)
    server = pn.serve(
        {"/": pages},
        port=port,
        address=args.address,
        show=not args.no_browser,
        websocket_origin=origins,
        title="hipfrac review" if args.qa is not None else "hipfrac",
        # uploads arrive base64-encoded (4/3 of the file) in one websocket message: cap the message size just
        # above the largest accepted file's; a file over the upload limit is refused in the browser before it
        # is sent (hipapp.views.upload_guard), so no upload meets this cap and drops the connection
        websocket_max_message_size=int(MAX_UPLOAD_BYTES * 1.4) + 2**20,
        threaded=False,
        unused_session_lifetime_milliseconds=UNUSED_SESSION_LIFETIME_MS,
        check_unused_sessions_milliseconds=CHECK_UNUSED_SESSIONS_MS,
        extra_patterns=[sessions_endpoint()],
        start=False,
    )
    install_stop_signals(server)  # after pn.serve, which sets its own SIGINT handler
    try:
        server.start()
        server.io_loop.start()
    finally:
        stop_workers()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
