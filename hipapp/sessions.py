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
* **SIGTERM and SIGINT stop the server at once**: the event loop is stopped,
  the ensemble process is killed (a queued ensemble is not worth finishing)
  and the meshcat server with it.  ``benchmarks/bench_app_sessions.py``
  measures all three.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import signal
from typing import Any, Callable

__all__ = ["UNUSED_SESSION_LIFETIME_MS", "CHECK_UNUSED_SESSIONS_MS", "release_memory", "on_session_end",
           "install_stop_signals", "stop_workers"]

log = logging.getLogger("hipapp")

#: A session whose browser has gone (or never connected) is destroyed after this long (ms): long enough for a
#: page reload or a short network drop to reconnect, short enough that a burst of plain GETs is freed quickly.
UNUSED_SESSION_LIFETIME_MS = 10_000
#: How often the server looks for such sessions (ms).
CHECK_UNUSED_SESSIONS_MS = 2_000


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

    def destroyed(_context: Any) -> None:
        try:
            close()
        finally:
            release_memory()

    pn.state.curdoc.on_session_destroyed(destroyed)


def stop_workers() -> None:
    """Kill the ensemble process and the meshcat server (the server is stopping; their work is abandoned)."""
    from . import ensemble_runner, viewer3d

    ensemble_runner.kill_pool()
    viewer3d.shutdown()


def install_stop_signals(server: Any) -> None:
    """SIGTERM and SIGINT stop ``server``'s event loop from the loop itself (thread-safe, at once)."""
    def stop(signum: int, _frame: Any) -> None:
        log.info("hipapp: signal %d, stopping", signum)
        server.io_loop.asyncio_loop.call_soon_threadsafe(server.io_loop.stop)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)
