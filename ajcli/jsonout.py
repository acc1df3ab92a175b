"""JSON output: plain types, non-finite numbers as null, stable formatting."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

__all__ = ["plain", "dumps"]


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


def dumps(value: Any) -> str:
    """Serialise ``value`` (after :func:`plain`) as indented JSON."""
    return json.dumps(plain(value), indent=2, allow_nan=False)
