"""The command-line entry: the ``ajcli`` script and ``python -m ajcli``.

Sets what must be set before numpy loads, installs the interrupt handlers
(Ctrl-C and SIGTERM are one ``Error:`` line from the very start, see
:mod:`ajcli.interrupts`), then runs :func:`ajcli.cli.run` and ends the process
(when it succeeds) without the interpreter's teardown (:func:`_exit`).
"""

import atexit
import os
import sys

__all__ = ["main", "tune_malloc"]


def main() -> None:
    """Run the ``ajcli`` command line with one BLAS thread per process."""
    from . import blas_threads, interrupts

    interrupts.install()
    try:                                        # everything up to run() is covered: a signal is one line
        # one BLAS thread (numpy's BLAS reads its variables once, when it loads); forked workers inherit
        # it and skip their own limit (executor.py)
        blas_threads.limit_before_numpy()
        tune_malloc()
        from .cli import run
    except KeyboardInterrupt as err:            # while click loads
        sys.stderr.write(f"Error: {err if isinstance(err, interrupts.Interrupted) else 'interrupted'}\n")
        sys.exit(getattr(err, "exit_code", 130))
    try:
        run()
    except SystemExit as done:
        if done.code not in (None, 0):
            raise
    _exit()


#: glibc malloc, as :func:`tune_malloc` sets it: blocks below this many bytes come from the heap ...
MALLOC_MMAP_THRESHOLD = 64 << 20
#: ... and the heap's free top is given back to the system only beyond this many bytes.
MALLOC_TRIM_THRESHOLD = 256 << 20


def tune_malloc() -> bool:
    """Keep the arrays of a batch (a few MB each) in malloc's heap, reused, where the C library is glibc.

    By default glibc serves blocks above a threshold with their own mmap, and the threshold moves
    with what was freed: in most processes (5 of 6 measured) the simulation's arrays of every
    sweep chunk were mapped and unmapped each time, ~1,800 fresh pages per chunk (55,000-59,000
    minor page faults for a 1,504-case sweep in one process) and 10 % more CPU (0.78-0.84 against
    0.71-0.75 s, in the same minutes). With fixed thresholds the same sweep takes 15-40 page faults.
    The command's own process only (worker processes inherit it through fork); the peak memory is
    unchanged (the same arrays, reused instead of mapped anew). Returns whether it was set.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt          # the process's C library
    except (OSError, AttributeError):                # not glibc (or no mallopt): the library's defaults
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3      # glibc's malloc.h
    return bool(mallopt(m_mmap_threshold, MALLOC_MMAP_THRESHOLD)) & bool(mallopt(m_trim_threshold,
                                                                                 MALLOC_TRIM_THRESHOLD))


def _exit() -> None:
    """End a successful run (status 0) without tearing the interpreter down.

    Everything is written by now (every output file is closed, the worker processes have
    stopped and been joined); what is left is the atexit handlers, run here, and freeing every
    module and object, which with numpy, scipy and numba loaded took 0.1-0.25 s of wall time
    after ``ajcli design`` had finished (measured; 0.03 s with numpy alone). A failed or
    interrupted run ends the ordinary way (its workers may still be finishing a task).
    """
    status = 0
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):        # a closed pipe: as the interpreter's own flush at exit
            status = 120
    os._exit(status)


if __name__ == "__main__":
    main()
