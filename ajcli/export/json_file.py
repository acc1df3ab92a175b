"""The JSON writer and reader (export format 1).

Layout::

    {"format": 1, "kind": "ajcli-controller", "ajcli_version": "...",
     "vehicle": {"name": ..., "file": ..., "sha256": ...},
     "ecu": {"sample_time": s, "measurement_dead_time": s, "actuator_dead_time": s},
     "controller": {"feedback_gain": N m s/rad, "observer_bandwidth": rad/s, "transition_time": s,
                    "em_torque_limit": N m or null, "ice_torque_rate_limit": N m/s or null},
     "dimensions": {"plan_length": P, "ice_history": Li, "em_history": Le, "ice_n": .., "em_n": ..},
     "fields": {name: {"shape": .., "unit": .., "meaning": ..}, ...},
     "gears": [{"gear": 1, "total_ratio": .., "observer_poles": [[re, im], ...],
                <every field of "fields">,
                "scenarios": [{"name", "start" (s), "start_sample", "ice_torque_before" (N m),
                               "reference_before" (rad/s), "ice_torque" [N m], "reference" [rad/s]}]}]}

Matrices are lists of rows. Numbers are written with repr, so they read back exactly.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from ..errors import AjcliError
from ..feedback import CompensatorDesign
from ..vehicle import Controller, Ecu
from .schedule import STRATEGY
from .model import FORMAT, GEAR_FIELDS, ControllerExport, GearExport, ScenarioTable

__all__ = ["KIND", "to_json", "from_json", "ExportFileError", "to_dict", "from_dict"]

KIND = "ajcli-controller"
_INTEGER_FIELDS = ("ice_n", "em_n")


class ExportFileError(AjcliError, ValueError):
    """An export file that cannot be read back."""


def _plain(value):
    """JSON types; an infinite limit becomes null."""
    value = np.asarray(value)
    if value.ndim == 0:
        v = value.item()
        return None if isinstance(v, float) and not np.isfinite(v) else v
    return value.tolist()


def to_dict(exp: ControllerExport) -> dict:
    """The JSON document as Python data.

    Parameters
    ----------
    exp : ControllerExport
        What :func:`ajcli.export.build_export` made.

    Returns
    -------
    dict
        Plain lists, numbers and strings, in the key order of the file.
    """

    gears = []
    for g in exp.gears:
        entry = {"gear": g.gear, "total_ratio": g.total_ratio,
                 "observer_poles": [[float(z.real), float(z.imag)] for z in g.observer_poles]}
        entry.update({f.name: _plain(g.array(f.name)) for f in GEAR_FIELDS})
        entry["scenarios"] = [{"name": s.name, "start": s.start, "start_sample": s.start_sample,
                               "ice_torque_before": s.ice_torque_before, "reference_before": s.reference_before,
                               "ice_torque": s.ice_torque.tolist(), "reference": s.reference.tolist()}
                              for s in g.scenarios]
        gears.append(entry)
    return {"format": FORMAT, "kind": KIND, "strategy": STRATEGY, "ajcli_version": exp.ajcli_version,
            "vehicle": {"name": exp.vehicle_name, "file": exp.vehicle_file, "sha256": exp.vehicle_sha256},
            "ecu": dataclasses.asdict(exp.ecu), "controller": dataclasses.asdict(exp.controller),
            "dimensions": exp.dimensions(),
            "fields": {f.name: {"shape": f.shape, "unit": f.unit, "meaning": f.meaning} for f in GEAR_FIELDS},
            "gears": gears}


def to_json(exp: ControllerExport) -> str:
    """The JSON file's text (deterministic: fixed key order, repr numbers).

    Parameters
    ----------
    exp : ControllerExport
        What :func:`ajcli.export.build_export` made.

    Returns
    -------
    str
        The document of docs/export-format.md, indented, with a final newline.
    """
    return json.dumps(to_dict(exp), indent=1, allow_nan=False) + "\n"


def from_dict(data: dict, source: str = "<json>") -> ControllerExport:
    """Rebuild the export from the JSON document ``data``.

    Parameters
    ----------
    data : dict
        The parsed JSON document.
    source : str
        Its name in error messages.

    Returns
    -------
    ControllerExport
        The export whose arrays step bit for bit like the original (:func:`ajcli.export.rebuild_controller`).

    Raises
    ------
    ExportFileError
        If it is not an ajcli controller export of format 1, or lacks a field.
    """
    if not isinstance(data, dict) or data.get("kind") != KIND or data.get("format") != FORMAT:
        raise ExportFileError(f"{source}: not an ajcli controller export of format {FORMAT}")
    try:
        gears = tuple(_gear(g) for g in data["gears"])
        v = data["vehicle"]
        return ControllerExport(v["name"], v["file"], v["sha256"], data["ajcli_version"], Ecu(**data["ecu"]),
                                Controller(**data["controller"]), gears)
    except (KeyError, TypeError, ValueError) as err:
        raise ExportFileError(f"{source}: malformed export: {err!r}") from err


def _gear(g: dict) -> GearExport:
    values = {}
    for f in GEAR_FIELDS:
        raw = g[f.name]
        if f.name in _INTEGER_FIELDS:
            values[f.name] = np.array(int(raw))
        elif raw is None:
            values[f.name] = np.array(np.inf)
        else:
            values[f.name] = np.array(raw, dtype=float)
    equilibrium = values.pop("equilibrium")
    design = CompensatorDesign(**values)
    poles = np.array([complex(re, im) for re, im in g["observer_poles"]])
    tables = tuple(ScenarioTable(s["name"], float(s["start"]), int(s["start_sample"]),
                                 float(s["ice_torque_before"]), float(s["reference_before"]),
                                 np.array(s["ice_torque"], dtype=float), np.array(s["reference"], dtype=float))
                   for s in g["scenarios"])
    return GearExport(int(g["gear"]), float(g["total_ratio"]), design, equilibrium, poles, tables)


def from_json(text: str, source: str = "<json>") -> ControllerExport:
    """Rebuild the export from a JSON file's text.

    Parameters
    ----------
    text : str
        The file's text (:func:`to_json`'s).
    source : str
        Its name in error messages.

    Returns
    -------
    ControllerExport
        As :func:`from_dict`.

    Raises
    ------
    ExportFileError
        If the text is not JSON, or not an ajcli controller export of format 1.
    """

    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ExportFileError(f"{source}: not JSON: {err}") from err
    return from_dict(data, source)
