"""One way to run batches of independent tasks: here, over local processes, or on a Dask cluster.

Every batch (sweep chunks, robustness samples, report plots) goes through
:func:`open_executor`, whose :meth:`Executor.map` yields the results in the
order of the tasks, each as soon as it and every task before it are done. A
bounded number of tasks is in flight, so a long batch streams with memory that
does not grow with its length. Tasks and their results must be picklable
(module-level functions, dataclasses). Where a task runs never changes its
result: the tasks are pure and their order is kept.

Backends:

- ``jobs=1``, or a local batch whose work is small (``work`` below
  ``PROCESS_MIN_SECONDS``, see :func:`open_executor`): in this process;
- ``jobs=N``: N local processes (fork where available);
- :func:`shared_pool`: for a command of several batches in a row (``ajcli design``'s gear
  analyses, scenarios and robustness section): N local processes started by the first
  batch that pays for them, then used by every later batch, so that the workers start and
  load the numerical stack once;
- ``scheduler="local"`` or ``"local:N"``: a ``dask.distributed`` LocalCluster of
  N single-threaded worker processes on 127.0.0.1 (default: the cores);
- ``scheduler="tcp://HOST:PORT"``: an existing Dask scheduler and its workers,
  which need ajcli (the same version) installed. Dask is the optional extra
  ``ajcli[dask]``. A task whose worker dies is run again elsewhere (Dask's own
  rescheduling, plus ``TASK_RETRIES`` retries of a task that failed).
"""

from __future__ import annotations

import collections
import contextlib
import functools
import gc
import logging
import multiprocessing
import os
import pickle
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor as _FuturesExecutor
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from . import blas_threads
from .errors import AjcliError
from .interrupts import deferred, worker_init

__all__ = ["Executor", "SchedulerError", "default_jobs", "open_executor", "parallel_map", "parse_scheduler",
           "Prefetch", "SharedPool", "shared_pool", "split", "worth_processes", "CONNECT_TIMEOUT", "DASK_EXTRA", "PROCESS_MIN_SECONDS"]

T = TypeVar("T")
R = TypeVar("R")

#: Seconds to wait for a Dask scheduler before giving up.
CONNECT_TIMEOUT = 5.0
#: Times Dask runs a task again after it raised (lost workers are rescheduled anyway).
TASK_RETRIES = 2
#: The extra that brings Dask: ``pip install "ajcli[dask]"``.
DASK_EXTRA = "ajcli[dask]"
#: Local processes are started only for a batch estimated to take at least this long in this
#: process (s). Below it the start-up (fork, measured 25 ms; the pool's threads; sending tasks and
#: results back, ~0.1 s for a design's gear analyses; a worker's first touch of numba's cache where
#: the parent had not loaded it) costs about as much as the second core saves: measured, a design's
#: 7 remaining gears (0.69 s here) took 0.48 s in a pool of 2; a few hundred load changes run here.
PROCESS_MIN_SECONDS = 0.3


class SchedulerError(AjcliError, RuntimeError):
    """A ``--scheduler`` cannot be used: malformed, unreachable, or Dask not installed."""


def default_jobs() -> int:
    """The machine's cores available to this process."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


def split(items: Sequence[T], count: int) -> list[tuple[T, ...]]:
    """``items`` cut into ``count`` contiguous, nearly equal parts (none empty)."""
    count = max(1, min(count, len(items)))
    bounds = [round(i * len(items) / count) for i in range(count + 1)]
    return [tuple(items[a:b]) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def parse_scheduler(spec: str) -> tuple[str, Any]:
    """``("local", workers or None)`` or ``("remote", address)`` from a ``--scheduler`` value.

    Raises
    ------
    SchedulerError
        If ``spec`` is neither ``local``, ``local:N`` (N >= 1) nor ``tcp://HOST:PORT``
        (or another Dask protocol such as ``tls://``).
    """
    spec = spec.strip()
    if spec == "local":
        return "local", None
    if spec.startswith("local:"):
        count = spec[len("local:"):]
        if not count.isdigit() or int(count) < 1:
            raise SchedulerError(f"{spec!r}: local:N needs a whole number of workers N >= 1")
        return "local", int(count)
    protocol, sep, rest = spec.partition("://")
    host, colon, port = rest.rpartition(":")
    if not sep or protocol not in ("tcp", "tls", "ucx", "inproc") or not colon or not host or not port.isdigit():
        raise SchedulerError(f"{spec!r}: expected tcp://HOST:PORT, local or local:N")
    return "remote", spec


class Executor:
    """Runs ``func`` over items; results in task order, streamed (see the module docstring)."""

    #: How many tasks may run at once (to size chunks).
    workers: int = 1

    def map(self, func: Callable[[T], R], items: Iterable[T], work: float | None = None) -> Iterator[R]:
        """``map(func, items)``, in order, each result yielded as soon as its predecessors are.

        ``work``: the batch's estimated time in this process (s); only :func:`shared_pool`'s
        executor uses it (to decide whether to start its processes).
        """
        return map(func, items)

    def submit(self, func: Callable[[T], R], item: T) -> Callable[[], R]:
        """Hand ``func(item)`` over now, to run where :meth:`map` would run it; the returned function waits
        for the result and returns it (raises what the task raised). Here: computed when asked for."""
        return functools.partial(func, item)

    def _window(self) -> int:
        return 2 * self.workers + 2


class _FuturesBackend(Executor):
    """Shared by the local pool and Dask: a bounded window of futures, yielded in order."""

    def _submit(self, func: Callable[[T], R], item: T) -> Any:
        raise NotImplementedError

    def _result(self, future: Any) -> Any:
        return future.result()

    def submit(self, func: Callable[[T], R], item: T) -> Callable[[], R]:
        return functools.partial(self._result, self._submit(func, item))

    def map(self, func: Callable[[T], R], items: Iterable[T], work: float | None = None) -> Iterator[R]:
        pending: collections.deque = collections.deque()
        iterator = iter(items)
        try:
            for item in iterator:
                pending.append(self._submit(func, item))
                if len(pending) >= self._window():
                    yield self._result(pending.popleft())
            while pending:
                yield self._result(pending.popleft())
        finally:
            for future in pending:         # an abandoned or failed batch leaves nothing running
                future.cancel()


class _LocalProcesses(_FuturesBackend):
    def __init__(self, pool: _FuturesExecutor, workers: int):
        self.pool, self.workers = pool, workers

    def _submit(self, func, item):
        return self.pool.submit(func, item)


class _Dask(_FuturesBackend):
    def __init__(self, client: Any, describe: str):
        self.client, self.describe = client, describe
        threads = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values())
        self.workers = max(threads, 1)

    def _submit(self, func, item):
        return self.client.submit(func, item, pure=False, retries=TASK_RETRIES)

    def _result(self, future):
        try:
            return future.result()
        except AjcliError:
            raise
        except (OSError, TimeoutError) as err:
            raise SchedulerError(f"the Dask cluster at {self.describe} failed: {err}") from err
        finally:
            future.release()


def _import_dask():
    try:
        import distributed
    except ImportError as err:
        raise SchedulerError(f"--scheduler needs Dask, which is not installed: pip install \"{DASK_EXTRA}\""
                             ) from err
    return distributed


@contextlib.contextmanager
def _dask_client(kind: str, target: Any) -> Iterator[_Dask]:
    distributed = _import_dask()
    logging.getLogger("distributed").setLevel(logging.ERROR)
    with contextlib.ExitStack() as stack:
        if kind == "local":
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=target or default_jobs(), threads_per_worker=1, processes=True, host="127.0.0.1",
                # The scheduler always starts an HTTP server; a fixed port (8787 by default) clashes
                # with any other cluster on the machine, so take a free one.
                dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR))
            address, describe = cluster, f"local:{target or default_jobs()}"
        else:
            address, describe = target, target
        try:
            client = stack.enter_context(distributed.Client(address, timeout=CONNECT_TIMEOUT,
                                                            set_as_default=False))
        except (OSError, TimeoutError, ValueError) as err:
            raise SchedulerError(f"cannot reach the Dask scheduler at {describe} within "
                                 f"{CONNECT_TIMEOUT:g} s: {err}") from err
        if kind == "remote":
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as err:
                raise SchedulerError(f"the Dask scheduler at {describe} has no workers") from err
        yield _Dask(client, describe)


def worth_processes(work: float | None, jobs: int) -> bool:
    """Whether a local batch of ``work`` seconds (serial estimate; None: unknown) should use ``jobs`` processes.

    The rule: more than one job, and the work unknown or at least PROCESS_MIN_SECONDS.
    """
    return jobs > 1 and (work is None or work >= PROCESS_MIN_SECONDS)


@contextlib.contextmanager
def open_executor(jobs: int | None = None, scheduler: str | None = None,
                  work: float | None = None) -> Iterator[Executor]:
    """An executor for a batch of tasks, closed (workers stopped) on leaving the block.

    Parameters
    ----------
    jobs : int, optional
        Local processes (default: the machine's cores; 1 runs in this process).
        Ignored with ``scheduler``.
    scheduler : str, optional
        ``local``, ``local:N`` or ``tcp://HOST:PORT`` (see :func:`parse_scheduler`).
    work : float, optional
        The batch's estimated time in this process (s). A local batch below
        PROCESS_MIN_SECONDS runs in this process (:func:`worth_processes`); a
        scheduler is always used when asked for. The results are the same either way.

    Raises
    ------
    SchedulerError
        If the scheduler is malformed or unreachable, or Dask is not installed.
    """
    if scheduler:
        with _dask_client(*parse_scheduler(scheduler)) as executor:
            yield executor
        return
    jobs = jobs or default_jobs()
    if not worth_processes(work, jobs):
        yield Executor()
        return
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context, initializer=_worker_start,
                             initargs=(os.getpid(),)) as pool:
        try:
            with deferred(), _frozen_heap():    # fork the workers now, with Ctrl-C and SIGTERM held back
                pool.submit(int)                # (not waiting for them: this process goes on meanwhile)
            yield _LocalProcesses(pool, jobs)
        except BaseException:              # an error or an interrupt: stop the workers now, not after their task
            _terminate(pool)
            raise


@contextlib.contextmanager
def _frozen_heap() -> Iterator[None]:
    """Fork workers with the parent's objects out of their collector's reach (``gc.freeze``).

    A forked worker inherits the parent's garbage, e.g. a finished ProcessPoolExecutor of an
    earlier batch; had the worker's collector freed it, its weakref callback would take a lock
    that the fork copied in its held state, and the worker would hang (seen once in the test
    suite: a design's worker stuck in concurrent.futures' ``weakref_cb``, the command waiting on
    it). What is frozen is never collected in a worker; the parent collects it as usual once it is
    unfrozen. (Collecting first cost 20-33 ms before every fork, serial, and is not needed for that.)
    """
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _terminate(pool: ProcessPoolExecutor) -> None:
    """End every worker of ``pool`` at once (shutdown alone would wait for the running tasks).

    With Ctrl-C and SIGTERM held back: a second signal (Ctrl-C pressed twice, a signal sent to the
    whole process group) arrives after every worker is stopped, not between shutdown and terminate.
    """
    with deferred():
        processes = list((getattr(pool, "_processes", None) or {}).values())   # shutdown() forgets them
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                process.terminate()
        for process in processes:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                process.join(5.0)
                # The pool's manager thread joins the same processes, and multiprocessing's Popen is not
                # thread-safe (CPython gh-130895): where its waitpid reaped the worker first, ours failed with
                # ECHILD and join returned before the exit code is set; until then is_alive() says True.
                deadline = time.monotonic() + 1.0
                while process.exitcode is None and time.monotonic() < deadline:
                    time.sleep(0.005)


def _worker_start(parent: int | None = None) -> None:
    """Ctrl-C ignored and death with ``parent`` (:func:`ajcli.interrupts.worker_init`), and one BLAS
    thread in each worker process, whatever the parent had when numpy loaded.

    The matrices are small and the processes already use every core: measured on the 2-core
    machine, two BLAS threads in each of 2 processes made the reference sweep take 6-10 s
    instead of 1.5-2.2 s. (Dask's workers start with one BLAS thread by their own default.)
    Forked from a process whose BLAS loaded single-threaded (the ``ajcli`` command,
    :func:`ajcli.blas_threads.limit_before_numpy`), a worker has one thread already and skips
    threadpoolctl (its import and its scan of the loaded libraries: about 11 ms of CPU per worker,
    before its first task).
    """
    worker_init(parent)
    if not blas_threads.single_threaded():
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)


class SharedPool(Executor):
    """Local processes started by the first batch that pays for them, then kept (:func:`shared_pool`)."""

    def __init__(self, jobs: int, stack: contextlib.ExitStack):
        self.workers = jobs
        self._stack = stack
        self._processes: Executor | None = None
        self._stopping: threading.Thread | None = None

    @property
    def started(self) -> bool:
        """Whether the processes run (after :meth:`start` or a batch that paid for them)."""
        return self._processes is not None

    def start(self) -> None:
        """Start the processes now (more than one job), for a caller that knows its batches will pay."""
        if self._processes is None and self.workers > 1:
            self._processes = self._stack.enter_context(open_executor(self.workers))

    def finish(self) -> None:
        """No more tasks: the processes stop now, in the background (a thread waits for them), while this
        process goes on with its own last work (``ajcli design`` writing results.json); the block of
        :func:`shared_pool` waits for that thread. Measured at the end of a design (load 2), stopping its 2
        workers took 0.027 s of wall time (0.0006 s of this process's CPU) after results.json was written,
        with the cores otherwise idle. Nothing may be handed over after it."""
        pool = getattr(self._processes, "pool", None)
        if pool is not None and self._stopping is None:
            self._stopping = threading.Thread(target=pool.shutdown, name="ajcli-pool-shutdown")
            self._stopping.start()
            self._stack.callback(self._stopping.join)        # before the pool's own exit (a stack: last in, first out)

    def submit(self, func: Callable[[T], R], item: T) -> Callable[[], R]:
        """On the processes if they run (:meth:`start`), else computed here when asked for."""
        return (self._processes or Executor()).submit(func, item)

    def map(self, func: Callable[[T], R], items: Iterable[T], work: float | None = None) -> Iterator[R]:
        if self._processes is None:
            if work is None:              # unknown: time the first item here when there are more than workers
                items = list(items)
                if len(items) <= 1:
                    yield from map(func, items)
                    return
                if len(items) > self.workers > 1:
                    started = time.perf_counter()
                    yield func(items[0])
                    work = (time.perf_counter() - started) * (len(items) - 1)
                    items = items[1:]
            if not worth_processes(work, self.workers):
                yield from map(func, items)
                return
            self.start()
        yield from self._processes.map(func, items)


@contextlib.contextmanager
def shared_pool(jobs: int | None = None) -> Iterator[SharedPool]:
    """One executor for several batches in a row, closed (workers stopped) on leaving the block.

    Its :meth:`~Executor.map` runs a batch in this process unless it pays for ``jobs``
    local processes (:func:`worth_processes` of the batch's ``work``; when that is not
    given and there are more items than jobs, the first item runs here and is timed,
    and the others go to processes only if that many more of it would take
    PROCESS_MIN_SECONDS or longer). The first batch that pays starts the processes
    (forked from a process that has loaded what the tasks need) and every later batch
    uses them, whatever its size: the workers start once per command, not once per batch.
    ``start()`` starts them at once. The results are the same either way.
    """
    with contextlib.ExitStack() as stack:
        yield SharedPool(jobs or default_jobs(), stack)


class Prefetch:
    """``func(*args)`` computed in a forked process while this one goes on; :meth:`result` returns it.

    For work that needs modules this process does not (yet) have and that can run on a core
    this process leaves idle: ``ajcli design`` draws its robustness section's samples (which
    need scipy.stats, about 0.3 s of import) while the command itself imports the numerical
    stack, before any worker exists. ``func``, ``args`` and the result must be picklable. Where
    fork is unavailable, this process has other threads, or the child fails in any way,
    :meth:`result` computes ``func(*args)`` here instead: the result is the same either way.
    """

    def __init__(self, func: Callable[..., R], *args: Any):
        self._func, self._args = func, args
        self._child: tuple[int, int] | None = None
        self._value: tuple[R] | None = None
        if "fork" not in multiprocessing.get_all_start_methods() or threading.active_count() > 1:
            return
        parent = os.getpid()
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:                                       # the child: compute, send, leave at once
            code = 1
            try:
                os.close(read)
                worker_init(parent)
                data = pickle.dumps(func(*args), protocol=pickle.HIGHEST_PROTOCOL)
                with os.fdopen(write, "wb") as pipe:
                    pipe.write(data)
                code = 0
            finally:
                os._exit(code)
        os.close(write)
        self._child = (pid, read)

    def result(self) -> R:
        """The value, waiting for the child if it is still at work (computed once, then kept)."""
        if self._child is not None:
            pid, read = self._child
            self._child = None
            with os.fdopen(read, "rb") as pipe:
                data = pipe.read()
            _, status = os.waitpid(pid, 0)
            if status == 0 and data:
                self._value = (pickle.loads(data),)
        if self._value is None:
            self._value = (self._func(*self._args),)
        return self._value[0]

    def close(self) -> None:
        """Stop a child whose result is not wanted (any more)."""
        if self._child is not None:
            pid, read = self._child
            self._child = None
            os.close(read)
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGTERM)
                os.waitpid(pid, 0)


def parallel_map(func: Callable[[T], R], items: Iterable[T], jobs: int | None = None,
                 work: float | None = None) -> Iterator[R]:
    """``map(func, items)`` in order over up to ``jobs`` local processes (1: in this process).

    ``work``: the batch's estimated time in this process (s), which decides whether processes
    are started; without it the first item may be timed (the rule of :func:`shared_pool`).
    """
    items = list(items)
    with shared_pool(min(jobs or default_jobs(), max(len(items), 1))) as executor:
        yield from executor.map(func, items, work)
