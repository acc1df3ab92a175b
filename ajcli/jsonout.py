"""JSON output: plain types, non-finite numbers as null, stable formatting."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["FORMAT", "plain", "vehicle_header", "envelope", "dumps"]

#: The format of the JSON documents ajcli writes (results.json, modal, margin, sweep.json).
FORMAT = 1


def plain(value: Any) -> Any:
    """Turn numpy scalars and arrays, tuples and non-finite floats into JSON types.

    An infinite or NaN number becomes ``None`` (``null``): results.json says
    ``null`` for an infinite delay margin and for metrics of an unstable response.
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
    """The ``vehicle`` entry of every JSON document: the vehicle's name and the file it came from."""
    return {"name": vehicle.name, "file": vehicle.source}


def envelope(vehicle: Any, **sections: Any) -> dict:
    """Every JSON document ajcli writes about a vehicle: the common head, then ``sections`` in order.

    results.json, ``ajcli modal/margin --format json`` and sweep.json all start with
    ``{"format": 1, "ajcli_version": ..., "vehicle": {"name": ..., "file": ...}}``.

    >>> from types import SimpleNamespace
    >>> doc = envelope(SimpleNamespace(name="sedan", source="s.toml"), rows=[])
    >>> list(doc), doc["vehicle"]
    (['format', 'ajcli_version', 'vehicle', 'rows'], {'name': 'sedan', 'file': 's.toml'})
    """
    from . import __version__
    return {"format": FORMAT, "ajcli_version": __version__, "vehicle": vehicle_header(vehicle), **sections}


def dumps(value: Any) -> str:
    """Serialise ``value`` (after :func:`plain`) as indented JSON."""
    return json.dumps(plain(value), indent=2, allow_nan=False)
