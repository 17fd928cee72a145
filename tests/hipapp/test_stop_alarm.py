"""SIGTERM's last resort: the kernel ends the server even when no Python thread can run (issue 20)."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest


@pytest.mark.skipif(not hasattr(signal, "setitimer"), reason="no SIGALRM here")
def test_the_armed_alarm_ends_a_process_whose_threads_never_get_to_exit():
    # no Python code acts on the alarm (no handler, no thread): SIGALRM's default action, in the kernel, ends it
    code = "import time, hipapp.sessions as s\ns._arm_alarm(0.3)\ntime.sleep(60)\nprint('not ended')\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=50)
    assert proc.returncode == -signal.SIGALRM and "not ended" not in proc.stdout
