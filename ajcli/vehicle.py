"""Vehicle files (format 1) read into frozen, validated dataclasses.

No numerics here: this module only knows what a valid file looks like
(``docs/vehicle-format.md``). Every problem of a file is collected and
reported at once by :class:`ajcli.errors.VehicleFileError`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from . import bounds
from .errors import VehicleFileError
from .validation import Problems, TableReader

if TYPE_CHECKING:
    from .uncertainty import Uncertainty

__all__ = ["FORMAT", "INERTIA_KEYS", "INERTIA_NAMES", "COUPLING_NAMES", "EM_INDEX", "DEFAULT_VEHICLE",
           "GRAVITY", "DamperCharacteristic", "Coupling", "Road", "Ecu", "Controller", "Scenario",
           "DEFAULT_SCENARIOS", "Vehicle", "load_vehicle", "default_vehicle_path", "parse_vehicle",
           "ReportThresholds"]

FORMAT = 1

#: The seven inertias given in ``[inertias]``, ICE to final drive.
INERTIA_KEYS = ("ice", "separation_clutch", "em", "gear_clutch", "input_shaft",
                "output_shaft", "final_drive")
#: All eight inertias of the chain; the last is the vehicle at the wheel.
INERTIA_NAMES = INERTIA_KEYS + ("vehicle",)
#: The seven couplings; coupling k joins inertia k and k+1.
COUPLING_NAMES = ("torsional_damper", "separation_clutch", "em_shaft", "gear_clutch",
                  "gearbox", "propeller_shaft", "drive_shaft")
#: Index of the EM among the eight inertias.
EM_INDEX = 2

DEFAULT_VEHICLE = "p2-sedan-8at.toml"
GRAVITY = 9.80665


@dataclass(frozen=True)
class DamperCharacteristic:
    """Piecewise-linear spring torque over twist of a coupling (N m over rad), e.g. a two-stage damper."""

    twist: tuple[float, ...]
    torque: tuple[float, ...]

    def slope_at_zero(self) -> tuple[float, float]:
        """Slopes (left, right) of the segments next to zero twist."""
        i = self.twist.index(0.0)
        left = (self.torque[i] - self.torque[i - 1]) / (self.twist[i] - self.twist[i - 1]) if i > 0 else math.nan
        right = ((self.torque[i + 1] - self.torque[i]) / (self.twist[i + 1] - self.twist[i])
                 if i + 1 < len(self.twist) else math.nan)
        return left, right


@dataclass(frozen=True)
class Coupling:
    """One of the seven couplings: stiffness and damping on its output side.

    Any coupling may also have a spring ``characteristic``, a friction ``hysteresis``
    torque (N m) and a total ``backlash`` (rad); their laws are in couplings.py.
    """

    name: str
    stiffness: float
    damping: float
    characteristic: DamperCharacteristic | None = None
    hysteresis: float = 0.0
    backlash: float = 0.0

    @property
    def is_linear(self) -> bool:
        """True when the coupling is the plain spring-damper of the linear models."""
        return self.characteristic is None and self.hysteresis == 0.0 and self.backlash == 0.0


@dataclass(frozen=True)
class Road:
    """Road load parameters (simulation only)."""

    rolling_resistance: float = 0.0
    drag_area: float = 0.0
    air_density: float = 1.2
    grade: float = 0.0


@dataclass(frozen=True)
class Ecu:
    """Controller sampling and the two communication dead times (s)."""

    sample_time: float
    measurement_dead_time: float
    actuator_dead_time: float

    @property
    def dead_time(self) -> float:
        """tau_ms + tau_act: the loop's communication dead time (s)."""
        return self.measurement_dead_time + self.actuator_dead_time

    @property
    def total_dead_time(self) -> float:
        """tau_ms + tau_act + T0/2: dead time including the zero-order hold's half sample (s)."""
        return self.dead_time + 0.5 * self.sample_time


@dataclass(frozen=True)
class Controller:
    """Anti-jerk controller settings."""

    feedback_gain: float
    observer_bandwidth: float = 60.0
    transition_time: float = 0.25
    em_torque_limit: float | None = None
    ice_torque_rate_limit: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A load change: a step in the driver's ICE torque request.

    ``duration`` is the simulated time (s); None: long enough for the slowest gear's
    shuffle to show (simulation.run_length).
    """

    name: str
    ice_torque: tuple[float, float]
    start: float = 0.1
    duration: float | None = None


DEFAULT_SCENARIOS = (Scenario("tip-in", (0.0, 150.0)),)


@dataclass(frozen=True)
class ReportThresholds:
    """``[report]``: the absolute limits the report rates each load change by (good / acceptable).

    ``oscillation_*`` in rad/s (peak-to-peak of y after the transition), ``overshoot_*``
    as a fraction of the change, ``residual_mtvv_*`` in m/s² (ajcli.comfort). The default
    comfort limits are ISO 2631-1:1997 Annex C: 0.315 m/s² is the top of "not
    uncomfortable"; 0.05 m/s² a few times the perception threshold (0.015 m/s² peak).
    """

    oscillation_good: float = 0.1
    oscillation_acceptable: float = 0.5
    overshoot_good: float = 0.05
    overshoot_acceptable: float = 0.10
    residual_mtvv_good: float = 0.05
    residual_mtvv_acceptable: float = 0.315


@dataclass(frozen=True)
class Vehicle:
    """A validated P2 hybrid vehicle: the detailed driveline and its controller."""

    name: str
    mass: float
    wheel_radius: float
    wheel_inertia: float
    final_drive_ratio: float
    gear_ratios: tuple[float, ...]
    inertias: tuple[float, ...]          # the seven of [inertias], ICE to final drive
    couplings: tuple[Coupling, ...]      # the seven couplings, COUPLING_NAMES order
    ecu: Ecu
    controller: Controller
    road: Road = Road()
    scenarios: tuple[Scenario, ...] = DEFAULT_SCENARIOS
    report: ReportThresholds = ReportThresholds()
    #: The file's ``[uncertainty]`` (ajcli.uncertainty); None: the defaults.
    uncertainty: Uncertainty | None = None
    source: str = ""
    source_text: str = field(default="", repr=False, compare=False)

    @property
    def vehicle_inertia(self) -> float:
        """The eighth inertia: m r^2 + wheel inertia (kg m^2)."""
        return self.mass * self.wheel_radius ** 2 + self.wheel_inertia

    @property
    def gears(self) -> tuple[int, ...]:
        """Gear numbers, 1 first."""
        return tuple(range(1, len(self.gear_ratios) + 1))

    def total_ratio(self, gear: int) -> float:
        """i_g = gear ratio * final drive ratio between EM and wheel."""
        return self.gear_ratios[gear - 1] * self.final_drive_ratio

    def coupling(self, name: str) -> Coupling:
        """The coupling called ``name``."""
        return self.couplings[COUPLING_NAMES.index(name)]

    @property
    def is_linear(self) -> bool:
        """True when no coupling has a nonlinear characteristic, hysteresis or lash."""
        return all(c.is_linear for c in self.couplings)

    def with_ecu(self, **changes: float) -> Vehicle:
        """A copy with some ECU fields replaced (e.g. ``measurement_dead_time=0.02``)."""
        return dataclasses.replace(self, ecu=dataclasses.replace(self.ecu, **changes))

    def with_controller(self, **changes: float) -> Vehicle:
        """A copy with some controller fields replaced (e.g. ``feedback_gain=100``)."""
        return dataclasses.replace(self, controller=dataclasses.replace(self.controller, **changes))

    def warnings(self) -> list[str]:
        """Things that are valid but probably not meant (shown by ``ajcli check``)."""
        out = []
        for c in self.couplings:
            if c.characteristic is None:
                continue
            for side, slope in zip(("left", "right"), c.characteristic.slope_at_zero()):
                if math.isfinite(slope) and abs(slope - c.stiffness) > 0.05 * c.stiffness:
                    out.append(f"couplings.{c.name}: the characteristic's {side} slope at zero "
                               f"({slope:g} N m/rad) differs from stiffness ({c.stiffness:g}) by "
                               "more than 5 %; the linear models use stiffness")
        return out


# --------------------------------------------------------------------------- reading

_TOP_KEYS = ("format", "vehicle", "road", "inertias", "couplings", "ecu", "controller", "scenario", "report",
             "uncertainty")
#: Every coupling may have a characteristic, friction and lash (couplings.py).
_COUPLING_KEYS = {name: ("stiffness", "damping", "twist", "torque", "hysteresis", "backlash")
                  for name in COUPLING_NAMES}


def load_vehicle(path: str | Path) -> Vehicle:
    """Read and validate a vehicle file.

    Parameters
    ----------
    path : str or Path
        A vehicle file, format 1.

    Returns
    -------
    Vehicle

    Raises
    ------
    VehicleFileError
        With every problem found: unreadable, not TOML, missing, unknown, wrong
        type, not finite, out of range, wrong length or order.
    """
    shown = str(path)
    try:
        with open(path, "rb") as handle:       # read no more than the limit (``ajcli check /dev/zero``)
            raw = handle.read(bounds.MAX_FILE_BYTES + 1)
        if len(raw) > bounds.MAX_FILE_BYTES:
            raise VehicleFileError(shown, [("", f"larger than {bounds.MAX_FILE_BYTES // 1024} KiB; "
                                                "a vehicle file is a few kB of TOML")])
        text = raw.decode("utf-8")
    except OSError as err:
        raise VehicleFileError(shown, [("", f"cannot read the file: {err.strerror or err}")]) from err
    except UnicodeDecodeError as err:
        raise VehicleFileError(shown, [("", f"not UTF-8 text: {err}")]) from err
    return parse_vehicle(text, shown)


def default_vehicle_path() -> Path:
    """Path of the reference vehicle bundled inside the package.

    Returns
    -------
    pathlib.Path
        The bundled ``p2-sedan-8at.toml`` (what ``ajcli design`` reads without FILE).
    """
    return Path(str(resources.files("ajcli.vehicles").joinpath(DEFAULT_VEHICLE)))


def parse_vehicle(text: str, source: str = "<string>") -> Vehicle:
    """Validate the TOML ``text`` of a vehicle file (see :func:`load_vehicle`).

    Parameters
    ----------
    text : str
        The file's TOML text, format 1.
    source : str
        The name problems are reported under (a file name, for :func:`load_vehicle`).

    Returns
    -------
    Vehicle
        Its ``source`` is ``source``, its ``source_text`` is ``text``.

    Raises
    ------
    VehicleFileError
        With every problem found, as :func:`load_vehicle`.
    """
    try:
        data = tomllib.loads(text.removeprefix("\ufeff"))   # a byte-order mark (Windows editors) is not TOML
    except tomllib.TOMLDecodeError as err:
        raise VehicleFileError(source, [("", f"not valid TOML: {err}")]) from err
    except RecursionError as err:
        raise VehicleFileError(source, [("", "not a vehicle file: arrays or tables nested too deeply")]) from err
    except ValueError as err:                  # e.g. an integer beyond Python's digit limit
        raise VehicleFileError(source, [("", f"not valid TOML: {err}")]) from err
    problems: Problems = []
    root = TableReader(problems, data, "", _TOP_KEYS, bounds.bound_for)
    fmt = root.integer("format")
    if fmt is not None and fmt != FORMAT:
        root.problem("format", f"unsupported format {fmt}; this ajcli reads format {FORMAT}")
    parts = dict(
        body=_read_body(root), inertias=_read_inertias(root), couplings=_read_couplings(root),
        ecu=_read_ecu(root), controller=_read_controller(root), road=_read_road(root),
        scenarios=_read_scenarios(root), report=_read_report(root),
        uncertainty=_read_uncertainty(root),
    )
    if not problems:
        _check_costs(root, parts["ecu"], parts["controller"], parts["scenarios"])
    if problems:
        raise VehicleFileError(source, problems)
    return Vehicle(**parts.pop("body"), **parts, source=source, source_text=text)


def _check_costs(root: TableReader, ecu: Ecu, controller: Controller, scenarios: tuple[Scenario, ...]) -> None:
    """Limits that join several keys: what a run costs, what the sampling can observe."""
    t0 = ecu.sample_time
    delay = round(ecu.dead_time / t0, 6)
    if delay > bounds.MAX_DELAY_SAMPLES:
        root.problem("ecu", f"measurement + actuator dead time is {delay:g} samples of {t0:g} s; at most "
                            f"{bounds.MAX_DELAY_SAMPLES} (each sample of dead time is a state of the "
                            "sampled loop): lengthen sample_time or shorten the dead times")
    nyquist = math.pi / t0
    if 1.5 * controller.observer_bandwidth > bounds.NYQUIST_MARGIN * nyquist:
        root.problem("controller.observer_bandwidth",
                     f"{controller.observer_bandwidth:g} rad/s cannot be observed at sample_time {t0:g} s: "
                     f"the faster observer pair (1.5 x bandwidth) must stay below the Nyquist frequency "
                     f"{nyquist:g} rad/s, i.e. bandwidth <= {bounds.NYQUIST_MARGIN * nyquist / 1.5:.4g} rad/s")
    for i, s in enumerate(scenarios if "scenario" in root.data else ()):
        if s.duration is None:            # the default run length (simulation.run_length) keeps within both
            continue
        samples = s.duration / t0
        if samples > bounds.MAX_SAMPLES:
            root.problem(f"scenario[{i}].duration",
                         f"{s.duration:g} s at sample_time {t0:g} s is {samples:.4g} samples; at most "
                         f"{bounds.MAX_SAMPLES} per load change (memory grows with them)")
        if s.start + controller.transition_time + bounds.MIN_WINDOW > s.duration:
            root.problem(f"scenario[{i}].start",
                         f"the transition ({controller.transition_time:g} s from {s.start:g} s) must end at "
                         f"least {bounds.MIN_WINDOW:g} s before the run does ({s.duration:g} s)")


def _read_body(root: TableReader) -> dict | None:
    t = root.table("vehicle", ("name", "mass", "wheel_radius", "wheel_inertia",
                               "final_drive_ratio", "gear_ratios"))
    if t is None:
        return None
    return dict(
        name=t.string("name", max_length=bounds.MAX_NAME_LENGTH), mass=t.number("mass", minimum="positive"),
        wheel_radius=t.number("wheel_radius", minimum="positive"),
        wheel_inertia=t.number("wheel_inertia", 0.0, minimum="nonnegative"),
        final_drive_ratio=t.number("final_drive_ratio", minimum="positive"),
        gear_ratios=t.number_list("gear_ratios", minimum="positive"),
    )


def _read_inertias(root: TableReader) -> tuple[float, ...] | None:
    t = root.table("inertias", INERTIA_KEYS)
    if t is None:
        return None
    values = tuple(t.number(key, minimum="positive") for key in INERTIA_KEYS)
    return None if None in values else values


def _read_couplings(root: TableReader) -> tuple[Coupling, ...] | None:
    t = root.table("couplings", COUPLING_NAMES)
    if t is None:
        return None
    out = []
    for name in COUPLING_NAMES:
        c = t.table(name, _COUPLING_KEYS[name])
        if c is None:
            continue
        stiffness = c.number("stiffness", minimum="positive")
        damping = c.number("damping", minimum="nonnegative")
        out.append(Coupling(name, stiffness, damping, characteristic=_read_characteristic(c),
                            hysteresis=c.number("hysteresis", 0.0, minimum="nonnegative"),
                            backlash=c.number("backlash", 0.0, minimum="nonnegative")))
    return tuple(out) if len(out) == len(COUPLING_NAMES) else None


def _read_characteristic(c: TableReader) -> DamperCharacteristic | None:
    has_twist, has_torque = "twist" in c.data, "torque" in c.data
    if not has_twist and not has_torque:
        return None
    if has_twist != has_torque:
        c.problem("twist" if not has_twist else "torque",
                  "missing: the characteristic needs both twist and torque")
        return None
    twist = c.number_list("twist", min_length=3)
    torque = c.number_list("torque", min_length=3)
    if twist is None or torque is None:
        return None
    if len(twist) != len(torque):
        c.problem("torque", f"must hold as many values as twist ({len(twist)}), got {len(torque)}")
        return None
    if any(b <= a for a, b in zip(twist, twist[1:])):
        c.problem("twist", "must be strictly increasing")
        return None
    if any(b <= a for a, b in zip(torque, torque[1:])):
        c.problem("torque", "must be strictly increasing (a damper spring has a positive slope)")
        return None
    if 0.0 not in twist or torque[twist.index(0.0)] != 0.0 or twist[0] >= 0 or twist[-1] <= 0:
        c.problem("twist", "the characteristic must pass through (0, 0) with points on both sides")
        return None
    return DamperCharacteristic(twist, torque)


def _read_ecu(root: TableReader) -> Ecu | None:
    t = root.table("ecu", ("sample_time", "measurement_dead_time", "actuator_dead_time"))
    if t is None:
        return None
    values = (t.number("sample_time", minimum="positive"),
              t.number("measurement_dead_time", minimum="nonnegative"),
              t.number("actuator_dead_time", minimum="nonnegative"))
    return None if None in values else Ecu(*values)


def _read_controller(root: TableReader) -> Controller | None:
    t = root.table("controller", ("feedback_gain", "observer_bandwidth", "transition_time",
                                  "em_torque_limit", "ice_torque_rate_limit"))
    if t is None:
        return None
    gain = t.number("feedback_gain", minimum="positive")
    return Controller(
        feedback_gain=gain,
        observer_bandwidth=t.number("observer_bandwidth", 60.0, minimum="positive"),
        transition_time=t.number("transition_time", 0.25, minimum="positive"),
        em_torque_limit=t.number("em_torque_limit", None, minimum="positive"),
        ice_torque_rate_limit=t.number("ice_torque_rate_limit", None, minimum="positive"),
    )


def _read_road(root: TableReader) -> Road:
    t = root.table("road", ("rolling_resistance", "drag_area", "air_density", "grade"), required=False)
    if t is None:
        return Road()
    return Road(
        rolling_resistance=t.number("rolling_resistance", 0.0, minimum="nonnegative"),
        drag_area=t.number("drag_area", 0.0, minimum="nonnegative"),
        air_density=t.number("air_density", 1.2, minimum="nonnegative"),
        grade=t.number("grade", 0.0, limit=math.pi / 2),
    )


def _read_uncertainty(root: TableReader) -> Uncertainty:
    from .uncertainty import read_uncertainty     # that module builds on this one's names

    return read_uncertainty(root)


def _read_scenarios(root: TableReader) -> tuple[Scenario, ...]:
    tables = root.table_list("scenario", ("name", "ice_torque", "start", "duration"))
    if tables is None:
        return DEFAULT_SCENARIOS
    if not tables:
        root.problem("scenario", "must hold at least one scenario")
        return DEFAULT_SCENARIOS
    out, seen = [], set()
    for i, t in enumerate(tables):
        name = t.string("name", f"scenario-{i + 1}", max_length=bounds.MAX_NAME_LENGTH)
        torque = t.number_list("ice_torque", length=2)
        start = t.number("start", 0.1, minimum="nonnegative")
        duration = t.number("duration", None, minimum="positive")
        if name in seen:
            t.problem("name", f"duplicate scenario name {name!r}")
        seen.add(name)
        if start is not None and duration is not None and start >= duration:
            t.problem("start", f"must be before the end of the simulation (duration {duration:g} s)")
        if torque is not None and torque[0] == torque[1]:
            t.problem("ice_torque", "before and after must differ (no load change)")
        out.append(Scenario(name, torque, start, duration))
    return tuple(out)


_REPORT_CRITERIA = ("oscillation", "overshoot", "residual_mtvv")


def _read_report(root: TableReader) -> ReportThresholds:
    keys = tuple(f"{c}_{level}" for c in _REPORT_CRITERIA for level in ("good", "acceptable"))
    t = root.table("report", keys, required=False)
    if t is None:
        return ReportThresholds()
    defaults = ReportThresholds()
    values = {k: t.number(k, getattr(defaults, k), minimum="positive") for k in keys}
    for c in _REPORT_CRITERIA:
        good, acceptable = values[f"{c}_good"], values[f"{c}_acceptable"]
        if good is not None and acceptable is not None and good > acceptable:
            t.problem(f"{c}_good", f"must not exceed {c}_acceptable ({acceptable:g}), got {good:g}")
    return ReportThresholds(**{k: (getattr(defaults, k) if v is None else v) for k, v in values.items()})
