"""The command-line entry: the ``ajcli`` script and ``python -m ajcli``.

Sets what must be set before numpy loads, installs the interrupt handlers
(Ctrl-C and SIGTERM are one ``Error:`` line from the very start, see
:mod:`ajcli.interrupts`), then runs :func:`ajcli.cli.run`.
"""

import os
import sys

__all__ = ["main"]


def main() -> None:
    """Run the ``ajcli`` command line with one BLAS thread per process."""
    from . import interrupts

    interrupts.install()
    # numpy's BLAS reads these once, when it loads. The matrices here are small (15 x 15) and the
    # work is spread over processes instead; measured on the 2-core machine, two BLAS threads in
    # each of 2 processes made the reference sweep take 6-10 s instead of 1.5-2.2 s. Worker
    # processes of a library user get the same limit at their start (executor.py).
    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")
    try:
        from .cli import run
    except KeyboardInterrupt as err:            # while click loads
        sys.stderr.write(f"Error: {err if isinstance(err, interrupts.Interrupted) else 'interrupted'}\n")
        sys.exit(getattr(err, "exit_code", 130))
    run()


if __name__ == "__main__":
    main()
