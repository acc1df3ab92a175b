"""Spread independent work items over processes; the results do not depend on how."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")


def default_jobs() -> int:
    """The machine's cores available to this process."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


def parallel_map(func: Callable[[T], R], items: Iterable[T], jobs: int | None = None) -> Iterator[R]:
    """``map(func, items)`` in order, over up to ``jobs`` processes (1: in this process).

    ``func`` and the items must be picklable (module-level functions, dataclasses).
    """
    items = list(items)
    jobs = min(jobs or default_jobs(), len(items))
    if jobs <= 1:
        yield from map(func, items)
        return
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        yield from pool.map(func, items)
