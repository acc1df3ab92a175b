"""Value lists on the command line: ``start:stop:step`` (stop included) or ``a,b,c``."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SpecError", "parse_spec"]

_UNITS = {"ms": 1e-3, "s": 1.0}
#: A SPEC of more values is a typo (a step in s read as ms), not a plan: each value costs a design.
MAX_SPEC_VALUES = 10_000


class SpecError(ValueError):
    """A value list that cannot be read; the message says what was expected."""


def _number(text: str, unit: str | None) -> float:
    """One number; with ``unit='ms'`` a bare number is in ms and 'ms'/'s' suffixes are read."""
    raw = text.strip()
    factor = 1.0
    if unit == "ms":
        factor = 1e-3
        for suffix in ("ms", "s"):
            if raw.endswith(suffix):
                raw, factor = raw[: -len(suffix)].strip(), _UNITS[suffix]
                break
    try:
        value = float(raw)
    except ValueError:
        raise SpecError(f"{text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise SpecError(f"{text.strip()!r} is not finite")
    return value * factor


def parse_spec(text: str, unit: str | None = None, *, positive: bool = False) -> list[float]:
    """Values of a SPEC, in SI units.

    Parameters
    ----------
    text : str
        ``"start:stop:step"`` (stop included) or ``"a,b,c"`` or one value.
    unit : {"ms", None}
        ``"ms"``: bare numbers are milliseconds, ``"5ms"`` and ``"0.005s"`` are read;
        the result is in seconds.
    positive : bool
        Every value must be > 0 (else >= 0).

    Raises
    ------
    SpecError
    """
    expected = "expected start:stop:step (stop included) or a,b,c"
    text = text.strip()
    if not text:
        raise SpecError(f"empty; {expected}")
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise SpecError(f"{text!r}: {expected}")
        start, stop, step = (_number(p, unit) for p in parts)
        if step <= 0:
            raise SpecError(f"{text!r}: the step must be positive")
        if stop < start:
            raise SpecError(f"{text!r}: stop is below start")
        count = int(math.floor((stop - start) / step + 1e-9)) + 1
        if count > MAX_SPEC_VALUES:                  # refused before a single value is made
            raise SpecError(f"{text!r}: {count:,} values; at most {MAX_SPEC_VALUES:,}")
        values = list(start + step * np.arange(count))
    else:
        values = [_number(p, unit) for p in text.split(",") if p.strip()]
        if not values:
            raise SpecError(f"{text!r}: {expected}")
    for v in values:
        if v < 0 or (positive and v == 0):
            raise SpecError(f"{text!r}: values must be {'positive' if positive else 'non-negative'}")
    return [float(round(v, 15)) for v in values]
