"""Uncertain plant parameters: the ``[uncertainty]`` table, quasi-random draws, perturbed vehicles.

A spread is relative (a fraction of the nominal value: inertias, stiffnesses,
damping, the damper table, friction and lash of every coupling that has them, mass, road
coefficients) or absolute
(seconds: the two dead times). ``uniform`` draws lie in nominal +- spread,
``normal`` draws have the spread as standard deviation. Draws that would be
non-physical are truncated (clipped) to the bound of their parameter and counted:
a relative factor stays at least ``MIN_FACTOR`` for quantities that must be
positive and at least 0 for those that may vanish; a dead time stays >= 0.

Draws come from ``scipy.stats.qmc`` (scrambled Sobol or Latin hypercube), seeded:
the same seed, sample count and table give the same draws on every machine.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .validation import TableReader
from .vehicle import COUPLING_NAMES, INERTIA_KEYS, DamperCharacteristic, Vehicle

if TYPE_CHECKING:        # numpy is imported where draws are made: reading a file (ajcli check) needs none
    import numpy as np

__all__ = ["Uncertainty", "Parameter", "Draws", "DEFAULT_UNCERTAINTY", "GROUP_DEFAULTS", "SAMPLINGS",
           "DISTRIBUTIONS", "MIN_FACTOR", "MEMBERS", "read_uncertainty", "parameters", "draw", "perturbed",
           "unit_draws", "import_in_background", "DEFAULT_SEED"]

#: The seed of ``ajcli robust`` and of the design report's robustness section unless given
#: (robust.DEFAULT_SEED is this one).
DEFAULT_SEED = 1
SAMPLINGS = ("sobol", "lhs")
DISTRIBUTIONS = ("uniform", "normal")
#: A positive quantity keeps at least this fraction of its nominal value.
MIN_FACTOR = 0.1
#: Largest relative spread (100 %) and absolute dead-time spread (s) a file may ask for.
MAX_RELATIVE, MAX_DEAD_TIME = 1.0, 0.1
#: u is kept this far inside (0, 1) so that a normal draw is finite.
_U_EDGE = 1e-12

#: Group key -> (default spread, unit, the members it sets). Relative unless the unit is s.
GROUP_DEFAULTS: dict[str, tuple[float, str, tuple[str, ...]]] = {
    "inertias": (0.03, "-", tuple(f"inertia_{k}" for k in INERTIA_KEYS)),
    "stiffnesses": (0.10, "-", tuple(f"stiffness_{k}" for k in COUPLING_NAMES)),
    "dampings": (0.30, "-", tuple(f"damping_{k}" for k in COUPLING_NAMES)),
    "road": (0.20, "-", ("rolling_resistance", "drag_area")),
    "dead_times": (0.001, "s", ("measurement_dead_time", "actuator_dead_time")),
}
#: Members that belong to no group: their default spread.
SINGLE_DEFAULTS = {"mass": 0.10, "damper_table": 0.10, "friction": 0.30, "lash": 0.20}
#: Members that must stay positive (factor >= MIN_FACTOR); the others may reach 0.
_POSITIVE = {f"inertia_{k}" for k in INERTIA_KEYS} | {f"stiffness_{k}" for k in COUPLING_NAMES} | {
    "mass", "damper_table"}
_ABSOLUTE = {"measurement_dead_time", "actuator_dead_time"}


def _member_order() -> tuple[str, ...]:
    out = []
    for _, _, members in GROUP_DEFAULTS.values():
        out += members
    return tuple(out) + tuple(SINGLE_DEFAULTS)


#: Every parameter that can be uncertain, in sampling order.
MEMBERS = _member_order()


@dataclass(frozen=True)
class Uncertainty:
    """The ``[uncertainty]`` table: a spread per member, the distribution and the sampling."""

    spreads: tuple[tuple[str, float], ...]
    distribution: str = "uniform"
    sampling: str = "sobol"
    from_file: bool = False

    def spread(self, name: str) -> float:
        return dict(self.spreads)[name]

    def to_dict(self) -> dict:
        return {"distribution": self.distribution, "sampling": self.sampling, "from_file": self.from_file,
                "spreads": dict(self.spreads)}


def _defaults() -> dict[str, float]:
    out = {}
    for spread, _, members in GROUP_DEFAULTS.values():
        out.update({m: spread for m in members})
    out.update(SINGLE_DEFAULTS)
    return out


#: What is assumed when a vehicle file has no ``[uncertainty]`` table.
DEFAULT_UNCERTAINTY = Uncertainty(tuple(_defaults().items()))

UNCERTAINTY_KEYS = ("distribution", "sampling") + tuple(GROUP_DEFAULTS) + MEMBERS


def read_uncertainty(root: TableReader) -> Uncertainty:
    """The ``[uncertainty]`` table of a vehicle file (problems recorded on ``root``).

    Parameters
    ----------
    root : TableReader
        The reader of the whole file (``ajcli.validation``), which collects every problem.

    Returns
    -------
    Uncertainty
        The spreads with group and member keys applied, the distribution and the sampling;
        :data:`DEFAULT_UNCERTAINTY` without the table.
    """

    t = root.table("uncertainty", UNCERTAINTY_KEYS, required=False)
    if t is None:
        return DEFAULT_UNCERTAINTY
    distribution = _choice(t, "distribution", DISTRIBUTIONS)
    sampling = _choice(t, "sampling", SAMPLINGS)
    spreads = _defaults()
    for group, (_, unit, members) in GROUP_DEFAULTS.items():
        value = _spread(t, group, unit)
        if value is not None:
            spreads.update({m: value for m in members})
    for member in MEMBERS:                        # a member's own key beats its group's
        value = _spread(t, member, "s" if member in _ABSOLUTE else "-")
        if value is not None:
            spreads[member] = value
    return Uncertainty(tuple(spreads.items()), distribution, sampling, from_file=True)


def _choice(t: TableReader, key: str, allowed: tuple[str, ...]) -> str:
    value = t.string(key, allowed[0])
    if value is not None and value not in allowed:
        t.problem(key, f"must be one of {', '.join(allowed)}, got {value!r}")
    return value if value in allowed else allowed[0]


def _spread(t: TableReader, key: str, unit: str) -> float | None:
    value = t.number(key, None, minimum="nonnegative")
    largest = MAX_DEAD_TIME if unit == "s" else MAX_RELATIVE
    if value is not None and value > largest:
        t.problem(key, f"must be at most {largest:g}{' s' if unit == 's' else ' (100 %)'}, got {value:g}")
        return None
    return value


@dataclass(frozen=True)
class Parameter:
    """One sampled dimension: a relative factor of a nominal value, or an absolute dead time (s)."""

    name: str
    spread: float
    nominal: float
    relative: bool
    lower: float                  # bound of the factor (relative) or of the value (absolute)

    def to_dict(self) -> dict:
        return {"name": self.name, "spread": self.spread, "nominal": self.nominal,
                "kind": "relative" if self.relative else "absolute (s)", "lower_bound": self.lower}


def _nominal(vehicle: Vehicle, name: str) -> float:
    """The nominal value behind a member, 0 where the vehicle does not have the part."""
    kind, _, part = name.partition("_")
    if kind == "inertia":
        return vehicle.inertias[INERTIA_KEYS.index(part)]
    if kind in ("stiffness", "damping"):
        return getattr(vehicle.coupling(part), kind)
    damper = vehicle.coupling("torsional_damper")
    return {"mass": vehicle.mass, "damper_table": 1.0 if damper.characteristic is not None else 0.0,
            "friction": max(c.hysteresis for c in vehicle.couplings),
            "lash": max(c.backlash for c in vehicle.couplings),
            "rolling_resistance": vehicle.road.rolling_resistance, "drag_area": vehicle.road.drag_area,
            "measurement_dead_time": vehicle.ecu.measurement_dead_time,
            "actuator_dead_time": vehicle.ecu.actuator_dead_time}[name]


def parameters(vehicle: Vehicle, uncertainty: Uncertainty) -> tuple[Parameter, ...]:
    """The dimensions that are sampled: spread > 0 and a part the vehicle has.

    A relative spread of a quantity that is 0 in the file (no lash, no friction,
    no road load) changes nothing and is left out; with a damper characteristic,
    ``damper_table`` scales the table and the damper's stiffness together and
    ``stiffness_torsional_damper`` is left out (the table is the damper's spring).

    Parameters
    ----------
    vehicle : Vehicle
        The nominal vehicle file as read.
    uncertainty : Uncertainty
        Its ``[uncertainty]`` table (``vehicle.uncertainty``) or another.

    Returns
    -------
    tuple of Parameter
        The sampled dimensions in the table's order: name, spread, nominal value, relative or absolute,
        lower bound.
    """
    has_table = vehicle.coupling("torsional_damper").characteristic is not None
    out = []
    for name, spread in uncertainty.spreads:
        if spread == 0 or (name == "stiffness_torsional_damper" and has_table):
            continue
        nominal = _nominal(vehicle, name)
        absolute = name in _ABSOLUTE
        if not absolute and nominal == 0:
            continue
        lower = 0.0 if absolute or name not in _POSITIVE else MIN_FACTOR
        out.append(Parameter(name, spread, nominal, not absolute, lower))
    return tuple(out)


@dataclass(frozen=True)
class Draws:
    """The sampled values, one row per sample: factors (relative) or seconds (dead times).

    ``truncated[i, j]`` says that draw ``i`` of parameter ``j`` was clipped to its bound.
    """

    parameters: tuple[Parameter, ...]
    values: np.ndarray
    truncated: np.ndarray

    def row(self, index: int) -> dict[str, float]:
        return {p.name: float(v) for p, v in zip(self.parameters, self.values[index])}

    @property
    def truncated_samples(self) -> int:
        """Samples in which at least one parameter was truncated."""
        return int(self.truncated.any(axis=1).sum()) if self.truncated.size else 0

    def truncated_by_parameter(self) -> dict[str, int]:
        return {p.name: int(n) for p, n in zip(self.parameters, self.truncated.sum(axis=0)) if n}


def import_in_background() -> threading.Thread:
    """Start importing what :func:`draw` needs (scipy.stats: about 0.3 s of CPU) in a daemon thread.

    For a caller that draws later and meanwhile waits for other processes (``ajcli design``
    while its workers analyse the gears): the import then costs no wall time. :func:`draw`
    imports the same modules and waits for the thread if it is not done. Join the thread
    before forking a process.
    """
    thread = threading.Thread(target=importlib.import_module, args=("scipy.stats",), daemon=True,
                              name="ajcli-import-scipy.stats")
    thread.start()
    return thread


def unit_draws(dimensions: int, samples: int, sampling: str, seed: int) -> np.ndarray:
    """``samples`` points in [0, 1)^dimensions from a scrambled Sobol sequence or a Latin hypercube.

    Sobol points are the first ``samples`` of the 2^m sequence (its prefix is
    still balanced and does not depend on ``samples``).

    Parameters
    ----------
    dimensions : int
        The number of sampled parameters.
    samples : int
        The number of points.
    sampling : str
        ``"sobol"`` or ``"lhs"``.
    seed : int
        The scrambling's (or the hypercube's) seed.

    Returns
    -------
    numpy.ndarray
        Shape (samples, dimensions).
    """
    import numpy as np
    from scipy.stats import qmc

    if dimensions == 0:
        return np.zeros((samples, 0))
    if sampling == "sobol":
        m = max(0, math.ceil(math.log2(samples)))
        return qmc.Sobol(dimensions, scramble=True, rng=seed).random_base2(m)[:samples]
    return qmc.LatinHypercube(dimensions, rng=seed).random(samples)


def draw(vehicle: Vehicle, uncertainty: Uncertainty, samples: int, seed: int) -> Draws:
    """The values of every sample (see the module docstring).

    Parameters
    ----------
    vehicle : Vehicle
        The nominal vehicle file as read.
    uncertainty : Uncertainty
        What to sample and how (distribution, sampling).
    samples : int
        The number of samples.
    seed : int
        The seed of the sequence: the same seed gives the same draws.

    Returns
    -------
    Draws
        One row per sample of factors (relative parameters) or seconds (dead times), each clipped to its
        physical bound, with which draws were clipped.
    """
    import numpy as np
    from scipy.stats import norm

    params = parameters(vehicle, uncertainty)
    u = unit_draws(len(params), samples, uncertainty.sampling, seed)
    spread = np.array([p.spread for p in params])
    centre = np.array([1.0 if p.relative else p.nominal for p in params])
    if uncertainty.distribution == "uniform":
        raw = centre + spread * (2.0 * u - 1.0)
    else:
        raw = centre + spread * norm.ppf(np.clip(u, _U_EDGE, 1.0 - _U_EDGE))
    lower = np.array([p.lower for p in params])
    truncated = raw < lower
    return Draws(params, np.where(truncated, lower, raw), truncated)


def perturbed(vehicle: Vehicle, values: dict[str, float]) -> Vehicle:
    """``vehicle`` with the sampled ``values`` applied (relative factors, dead times in s).

    Parameters
    ----------
    vehicle : Vehicle
        The nominal vehicle.
    values : dict of str to float
        One sample (:meth:`Draws.row`): a factor per relative parameter, seconds per dead time; a parameter
        left out keeps its nominal value.

    Returns
    -------
    Vehicle
        The perturbed copy (``vehicle`` itself when ``values`` is empty).
    """
    if not values:
        return vehicle
    get = values.get
    inertias = tuple(j * get(f"inertia_{k}", 1.0) for k, j in zip(INERTIA_KEYS, vehicle.inertias))
    table = get("damper_table", 1.0)
    couplings = []
    for c in vehicle.couplings:
        changes = {"stiffness": c.stiffness * get(f"stiffness_{c.name}", 1.0),
                   "damping": c.damping * get(f"damping_{c.name}", 1.0),
                   "hysteresis": c.hysteresis * get("friction", 1.0), "backlash": c.backlash * get("lash", 1.0)}
        if c.name == "torsional_damper" and c.characteristic is not None:
            changes["stiffness"] = c.stiffness * table
            changes["characteristic"] = DamperCharacteristic(
                c.characteristic.twist, tuple(t * table for t in c.characteristic.torque))
        couplings.append(dataclasses.replace(c, **changes))
    road = dataclasses.replace(vehicle.road,
                               rolling_resistance=vehicle.road.rolling_resistance * get("rolling_resistance", 1.0),
                               drag_area=vehicle.road.drag_area * get("drag_area", 1.0))
    ecu = dataclasses.replace(vehicle.ecu,
                              measurement_dead_time=get("measurement_dead_time",
                                                        vehicle.ecu.measurement_dead_time),
                              actuator_dead_time=get("actuator_dead_time", vehicle.ecu.actuator_dead_time))
    return dataclasses.replace(vehicle, mass=vehicle.mass * get("mass", 1.0), inertias=inertias,
                               couplings=tuple(couplings), road=road, ecu=ecu)
