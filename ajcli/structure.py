"""The structural analysis of one gear: detailed chain, modes, three-mass model."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .errors import DesignError, design_step
from .driveline import LinearDriveline, linear_driveline
from .modal import ModalAnalysis, modal_analysis
from .reduction import Identification, ThreeMassModel, identify
from .vehicle import Vehicle

__all__ = ["GearStructure", "gear_structure", "select_gears"]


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


def gear_structure(vehicle: Vehicle, gear: int) -> GearStructure:
    """Modal analysis and three-mass identification of ``vehicle`` in ``gear``.

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle file as read (:func:`ajcli.load_vehicle`).
    gear : int
        The gear, numbered from 1.

    Returns
    -------
    GearStructure
        The linear detailed chain of the gear, its modes (:func:`ajcli.modal.modal_analysis`) and the
        identified three-mass model (:func:`ajcli.reduction.identify`).

    Raises
    ------
    DesignError
        If a numerical step fails; the message names the gear.
    """

    with design_step(f"gear {gear}"):
        driveline = linear_driveline(vehicle, gear)
        modal = modal_analysis(driveline)
        return GearStructure(gear, vehicle.gear_ratios[gear - 1], driveline, modal,
                             identify(driveline, modal, vehicle.mass * vehicle.wheel_radius ** 2))


def select_gears(vehicle: Vehicle, gears: Iterable[int] | None) -> tuple[int, ...]:
    """The requested gears in ascending order, all of the vehicle's by default.

    Parameters
    ----------
    vehicle : Vehicle
    gears : iterable of int, optional
        Gear numbers, repeats allowed; None or empty: every gear.

    Returns
    -------
    tuple of int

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
