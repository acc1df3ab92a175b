"""Dead-time and gain sweeps over the same pipeline as ``design``, batched and in parallel.

Rows per (gear, measurement dead time, actuator dead time, gain, strategy). The
strategies that depend neither on the dead times nor on the gain (``none``,
``feedforward``) are simulated once per gear and reported in every row; the
``p_feedback`` rows also carry the exact verdict of the sampled detailed loop
(spectral radius) at their dead time, which the simulation can be checked against.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

from .errors import DesignError
from .executor import open_executor, split
from .metrics import METRIC_NAMES
from .pipeline import select_gears
from .ploop import detailed_margin, sampled_radius
from .simulation import STRATEGIES, Case, simulate, trace_metrics
from .structure import gear_structure
from .vehicle import Scenario, Vehicle

MODES = ("matched", "fixed")
COLUMNS = ("gear", "scenario", "measurement_dead_time", "actuator_dead_time", "total_dead_time", "gain",
           "strategy") + METRIC_NAMES + ("analysis_stable", "spectral_radius", "delay_margin_detailed")


@dataclass(frozen=True)
class SweepRow:
    """One row of a sweep. Metrics as in results.json; ``analysis_*`` only for p_feedback.

    ``total_dead_time`` is tau_ms + tau_act + T0/2 (s); ``spectral_radius`` and
    ``analysis_stable`` are the sampled detailed P loop's at this dead time and
    gain; ``delay_margin_detailed`` is its continuous delay margin (s).
    """

    gear: int
    scenario: str
    measurement_dead_time: float
    actuator_dead_time: float
    total_dead_time: float
    gain: float
    strategy: str
    stable: bool
    overshoot: float | None
    settling_time: float | None
    response_time: float | None
    peak_jerk: float | None
    oscillation: float | None
    analysis_stable: bool | None = None
    spectral_radius: float | None = None
    delay_margin_detailed: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SweepResult:
    """The rows of a sweep and what was swept."""

    vehicle: Vehicle
    mode: str
    scenario: str
    rows: tuple[SweepRow, ...]

    def to_dict(self) -> dict:
        """``{"format": 1, "rows": [...]}`` plus what was swept."""
        return {"format": 1, "vehicle": {"name": self.vehicle.name, "file": self.vehicle.source},
                "mode": self.mode, "scenario": self.scenario, "rows": [r.to_dict() for r in self.rows]}

    def columns(self) -> dict[str, list]:
        """A pandas-free table: column name -> values, in row order."""
        return {name: [getattr(r, name) for r in self.rows] for name in COLUMNS}


def _simulate_chunk(job: tuple[Vehicle, tuple[Case, ...], Scenario, dict]) -> list:
    """Simulate one chunk of cases and return their metrics (a parallel work item)."""
    vehicle, cases, scenario, models = job
    trace = simulate(vehicle, list(cases), scenario, models)
    return [trace_metrics(vehicle, scenario, trace, i) for i in range(len(cases))]


def _analyse_chunk(job: tuple[Vehicle, tuple[tuple[int, float, float], ...]]) -> list[float]:
    """Spectral radius of the sampled detailed P loop for (gear, gain, dead time) triples."""
    vehicle, triples = job
    structures = {}
    out = []
    for gear, gain, dead in triples:
        if gear not in structures:
            structures[gear] = gear_structure(vehicle, gear)
        out.append(sampled_radius(structures[gear], gain, vehicle.ecu.sample_time, dead))
    return out


def sweep(vehicle: Vehicle, measurement_dead_times: Iterable[float] | None = None,
          actuator_dead_times: Iterable[float] | None = None, gains: Iterable[float] | None = None, gears: Iterable[int] | None = None, mode: str = "matched",
          scenario: str | None = None, jobs: int | None = None,
          progress: Callable[[int], None] | None = None, scheduler: str | None = None) -> SweepResult:
    """Sweep dead times and gains for every gear.

    Parameters
    ----------
    vehicle : Vehicle
    measurement_dead_times, actuator_dead_times : iterable of float, optional
        Measurement dead times tau_ms and actuator dead times tau_act, in
        seconds; default the file's.
    gains : iterable of float, optional
        Feedback gains; default the file's.
    gears : iterable of int, optional
        Default every gear.
    mode : {"matched", "fixed"}
        ``matched``: the compensator is designed for each swept dead time;
        ``fixed``: designed for the file's dead times while the plant's vary.
    scenario : str, optional
        Name of the scenario to run (default the file's first).
    jobs : int, optional
        Processes (default: the machine's cores); results do not depend on it.
    progress : callable, optional
        Called with the number of cases finished after each chunk.
    scheduler : str, optional
        Run on Dask instead of local processes: ``local[:N]`` or ``tcp://HOST:PORT``
        (:func:`ajcli.executor.open_executor`); the results are the same.

    Returns
    -------
    SweepResult
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    chosen = select_gears(vehicle, gears)
    sc = _scenario(vehicle, scenario)
    ecu, ctrl = vehicle.ecu, vehicle.controller
    ms = list(measurement_dead_times) if measurement_dead_times is not None else [ecu.measurement_dead_time]
    act = list(actuator_dead_times) if actuator_dead_times is not None else [ecu.actuator_dead_time]
    ks = list(gains) if gains is not None else [ctrl.feedback_gain]
    structures = {g: gear_structure(vehicle, g) for g in chosen}
    models = {g: s.three_mass for g, s in structures.items()}
    fixed = mode == "fixed"

    def case_of(g: int, strategy: str, m: float, a: float, k: float) -> Case:
        """The simulated case behind a row: the swept values matter to the feedbacks only."""
        if strategy in ("none", "feedforward"):
            return Case(g, strategy, ecu.measurement_dead_time, ecu.actuator_dead_time, ctrl.feedback_gain)
        if strategy == "compensated" and fixed:
            return Case(g, strategy, m, a, k, ecu.measurement_dead_time, ecu.actuator_dead_time)
        return Case(g, strategy, m, a, k)

    grid = list(itertools.product(chosen, ms, act, ks))
    cases = list(dict.fromkeys(case_of(g, s, m, a, k) for g, m, a, k in grid for s in STRATEGIES))
    triples = [(g, k, m + a) for g, m, a, k in grid]
    metrics = []
    with open_executor(jobs, scheduler) as executor:
        # one chunk per worker: the cases of a chunk are simulated as one batch
        work = [(vehicle, chunk, sc, models) for chunk in split(cases, executor.workers)]
        for chunk_metrics in executor.map(_simulate_chunk, work):
            metrics.extend(chunk_metrics)
            if progress:
                progress(len(chunk_metrics))
        radii = [r for part in executor.map(_analyse_chunk, [(vehicle, c) for c in split(triples, executor.workers)])
                 for r in part]
    by_case = dict(zip(cases, metrics))
    rows = []
    margins = {(g, k): detailed_margin(structures[g], k).delay_margin for g in chosen for k in ks}
    for (g, m, a, k), rho in zip(grid, radii):
        total = m + a + 0.5 * ecu.sample_time
        margin = margins[(g, k)]
        for strategy in STRATEGIES:
            key = case_of(g, strategy, m, a, k)
            analysis = dict(analysis_stable=bool(rho < 1.0), spectral_radius=rho,
                            delay_margin_detailed=margin) if strategy == "p_feedback" else {}
            rows.append(SweepRow(g, sc.name, m, a, total, k, strategy, **by_case[key].to_dict(), **analysis))
    return SweepResult(vehicle, mode, sc.name, tuple(rows))


def _scenario(vehicle: Vehicle, name: str | None) -> Scenario:
    if name is None:
        return vehicle.scenarios[0]
    for s in vehicle.scenarios:
        if s.name == name:
            return s
    raise DesignError(f"no scenario {name!r} in {vehicle.source or vehicle.name}; "
                      f"it has {', '.join(s.name for s in vehicle.scenarios)}")
