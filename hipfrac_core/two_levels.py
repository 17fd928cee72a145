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

With ``report=True`` (``hipfrac assess``) the child then loads the report
modules (reportlab, jsonschema, the figures) and waits for the finished
assessment: :meth:`ForkedBody.render` draws the figures of the live
objects (overlay, heat map; this process has their modules and would
otherwise wait for the child's imports), sends both and gets the report
files' bytes back (:func:`hipfrac_core.report.render_report`), so neither
the report's imports nor most of its rendering are this process's.  The child is forked
once the modules both processes need are loaded (the femur level's: the
child unpickles the assessment it renders), so that none is imported twice.

The results are bitwise those of the serial path: the child runs the same
code on the same inputs, and pickling keeps every float and byte
(tests/test_two_levels.py).  Whatever goes wrong in the child -- an
exception, a failed (falsy, so not kept) stage, a crash or a kill -- the
parent gets nothing and computes the body level (or renders the report)
itself, so an error is raised here with its own message and traceback,
exactly as without the child.  Used by ``hipfrac assess`` / ``hipfrac demo``
(one case per process); the GUI and the cohort worker do not fork.  Linux
only (``os.fork`` of a process that may hold threads is not safe on macOS);
elsewhere the levels run one after the other.
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hipfrac_core.assessment import Assessment
    from hipfrac_core.case import CaseInputs
    from hipfrac_core.stages import StageGraph

__all__ = ["ForkedBody", "can_fork", "BODY_STAGES"]

#: The stage memo entries the child computes and hands back.
BODY_STAGES = ("whole_body", "body")
_HEADER = struct.Struct(">Q")  # the length (bytes) of each message on a pipe


def can_fork() -> bool:
    """Whether the body level can run in a forked child here (Linux with ``os.fork``)."""
    return sys.platform.startswith("linux") and hasattr(os, "fork")


def _send(fd: int, data: bytes) -> None:
    """One message on pipe ``fd``: its length, then its bytes."""
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        view = view[os.write(fd, view) :]


def _read_exactly(fd: int, n: int) -> bytes | None:
    chunks, left = [], n
    while left:
        b = os.read(fd, min(left, 1 << 20))
        if not b:
            return None  # the other end closed (finished without a message, or killed)
        chunks.append(b)
        left -= len(b)
    return b"".join(chunks)


def _receive(fd: int) -> bytes | None:
    """The next message on pipe ``fd``; None when the other end closed first."""
    head = _read_exactly(fd, _HEADER.size)
    if head is None:
        return None
    return _read_exactly(fd, _HEADER.unpack(head)[0])


def _spool_file() -> int | None:
    """A file descriptor of an unnamed in-memory file (shared with a child forked after), or None."""
    try:
        return os.memfd_create("hipfrac-body", getattr(os, "MFD_CLOEXEC", 0))
    except (AttributeError, OSError):  # no memfd: an unlinked temporary file
        import tempfile

        try:
            return os.dup(tempfile.TemporaryFile().fileno())
        except OSError:
            return None


def _read_spool(fd: int, n: int) -> bytes | None:
    """The first ``n`` bytes of the spool file ``fd`` (None if it holds fewer)."""
    chunks, at = [], 0
    while at < n:
        b = os.pread(fd, min(n - at, 1 << 24), at)
        if not b:
            return None
        chunks.append(b)
        at += len(b)
    return b"".join(chunks)


def _load_report_modules() -> None:
    """Import what rendering a report and unpickling an assessment need (the child's wait for the femur level).

    The modules :func:`hipfrac_core.report.render_report` imports when it
    runs (reportlab's, PIL's PNG codec, the figures' rasterisers) and the
    standard fonts' metrics, so that the rendering after the femur level is
    only the rendering.  Loading modules and font tables changes no output.
    """
    import PIL.PngImagePlugin  # noqa: F401
    import reportlab.lib.colors  # noqa: F401
    import reportlab.lib.pagesizes  # noqa: F401
    import reportlab.lib.styles  # noqa: F401
    import reportlab.lib.units  # noqa: F401
    import reportlab.lib.utils  # noqa: F401
    import reportlab.platypus  # noqa: F401
    from reportlab.pdfbase.pdfmetrics import stringWidth

    import hipfrac_core.assessment  # noqa: F401  # the classes of the assessment sent for rendering
    import hipfrac_core.femur.heatmap  # noqa: F401
    import hipfrac_core.femur.overlay  # noqa: F401
    import hipfrac_core.report.charts  # noqa: F401
    import hipfrac_core.report.figures  # noqa: F401
    import hipfrac_core.report.html  # noqa: F401
    import hipfrac_core.report.pdf  # noqa: F401
    import hipfrac_core.report.stress_map  # noqa: F401
    from hipfrac_core.report import _jsonschema, load_schema

    _jsonschema()  # without its optional format plugins, as validate_report imports it
    load_schema()
    for font in ("Helvetica", "Helvetica-Bold", "Helvetica-Oblique"):
        stringWidth("0", font, 10)  # reads the font's width table once


class ForkedBody:
    """The body level of ``case`` computing in a forked child; :meth:`join` puts it into ``graph``.

    Parameters
    ----------
    graph : StageGraph
        The case's stage memo (with its images read: the child inherits them).
    case : CaseInputs
    report : bool
        Keep the child for :meth:`render` after the body level (it loads the
        report modules meanwhile); end it with :meth:`close`.
    """

    def __init__(self, graph: "StageGraph", case: "CaseInputs", *, report: bool = False) -> None:
        self.graph = graph
        self.report = bool(report)
        self._pid: int | None = None
        self._read: int | None = None  # child -> parent
        self._write: int | None = None  # parent -> child (report=True)
        self._joined = False
        self._spool: int | None = None  # an in-memory file the child leaves the body level's entries in
        if not can_fork():
            return
        if self.report:
            self._spool = _spool_file()
        r, w = os.pipe()
        rq, wq = os.pipe() if self.report else (None, None)
        sys.stdout.flush()  # nothing buffered is written twice
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: compute, hand back, leave without running the parent's exit handlers
            code = 0
            try:
                os.close(r)
                if wq is not None:
                    os.close(wq)
                self._child(case, w, rq)
            except BaseException:  # the child must reach os._exit, never unwind into the parent's code; the
                code = 1  # parent sees no result and computes the body level itself, raising any error there
            finally:
                os._exit(code)
        os.close(w)
        if rq is not None:
            os.close(rq)
        self._pid, self._read, self._write = pid, r, wq

    def _child(self, case: "CaseInputs", w: int, rq: int | None) -> None:
        """The child's work: the body level's memo entries on ``w``, then (``rq``) one report rendered."""
        try:
            self.graph.body(case)
            payload = pickle.dumps(self.graph.entries(BODY_STAGES), protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException:  # the parent computes it again and raises it there
            payload = b""
        if rq is None or self._spool is None:
            _send(w, payload)
            return
        # A pipe holds 64 kB and the parent reads only when its femur level needs the loads: the entries go
        # to the spool file and the pipe carries only their length, so this process does not wait for the
        # parent before it loads the report modules.
        view, at = memoryview(payload), 0
        while at < len(payload):
            at += os.pwrite(self._spool, view[at:], at)
        _send(w, _HEADER.pack(len(payload)))
        try:
            _load_report_modules()
        except BaseException:  # imported (and any error raised) again when rendering, in the parent if need be
            pass
        request = _receive(rq)  # None: the parent needs no report (it closed the pipe)
        if not request:
            return
        try:
            from hipfrac_core.report import render_report

            assessment, kwargs = pickle.loads(request)
            out = pickle.dumps(render_report(assessment, **kwargs), protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException:  # rendered again by the parent, which raises the error there
            out = b""
        _send(w, out)

    def join(self) -> None:
        """Wait for the body level and keep what the child computed in the graph (nothing when it failed)."""
        if self._joined or self._pid is None or self._read is None:
            return
        self._joined = True
        data = _receive(self._read)
        if data and self._spool is not None:  # the length of the entries in the spool file
            data = _read_spool(self._spool, _HEADER.unpack(data)[0]) if len(data) == _HEADER.size else None
        if not self.report:
            self.close()
        if not data:
            return
        try:
            entries = pickle.loads(data)
        except Exception:  # a damaged message: computed here instead
            return
        self.graph.adopt(entries)

    def render(self, assessment: "Assessment", **kwargs: Any) -> dict[str, bytes] | None:
        """The report files' bytes (:func:`hipfrac_core.report.render_report` with ``kwargs``) rendered by the child.

        A ``render=`` of :func:`hipfrac_core.report.write_report`.  None when
        there is no child to render (not forked, ``report=False``, already
        used, or it failed or died): the caller renders it itself then.
        """
        if not self.report or self._pid is None or self._read is None or self._write is None:
            return None
        self.join()
        out: dict[str, bytes] | None = None
        try:
            if {"pdf", "html"} & set(kwargs.get("formats", ("pdf",))):
                # drawn here while the child may still be loading the report modules; the same bytes there
                from hipfrac_core.report.figures import live_figures

                kwargs = {**kwargs, "figures": live_figures(assessment)}
            _send(self._write, pickle.dumps((assessment, kwargs), protocol=pickle.HIGHEST_PROTOCOL))
            data = _receive(self._read)
            out = pickle.loads(data) if data else None
        except (OSError, pickle.PickleError, EOFError):  # the child is gone: rendered here
            out = None
        finally:
            # one rendering per child; it ends by itself now, and is reaped by close() (after the publishing,
            # which its exit then overlaps)
            self.report = False
            if self._write is not None:
                os.close(self._write)
                self._write = None
        return out if isinstance(out, dict) else None

    def close(self) -> None:
        """End the child (killed if it is still working on something no longer wanted) and reap it.

        Safe to call more than once; the caller of a ``report=True`` child calls it when done.
        """
        for fd in (self._write, self._read, self._spool):
            if fd is not None:
                os.close(fd)
        self._write = self._read = self._spool = None
        pid, self._pid = self._pid, None
        if pid is None:
            return
        try:
            os.kill(pid, signal.SIGKILL)  # done with it: whatever it still does is not wanted
        except ProcessLookupError:
            pass
        os.waitpid(pid, 0)

    def __enter__(self) -> "ForkedBody":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
