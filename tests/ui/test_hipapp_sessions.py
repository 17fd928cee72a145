"""Issue 20, behaviour only (no timing): plain GETs' sessions are destroyed, and SIGTERM ends the server.

The server counts its live sessions and serves the number at
``hipapp.sessions.SESSIONS_PATH`` (loopback only).  After a few plain GETs
the count goes up, and once the unused-session lifetime has passed it
returns to 0; SIGTERM then makes the process exit.
"""
from __future__ import annotations

import json
import signal
import time
import urllib.request

from hipapp.sessions import CHECK_UNUSED_SESSIONS_MS, SESSIONS_PATH, UNUSED_SESSION_LIFETIME_MS


def _live(server) -> int:
    with urllib.request.urlopen(server.url.rstrip("/") + SESSIONS_PATH, timeout=30) as r:
        return int(json.loads(r.read())["live"])


def test_plain_gets_sessions_are_destroyed_and_sigterm_stops(app_server_class, tmp_path):
    server = app_server_class(tmp_path, extra_args=["--no-warmup"])
    try:
        for _ in range(5):
            with urllib.request.urlopen(server.url, timeout=120) as r:
                assert r.status == 200
        assert _live(server) >= 1
        # past the lifetime, polled generously (a loaded machine is slow; nothing here is timed)
        wait_s = (UNUSED_SESSION_LIFETIME_MS + CHECK_UNUSED_SESSIONS_MS) / 1000.0
        deadline = time.monotonic() + 20 * wait_s
        live = _live(server)
        while live and time.monotonic() < deadline:
            time.sleep(1.0)
            live = _live(server)
        assert live == 0, f"{live} session(s) still alive:\n{server.output()}"
        server.proc.send_signal(signal.SIGTERM)
        assert server.proc.wait(timeout=120) is not None
    finally:
        server.stop()
