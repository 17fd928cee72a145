"""How long a browser session of the served app lives, and how the server stops.

A session is created by every ``GET /`` (Bokeh makes the document before a
browser connects).  Three rules keep the server small:

* **Nothing heavy before a browser is there.**  The demo patient is loaded
  when the page's browser has connected and rendered (``pn.state.onload``),
  not on a timer: a plain GET (a crawler, a health check, a reload storm)
  builds the page's objects and nothing else.
* **A session is destroyed** :data:`UNUSED_SESSION_LIFETIME_MS` after its
  browser went away (or never came), checked every
  :data:`CHECK_UNUSED_SESSIONS_MS`.  Its App then drops its stage graph (the
  session's cached images, meshes and FE results) and its queued ensemble,
  and the freed heap is returned to the operating system (glibc's
  ``malloc_trim``; elsewhere nothing is done), so the server's resident
  memory falls back instead of staying at its peak.
* **A plain GET builds almost nothing.**  The page served is a light shell
  (:func:`hipapp.app.create_page`); the App with its six views is built when
  the browser has connected, so a GET that no browser follows costs a few
  Bokeh models, not a whole App.
* **SIGTERM and SIGINT stop the server at once**: the ensemble process and
  the meshcat server are killed, the event loop is stopped, and should the
  loop still be busy (a long computation in it) :data:`STOP_GRACE_S` later,
  the process exits there and then (``os._exit``), and should no thread get the interpreter lock
  to do that, the kernel ends it :data:`ALARM_AFTER_GRACE_S` later (SIGALRM).
  ``benchmarks/bench_app_sessions.py`` measures all of it.

The number of live sessions is served as JSON at :data:`SESSIONS_PATH`
(``{"live": N}``), to loopback clients only (tests and the benchmark read it).

Why the memory was not freed before (issue 20): the Patient and Report views
share a history model that was kept per AppState in a module-level
``WeakKeyDictionary`` whose value -- watched by those views -- referred back
to its key, so no session's App was ever collected.  The state now owns it
(``AppState.history``, :func:`hipapp.history.history_of`) and
:meth:`hipapp.state.AppState.close` drops it; the warm-up's throw-away views
are cleaned up from Panel's registry of rendered roots.  What a served
process keeps after its sessions have gone: the process-wide stage results
(:data:`hipapp.state_cache.SHARED_MAX_ENTRIES` results of identical inputs,
the demo's among them) and the core's segmentation prefix cache.
``?objects`` on :data:`SESSIONS_PATH` counts the live App, AppState and
Document objects (:func:`live_objects`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import logging
import os
import signal
import threading
from typing import Any, Callable

__all__ = [
    "UNUSED_SESSION_LIFETIME_MS",
    "CHECK_UNUSED_SESSIONS_MS",
    "STOP_GRACE_S",
    "SESSIONS_PATH",
    "release_memory",
    "on_session_end",
    "live_sessions",
    "sessions_endpoint",
    "install_stop_signals",
    "stop_workers",
    "live_objects",
    "ALARM_AFTER_GRACE_S",
]

log = logging.getLogger("hipapp")

#: A session whose browser has gone (or never connected) is destroyed after this long (ms): long enough for a
#: page reload or a short network drop to reconnect, short enough that a burst of plain GETs is freed quickly.
UNUSED_SESSION_LIFETIME_MS = 10_000
#: How often the server looks for such sessions (ms).
CHECK_UNUSED_SESSIONS_MS = 2_000
#: After SIGTERM/SIGINT the event loop has this long (s) to stop before the process exits regardless.
STOP_GRACE_S = 3.0
#: Should even the watchdog not get to run (see :func:`_arm_alarm`), the kernel ends the process this long (s)
#: after the grace time (exit status 128 + SIGALRM instead of 0).
ALARM_AFTER_GRACE_S = 1.0
#: The loopback-only JSON endpoint with the number of live sessions.
SESSIONS_PATH = "/hipapp-sessions.json"

_LIVE_LOCK = threading.Lock()
_LIVE = 0


def live_sessions() -> int:
    """How many served sessions exist (created and not yet destroyed) in this process."""
    return _LIVE


def _count(delta: int) -> None:
    global _LIVE
    with _LIVE_LOCK:
        _LIVE += delta


def release_memory() -> bool:
    """Return the freed heap to the operating system (glibc ``malloc_trim(0)``); False where unavailable."""
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        trim = libc.malloc_trim
    except (OSError, AttributeError):  # not glibc (musl, macOS): the allocator keeps its own policy
        return False
    trim.argtypes = [ctypes.c_size_t]
    return bool(trim(0))


def on_session_end(close: Callable[[], None]) -> None:
    """Run ``close`` when the current Bokeh session is destroyed (no-op outside a served session)."""
    import panel as pn

    if pn.state.curdoc is None or pn.state.curdoc.session_context is None:
        return
    _count(+1)

    def destroyed(_context: Any) -> None:
        try:
            close()
        finally:
            _count(-1)
            release_memory()

    pn.state.curdoc.on_session_destroyed(destroyed)


def stop_workers() -> None:
    """Kill the ensemble process and the meshcat server (the server is stopping; their work is abandoned)."""
    from . import ensemble_runner, viewer3d

    ensemble_runner.kill_pool()
    viewer3d.shutdown()


def sessions_endpoint() -> tuple[str, Any]:
    """The ``(pattern, handler)`` for ``pn.serve(extra_patterns=...)`` serving ``{"live": N}`` to loopback only."""
    import ipaddress

    from tornado.web import RequestHandler

    class LiveSessions(RequestHandler):
        def get(self) -> None:
            try:
                loopback = ipaddress.ip_address(self.request.remote_ip or "").is_loopback
            except ValueError:
                loopback = False
            if not loopback:
                self.set_status(403)
                return
            self.set_header("Content-Type", "application/json")
            self.set_header("Cache-Control", "no-store")
            body: dict[str, Any] = {"live": live_sessions()}
            if self.get_argument("objects", None) is not None:  # ?objects: what a session leaves behind
                body["objects"] = live_objects()
            self.write(json.dumps(body))

    return SESSIONS_PATH, LiveSessions


#: The classes :func:`live_objects` counts (by name: served as ``python -m hipapp.app`` the App class lives in
#: ``__main__``): one of each per session while it lives.
_COUNTED = ("AppState", "App", "Document", "FEResult", "PatientHistory")
_COUNTED_FROM = ("hipapp", "__main__", "bokeh.document", "hipfrac_core")


def live_objects() -> dict[str, int]:
    """How many objects of each class of :data:`_COUNTED` the garbage collector finds (after a collection).

    For tests and the sessions benchmark (``?objects`` on :data:`SESSIONS_PATH`): once every session
    has been destroyed, no session's App or AppState may remain; the FE results left are the process's
    shared results (:mod:`hipapp.state_cache`).
    """
    import gc

    gc.collect()
    counts = dict.fromkeys(_COUNTED, 0)
    for obj in gc.get_objects():
        cls = type(obj)
        if cls.__qualname__ in counts and cls.__module__.startswith(_COUNTED_FROM):
            counts[cls.__qualname__] += 1
    return counts


def install_stop_signals(server: Any, *, grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM and SIGINT kill the workers, stop ``server``'s event loop, and exit after ``grace_s`` regardless.

    The handler runs in the main thread (the loop's) between two Python
    bytecodes; the loop stops when its current callback returns.  A watchdog
    thread ends the process with ``os._exit`` if it has not exited
    ``grace_s`` later (a long computation in a callback, a thread pool's
    worker still busy at interpreter exit).
    """

    def stop(signum: int, _frame: Any) -> None:
        log.info("hipapp: signal %d, stopping", signum)
        threading.Thread(target=_watchdog, args=(grace_s,), name="hipapp-stop-watchdog", daemon=True).start()
        _arm_alarm(grace_s + ALARM_AFTER_GRACE_S)
        try:
            stop_workers()
        finally:
            server.io_loop.asyncio_loop.call_soon_threadsafe(server.io_loop.stop)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)


def _arm_alarm(after_s: float) -> None:
    """Let the kernel end the process ``after_s`` from now (SIGALRM's default action), GIL or not.

    The watchdog thread needs the interpreter lock to run ``os._exit``; a thread that holds it while the
    machine is overloaded (a niced worker thread is scheduled seldom) can keep it from running for many
    seconds.  Where there is no SIGALRM (Windows) nothing is armed.
    """
    try:
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_REAL, after_s)
    except (AttributeError, ValueError, OSError):
        pass


def _watchdog(grace_s: float) -> None:
    threading.Event().wait(grace_s)
    try:
        stop_workers()  # idempotent: already done unless the first attempt failed
    finally:
        os._exit(0)
