"""The one executor (hipfrac_core.parallel): keyed results as they finish, failures reported, clean shutdown.

Functions the workers run are defined here, so the Dask tests use thread
workers (``processes=False``: worker processes could not import this test
module) -- except the lost-worker test, whose task is ``os._exit`` itself.
"""
import functools
import os
import threading

import pytest

from hipfrac_core.errors import InputError
from hipfrac_core.parallel import Engine, Executor

THREADS = Engine(workers=2, processes=False)


def square(x):
    if x == 3:
        raise ValueError("three is not allowed here")
    return x * x


def _tasks(n):
    return [(f"t{i}", functools.partial(square, i)) for i in range(n)]


def test_in_process_runs_in_order_and_reports_errors_without_stopping():
    seen = []
    with Executor(Engine(workers=0)) as ex:
        got = list(ex.run(_tasks(5), progress=lambda done, total: seen.append((done, total))))
    assert [r.key for r in got] == ["t0", "t1", "t2", "t3", "t4"]
    assert [r.value for r in got if r.ok] == [0, 1, 4, 16]
    bad = got[3]
    assert not bad.ok and not bad.lost and isinstance(bad.error, ValueError)
    assert seen == [(k, 5) for k in range(1, 6)] and ex.label == "in-process"


def test_local_cluster_gives_every_key_once_with_its_value():
    seen = []
    with Executor(THREADS) as ex:
        got = {r.key: r for r in ex.run(_tasks(9), progress=lambda done, total: seen.append(done))}
    assert sorted(got) == sorted(f"t{i}" for i in range(9))
    assert all(got[f"t{i}"].value == i * i for i in range(9) if i != 3)
    assert isinstance(got["t3"].error, ValueError) and not got["t3"].lost  # the function raised: not infrastructure
    assert sorted(seen) == list(range(1, 10)) and ex.label == "dask LocalCluster(2 threads)"


_running = {"now": 0, "most": 0}
_lock = threading.Lock()


def counted(x):
    with _lock:
        _running["now"] += 1
        _running["most"] = max(_running["most"], _running["now"])
    try:
        return sum(range(20000 * (x + 1)))  # some work, so a second task could overlap if it were submitted
    finally:
        with _lock:
            _running["now"] -= 1


def test_submissions_are_bounded():
    _running.update(now=0, most=0)
    tasks = [(f"c{i}", functools.partial(counted, i)) for i in range(12)]
    with Executor(Engine(workers=2, processes=False, max_in_flight=1)) as ex:
        assert len(list(ex.run(tasks))) == 12
    assert _running["most"] == 1  # with one in flight, never two tasks at once, though two workers were idle


def test_interrupt_cancels_what_is_queued_on_a_shared_scheduler():
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        tasks = [(f"s{i}", functools.partial(counted, 50)) for i in range(40)]
        with pytest.raises(KeyboardInterrupt):
            with Executor(Engine(scheduler=cluster.scheduler_address)) as ex:
                for _ in ex.run(tasks):
                    raise KeyboardInterrupt  # Ctrl+C while the client handles the first result
        with Client(cluster) as client:
            client.run_on_scheduler(lambda dask_scheduler: None)  # the cancellation has reached the scheduler
            left = client.run_on_scheduler(lambda dask_scheduler: [k for k in dask_scheduler.tasks
                                                                   if str(k).startswith("s")])
    assert left == []


def test_a_worker_that_dies_is_reported_as_lost():
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with Executor(Engine(workers=1, processes=True)) as ex:
            got = list(ex.run([("dies", functools.partial(os._exit, 1))]))
    assert len(got) == 1 and got[0].lost and type(got[0].error).__name__ == "KilledWorker"


def test_duplicate_keys_are_a_bug_of_the_caller():
    with Executor(Engine(workers=0)) as ex, pytest.raises(ValueError, match="unique"):
        list(ex.run([("a", int), ("a", int)]))


def test_unreachable_scheduler_is_one_line_on_entering():
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConnectionError, match=f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}") as e:
        Executor(Engine(scheduler=f"tcp://127.0.0.1:{port}", timeout_s=2.0)).__enter__()
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("kw,msg", [(dict(workers=-1), "workers must be an integer >= 0"),
                                    (dict(workers=True), "workers must be an integer >= 0"),
                                    (dict(max_in_flight=0), "max_in_flight must be an integer >= 1")])
def test_bad_engines_are_refused(kw, msg):
    with pytest.raises(InputError, match=msg):
        Engine(**kw)


def test_engine_labels():
    assert Engine(workers=3).label == "dask LocalCluster(3 processes)"
    assert Engine(scheduler="tcp://h:8786").label == "dask scheduler tcp://h:8786"
    assert Engine(workers=0).in_process and not Engine(workers=0, scheduler="tcp://h:1").in_process
