"""Plausibility bounds of vehicle-file values, and the limits on what one run may cost.

A finite number can still be absurd (an inertia of 1e-308 kg m^2, a dead time of
1e308 s) and make the numerics overflow or the run never end. Each bound below is
the range of the physical quantity in road vehicles with a generous margin, not
the range of the bundled files; docs/vehicle-format.md shows this table.

Key patterns use ``*`` for any one key and ``scenario[]`` for every scenario (as
docs/vehicle-format.md does); a number in a list has its list's bound
(``vehicle.gear_ratios[3]`` that of ``vehicle.gear_ratios``).
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass

__all__ = ["Bound", "BOUNDS", "bound_for", "MAX_FILE_BYTES", "MAX_NAME_LENGTH",
           "MAX_SAMPLES", "MAX_DELAY_SAMPLES", "MIN_WINDOW", "NYQUIST_MARGIN", "bounds_table"]


@dataclass(frozen=True)
class Bound:
    """A closed range ``low <= value <= high`` in ``unit``, and why."""

    low: float
    high: float
    unit: str
    why: str

    def admits(self, value: float) -> bool:
        return self.low <= value <= self.high

    def describe(self, joiner: str = "and") -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.low:g} {joiner} {self.high:g}{unit}"


BOUNDS: dict[str, Bound] = {
    "vehicle.mass": Bound(10.0, 1e6, "kg", "a light quadricycle to a large mining truck"),
    "vehicle.wheel_radius": Bound(0.05, 2.5, "m", "a scooter wheel to a mining-truck tyre"),
    "vehicle.wheel_inertia": Bound(0.0, 1e5, "kg m^2", "all wheels of a mining truck, with margin"),
    "vehicle.final_drive_ratio": Bound(0.1, 100.0, "", "axle ratios with hub reduction stay below about 40"),
    "vehicle.gear_ratios": Bound(0.05, 50.0, "", "overdrives near 0.5 to truck crawler gears near 20"),
    "inertias.*": Bound(1e-6, 1e3, "kg m^2", "a small gear wheel to a large engine's flywheel, with margin"),
    "couplings.*.stiffness": Bound(1.0, 1e9, "N m/rad", "a soft damper spring to a short, thick steel shaft"),
    "couplings.*.damping": Bound(0.0, 1e5, "N m s/rad", "undamped to far more than any shaft or damper"),
    "couplings.*.hysteresis": Bound(0.0, 1e5, "N m", "friction torques stay below the torques transmitted"),
    "couplings.*.backlash": Bound(0.0, 0.5, "rad", "real lash is a few hundredths of a radian"),
    "couplings.*.twist": Bound(-2.0, 2.0, "rad", "dual-mass flywheels travel about 1 rad"),
    "couplings.*.torque": Bound(-1e6, 1e6, "N m", "above any engine's torque multiplied by its gearing"),
    "ecu.sample_time": Bound(1e-4, 0.05, "s",
                             "ECU tasks run at 0.1 ms to 50 ms; a slower task cannot see a shuffle mode "
                             "of a few Hz"),
    "ecu.measurement_dead_time": Bound(0.0, 0.5, "s",
                                       "CAN dead times are milliseconds; 0.5 s is several periods of the "
                                       "slowest shuffle mode"),
    "ecu.actuator_dead_time": Bound(0.0, 0.5, "s", "as the measurement dead time"),
    "controller.feedback_gain": Bound(0.0, 1e5, "N m s/rad", "1e5 N m per rad/s exceeds any machine's torque"),
    "controller.observer_bandwidth": Bound(0.0, 1e5, "rad/s",
                                           "also below the sampling's Nyquist frequency, see below"),
    "controller.transition_time": Bound(1e-3, 60.0, "s", "a load change lasts milliseconds to seconds"),
    "controller.em_torque_limit": Bound(0.0, 1e5, "N m", "above any traction machine"),
    "controller.ice_torque_rate_limit": Bound(1.0, 1e7, "N m/s",
                                              "below 1 N m/s a tip-in would take minutes"),
    "road.rolling_resistance": Bound(0.0, 0.5, "", "tyres on asphalt about 0.01, deep sand about 0.3"),
    "road.drag_area": Bound(0.0, 50.0, "m^2", "cd A of a car about 0.6, of a truck about 6"),
    "road.air_density": Bound(0.0, 5.0, "kg/m^3", "1.2 at sea level, about 1.5 in arctic cold"),
    "scenario[].ice_torque": Bound(-1e5, 1e5, "N m", "above any vehicle engine"),
    "scenario[].start": Bound(0.0, 600.0, "s", "a load change within ten minutes of simulated time"),
    "scenario[].duration": Bound(0.0, 600.0, "s", "ten minutes of simulated time, see also the sample limit"),
}

#: The file reader refuses larger inputs (a vehicle file is a few kB).
MAX_FILE_BYTES = 1 << 20
#: Names (vehicle, scenarios) are labels in tables and plots.
MAX_NAME_LENGTH = 200
#: Samples of one simulated load change (duration / sample_time): the memory of a run grows with it.
MAX_SAMPLES = 100_000
#: Whole samples of dead time (tau_ms + tau_act) / sample_time: each is a state of the sampled loop.
MAX_DELAY_SAMPLES = 400
#: The metrics need at least this much of a run after the transition (s).
MIN_WINDOW = 0.02
#: The observer's faster pair (1.5 x bandwidth) must stay below this fraction of the Nyquist frequency.
NYQUIST_MARGIN = 1.0

_INDEX = re.compile(r"\[\d+\]")


def bound_for(key_path: str) -> Bound | None:
    """The bound of a key path (``couplings.gearbox.damping``, ``scenario[1].ice_torque[0]``), if any."""
    plain = _INDEX.sub("", key_path)
    for pattern, bound in BOUNDS.items():
        bare = pattern.replace("[]", "")
        if fnmatch.fnmatchcase(plain, bare) and plain.count(".") == bare.count("."):
            return bound
    return None


def bounds_table() -> str:
    """The bounds as a Markdown table (docs/vehicle-format.md holds a copy; a test compares)."""
    lines = ["| bounded key | accepted range | why |", "| --- | --- | --- |"]
    for pattern, bound in BOUNDS.items():      # plain keys: the key table above is the one in backticks
        lines.append(f"| {pattern} | {bound.describe('to')} | {bound.why} |")
    return "\n".join(lines)
