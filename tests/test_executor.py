"""The executor: order and results independent of the backend, bounded streaming, scheduler errors."""

import os
import sys
import time

import pytest

import ajcli.executor as executor_module
from ajcli.executor import (CONNECT_TIMEOUT, PROCESS_MIN_SECONDS, Executor, Prefetch, SchedulerError, open_executor,
                            parallel_map, parse_scheduler, shared_pool, split, worth_processes)


def square_and_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def slow_first(x: int) -> int:
    """The first task finishes last: results must still come back in task order."""
    time.sleep(0.3 if x == 0 else 0.01)
    return x


def test_split_keeps_order_and_covers_everything():
    items = list(range(10))
    for count in (1, 3, 4, 10, 20):
        parts = split(items, count)
        assert [x for p in parts for x in p] == items
        assert len(parts) == min(count, 10) and all(parts)
        assert max(map(len, parts)) - min(map(len, parts)) <= 1
    assert split([], 3) == []


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_backends_keep_task_order(jobs):
    with open_executor(jobs) as ex:
        assert ex.workers == jobs
        assert list(ex.map(slow_first, range(12))) == list(range(12))
        out = list(ex.map(square_and_pid, range(20)))
    assert [v for v, _ in out] == [x * x for x in range(20)]
    pids = {p for _, p in out}
    assert (pids == {os.getpid()}) if jobs == 1 else (os.getpid() not in pids)


def _slow_start(parent=None, start=executor_module._worker_start):
    time.sleep(2.0)
    start(parent)


def test_open_executor_does_not_wait_for_the_workers_to_start(monkeypatch):
    """The workers are forked on entering the block; this process goes on while they start (a sweep
    computes its first gear's structure meanwhile), and their first tasks run once they have."""
    monkeypatch.setattr(executor_module, "_worker_start", _slow_start)
    started = time.perf_counter()
    with open_executor(2) as ex:
        entered = time.perf_counter() - started
        assert [v for v, _ in ex.map(square_and_pid, range(4))] == [0, 1, 4, 9]
        assert time.perf_counter() - started >= 2.0        # the tasks waited for the slow start
    assert entered < 1.0


def test_parallel_map_equals_map():
    assert list(parallel_map(slow_first, range(6), 2)) == list(range(6))


def sleep_and_pid(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def test_processes_only_for_work_that_pays_for_them():
    assert not worth_processes(0.99 * PROCESS_MIN_SECONDS, 2) and worth_processes(PROCESS_MIN_SECONDS, 2)
    assert worth_processes(None, 2) and not worth_processes(100.0, 1)
    with open_executor(2, work=0.1 * PROCESS_MIN_SECONDS) as ex:          # small: here
        assert ex.workers == 1 and set(ex.map(square_and_pid, range(4))) == {(x * x, os.getpid()) for x in range(4)}
    with open_executor(2, work=PROCESS_MIN_SECONDS) as ex:
        assert ex.workers == 2 and os.getpid() not in {p for _, p in ex.map(square_and_pid, range(4))}
    # parallel_map times its first item: 5 more of 1 ms stay here, 5 more of a fifth of the threshold do not
    assert set(parallel_map(sleep_and_pid, [0.001] * 6, 2)) == {os.getpid()}
    pids = list(parallel_map(sleep_and_pid, [0.2 * PROCESS_MIN_SECONDS] * 6, 2))
    assert pids[0] == os.getpid() and os.getpid() not in pids[1:]


def test_a_shared_pool_starts_its_workers_once_for_every_later_batch():
    here = os.getpid()
    with shared_pool(2) as ex:
        assert set(ex.map(sleep_and_pid, [0.001] * 6)) == {here}          # small: here, no processes
        assert set(ex.map(square_and_pid, range(3), work=0.1 * PROCESS_MIN_SECONDS)) == {(x * x, here) for x in range(3)}
        first = list(ex.map(sleep_and_pid, [0.2 * PROCESS_MIN_SECONDS] * 6))   # pays: processes from the 2nd item
        assert first[0] == here and here not in first[1:]
        later = [p for _, p in ex.map(square_and_pid, range(8), work=0.0)]      # small, but the workers are up
        assert here not in later
        assert len(set(first[1:]) | set(later)) <= 2                             # the same two workers
        assert list(ex.map(slow_first, range(6))) == list(range(6))             # order kept
    with shared_pool(1) as ex:
        ex.start()                                                              # one job: nothing to start
        assert not ex.started
        assert set(ex.map(sleep_and_pid, [0.2 * PROCESS_MIN_SECONDS] * 3, work=100.0)) == {here}
    with shared_pool(2) as ex:
        ex.start()
        assert ex.started and here not in {p for _, p in ex.map(square_and_pid, range(2), work=0.0)}


def test_map_streams_with_a_bounded_window():
    """The executor does not read the whole (possibly huge) input before yielding results."""
    consumed = []

    def items():
        for i in range(1000):
            consumed.append(i)
            yield i

    with open_executor(2) as ex:
        results = ex.map(square_and_pid, items())
        first = next(results)
        assert first[0] == 0
        assert len(consumed) <= 2 * ex.workers + 3
        results.close()


@pytest.mark.parametrize("spec, expected", [
    ("local", ("local", None)), ("local:3", ("local", 3)),
    ("tcp://127.0.0.1:8786", ("remote", "tcp://127.0.0.1:8786")),
    ("tls://scheduler.example:8786", ("remote", "tls://scheduler.example:8786")),
])
def test_parse_scheduler(spec, expected):
    assert parse_scheduler(spec) == expected


@pytest.mark.parametrize("spec", ["", "local:0", "local:x", "127.0.0.1:8786", "tcp://127.0.0.1", "http://a:1",
                                  "tcp://:80"])
def test_parse_scheduler_refuses(spec):
    with pytest.raises(SchedulerError, match="expected tcp://HOST:PORT|local:N"):
        parse_scheduler(spec)


def test_unreachable_scheduler_fails_fast():
    start = time.monotonic()
    with pytest.raises(SchedulerError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        with open_executor(scheduler="tcp://127.0.0.1:9"):
            pass
    assert time.monotonic() - start < CONNECT_TIMEOUT + 5


def test_without_dask_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)       # import distributed -> ImportError
    with pytest.raises(SchedulerError, match=r'pip install "ajcli\[dask\]"'):
        with open_executor(scheduler="local:1"):
            pass


def test_local_cluster_gives_the_same_results_in_order():
    pytest.importorskip("distributed", reason="the dask extra is not installed")
    with open_executor(scheduler="local:2") as ex:
        assert ex.workers == 2
        out = list(ex.map(square_and_pid, range(8)))
        assert list(ex.map(slow_first, range(6))) == list(range(6))
    assert [v for v, _ in out] == [x * x for x in range(8)]
    assert os.getpid() not in {p for _, p in out}


def frozen_objects(_: int) -> int:
    import gc
    return gc.get_freeze_count()


def test_workers_never_collect_what_they_inherited_from_the_parent():
    """Forked workers start with the parent's objects frozen (gc.freeze): a worker that collected a stale
    executor inherited from the parent could hang in its weakref callback on a lock copied held."""
    import gc
    import multiprocessing

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("workers are spawned here, not forked: they inherit no objects")
    with open_executor(2, work=10.0) as executor:
        counts = list(executor.map(frozen_objects, range(2)))
    assert min(counts) > 1000                     # the parent's heap, out of the workers' collector's reach
    assert gc.get_freeze_count() == 0             # the parent collects its own objects again


def test_submit_runs_where_map_would():
    here = os.getpid()
    wait = Executor().submit(square_and_pid, 3)          # here, when asked for
    assert wait() == (9, here)
    with shared_pool(2) as pool:
        assert pool.submit(square_and_pid, 4)() == (16, here)    # not started: here
        pool.start()
        waits = [pool.submit(square_and_pid, x) for x in range(5)]
        results = [w() for w in waits]
    assert [r for r, _ in results] == [0, 1, 4, 9, 16] and here not in {pid for _, pid in results}


def pid_and_value(x: int, fail_in_child_of: int | None = None) -> tuple[int, list[int]]:
    if fail_in_child_of is not None and os.getpid() != fail_in_child_of:
        raise RuntimeError("only in the child")
    return os.getpid(), list(range(x))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="Prefetch computes in this process without fork")
def test_prefetch_computes_in_a_child_or_else_here():
    import threading

    here = os.getpid()
    alone = threading.active_count() == 1            # an earlier test's thread (a cluster's) may still run
    ahead = Prefetch(pid_and_value, 5)
    first = ahead.result()
    assert first[1] == [0, 1, 2, 3, 4] and (first[0] != here) == alone     # in the forked child
    assert ahead.result() is first                                 # kept, not computed again
    # the child failed: computed here, the same value
    assert Prefetch(pid_and_value, 3, here).result() == (here, [0, 1, 2])
    # another thread runs (forking would copy its locks): computed here, when asked
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait)
    thread.start()
    try:
        assert Prefetch(pid_and_value, 2).result() == (here, [0, 1])
    finally:
        stop.set()
        thread.join()
    # not wanted: the child is stopped and reaped, result() then computes here
    unwanted = Prefetch(time.sleep, 30)
    started = time.monotonic()
    unwanted.close()
    assert time.monotonic() - started < 5
    assert unwanted.result() is None


def test_terminate_stops_workers_in_the_middle_of_a_task():
    """executor._terminate (an error or an interrupt in a batch): every worker is stopped at once, not after its
    task; ProcessPoolExecutor.shutdown forgets its processes, so they are taken before it."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from ajcli.executor import _terminate

    context = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    pool = ProcessPoolExecutor(max_workers=2, mp_context=context)
    for _ in range(2):
        pool.submit(time.sleep, 30)
    processes = list(pool._processes.values())
    time.sleep(0.5)
    started = time.monotonic()
    _terminate(pool)
    assert time.monotonic() - started < 10
    assert not any(p.is_alive() for p in processes)            # at once: not after their 30 s task


def test_terminate_returns_when_every_worker_s_exit_code_is_known(monkeypatch):
    """The cause of the flaky check above (a worker "alive" right after _terminate's join): the pool's manager
    thread joins the same processes, and multiprocessing's Popen is not thread-safe (CPython gh-130895): where
    the manager's waitpid reaps a worker first, ours fails with ECHILD, join returns, and the exit code is set
    only when the manager gets to it; until then is_alive() says True. Here waitpid plays that race every time:
    whoever reaps a worker gets ECHILD, as if another thread had won, and the exit code is set 0.3 s later."""
    import multiprocessing
    import threading
    from concurrent.futures import ProcessPoolExecutor

    from ajcli.executor import _terminate

    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("the reaping race is the fork Popen's")
    pool = ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork"))
    for _ in range(2):
        pool.submit(time.sleep, 30)
    workers = {p.pid: p for p in pool._processes.values()}
    time.sleep(0.5)
    real = os.waitpid

    def waitpid(pid, options):
        reaped, status = real(pid, options)
        if pid in workers and reaped == pid:   # the other thread's poll() sets the exit code after its waitpid
            popen = workers[pid]._popen
            threading.Timer(0.3, setattr, (popen, "returncode", os.waitstatus_to_exitcode(status))).start()
            raise ChildProcessError(10, "No child processes")
        return reaped, status

    monkeypatch.setattr(os, "waitpid", waitpid)
    _terminate(pool)
    assert not any(p.is_alive() for p in workers.values())
    assert all(p.exitcode is not None for p in workers.values())


def _blas_threads(_: int) -> int:
    """The largest thread count of the BLAS and OpenMP libraries loaded in this (worker) process."""
    from threadpoolctl import threadpool_info

    return max([info["num_threads"] for info in threadpool_info()] or [1])


_LIMITED = "AJCLI_TEST_THREADPOOL_LIMITED"


def _record_limit(**_) -> None:
    os.environ[_LIMITED] = "1"


def _limited_in_worker(_: int) -> bool:
    return os.environ.get(_LIMITED) == "1"


def test_workers_have_one_blas_thread_and_skip_threadpoolctl_only_where_it_was_set_before_numpy(monkeypatch):
    """A worker forked from a process whose BLAS loaded with one thread (``ajcli.blas_threads.limit_before_numpy``,
    as the command calls it) does not run threadpoolctl; a worker of any other process does, and both have one
    BLAS thread whatever the parent has."""
    import subprocess

    import threadpoolctl

    from ajcli import blas_threads

    assert blas_threads.limit_before_numpy() is False           # numpy is loaded in this process
    monkeypatch.delenv(_LIMITED, raising=False)
    monkeypatch.setattr(threadpoolctl, "threadpool_limits", _record_limit)     # the workers inherit the patch
    for before_numpy in (False, True):
        monkeypatch.setattr(blas_threads, "_set_before_numpy", before_numpy)
        with open_executor(2) as ex:
            assert set(ex.map(_limited_in_worker, range(4))) == {not before_numpy}
    assert _LIMITED not in os.environ
    code = ("import sys\nsys.path.insert(0, {tests!r})\nfrom ajcli import blas_threads\n"
            "print(blas_threads.limit_before_numpy())\nimport numpy, scipy.linalg\n"
            "from ajcli.executor import open_executor\nfrom test_executor import _blas_threads\n"
            "with open_executor(2) as ex:\n    print(sorted(set(ex.map(_blas_threads, range(4)))))\n"
            ).format(tests=os.path.dirname(os.path.abspath(__file__)))
    env = {k: v for k, v in os.environ.items() if k not in blas_threads.VARIABLES}
    for extra, expected in (({}, "True\n[1]\n"), ({"OPENBLAS_NUM_THREADS": "2"}, "False\n[1]\n")):
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**env, **extra},
                              cwd="/")
        assert done.returncode == 0 and done.stdout == expected, done.stdout + done.stderr


def _pid(_: int) -> int:
    return os.getpid()


def test_a_finished_shared_pool_stops_its_workers_before_its_block_ends():
    """SharedPool.finish (ajcli design once its last tasks are done): the workers stop in the background, the
    block waits for them; finishing twice, or a pool that never started, is nothing."""
    with shared_pool(2) as executor:
        executor.finish()                            # not started: nothing to stop
        executor.start()
        pids = set(executor.map(_pid, range(6)))
        executor.finish()
        executor.finish()
        with pytest.raises(RuntimeError):
            executor.submit(_pid, 0)
    assert pids and os.getpid() not in pids
    for pid in pids:                                 # reaped: not even a zombie is left
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
