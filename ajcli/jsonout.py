"""JSON output: plain types, non-finite numbers as null, stable formatting."""

from __future__ import annotations

import math
from json.encoder import encode_basestring_ascii as _string
from typing import Any

import numpy as np

__all__ = ["FORMAT", "plain", "vehicle_header", "envelope", "dumps"]

#: The format of the JSON documents ajcli writes (results.json, modal, margin, sweep.json).
FORMAT = 1


def plain(value: Any) -> Any:
    """Turn numpy scalars and arrays, tuples and non-finite floats into JSON types.

    An infinite or NaN number becomes ``None`` (``null``): results.json says
    ``null`` for an infinite delay margin and for metrics of an unstable response.

    Parameters
    ----------
    value : object
        Nested dicts, lists and tuples of numbers (Python or numpy), arrays, strings, booleans and None.

    Returns
    -------
    object
        The same structure of dicts (keys as strings), lists, int, float, bool, str and None.
    """
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def vehicle_header(vehicle: Any) -> dict:
    """The ``vehicle`` entry of every JSON document: the vehicle's name and the file it came from.

    Parameters
    ----------
    vehicle : Vehicle
        Anything with ``name`` and ``source``.

    Returns
    -------
    dict
        ``{"name": ..., "file": ...}``.
    """
    return {"name": vehicle.name, "file": vehicle.source}


def envelope(vehicle: Any, **sections: Any) -> dict:
    """Every JSON document ajcli writes about a vehicle: the common head, then ``sections`` in order.

    results.json, ``ajcli modal/margin --format json`` and sweep.json all start with
    ``{"format": 1, "ajcli_version": ..., "vehicle": {"name": ..., "file": ...}}``.

    Parameters
    ----------
    vehicle : Vehicle
        Anything with ``name`` and ``source``.
    **sections : object
        The document's own entries, after the head, in this order.

    Returns
    -------
    dict
        The document, ready for :func:`dumps`.

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> doc = envelope(SimpleNamespace(name="sedan", source="s.toml"), rows=[])
    >>> list(doc), doc["vehicle"]
    (['format', 'ajcli_version', 'vehicle', 'rows'], {'name': 'sedan', 'file': 's.toml'})
    """
    from . import __version__
    return {"format": FORMAT, "ajcli_version": __version__, "vehicle": vehicle_header(vehicle), **sections}


def dumps(value: Any) -> str:
    """Serialise ``value`` (after :func:`plain`) as indented JSON.

    The text of ``json.dumps(plain(value), indent=2, allow_nan=False)``, character for character
    (tested), in one pass: the json module's indented encoder is its pure-Python one, and with
    :func:`plain` before it took 0.025 s of CPU for a design's results.json (450 kB), serial at
    the end of ``ajcli design``.

    Parameters
    ----------
    value : object
        What :func:`plain` accepts (an :func:`envelope` document, a result's ``to_dict()``).

    Returns
    -------
    str
        Indented JSON (2 spaces), no final newline; non-finite numbers as ``null``.

    Raises
    ------
    TypeError
        If ``value`` holds something JSON cannot represent.
    """

    parts: list[str] = []
    _encode(value, "\n", parts)
    return "".join(parts)


def _encode(value: Any, newline: str, parts: list[str]) -> None:
    """Append the JSON of ``plain(value)`` to ``parts``; ``newline``: a line break and the current indent."""
    kind = type(value)
    if kind is float:
        parts.append(float.__repr__(value) if math.isfinite(value) else "null")
    elif kind is dict:
        if not value:
            parts.append("{}")
            return
        if not all(type(key) is str for key in value):
            # plain()'s keys: str(key), where two keys of one text are one, at the first one's place
            value = {str(key): item for key, item in value.items()}
        inner = newline + "  "
        separator = "{" + inner
        for key, item in value.items():
            parts.append(separator + _string(key) + ": ")
            _encode(item, inner, parts)
            separator = "," + inner
        parts.append(newline + "}")
    elif kind is list or kind is tuple:
        if not value:
            parts.append("[]")
            return
        inner = newline + "  "
        separator = "[" + inner
        for item in value:
            parts.append(separator)
            _encode(item, inner, parts)
            separator = "," + inner
        parts.append(newline + "]")
    elif kind is str:
        parts.append(_string(value))
    elif value is None:
        parts.append("null")
    elif kind is bool or isinstance(value, np.bool_):
        parts.append("true" if value else "false")
    elif kind is int:
        parts.append(int.__repr__(value))
    else:
        converted = plain(value)                # numpy scalars and arrays, subclasses of the plain types
        if converted is not value:
            _encode(converted, newline, parts)
        elif isinstance(value, str):
            parts.append(_string(value))
        else:
            raise TypeError(f"Object of type {kind.__name__} is not JSON serializable")
