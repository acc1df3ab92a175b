"""The command-line entry: the ``ajcli`` script and ``python -m ajcli``.

Sets what must be set before numpy loads, installs the interrupt handlers
(Ctrl-C and SIGTERM are one ``Error:`` line from the very start, see
:mod:`ajcli.interrupts`), then runs :func:`ajcli.cli.run` and ends the process
(when it succeeds) without the interpreter's teardown (:func:`_exit`).
"""

import atexit
import os
import sys

__all__ = ["main"]


def main() -> None:
    """Run the ``ajcli`` command line with one BLAS thread per process."""
    from . import interrupts

    interrupts.install()
    try:                                        # everything up to run() is covered: a signal is one line
        # numpy's BLAS reads these once, when it loads. The matrices here are small (15 x 15) and the
        # work is spread over processes instead; measured on the 2-core machine, two BLAS threads in
        # each of 2 processes made the reference sweep take 6-10 s instead of 1.5-2.2 s. Worker
        # processes of a library user get the same limit at their start (executor.py).
        for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(variable, "1")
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
