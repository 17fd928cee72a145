"""The body level of one case in a forked child process while this process prepares the femur level (issue 25).

The two levels of the model meet only at the FE loads (thesis Figure 3.1):
the whole-body estimate, fall and impact (Chapter 4) need neither the hip
segmentation nor the mesh, and the segmentation, mesh, material, stiffness
and the factorisation of each constraint set (Sections 5.1-5.3) need no
force.  Threads do not run them side by side: both are mostly Python and
``scipy.ndimage`` code that holds the GIL (two threads took 0.97 of the
serial wall time on the demo patient, benchmarks/bench_assess.py's notes).
A child forked after the images are read starts with this process's
modules, images and stage memo, computes the body level (importing
scipy.optimize and scipy.integrate, which only the body level uses) and
sends the memo entries it computed back through a pipe; meanwhile this
process segments the hip and prepares the FE
(:func:`hipfrac_core.femur.analysis.prepare_femur_fe`).

The results are bitwise those of the serial path: the child runs the same
code on the same inputs, and pickling keeps every float
(tests/test_two_levels.py).  Whatever goes wrong in the child -- an
exception, a failed (falsy, so not kept) stage, a crash or a kill -- the
parent gets no entries and computes the body level itself, so an error is
raised here with its own message and traceback, exactly as without the
child.  Used by ``hipfrac assess`` / ``hipfrac demo`` (one case per process);
the GUI and the cohort worker do not fork.  Linux only (``os.fork`` of a
process that may hold threads is not safe on macOS); elsewhere the levels
run one after the other.
"""
from __future__ import annotations

import os
import pickle
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hipfrac_core.case import CaseInputs
    from hipfrac_core.stages import StageGraph

__all__ = ["ForkedBody", "can_fork"]

#: The stage memo entries the child computes and hands back.
BODY_STAGES = ("whole_body", "body")


def can_fork() -> bool:
    """Whether the body level can run in a forked child here (Linux with ``os.fork``)."""
    return sys.platform.startswith("linux") and hasattr(os, "fork")


class ForkedBody:
    """The body level of ``case`` computing in a forked child; :meth:`join` puts it into ``graph``.

    Parameters
    ----------
    graph : StageGraph
        The case's stage memo (with its images read: the child inherits them).
    case : CaseInputs
    """

    def __init__(self, graph: "StageGraph", case: "CaseInputs") -> None:
        self.graph = graph
        self._pid: int | None = None
        self._read: int | None = None
        if not can_fork():
            return
        r, w = os.pipe()
        sys.stdout.flush()  # nothing buffered is written twice
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: compute, hand back, leave without running the parent's exit handlers
            code = 0
            try:
                os.close(r)
                try:
                    graph.body(case)
                    payload = pickle.dumps(graph.entries(BODY_STAGES), protocol=pickle.HIGHEST_PROTOCOL)
                except BaseException:  # the parent computes it again and raises it there
                    payload = b""
                with os.fdopen(w, "wb") as f:
                    f.write(payload)
            except BaseException:
                code = 1
            finally:
                os._exit(code)
        os.close(w)
        self._pid, self._read = pid, r

    def join(self) -> None:
        """Wait for the child and keep what it computed in the graph (nothing when it failed: computed here then)."""
        if self._pid is None or self._read is None:
            return
        chunks = []
        try:
            with os.fdopen(self._read, "rb") as f:
                chunks.append(f.read())
        finally:
            self._read = None
            os.waitpid(self._pid, 0)
            self._pid = None
        data = b"".join(chunks)
        if not data:
            return
        try:
            entries = pickle.loads(data)
        except Exception:  # a truncated pipe (the child was killed): computed here instead
            return
        self.graph.adopt(entries)
