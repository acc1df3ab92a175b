"""The designed controller as plain data: what an ECU task needs, per gear.

:func:`build_export` designs the dead-time compensated feedback of every chosen
gear exactly as ``ajcli design`` does and samples each scenario's feedforward
at the ECU rate. The writers (json, mat, c) only format this model; the
readers turn a file back into it, and :func:`rebuild_controller` turns a gear
back into a :class:`~ajcli.feedback.CompensatedFeedbackBatch` that steps like the
original.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from ..errors import DesignError
from ..feedback import CompensatedFeedback, CompensatedFeedbackBatch, CompensatorDesign
from ..structure import gear_structure
from ..vehicle import Controller, Ecu, Vehicle
from .schedule import ScenarioTable, scenario_schedule

__all__ = ["FORMAT", "Field", "GEAR_FIELDS", "ScenarioTable", "GearExport", "ControllerExport", "build_export",
           "design_dimensions", "rebuild_controller"]

#: Version of the export format (JSON ``format``, MAT ``format``).
FORMAT = 1


@dataclass(frozen=True)
class Field:
    """One per-gear quantity of the export: its name in every format, shape, unit and meaning.

    Shapes use ``P`` (plan length), ``Li`` and ``Le`` (ICE and EM history lengths).
    The model state is ``x = [dphi1 rad, dphi2 rad, dw1 rad/s, dw2 rad/s]`` and
    ``y = c x`` (rad/s); a unit ``state/N m`` is that state per N m of torque.
    """

    name: str
    shape: str
    unit: str
    meaning: str


#: Every array of a gear, in the order of :class:`~ajcli.feedback.CompensatorDesign` plus the rest state.
GEAR_FIELDS = (
    Field("ad", "4x4", "1", "e^{A T0}: the three-mass model over one ECU sample"),
    Field("c", "4", "1", "y = c . x, the measured output (rad/s)"),
    Field("observer_gain", "4", "state per rad/s", "observer gain L on the innovation y_measured - c . xi"),
    Field("e_horizon", "4x4", "1", "e^{A (tau_ms + tau_act)}: the predictor's free response"),
    Field("plan_matrix", "4xP", "state/N m", "effect at t_k + tau_act of the planned ICE torques k .. k+P-1"),
    Field("ice_step", "4", "state/N m", "window update: ICE torque of sample k"),
    Field("em_step", "4", "state/N m", "window update: EM command of sample k"),
    Field("history_ice", "4xLi", "state/N m", "window term from the ICE history (used at init)"),
    Field("history_em", "4xLe", "state/N m", "window term from the EM history (zero at rest)"),
    Field("ice_n", "scalar int", "samples", "whole samples of tau_ms; the ICE history holds ice_n + 2"),
    Field("em_n", "scalar int", "samples", "whole samples of tau_ms + tau_act; the EM history holds em_n + 2"),
    Field("ice_before", "4", "state/N m", "observer input: ICE torque k - ice_n - 1 (fractional dead time)"),
    Field("ice_after", "4", "state/N m", "observer input: ICE torque k - ice_n"),
    Field("em_before", "4", "state/N m", "observer input: EM command k - em_n - 1"),
    Field("em_after", "4", "state/N m", "observer input: EM command k - em_n"),
    Field("gain", "scalar", "N m s/rad", "P gain K: u_EM = K (reference - c . x_pred)"),
    Field("em_limit", "scalar", "N m", "the command is clipped to +-em_limit (JSON null / MAT Inf: none)"),
    Field("equilibrium", "4", "state/N m", "model state at rest per N m of constant ICE torque (init)"),
)
_DESIGN_NAMES = tuple(f.name for f in fields(CompensatorDesign))


def design_dimensions(design: CompensatorDesign) -> dict[str, int]:
    """The sizes of one design: plan length P, history lengths Li, Le and the delays in whole samples."""
    return {"plan_length": design.plan_length, "ice_history": design.ice_length, "em_history": design.em_length,
            "ice_n": int(design.ice_n), "em_n": int(design.em_n)}


@dataclass(frozen=True)
class GearExport:
    """One gear's controller: the design arrays (:data:`GEAR_FIELDS`) and its scenario tables."""

    gear: int
    total_ratio: float
    design: CompensatorDesign
    equilibrium: np.ndarray
    observer_poles: np.ndarray   # z-plane, complex
    scenarios: tuple[ScenarioTable, ...]

    def array(self, name: str) -> np.ndarray:
        """The field ``name`` of :data:`GEAR_FIELDS` as an array."""
        return np.asarray(self.equilibrium if name == "equilibrium" else getattr(self.design, name))

    @property
    def plan_length(self) -> int:
        return self.design.plan_length


@dataclass(frozen=True)
class ControllerExport:
    """Everything ``ajcli export`` writes: the vehicle's identity, the design parameters, the gears."""

    vehicle_name: str
    vehicle_file: str            # the file's name (no folder: output does not depend on where it lies)
    vehicle_sha256: str
    ajcli_version: str
    ecu: Ecu
    controller: Controller
    gears: tuple[GearExport, ...]

    @property
    def scenario_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.gears[0].scenarios) if self.gears else ()

    def dimensions(self) -> dict[str, int]:
        """P, Li, Le and the delays in samples: shared by every gear (one ECU)."""
        return design_dimensions(self.gears[0].design)

    def parameters(self) -> list[tuple[str, str]]:
        """The design parameters as (name with unit, value) for headers."""
        e, c = self.ecu, self.controller
        def opt(v):
            return "none" if v is None else repr(float(v))
        return [("sample_time_s", repr(e.sample_time)), ("measurement_dead_time_s", repr(e.measurement_dead_time)),
                ("actuator_dead_time_s", repr(e.actuator_dead_time)),
                ("feedback_gain_Nms_per_rad", repr(c.feedback_gain)),
                ("observer_bandwidth_rad_per_s", repr(c.observer_bandwidth)),
                ("transition_time_s", repr(c.transition_time)), ("em_torque_limit_Nm", opt(c.em_torque_limit)),
                ("ice_torque_rate_limit_Nm_per_s", opt(c.ice_torque_rate_limit))]


def _design_controller(vehicle: Vehicle, structure) -> CompensatedFeedback:
    c = vehicle.controller
    return CompensatedFeedback(structure.three_mass, vehicle.ecu, c.feedback_gain, c.observer_bandwidth,
                               c.em_torque_limit)


def build_export(vehicle: Vehicle, gears: tuple[int, ...]) -> ControllerExport:
    """Design the compensated feedback of ``gears`` and sample every scenario at the ECU rate.

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle file as read (:func:`ajcli.load_vehicle`).
    gears : tuple of int
        The gears to export, numbered from 1.

    Returns
    -------
    ControllerExport
        The vehicle's identity (name, file name, SHA-256 of the file's text), the design parameters and per
        gear the controller's arrays and the scenarios' ICE plan and reference tables.

    Raises
    ------
    DesignError
        If a designed quantity is not finite (nothing an ECU could run).
    """
    from .. import __version__
    out = []
    for g in gears:
        structure = gear_structure(vehicle, g)
        cf = _design_controller(vehicle, structure)
        model = structure.three_mass
        tables = tuple(scenario_schedule(vehicle, scenario, g, model, cf.plan_length) for scenario in vehicle.scenarios)
        gear = GearExport(g, structure.total_ratio, cf.design, model.equilibrium(1.0), cf.poles, tables)
        for f in GEAR_FIELDS:
            value = gear.array(f.name)
            if f.name != "em_limit" and not np.all(np.isfinite(value)):
                raise DesignError(f"{vehicle.source}: gear {g}: the designed {f.name} is not finite")
        out.append(gear)
    text = vehicle.source_text.encode("utf-8")
    return ControllerExport(vehicle.name, Path(vehicle.source).name, hashlib.sha256(text).hexdigest(), __version__,
                            vehicle.ecu, vehicle.controller, tuple(out))


def rebuild_controller(*gears: GearExport) -> CompensatedFeedbackBatch:
    """A controller that steps the exported arrays of ``gears`` (e.g. read back from a file).

    Parameters
    ----------
    *gears : GearExport
        One or more gears of a :class:`ControllerExport` (its ``gears``).

    Returns
    -------
    CompensatedFeedbackBatch
        One gear: a single controller; several: one batch whose axis 0 runs over them.
    """

    if len(gears) == 1:
        return CompensatedFeedbackBatch(gears[0].design, gears[0].equilibrium)
    return CompensatedFeedbackBatch(CompensatorDesign.stack([g.design for g in gears]),
                                    np.stack([g.equilibrium for g in gears]))
