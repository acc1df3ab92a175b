"""The exceptions ajcli raises.

Each subclasses a builtin so that callers who do not know ajcli can still catch
them sensibly (``except ValueError``). The command line turns every one of them
into ``Error: ...`` and exit code 1.
"""

from __future__ import annotations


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
        for key, what in self.problems:
            lines.append(f"{self.path}: {key}: {what}" if key else f"{self.path}: {what}")
        if len(lines) == 1:
            return lines[0]
        return f"{self.path}: {len(lines)} problems\n" + "\n".join("  " + line for line in lines)


class DesignError(AjcliError, ValueError):
    """A valid vehicle for which a design step is impossible (e.g. uncontrollable)."""
