"""Typed reading of nested TOML tables that collects every problem at once.

The vehicle loader describes what it expects key by key through
:class:`TableReader`; nothing here knows about drivelines.
"""

from __future__ import annotations

import difflib
import math
import unicodedata
from collections.abc import Callable, Iterable
from typing import Any, Protocol

__all__ = ["unknown_key_message", "TableReader", "Range"]

_REQUIRED = object()

Problems = list[tuple[str, str]]


class Range(Protocol):
    """What a plausibility bound offers (see :mod:`ajcli.bounds`)."""

    def admits(self, value: float) -> bool: ...

    def describe(self) -> str: ...


#: Looks up the plausibility range of a key path; None: no range beyond the type's.
RangeLookup = Callable[[str], "Range | None"]


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _describe(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"the string {_shorten(repr(value))}"
    if isinstance(value, int) and value.bit_length() > 64:
        return f"an integer of {len(str(abs(value)))} digits"
    return _shorten(repr(value))


def _not_xml(ch: str) -> bool:
    """A character XML 1.0 cannot hold: C0/C1 controls but tab, LF and CR; surrogates; U+FFFE/U+FFFF."""
    return (unicodedata.category(ch) in ("Cc", "Cs") and ch not in "\t\n\r") or ch in "\ufffe\uffff"


def _shorten(text: str, length: int = 60) -> str:
    """At most ``length`` characters of ``text`` (a message must not echo a megabyte)."""
    return text if len(text) <= length else text[:length - 3] + "..."


def unknown_key_message(key: str, allowed: Iterable[str]) -> str:
    """Say that ``key`` is unknown, with a "did you mean" hint where one fits."""
    close = difflib.get_close_matches(key, list(allowed), n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return f"unknown key{hint} (allowed: {', '.join(sorted(allowed))})"


class TableReader:
    """Read keys of one TOML table, recording problems instead of raising.

    Parameters
    ----------
    problems : list
        Shared list that receives ``(key path, message)`` pairs.
    data : dict
        The table as parsed by ``tomllib``.
    path : str
        Key path of this table (``""`` for the document root).
    allowed : iterable of str
        Every key the table may hold; any other key is reported as unknown.
    ranges : callable, optional
        Plausibility range of a key path (inherited by sub-tables): numbers
        outside it are problems.
    """

    def __init__(self, problems: Problems, data: dict, path: str, allowed: Iterable[str],
                 ranges: RangeLookup | None = None):
        self.problems = problems
        self.data = data
        self.path = path
        self.ranges = ranges
        allowed = tuple(allowed)
        for key in data:
            if key not in allowed:
                self.problem(key, unknown_key_message(key, allowed))

    def problem(self, key: str, message: str) -> None:
        """Record a problem of ``key`` in this table."""
        self.problems.append((_join(self.path, key), message))

    def _get(self, key: str, default: Any) -> Any:
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            self.problem(key, "missing (required)")
            return None
        return default

    def number(self, key: str, default: Any = _REQUIRED, *, minimum: str | None = None,
               limit: float | None = None) -> Any:
        """A finite real number.

        ``minimum`` is ``"positive"`` (> 0) or ``"nonnegative"`` (>= 0);
        ``limit`` bounds the magnitude (``|value| < limit``). Returns the
        default (or None) when the key is missing or wrong.
        """
        value = self._get(key, default)
        if key not in self.data:
            return value
        checked = self._check_number(value, key, minimum, limit)
        return default if checked is None and default is not _REQUIRED else checked

    def _check_number(self, value: Any, key: str, minimum: str | None,
                      limit: float | None) -> float | None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.problem(key, f"must be a number, got {_describe(value)}")
            return None
        try:
            value = float(value)
        except OverflowError:                   # an integer with hundreds of digits
            self.problem(key, f"must be a number of plausible size, got an integer of {len(str(abs(value)))} digits")
            return None
        if not math.isfinite(value):
            self.problem(key, f"must be finite, got {value}")
            return None
        if minimum == "positive" and value <= 0:
            self.problem(key, f"must be positive, got {value:g}")
            return None
        if minimum == "nonnegative" and value < 0:
            self.problem(key, f"must not be negative, got {value:g}")
            return None
        if limit is not None and abs(value) >= limit:
            self.problem(key, f"must lie strictly between {-limit:g} and {limit:g}, got {value:g}")
            return None
        plausible = self.ranges(_join(self.path, key)) if self.ranges else None
        if plausible is not None and not plausible.admits(value):
            self.problem(key, f"{value:g} is implausible: must lie between {plausible.describe()}")
            return None
        return value

    def integer(self, key: str, default: Any = _REQUIRED) -> Any:
        """A whole number (TOML integer)."""
        value = self._get(key, default)
        if key not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            self.problem(key, f"must be a whole number, got {_describe(value)}")
            return None
        return value

    def string(self, key: str, default: Any = _REQUIRED, *, max_length: int | None = None) -> Any:
        """A non-empty string that XML can hold (it labels tables, plots and SVG)."""
        value = self._get(key, default)
        if key not in self.data:
            return value
        if not isinstance(value, str):
            self.problem(key, f"must be a string, got {_describe(value)}")
            return None
        if not value.strip():
            self.problem(key, "must not be empty")
            return None
        if max_length is not None and len(value) > max_length:
            self.problem(key, f"must hold at most {max_length} characters, got {len(value)}")
            return None
        bad = next((ch for ch in value if _not_xml(ch)), None)
        if bad is not None:
            self.problem(key, f"must not contain control characters (XML cannot hold them), got U+{ord(bad):04X}")
            return None
        return value

    def number_list(self, key: str, default: Any = _REQUIRED, *, minimum: str | None = None,
                    length: int | None = None, min_length: int = 1) -> Any:
        """A list of finite numbers, each checked like :meth:`number`."""
        value = self._get(key, default)
        if key not in self.data:
            return value
        if not isinstance(value, list):
            self.problem(key, f"must be a list of numbers, got {_describe(value)}")
            return None
        if length is not None and len(value) != length:
            self.problem(key, f"must hold exactly {length} numbers, got {len(value)}")
            return None
        if len(value) < min_length:
            self.problem(key, f"must hold at least {min_length} numbers, got {len(value)}")
            return None
        out = [self._check_number(item, f"{key}[{i}]", minimum, None) for i, item in enumerate(value)]
        if any(item is None for item in out):
            return None
        return tuple(out)

    def table(self, key: str, allowed: Iterable[str], *, required: bool = True) -> TableReader | None:
        """A sub-table, or None when it is missing (reported if required) or not a table."""
        if key not in self.data:
            if required:
                self.problem(key, "missing (required table)")
            return None
        value = self.data[key]
        if not isinstance(value, dict):
            self.problem(key, f"must be a table, got {_describe(value)}")
            return None
        return TableReader(self.problems, value, _join(self.path, key), allowed, self.ranges)

    def table_list(self, key: str, allowed: Iterable[str]) -> list[TableReader] | None:
        """An array of tables (``[[key]]``), or None when absent or wrong."""
        if key not in self.data:
            return None
        value = self.data[key]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.problem(key, f"must be an array of tables ([[{key}]]), got {_describe(value)}")
            return None
        allowed = tuple(allowed)
        return [TableReader(self.problems, v, f"{_join(self.path, key)}[{i}]", allowed, self.ranges)
                for i, v in enumerate(value)]
