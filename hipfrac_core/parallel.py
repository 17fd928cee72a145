"""The one Dask executor: run keyed tasks in-process, on a LocalCluster or on a named scheduler, as they finish.

The cohort runner (:mod:`hipfrac_core.cohort.runner`) and the QA queue
(:mod:`hipfrac_core.qa.queue`) both map a per-scan function over many
scans; this module is the only place that starts, feeds and stops Dask.

* :class:`Engine` says where tasks run: ``workers=0`` in this process, in
  order (no Dask: debugging, and the 1-worker baseline); ``workers=N`` a
  ``LocalCluster`` of N single-threaded workers (processes unless
  ``processes=False``); ``scheduler="tcp://HOST:PORT"`` an existing
  scheduler (a hospital cluster), whose workers must see the same files.
* :class:`Executor` is a context manager.  Entering it connects to a named
  scheduler at once -- an unreachable one is a one-line ``ConnectionError``
  before the caller creates anything -- but starts a LocalCluster only
  when the first task is submitted, so a run with nothing to do costs no
  cluster start.  Leaving it (normally, on an error or on
  ``KeyboardInterrupt``) cancels what is still queued and closes the client
  and the cluster it started.
* :meth:`Executor.run` submits at most ``max_in_flight`` tasks at a time
  (default one per worker thread: a worker holds only the task it runs, so
  when its process dies only that task is failed -- Dask counts a death
  against every task assigned to the worker --, and the scheduler never
  holds the whole cohort's arguments; the next task is submitted as soon
  as one finishes, before its result is handed on) and yields a
  :class:`TaskResult` per task, in completion order, with the caller's
  key.  A task's failure never stops the iteration: ``error`` holds the
  exception and ``lost`` says whether the worker died or the task was
  lost or cancelled (infrastructure) rather than the function raising (a
  bug in it: each caller's function catches the input refusals it
  expects, so an exception that reaches here is one it did not expect).

Scripts that use a LocalCluster of processes need an
``if __name__ == "__main__":`` guard: the worker processes import the
main module.

>>> with Executor(Engine(workers=0)) as ex:
...     got = [(r.key, r.value, r.error) for r in ex.run([("a", lambda: 1), ("b", lambda: 1 / 0)])]
>>> got[0], got[1][0], type(got[1][2]).__name__, ex.label
(('a', 1, None), 'b', 'ZeroDivisionError', 'in-process')
"""
from __future__ import annotations

import socket
import uuid
from concurrent.futures import CancelledError
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Callable, Iterator, Sequence

from hipfrac_core.errors import InputError

__all__ = ["Engine", "Executor", "TaskResult", "cluster_settings", "connect_scheduler", "start_local_cluster"]

#: A task: the caller's key and a picklable function of no arguments (bind arguments with functools.partial).
Task = tuple[str, Callable[[], Any]]


@dataclass(frozen=True)
class Engine:
    """Where tasks run (see the module doc).

    Parameters
    ----------
    workers : int
        0 = in-process, in order; N >= 1 = a LocalCluster of N workers.
        Ignored when ``scheduler`` is given.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``).
    processes : bool
        LocalCluster workers as processes (True) or threads.
    timeout_s : float
        How long to try to reach ``scheduler``.
    max_in_flight : int, optional
        Tasks submitted and not yet collected, at most; default one per
        worker thread (see the module doc).
    profile : bool
        Keep Dask's statistical profiler on in LocalCluster workers (for a
        ``distributed.performance_report``); off by default: sampling the
        running task's stack every 10 ms cost about 6 % of each
        assessment's CPU time.

    Raises
    ------
    InputError
        ``workers`` not an integer >= 0, or ``max_in_flight`` not >= 1.
    """

    workers: int = 2
    scheduler: str | None = None
    processes: bool = True
    timeout_s: float = 20.0
    max_in_flight: int | None = None
    profile: bool = False

    def __post_init__(self) -> None:
        w = self.workers
        if self.scheduler is None and (isinstance(w, bool) or not isinstance(w, int) or w < 0):
            raise InputError(f"workers must be an integer >= 0 (0 = in-process), got {w!r}")
        m = self.max_in_flight
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise InputError(f"max_in_flight must be an integer >= 1, got {m!r}")

    @property
    def in_process(self) -> bool:
        """True when tasks run in this process (no Dask)."""
        return self.scheduler is None and self.workers == 0

    @property
    def label(self) -> str:
        """The engine in words, as run summaries print it ("dask LocalCluster(2 processes)")."""
        if self.scheduler is not None:
            return f"dask scheduler {self.scheduler}"
        if self.workers == 0:
            return "in-process"
        return f"dask LocalCluster({self.workers} {'processes' if self.processes else 'threads'})"


@dataclass(frozen=True)
class TaskResult:
    """One finished task: its key and its value, or the exception that stopped it.

    ``lost`` is True when the task did not run to an answer because of the
    infrastructure (the worker died, the task was lost or cancelled); False
    with an ``error`` means the function itself raised.
    """

    key: str
    value: Any = None
    error: BaseException | None = None
    lost: bool = False

    @property
    def ok(self) -> bool:
        """True when the task returned a value."""
        return self.error is None


def _lost_errors() -> tuple[type[BaseException], ...]:
    """Exceptions of a task that say the worker or the connection failed, not the function."""
    from distributed.comm.core import CommClosedError
    from distributed.scheduler import KilledWorker

    return (KilledWorker, CancelledError, CommClosedError)


def connect_scheduler(address: str, timeout_s: float):
    """A Dask ``Client`` of the scheduler at ``address``.

    Raises
    ------
    InputError
        ``address`` is not an address like ``tcp://HOST:PORT``.
    ConnectionError
        The scheduler cannot be reached (one line, naming the address).
    """
    from urllib.parse import urlsplit

    if not isinstance(address, str) or "://" not in address:
        raise InputError(f"--scheduler must be an address like tcp://HOST:PORT, got {address!r}")
    u = urlsplit(address)
    if u.scheme == "tcp":
        try:
            host, port = u.hostname, u.port
        except ValueError:
            host = port = None
        if not host or port is None:
            raise InputError(f"--scheduler must be an address like tcp://HOST:PORT, got {address!r}")
        try:  # a refused connection is known at once; Dask itself would retry until its timeout
            socket.create_connection((host, port), timeout=min(timeout_s, 10.0)).close()
        except OSError as e:
            why = e.strerror or str(e) or type(e).__name__
            raise ConnectionError(f"cannot reach the Dask scheduler at {address} ({why}); check that it runs and "
                                  "that the address is right") from None
    from dask.distributed import Client

    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConnectionError(f"cannot reach the Dask scheduler at {address} ({first}); "
                              "check that it runs and that the address is right") from None


def start_local_cluster(engine: Engine):
    """A ``LocalCluster`` of ``engine.workers`` single-threaded workers, with the settings every run uses.

    Public so that a benchmark can start the very cluster the executor would
    (and wrap it in a Dask performance report); the caller closes it.  The
    settings (:func:`cluster_settings`) reach the worker processes: each
    worker's nanny copies the configuration it was created under.
    """
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set(cluster_settings(engine)):
        return LocalCluster(n_workers=engine.workers, threads_per_worker=1, processes=engine.processes,
                            dashboard_address=None, silence_logs=40)


def cluster_settings(engine: Engine) -> dict[str, Any]:
    """The Dask settings of a LocalCluster this module starts (see the comments for each one's reason).

    Dask's periodic housekeeping of an idle 2-worker LocalCluster took 79 ms
    of CPU per second with Dask's defaults (client process 33, each worker
    23) and 12 ms with these (2 cores, 8 s, process CPU times, 2026-12-22).
    A cohort's workers each run one CPU-bound task at a time, so that CPU
    came out of the assessments.
    """
    return {
        # Dask's default MALLOC_TRIM_THRESHOLD_=65536 for worker processes made each assessment about
        # 1.7x slower here (the image and FE steps allocate and free many MB-sized arrays); unset it.
        "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
        # One thread per worker for OpenCV too (Dask already sets OMP/MKL/OPENBLAS_NUM_THREADS=1): its
        # pthreads pool otherwise starts one thread per CPU in every worker, N workers x N threads on N cores.
        "distributed.nanny.pre-spawn-environ.OPENCV_FOR_THREADS_NUM": 1,
        # A task whose worker dies is failed at once (KilledWorker: the caller records that patient),
        # not run again on the next worker: Dask's 3 retries killed 4 workers for a patient that
        # crashes its worker, and in 2 of 3 such test runs the nannies then started no new worker
        # and the run waited for ever for the patients still queued.
        "distributed.scheduler.allowed-failures": 0,
        # The event-loop health check runs every 20 ms in every server (scheduler, nannies, workers):
        # about 15 ms of CPU per second in the client process alone.  It only warns about a blocked loop.
        "distributed.admin.tick.interval": "1s",
        # The statistical profiler samples each worker's running task every 10 ms (about 6 % of an
        # assessment's CPU); only a performance report reads it.
        "distributed.worker.profile.enabled": engine.profile,
        # CPU/memory/network samples for the dashboard (none here) and memory checks 10x a second:
        # a cohort task runs for 0.3-1 s, so a memory check every 0.5 s still sees a runaway one.
        "distributed.admin.system-monitor.interval": "2s",
        "distributed.worker.memory.monitor-interval": "500ms",
    }


class Executor:
    """Runs keyed tasks on an :class:`Engine`; use it as a context manager (see the module doc).

    Parameters
    ----------
    engine : Engine
    """

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._client: Any = None  # a dask.distributed.Client once connected or started
        self._cluster: Any = None  # the LocalCluster this executor started
        self._pending: set = set()

    @property
    def label(self) -> str:
        """The engine in words (:attr:`Engine.label`)."""
        return self.engine.label

    def __enter__(self) -> "Executor":
        if self.engine.scheduler is not None:
            self._client = connect_scheduler(self.engine.scheduler, self.engine.timeout_s)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Cancel the tasks still queued, close the client and the cluster this executor started."""
        client, cluster, pending = self._client, self._cluster, self._pending
        self._client, self._cluster, self._pending = None, None, set()
        try:
            if client is not None and pending:
                client.cancel(list(pending))  # a shared scheduler must not keep computing for a run that ended
        finally:
            try:
                if client is not None:
                    client.close()
            finally:
                if cluster is not None:
                    cluster.close()

    def _dask_client(self):
        """The client: of the named scheduler, or of a LocalCluster started now (first use)."""
        if self._client is None:
            from dask.distributed import Client

            self._cluster = start_local_cluster(self.engine)
            self._client = Client(self._cluster)
        return self._client

    def run(self, tasks: Sequence[Task], *, progress: Callable[[int, int], None] | None = None
            ) -> Iterator[TaskResult]:
        """A :class:`TaskResult` per task, as the tasks finish (in order in-process).

        Parameters
        ----------
        tasks : sequence of (key, function of no arguments)
            Keys must be unique; for process workers the functions must be
            picklable (module-level, or partials of module-level functions).
        progress : callable(done, total), optional
            Called in the client after each task finishes, before its result
            is yielded.

        Raises
        ------
        ValueError
            Two tasks with the same key.
        """
        keys = [k for k, _ in tasks]
        if len(set(keys)) != len(keys):
            raise ValueError("task keys must be unique")
        if not tasks:
            return
        if self.engine.in_process:
            yield from self._run_here(tasks, progress)
        else:
            yield from self._run_dask(tasks, progress)

    @staticmethod
    def _run_here(tasks: Sequence[Task], progress: Callable[[int, int], None] | None) -> Iterator[TaskResult]:
        for n, (key, func) in enumerate(tasks, 1):
            try:
                res = TaskResult(key, func())
            except Exception as e:  # noqa: BLE001 -- reported to the caller, as a worker's would be
                res = TaskResult(key, error=e)
            if progress is not None:
                progress(n, len(tasks))
            yield res

    def _run_dask(self, tasks: Sequence[Task], progress: Callable[[int, int], None] | None) -> Iterator[TaskResult]:
        from dask.distributed import as_completed

        client = self._dask_client()
        # one per worker thread: with two per worker, the task queued behind one that killed its worker was
        # failed with it (Dask blames a death on every task assigned to the worker)
        limit = self.engine.max_in_flight or max(1, sum(client.nthreads().values()))
        run_id = uuid.uuid4().hex[:12]  # a shared scheduler may hold tasks of other runs with the same keys
        lost = _lost_errors()
        queue = iter(tasks)
        by_future: dict[str, str] = {}
        done = as_completed()

        def submit_next() -> None:
            key, func = next(queue)
            fut = client.submit(func, key=f"{key}-{run_id}", pure=False)
            by_future[fut.key] = key
            self._pending.add(fut)
            done.add(fut)

        for _ in range(min(limit, len(tasks))):
            submit_next()
        submitted = min(limit, len(tasks))
        for n, fut in enumerate(done, 1):
            key = by_future.pop(fut.key)
            # Submit the next task before gathering this one's result: the worker starts it while the result
            # travels back (gathering first left each worker idle for a fetch round trip per task, ~50-130 ms
            # on a loaded machine in Dask's task stream).  The finished task holds no worker thread, so a
            # worker still runs only one task at a time.
            if submitted < len(tasks):
                submit_next()
                submitted += 1
            try:
                res = TaskResult(key, fut.result())
            except lost as e:
                res = TaskResult(key, error=e, lost=True)
            except Exception as e:  # noqa: BLE001 -- the function raised on its worker: the caller decides
                res = TaskResult(key, error=e)
            self._pending.discard(fut)
            fut.release()
            if progress is not None:
                progress(n, len(tasks))
            yield res
