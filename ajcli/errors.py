"""The exceptions ajcli raises.

Each subclasses a builtin so that callers who do not know ajcli can still catch
them sensibly (``except ValueError``). The command line turns every one of them
into ``Error: ...`` and exit code 1.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["MAX_PROBLEMS_SHOWN", "AjcliError", "VehicleFileError", "DesignError", "NUMERICAL_FAILURES",
           "design_step"]

#: At most this many problems of one file are listed; the rest are counted.
MAX_PROBLEMS_SHOWN = 50


class AjcliError(Exception):
    """Base class of every error ajcli raises on purpose."""


class VehicleFileError(AjcliError, ValueError):
    """A vehicle file cannot be used.

    Parameters
    ----------
    path : str
        The file as the user named it.
    problems : list of (str, str)
        ``(key path, what is wrong)`` pairs; the key path is ``""`` for a
        problem of the whole file (unreadable, not TOML).
    """

    def __init__(self, path: str, problems: list[tuple[str, str]]):
        self.path = path
        self.problems = list(problems)
        super().__init__(self._message())

    def _message(self) -> str:
        lines = []
        for key, what in self.problems[:MAX_PROBLEMS_SHOWN]:
            lines.append(f"{self.path}: {key}: {what}" if key else f"{self.path}: {what}")
        if len(self.problems) == 1:
            return lines[0]
        more = len(self.problems) - len(lines)
        if more:
            lines.append(f"... and {more} more")
        return f"{self.path}: {len(self.problems)} problems\n" + "\n".join("  " + line for line in lines)


class DesignError(AjcliError, ValueError):
    """A valid vehicle for which a design step is impossible (e.g. uncontrollable)."""


#: The exceptions numerical code raises when its input is degenerate (LinAlgError is a ValueError).
NUMERICAL_FAILURES = (ValueError, ArithmeticError)


@contextmanager
def design_step(where: str) -> Iterator[None]:
    """Turn a numerical failure inside the block into a :class:`DesignError` that says ``where``.

    ``where`` names the gear (and scenario) so that the user learns what could
    not be designed; ajcli's own errors pass through with ``where`` prefixed
    unless they already say it.
    """
    try:
        yield
    except DesignError as err:
        if where in str(err):
            raise
        raise DesignError(f"{where}: {err}") from err
    except AjcliError:
        raise
    except NUMERICAL_FAILURES as err:
        raise DesignError(f"{where}: numerical failure ({type(err).__name__}: {err})") from err
