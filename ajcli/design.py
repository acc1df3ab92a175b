"""Vehicle -> per-gear results. Pure: no files, no printing."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .driveline import LinearDriveline, linear_driveline
from .errors import DesignError
from .modal import ModalAnalysis, modal_analysis
from .reduction import Identification, ThreeMassModel, identify
from .vehicle import Vehicle


@dataclass(frozen=True)
class GearStructure:
    """The structural analysis of one gear: detailed chain, modes, three-mass model."""

    gear: int
    gear_ratio: float
    driveline: LinearDriveline
    modal: ModalAnalysis
    identification: Identification

    @property
    def total_ratio(self) -> float:
        return self.driveline.total_ratio

    @property
    def three_mass(self) -> ThreeMassModel:
        return self.identification.model

    def to_dict(self) -> dict:
        """The structural fields of a results.json gear entry."""
        return {"gear": self.gear, "gear_ratio": self.gear_ratio, "total_ratio": self.total_ratio,
                "modes": self.modal.to_dict(), "three_mass": self.three_mass.to_dict(),
                "identification": self.identification.to_dict()}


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


def gear_structure(vehicle: Vehicle, gear: int) -> GearStructure:
    """Modal analysis and three-mass identification of ``vehicle`` in ``gear``."""
    driveline = linear_driveline(vehicle, gear)
    modal = modal_analysis(driveline)
    return GearStructure(gear, vehicle.gear_ratios[gear - 1], driveline, modal,
                         identify(driveline, modal))


def vehicle_header(vehicle: Vehicle) -> dict:
    """results.json ``vehicle``."""
    return {"name": vehicle.name, "file": vehicle.source}
