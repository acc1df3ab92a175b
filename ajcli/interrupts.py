"""Ctrl-C and SIGTERM: end the run promptly with one line, stop the workers, write nothing half.

The command line installs :func:`install` first thing. Both signals then raise
:class:`Interrupted` in the main thread, so that every ``with`` block unwinds
(worker pools are terminated, temporary outputs removed) and the command ends
with exit code 128 + the signal number (130 for Ctrl-C, 143 for SIGTERM).

Some libraries run Python callbacks from C (WeasyPrint's font handling through
cffi) and print, then drop, an exception raised inside them: the signal is
therefore also remembered, and :func:`check` raises it again at the next safe
point (the command calls it before it writes anything).

Worker processes ignore SIGINT (a terminal sends Ctrl-C to the whole process
group; only the parent reacts) and, on Linux, receive SIGTERM when their parent
dies, so that no worker outlives a run even if the parent is killed.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import ctypes.util
import signal
import sys
from collections.abc import Iterator

__all__ = ["Interrupted", "install", "check", "deferred", "worker_init", "EXIT_CODES"]

#: Exit codes by signal: the shell's convention 128 + signal number.
EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}

_received: int | None = None


class Interrupted(KeyboardInterrupt):
    """The run was interrupted by ``signum`` (SIGINT or SIGTERM)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.signum, 128 + int(self.signum))

    def __str__(self) -> str:
        return "interrupted" if self.signum == signal.SIGINT else "terminated"


def _handler(signum: int, frame: object) -> None:
    global _received
    _received = signum
    raise Interrupted(signum)


def install() -> None:
    """Raise :class:`Interrupted` on SIGINT and SIGTERM in this (main) process.

    Installing again keeps a signal already received: ``ajcli.__main__`` installs the handlers before
    it imports the command, ``cli.run`` once more, and a Ctrl-C in between that an import's callback
    swallowed (importlib's module-lock callbacks print and drop it) must still end the run.
    """
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)


def check() -> None:
    """Raise :class:`Interrupted` if a signal arrived that a library swallowed."""
    if _received is not None:
        raise Interrupted(_received)


_SIGNALS = {signal.SIGINT, signal.SIGTERM}


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back inside the block; they arrive (and raise) right after it.

    For forking worker processes: an exception raised by a handler in the middle
    of ``os.fork`` is swallowed by the fork hooks (the interrupt would be lost and
    a lock of ``logging`` left held) or hits the child before it ignores Ctrl-C.
    """
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


_PR_SET_PDEATHSIG = 1


def _prctl():
    """The C library's ``prctl``: from the symbols the process has loaded (``dlopen(NULL)``), where the C
    library always is; by name only where that fails. ``ctypes.util.find_library("c")`` runs ``ldconfig -p``
    in a subprocess: 5-6 ms of every worker's start, measured, before its first task."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl


def worker_init(parent: int | None = None) -> None:
    """Initializer of worker processes: ignore Ctrl-C, die with the parent (Linux).

    ``parent`` is the parent's pid: a parent that died before the death signal
    was armed leaves the worker with a new parent, and it exits at once.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if hasattr(signal, "pthread_sigmask"):          # forked inside deferred(): the mask is inherited
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)
    if sys.platform.startswith("linux"):
        try:
            _prctl()(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except OSError:            # no libc to ask: the parent still terminates its workers
            pass
    if parent is not None and os.getppid() != parent:
        os._exit(1)
