"""The MAT writer and reader (MATLAB 5 format via scipy.io; MATLAB and Octave load it).

Variables carry the JSON export's names: ``format``, ``kind``, ``ajcli_version``,
``vehicle``, ``ecu``, ``controller`` (structs; a missing limit is Inf),
``dimensions`` and ``gears``, a 1 x N struct array with every field of
:data:`~ajcli.export.model.GEAR_FIELDS`, ``gear``, ``total_ratio``,
``observer_poles`` (complex) and ``scenarios``, a struct array per gear.
Vectors are rows, matrices as in JSON (rows = state). The file is
byte-identical for identical input: its header text carries no date.
"""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import scipy.io

from ..feedback import CompensatorDesign
from ..vehicle import Controller, Ecu
from .json_file import KIND, ExportFileError
from .schedule import STRATEGY
from .model import FORMAT, GEAR_FIELDS, ControllerExport, GearExport, ScenarioTable

__all__ = ["to_mat", "from_mat"]

_HEADER_BYTES = 116


def _struct_array(rows: list[dict]) -> np.ndarray:
    names = list(rows[0]) if rows else []
    out = np.empty((1, len(rows)), dtype=[(n, object) for n in names])
    for i, row in enumerate(rows):
        for n in names:
            out[0, i][n] = row[n]
    return out


def _no_none(d: dict) -> dict:
    return {k: (np.inf if v is None else v) for k, v in d.items()}


def to_mat(exp: ControllerExport) -> bytes:
    """The MAT file's bytes.

    Parameters
    ----------
    exp : ControllerExport
        What :func:`ajcli.export.build_export` made.

    Returns
    -------
    bytes
        A MATLAB 5 MAT file (the same names as the JSON file), its header's date replaced by fixed text so
        that the same input gives the same bytes.
    """
    gears = []
    for g in exp.gears:
        row = {"gear": g.gear, "total_ratio": g.total_ratio, "observer_poles": np.asarray(g.observer_poles)}
        row.update({f.name: g.array(f.name) for f in GEAR_FIELDS})
        row["scenarios"] = _struct_array([
            {"name": s.name, "start": s.start, "start_sample": s.start_sample,
             "ice_torque_before": s.ice_torque_before, "reference_before": s.reference_before,
             "ice_torque": s.ice_torque, "reference": s.reference} for s in g.scenarios])
        gears.append(row)
    variables = {"format": FORMAT, "kind": KIND, "strategy": STRATEGY, "ajcli_version": exp.ajcli_version,
                 "vehicle": {"name": exp.vehicle_name, "file": exp.vehicle_file, "sha256": exp.vehicle_sha256},
                 "ecu": dataclasses.asdict(exp.ecu), "controller": _no_none(dataclasses.asdict(exp.controller)),
                 "dimensions": exp.dimensions(), "gears": _struct_array(gears)}
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, variables, long_field_names=True)
    data = bytearray(buffer.getvalue())
    text = f"MATLAB 5.0 MAT-file, written by ajcli {exp.ajcli_version} (controller export, format {FORMAT})"
    data[:_HEADER_BYTES] = text.encode("ascii")[:_HEADER_BYTES].ljust(_HEADER_BYTES, b" ")
    return bytes(data)


def _records(value) -> list:
    return list(np.atleast_1d(value).ravel())


def from_mat(data: bytes, source: str = "<mat>") -> ControllerExport:
    """Rebuild the export from a MAT file's bytes.

    Parameters
    ----------
    data : bytes
        The file's bytes (:func:`to_mat`'s).
    source : str
        Its name in error messages.

    Returns
    -------
    ControllerExport
        The export whose arrays step bit for bit like the original (:func:`ajcli.export.rebuild_controller`).

    Raises

    ------
    ExportFileError
        If it is not an ajcli controller export of format 1.
    """
    try:
        m = scipy.io.loadmat(io.BytesIO(data), squeeze_me=True, struct_as_record=False)
    except Exception as err:  # scipy raises several unrelated types for a bad file
        raise ExportFileError(f"{source}: not a MAT file: {err}") from err
    if str(m.get("kind")) != KIND or int(np.asarray(m.get("format", -1))) != FORMAT:
        raise ExportFileError(f"{source}: not an ajcli controller export of format {FORMAT}")
    try:
        v, ecu, ctrl = m["vehicle"], m["ecu"], m["controller"]
        controller = {f.name: float(getattr(ctrl, f.name)) for f in dataclasses.fields(Controller)}
        for key in ("em_torque_limit", "ice_torque_rate_limit"):
            controller[key] = None if np.isinf(controller[key]) else controller[key]
        gears = tuple(_gear(g) for g in _records(m["gears"]))
        return ControllerExport(str(v.name), str(v.file), str(v.sha256), str(m["ajcli_version"]),
                                Ecu(*(float(getattr(ecu, f.name)) for f in dataclasses.fields(Ecu))),
                                Controller(**controller), gears)
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        raise ExportFileError(f"{source}: malformed export: {err!r}") from err


def _gear(g) -> GearExport:
    shapes = {"ad": (4, 4), "e_horizon": (4, 4), "plan_matrix": (4, -1), "history_ice": (4, -1),
              "history_em": (4, -1)}
    values = {}
    for f in GEAR_FIELDS:
        raw = np.asarray(getattr(g, f.name))
        if f.name in ("ice_n", "em_n"):
            values[f.name] = np.array(int(raw))
        elif f.name in shapes:
            # C order as everywhere else: the same products in the same order, the same bits
            values[f.name] = np.ascontiguousarray(raw.astype(float).reshape(shapes[f.name]))
        elif f.shape == "scalar":
            values[f.name] = np.array(float(raw))
        else:
            values[f.name] = np.atleast_1d(raw).astype(float)
    equilibrium = values.pop("equilibrium")
    tables = tuple(ScenarioTable(str(s.name), float(s.start), int(s.start_sample), float(s.ice_torque_before),
                                 float(s.reference_before), np.atleast_1d(s.ice_torque).astype(float),
                                 np.atleast_1d(s.reference).astype(float)) for s in _records(g.scenarios))
    return GearExport(int(g.gear), float(g.total_ratio), CompensatorDesign(**values), equilibrium,
                      np.atleast_1d(g.observer_poles).astype(complex), tables)
