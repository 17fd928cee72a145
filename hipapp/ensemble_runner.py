"""The fall ensemble of a session (issue 15), computed off the caller's thread, owned by its case.

:class:`EnsembleRunner` computes the ensemble of the *current* case after its
FRIs are published and the inputs stay unchanged for :data:`ENSEMBLE_DEBOUNCE_S`
(never inside a head-circle drag): first :data:`ENSEMBLE_PREVIEW_N` falls,
then the case's N.  The assessment comes from the session's
:class:`~hipfrac_core.stages.StageGraph` (its stages are those the steps
computed), and each ensemble is kept in that graph on its case hash -- the
runner keeps no results of its own.

**A status belongs to a case.**  Every :class:`EnsembleStatus` carries the
case hash it was computed for; the runner publishes one only while that is
the session's current ensemble case (:meth:`EnsembleRunner.set_current`), so
a job of the previous patient that finishes late is dropped, never shown.

**The executor.**  With ``in_process`` the simulated falls (seconds of
Python and NumPy) run in one spawned process (:func:`ensemble_pool`): in a
thread they would hold this interpreter's lock and a drag on the Contour
step would wait for them.  The process is an executor only: it is handed
the assessment and N and keeps nothing between jobs.
"""
from __future__ import annotations

import atexit
import dataclasses
import logging
import os
import threading
import time
from typing import Any, Callable

from hipfrac_core.assessment import assess
from hipfrac_core.errors import HipfracError, InputError

from .words import internal_error, refusal_text

__all__ = ["EnsembleStatus", "EnsembleRunner", "ENSEMBLE_PREVIEW_N", "ENSEMBLE_DEBOUNCE_S", "ensemble_pool", "kill_pool",
           "start_ensemble_process", "ensemble_of"]

log = logging.getLogger("hipapp")

#: Falls of the first, quick ensemble picture, before the case's full N.
ENSEMBLE_PREVIEW_N = 200
#: Quiet time (s) after the last change before the ensemble starts (a drag sends many changes).
ENSEMBLE_DEBOUNCE_S = 0.35
#: The graph stage the session's ensembles (and their rank correlations) are kept under.
_STAGE = "gui_ensemble"


@dataclasses.dataclass(frozen=True)
class EnsembleStatus:
    """What the fall ensemble of a session shows now, for the case ``case_hash``.

    ``phase``: "none" (no FRIs to vary), "waiting" (queued or computing),
    "preview" (the first ``ENSEMBLE_PREVIEW_N`` falls, the full N being
    computed), "done", or "failed" (``message`` says why).  ``record`` is the
    report's ``ensemble`` object of what is shown (``case_hash`` +
    ``EnsembleResult.to_dict()``, as :func:`~hipfrac_core.ensemble.run_case_ensemble`
    gives it for the full N), ``drivers`` the Spearman rank correlation of
    each varied part of the fall with the subject-specific femoral-neck FRI.
    """

    phase: str = "none"
    n_target: int = 0
    record: dict | None = None
    drivers: dict | None = None
    case_hash: str | None = None
    message: str | None = None
    seconds: float = 0.0

    @property
    def n_shown(self) -> int:
        return 0 if self.record is None else int(self.record["n"])


def ensemble_of(a, n: int) -> tuple[dict, dict]:
    """(the ``ensemble`` object of ``n`` falls of assessment ``a``, its rank correlations); no cache.

    The case's seed and resolved prior, as :func:`hipfrac_core.ensemble.run_case_ensemble`
    runs them (for ``n == a.options.ensemble_n`` the same object; a test checks it).
    """
    from hipfrac_core.ensemble import EnsembleContext, FallPrior, rank_correlations, run_ensemble

    o = a.options
    prior = FallPrior.from_dict(o.fall_prior) if o.fall_prior is not None else FallPrior.default()
    res = run_ensemble(a, n=int(n), prior=prior, seed=int(o.ensemble_seed), context=EnsembleContext(a))
    return {"case_hash": a.case_hash, **res.to_dict()}, dict(rank_correlations(res))


_POOL = None
_POOL_LOCK = threading.Lock()
#: Set by :func:`kill_pool`: the server is stopping, an ensemble whose process was killed is abandoned.
_STOPPING = threading.Event()


def _pool_init() -> None:
    try:  # below the GUI's process
        os.nice(5)
    except (AttributeError, OSError):
        pass
    import hipfrac_core.ensemble  # noqa: F401  (its imports once, before the first case)


def ensemble_pool():
    """The one process the background ensembles run in (spawned on first use; no panel, no cache in it)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            _POOL = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_pool_init)
            # shut it down while the interpreter is still whole (its weakref callback fails at teardown)
            atexit.register(_POOL.shutdown, wait=False, cancel_futures=True)
        return _POOL


def kill_pool() -> None:
    """Kill the ensemble process now (the server is stopping: a running ensemble is abandoned, not awaited)."""
    global _POOL
    _STOPPING.set()
    with _POOL_LOCK:
        pool, _POOL = _POOL, None
    if pool is None:
        return
    for proc in list(getattr(pool, "_processes", {}).values()):  # the executor has no public kill
        proc.kill()
    pool.shutdown(wait=False, cancel_futures=True)


def start_ensemble_process() -> None:
    """Spawn the ensemble process now and let it import the core (the first case is then quick)."""
    ensemble_pool().submit(_pool_init)


def _not_in_process() -> bool:
    return False


class _Absent(Exception):
    pass


class _Abandoned(Exception):
    """The ensemble process was lost while the server stops or the case is no longer the session's."""


def _absent():
    raise _Absent


@dataclasses.dataclass(frozen=True)
class _Job:
    case: Any  # CaseInputs with the ensemble's options
    n: int


class EnsembleRunner:
    """The background ensemble of one session (see the module docstring); ``graph`` is the session's."""

    def __init__(self, graph, *, in_process: Callable[[], bool] = lambda: False):
        self.graph = graph
        self._in_process = in_process
        self._cond = threading.Condition()
        self._job: _Job | None = None
        self._job_t = 0.0
        self._thread: threading.Thread | None = None
        self._current: str | None = None
        self._status = EnsembleStatus()
        self._listeners: list[Callable[[EnsembleStatus], None]] = []

    @property
    def status(self) -> EnsembleStatus:
        return self._status

    def add_listener(self, fn: Callable[[EnsembleStatus], None]) -> None:
        self._listeners.append(fn)

    # ------------------------------------------------------------------ publishing
    def set_current(self, case_hash: str | None, n: int) -> None:
        """The session's current ensemble case (None: no FRIs); a status of any other case is dropped now."""
        with self._cond:
            self._current = case_hash
            if self._status.case_hash == case_hash and self._status.phase != "none":
                return
            self._status = EnsembleStatus("waiting" if case_hash else "none", n, case_hash=case_hash)
            status = self._status
        self._notify(status)

    def _publish(self, status: EnsembleStatus) -> bool:
        """Show ``status`` if it belongs to the current case; False (dropped) otherwise."""
        with self._cond:
            if status.case_hash != self._current:
                return False
            self._status = status
        self._notify(status)
        return True

    def _notify(self, status: EnsembleStatus) -> None:
        for fn in list(self._listeners):
            try:
                fn(status)
            except Exception as exc:  # a view's bug must not stop the ensemble
                internal_error(exc, during="showing the fall ensemble")

    # ------------------------------------------------------------------ jobs
    def request(self, case, n: int) -> None:
        """Queue the ensemble of ``case`` (run after ENSEMBLE_DEBOUNCE_S of no further request)."""
        with self._cond:
            self._job = _Job(case, int(n))
            self._job_t = time.monotonic()
            self._cond.notify_all()
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="hipapp-ensemble", daemon=True)
                self._thread.start()

    def close(self) -> None:
        """Forget the queued job and the current case (the session has ended); a running job's result is dropped."""
        with self._cond:
            self._job = None
            self._current = None  # a running job's status is then dropped by _publish
            self._listeners.clear()  # nor is anything posted to the session's destroyed document
            # a job still waiting for the ensemble process keeps this runner: it must not keep the session's
            # AppState (this callable's closure) and through its watchers the App (issue 20)
            self._in_process = _not_in_process
            self._cond.notify_all()

    def compute_now(self, case, n: int) -> EnsembleStatus:
        """The full ensemble of ``case`` in this thread (a notebook, a test); returns its status."""
        status = self._run(_Job(case, int(n)), background=False)
        return status

    def wait(self, timeout: float = 60.0) -> EnsembleStatus:
        """Wait until nothing is queued or running (or ``timeout`` s); the status then."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._cond:
                if self._job is None and self._thread is None:
                    break
            time.sleep(0.05)
        return self._status

    def _loop(self) -> None:
        try:  # below the GUI's threads where the OS allows it (Linux: per thread)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
        except (AttributeError, OSError):
            pass
        while True:
            with self._cond:
                while True:
                    job = self._job
                    if job is None:
                        self._thread = None
                        return
                    wait = self._job_t + ENSEMBLE_DEBOUNCE_S - time.monotonic()
                    if wait <= 0:
                        break
                    self._cond.wait(wait)
                self._job = None
            self._run(job, background=True)

    def _superseded(self, h: str) -> bool:
        with self._cond:
            return self._current != h or (self._job is not None and self._job.case.hash != h)

    def _compute(self, a, n: int, *, background: bool):
        """(record, drivers) of ``n`` falls, kept in the session's graph on the case hash."""
        def run():
            if background and self._in_process():
                try:
                    return ensemble_pool().submit(ensemble_of, a, n).result()
                except HipfracError:  # the case's refusal, from the process: said as such
                    raise
                except Exception as exc:  # the process died or could not take the job: here instead
                    if _STOPPING.is_set() or self._superseded(a.case_hash):
                        # not here: at SIGTERM every waiting session's thread fell back to computing its whole
                        # ensemble in the server (a niced thread holding the GIL), and the exit took 11 s
                        raise _Abandoned from exc
                    log.warning("hipapp: the ensemble process failed (%s); computing in this process", exc)
            return ensemble_of(a, n)

        return self.graph.memo(_STAGE, {"case": a.case_hash, "n": int(n)}, run)

    def _run(self, job: _Job, *, background: bool) -> EnsembleStatus:
        t0 = time.perf_counter()
        h = job.case.hash
        try:
            try:  # the whole ensemble of this case already computed: shown at once
                record, drivers = self.graph.memo(_STAGE, {"case": h, "n": job.n}, _absent)
            except _Absent:
                a = assess(job.case, graph=self.graph)  # the steps' stages, from the session's graph
                if not a:
                    raise InputError(f"the assessment of this case did not complete: {a.reason}")
                if background and job.n > ENSEMBLE_PREVIEW_N:
                    pre, pre_drivers = self._compute(a, ENSEMBLE_PREVIEW_N, background=True)
                    if self._superseded(h):
                        return self._status
                    self._publish(EnsembleStatus("preview", job.n, pre, pre_drivers, h, None, time.perf_counter() - t0))
                record, drivers = self._compute(a, job.n, background=background)
        except _Abandoned:
            return self._status
        except HipfracError as exc:  # a refusal; any other error (a plain ValueError too) is a bug, below
            status = EnsembleStatus("failed", job.n, case_hash=h, message=refusal_text(exc))
        except Exception as exc:  # a bug in hipfrac: logged, and said to be one
            status = EnsembleStatus("failed", job.n, case_hash=h,
                                    message=internal_error(exc, during="the fall ensemble"))
        else:
            status = EnsembleStatus("done", job.n, record, drivers, h, None, time.perf_counter() - t0)
        self._publish(status)
        return status
