"""Vehicle -> per-gear results. Pure: no files, no printing."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .errors import DesignError
from .ploop import MarginCurve, PLoopAnalysis, affordable_gain, analyse_p_loop, default_gain_grid, margin_curve
from .structure import GearStructure, gear_structure
from .vehicle import Vehicle

__all__ = ["GearStructure", "GearControl", "gear_structure", "gear_control", "select_gears",
           "vehicle_header", "ecu_header"]


def select_gears(vehicle: Vehicle, gears: Iterable[int] | None) -> tuple[int, ...]:
    """The requested gears in ascending order, all of the vehicle's by default.

    Raises
    ------
    DesignError
        If a gear does not exist.
    """
    if not gears:
        return vehicle.gears
    chosen = sorted(set(gears))
    missing = [g for g in chosen if g not in vehicle.gears]
    if missing:
        raise DesignError(f"gear {missing[0]} does not exist: {vehicle.source or vehicle.name} "
                          f"has gears 1 to {len(vehicle.gears)}")
    return tuple(chosen)


def vehicle_header(vehicle: Vehicle) -> dict:
    """results.json ``vehicle``."""
    return {"name": vehicle.name, "file": vehicle.source}


def ecu_header(vehicle: Vehicle) -> dict:
    """results.json ``ecu``."""
    e = vehicle.ecu
    return {"sample_time": e.sample_time, "measurement_dead_time": e.measurement_dead_time,
            "actuator_dead_time": e.actuator_dead_time, "total_dead_time": e.total_dead_time}


@dataclass(frozen=True)
class GearControl:
    """P-loop analysis of one gear (results.json ``p_control`` and friends)."""

    structure: GearStructure
    p_control: PLoopAnalysis
    by_gain: tuple[PLoopAnalysis, ...]
    affordable_gain: float
    safety_factor: float
    curve: MarginCurve | None = None

    def to_dict(self) -> dict:
        out = {"gear": self.structure.gear, "gear_ratio": self.structure.gear_ratio,
               "total_ratio": self.structure.total_ratio, "three_mass": self.structure.three_mass.to_dict(),
               "p_control": self.p_control.to_dict(),
               "affordable_gain": {"gain": self.affordable_gain, "safety_factor": self.safety_factor}}
        if self.by_gain:
            out["p_control_by_gain"] = [p.to_dict() for p in self.by_gain]
        if self.curve is not None:
            out["margin_curve"] = self.curve.to_dict()
        return out


def gear_control(vehicle: Vehicle, structure: GearStructure, gains: Iterable[float] = (),
                 safety_factor: float = 1.5, curve: bool = False) -> GearControl:
    """P-loop margins at the file's gain and at ``gains``, the affordable gain, optionally the curve."""
    k = vehicle.controller.feedback_gain
    return GearControl(
        structure=structure,
        p_control=analyse_p_loop(structure, k, vehicle.ecu),
        by_gain=tuple(analyse_p_loop(structure, g, vehicle.ecu) for g in gains),
        affordable_gain=affordable_gain(structure, vehicle.ecu.total_dead_time, safety_factor),
        safety_factor=safety_factor,
        curve=margin_curve(structure, default_gain_grid(k)) if curve else None,
    )
