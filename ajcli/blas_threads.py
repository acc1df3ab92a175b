"""One BLAS thread per process, set before numpy loads, and whether it was.

The matrices of ajcli are small (15 x 15) and its work is spread over processes instead:
measured on the 2-core machine, two BLAS threads in each of 2 processes made the reference
sweep take 6-10 s instead of 1.5-2.2 s. numpy's BLAS reads the variables below once, when it
loads, so they are set by the ``ajcli`` command before anything imports numpy
(:func:`limit_before_numpy`). Worker processes forked from such a process have one BLAS
thread already; the workers of any other process (a library caller's) are limited at their
start with threadpoolctl (:func:`ajcli.executor._worker_start`: about 11 ms of CPU per worker,
its import and its scan of the loaded libraries). This module imports nothing but ``os`` and
``sys``: the command imports it before numpy.
"""

from __future__ import annotations

import os
import sys

__all__ = ["VARIABLES", "limit_before_numpy", "single_threaded"]

#: The BLAS (OpenBLAS, MKL) and OpenMP thread counts read when their libraries load.
VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

_set_before_numpy = False


def limit_before_numpy() -> bool:
    """Set each of :data:`VARIABLES` to 1 where it is not set; returns whether that makes this process's
    BLAS single-threaded: numpy not loaded yet and every variable 1 (one the caller set to 2 stays 2, and
    then this is False). The answer is kept for :func:`single_threaded`."""
    global _set_before_numpy
    for variable in VARIABLES:
        os.environ.setdefault(variable, "1")
    _set_before_numpy = "numpy" not in sys.modules and all(os.environ[v] == "1" for v in VARIABLES)
    return _set_before_numpy


def single_threaded() -> bool:
    """Whether :func:`limit_before_numpy` made this process's BLAS single-threaded (True in a process
    forked from one where it did)."""
    return _set_before_numpy
