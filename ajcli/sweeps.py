"""Dead-time and gain sweeps over the same pipeline as ``design``, batched and in parallel.

Rows per (gear, measurement dead time, actuator dead time, gain, strategy). A
strategy is simulated once per combination of the swept values it depends on
(its registry entry's ``swept``): ``none`` and ``feedforward`` once per gear,
reported in every row; a ``lash_aware`` case that is exactly ``compensated`` (no lash
reversed in its gear) is not simulated: it takes its twin's metrics
(:func:`ajcli.lash_control.compensated_twins`). The rows of the P-loop strategy (``p_feedback``) also
carry the exact verdict of the sampled detailed loop (spectral radius) at their
dead time, which the simulation can be checked against.
"""

from __future__ import annotations

import collections
import itertools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, fields

import numpy as np

from .errors import DesignError
from .executor import default_jobs, open_executor
from .jsonout import envelope
from .metrics import METRIC_NAMES, LoadChangeMetrics
from .reversal import REVERSAL_NAMES
from .pipeline import load_compiled_code, select_gears
from .discretize import SampledPLoop
from .ploop import detailed_margin, sampled_loop
from . import strategies
from .simulation import Case, batch_metrics, kernel_chunks, run_length, simulate
from .structure import gear_structure
from .vehicle import Scenario, Vehicle

__all__ = ["MODES", "COLUMNS", "SweepRow", "SweepResult", "sweep_cases", "sweep", "scenarios_to_sweep"]

MODES = ("matched", "fixed")
COLUMNS = ("gear", "scenario", "measurement_dead_time", "actuator_dead_time", "total_dead_time", "gain",
           "strategy") + METRIC_NAMES + ("analysis_stable", "spectral_radius", "delay_margin_detailed") \
    + REVERSAL_NAMES


@dataclass(frozen=True)
class SweepRow:
    """One row of a sweep. Metrics as in results.json; the analysis fields only for the P-loop strategy.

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
    settled: bool = False
    analysis_stable: bool | None = None
    spectral_radius: float | None = None
    delay_margin_detailed: float | None = None
    impact_speed: float | None = None
    lash_crossings: int | None = None
    gap_time: float | None = None

    def to_dict(self) -> dict:
        """The row's fields by name (all scalars: the same dict as ``dataclasses.asdict``, 20 x faster)."""
        return {name: getattr(self, name) for name in _ROW_FIELDS}


_ROW_FIELDS = tuple(f.name for f in fields(SweepRow))


@dataclass(frozen=True)
class SweepResult:
    """The rows of a sweep and what was swept."""

    vehicle: Vehicle
    mode: str
    scenario: str
    rows: tuple[SweepRow, ...]

    def to_dict(self) -> dict:
        """sweep.json: the common head (jsonout.envelope), what was swept and the rows."""
        return envelope(self.vehicle, mode=self.mode, scenario=self.scenario, rows=[r.to_dict() for r in self.rows])

    def columns(self) -> dict[str, list]:
        """A pandas-free table: column name -> values, in row order."""
        return {name: [getattr(r, name) for r in self.rows] for name in COLUMNS}


def _simulate_chunk(job: tuple[Vehicle, tuple[Case, ...], Scenario, dict]) -> list:
    """Simulate one chunk of cases and return their metrics (a parallel work item)."""
    vehicle, cases, scenario, models = job
    return batch_metrics(vehicle, scenario, simulate(vehicle, list(cases), scenario, models))


def _twins(vehicle: Vehicle, scenario: Scenario, models: dict, cases: list[Case]) -> dict[Case, Case]:
    """{lash_aware case: its compensated twin} of the cases that are exactly their twin in this scenario
    (:func:`ajcli.lash_control.compensated_twins`): they take the twin's metrics instead of being simulated."""
    from . import lash_control      # lash_control builds on strategies

    t0 = vehicle.ecu.sample_time
    grid = np.arange(int(round(run_length(vehicle, scenario) / t0)) + 1) * t0
    twins = lash_control.compensated_twins(strategies.StrategyContext(vehicle, scenario, models, grid), cases)
    return {cases[i]: cases[j] for i, j in twins.items()}


def _analyse_chunk(job: tuple[dict[int, SampledPLoop], tuple[tuple[int, float, float], ...]]) -> list[float]:
    """Spectral radius of the sampled detailed P loop for (gear, gain, dead time) triples."""
    loops, triples = job
    return [loops[gear].radius(dead, gain) for gear, gain, dead in triples]


@dataclass(frozen=True)
class _Grid:
    """The swept values of a sweep, defaults filled in from the vehicle file."""

    vehicle: Vehicle
    gears: tuple[int, ...]
    measurement_dead_times: tuple[float, ...]
    actuator_dead_times: tuple[float, ...]
    gains: tuple[float, ...]
    fixed: bool

    @classmethod
    def of(cls, vehicle: Vehicle, measurement_dead_times: Iterable[float] | None,
           actuator_dead_times: Iterable[float] | None, gains: Iterable[float] | None,
           gears: Iterable[int] | None, mode: str) -> _Grid:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        ecu = vehicle.ecu

        def values(given: Iterable[float] | None, default: float) -> tuple[float, ...]:
            return tuple(given) if given is not None else (default,)
        return cls(vehicle, select_gears(vehicle, gears), values(measurement_dead_times, ecu.measurement_dead_time),
                   values(actuator_dead_times, ecu.actuator_dead_time),
                   values(gains, vehicle.controller.feedback_gain), mode == "fixed")

    def points(self) -> list[tuple[int, float, float, float]]:
        """(gear, tau_ms, tau_act, gain) of every row group, in row order."""
        return list(itertools.product(self.gears, self.measurement_dead_times, self.actuator_dead_times,
                                      self.gains))

    def case(self, gear: int, name: str, m: float, a: float, k: float) -> Case:
        """The simulated case behind a row: only the swept values the strategy depends on are used."""
        ecu, entry = self.vehicle.ecu, strategies.get(name)
        if "dead_time" not in entry.swept:
            m, a = ecu.measurement_dead_time, ecu.actuator_dead_time
        if "gain" not in entry.swept:
            k = self.vehicle.controller.feedback_gain
        if self.fixed and entry.designed_for_dead_time:
            return Case(gear, name, m, a, k, ecu.measurement_dead_time, ecu.actuator_dead_time)
        return Case(gear, name, m, a, k)

    def cases(self) -> list[Case]:
        """The distinct cases to simulate, in order of first use."""
        return list(dict.fromkeys(self.case(g, s, m, a, k) for g, m, a, k in self.points()
                                  for s in strategies.names()))


def sweep_cases(vehicle: Vehicle, measurement_dead_times: Iterable[float] | None = None,
                actuator_dead_times: Iterable[float] | None = None, gains: Iterable[float] | None = None,
                gears: Iterable[int] | None = None, mode: str = "matched") -> tuple[Case, ...]:
    """The cases :func:`sweep` simulates with the same arguments (e.g. for a progress bar)."""
    return tuple(_Grid.of(vehicle, measurement_dead_times, actuator_dead_times, gains, gears, mode).cases())


def sweep(vehicle: Vehicle, measurement_dead_times: Iterable[float] | None = None,
          actuator_dead_times: Iterable[float] | None = None, gains: Iterable[float] | None = None,
          gears: Iterable[int] | None = None, mode: str = "matched", scenario: str | None = None,
          jobs: int | None = None, progress: Callable[[int], None] | None = None,
          scheduler: str | None = None) -> SweepResult:
    """Sweep dead times and gains for every gear.

    Parameters
    ----------
    vehicle : Vehicle
    measurement_dead_times, actuator_dead_times : iterable of float, optional
        Measurement dead times tau_ms and actuator dead times tau_act, in
        seconds; default the file's.
    gains : iterable of float, optional
        Feedback gains (N m s/rad); default the file's.
    gears : iterable of int, optional
        Default every gear.
    mode : {"matched", "fixed"}
        ``matched``: the compensator is designed for each swept dead time;
        ``fixed``: designed for the file's dead times while the plant's vary.
    scenario : str, optional
        Name of the scenario to run (default the file's first); ``"all"``: every scenario.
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
    grid = _Grid.of(vehicle, measurement_dead_times, actuator_dead_times, gains, gears, mode)
    scenarios = scenarios_to_sweep(vehicle, scenario)
    if not scheduler and (jobs or default_jobs()) > 1:
        # numba's compiler target and the compiled functions, loaded once here and shared by the forked
        # workers, instead of by each of them at its first task (0.2 s of CPU; nothing where already loaded)
        load_compiled_code()
    # The processes start first (they need nothing of this sweep but its tasks); the work items, gear
    # structures, twins, margins and rows are computed here while the workers have tasks queued.
    with open_executor(jobs, scheduler) as executor:
        work = _Work(vehicle, grid, scenarios, progress)
        work.collect(executor.map(_gear_item, work.tasks(executor.workers)))
    return SweepResult(vehicle, mode, ", ".join(sc.name for sc in work.scenarios), work.rows())


#: Chunks of one gear per work item with processes (the last blocks of a sweep: one per item).
GROUP_CHUNKS = 4


def _gear_item(job: tuple) -> tuple[list, list[float]]:
    """A sweep's work item: chunks of one gear's cases, then (or only) spectral radii of its sampled loop.

    ``job`` is (vehicle, chunks, scenario, models, (loops, triples) or None); returns the metrics of
    every case of the chunks in order and the radii of the triples.
    """
    vehicle, chunks, scenario, models, analysis = job
    metrics = [m for chunk in chunks for m in _simulate_chunk((vehicle, chunk, scenario, models))]
    return metrics, (_analyse_chunk(analysis) if analysis else [])


class _Work:
    """A sweep as one stream of work items, and its rows, built (scenario, gear) by (scenario, gear).

    Per scenario and gear (a *block*; blocks in row order): the gear's chunks of cases, then, in the
    first scenario, the spectral radii of its sampled loop; up to GROUP_CHUNKS chunks and the radii
    per item, except in the last blocks (one item per chunk, so that no worker waits for another's
    last long item). The gear's row points, cases and structure are computed when
    its first item is asked for, so the first items are handed over after one gear's structure,
    not all of them; a block's rows are built as soon as its items are done, while the workers run
    later ones. Results come back in item order, so every item of a block is done once an item of a
    later block is. The computations are those of one process in any order: the same rows.
    """

    def __init__(self, vehicle: Vehicle, grid: _Grid, scenarios: list[Scenario],
                 progress: Callable[[int], None] | None):
        self.vehicle, self.grid, self.scenarios, self.progress = vehicle, grid, scenarios, progress
        self.entries = strategies.strategies()
        # gear -> [(tau_ms, tau_act, gain, row cases)] and grid.cases() of the gear, built when the stream
        # reaches the gear (the first items are handed over sooner)
        self.points: dict[int, list] = {}
        self.gear_cases: dict[int, list[Case]] = {}
        self.blocks = [(sc, g) for sc in scenarios for g in grid.gears]
        self.structures: dict = {}
        self.models: dict = {}
        self.margins: dict[tuple[int, float], float] = {}
        self.radii: dict[tuple[int, float, float], float] = {}
        self.found: dict[int, dict] = {b: {} for b in range(len(self.blocks))}
        self.twins: dict[int, dict[Case, Case]] = {}
        self._sent: collections.deque = collections.deque()   # (block, what, cases or triples) per item
        self._rows: dict[int, list[SweepRow]] = {}

    def _gear(self, gear: int) -> list[Case]:
        """The gear's row points and distinct cases (computed once)."""
        if gear not in self.points:
            grid, points, cases = self.grid, [], {}
            for m, a, k in itertools.product(grid.measurement_dead_times, grid.actuator_dead_times, grid.gains):
                group = [grid.case(gear, e.name, m, a, k) for e in self.entries]
                points.append((m, a, k, group))
                cases.update(dict.fromkeys(group))
            self.points[gear], self.gear_cases[gear] = points, list(cases)
        return self.gear_cases[gear]

    def _structure(self, gear: int):
        if gear not in self.structures:
            self.structures[gear] = gear_structure(self.vehicle, gear)
            self.models[gear] = self.structures[gear].three_mass
        return self.structures[gear]

    def tasks(self, workers: int) -> Iterator[tuple]:
        """The work items in order (each recorded for :meth:`collect` as it is handed over)."""
        sample_time = self.vehicle.ecu.sample_time
        for b, (sc, g) in enumerate(self.blocks):
            cases, structure = self._gear(g), self._structure(g)
            models = {g: self.models[g]}
            twins = self.twins[b] = _twins(self.vehicle, sc, models, cases)
            # chunks sized for the kernel; each comes back as metrics only (memory flat in the cases)
            chunks = kernel_chunks([c for c in cases if c not in twins], sample_time)
            radii = None
            if sc is self.scenarios[0]:
                # rows with the same gear, gain and total dead time (tau_ms + tau_act) share one loop
                triples = tuple(dict.fromkeys((g, k, m + a) for m, a, k, _ in self.points[g]))
                radii = ({g: sampled_loop(structure, sample_time)}, triples)
            if b < len(self.blocks) - workers:
                # up to GROUP_CHUNKS chunks of a gear per item: a worker computes the designs, plans and
                # propagators the gear's chunks share once, not each worker for every gear
                items = [(tuple(chunks[i:i + GROUP_CHUNKS]), None) for i in range(0, len(chunks), GROUP_CHUNKS)]
                items[-1:] = [(items[-1][0] if items else (), radii)]
            else:       # the last blocks chunk by chunk, the radii last: the workers finish together
                items = [((chunk,), None) for chunk in chunks] + [((), radii)]
            for part, analysis in (item for item in items if item[0] or item[1]):
                self._sent.append((b, tuple(c for chunk in part for c in chunk), analysis[1] if analysis else ()))
                yield self.vehicle, part, sc, models, analysis
            if radii:
                # the detailed chain's delay margin of P feedback per gain: this process's own work
                self.margins.update(((g, k), detailed_margin(structure, k).delay_margin) for k in self.grid.gains)

    def collect(self, results: Iterable[tuple[list, list[float]]]) -> None:
        """Take the items' results in order; build each block's rows once its items are done."""
        for metrics, radii in results:
            b, cases, triples = self._sent.popleft()
            self._close_blocks(b)
            self.radii.update(zip(triples, radii))
            self.found[b].update(zip(cases, metrics))
            if self.progress and metrics:
                self.progress(len(metrics))
        self._close_blocks(len(self.blocks))

    def _close_blocks(self, upto: int) -> None:
        """Build the rows of every block before ``upto`` not built yet (their items are all done)."""
        for b in range(len(self._rows), upto):
            found, twins = self.found[b], self.twins[b]
            found.update((case, found[twin]) for case, twin in twins.items())
            if self.progress and twins:
                self.progress(len(twins))
            self._rows[b] = self._block_rows(b)
            del self.found[b], self.twins[b]

    def _block_rows(self, b: int) -> list[SweepRow]:
        sc, g = self.blocks[b]
        half_sample = 0.5 * self.vehicle.ecu.sample_time
        names = [f.name for f in fields(LoadChangeMetrics)]
        # the metrics are scalars: a flat dict per case (no deep copy per row)
        metrics_of = {case: {f: getattr(m, f) for f in names} for case, m in self.found[b].items()}
        rows = []
        for m, a, k, group in self.points[g]:
            rho = self.radii[(g, k, m + a)]
            analysis = dict(analysis_stable=bool(rho < 1.0), spectral_radius=rho,
                            delay_margin_detailed=self.margins[(g, k)])
            total = m + a + half_sample
            for entry, case in zip(self.entries, group):
                rows.append(SweepRow(g, sc.name, m, a, total, k, entry.name, **metrics_of[case],
                                     **(analysis if entry.p_loop else {})))
        return rows

    def rows(self) -> tuple[SweepRow, ...]:
        """Every row, in row order (scenario, then the grid's points, then the strategies)."""
        return tuple(r for b in range(len(self.blocks)) for r in self._rows[b])


#: ``scenario=ALL_SCENARIOS`` sweeps every scenario of the file.
ALL_SCENARIOS = "all"


def scenarios_to_sweep(vehicle: Vehicle, name: str | None) -> list[Scenario]:
    """The scenarios to sweep: ``name``, every one for :data:`ALL_SCENARIOS`, the first by default."""
    if name == ALL_SCENARIOS and not any(s.name == ALL_SCENARIOS for s in vehicle.scenarios):
        return list(vehicle.scenarios)
    return [_scenario(vehicle, name)]


def _scenario(vehicle: Vehicle, name: str | None) -> Scenario:
    if name is None:
        return vehicle.scenarios[0]
    for s in vehicle.scenarios:
        if s.name == name:
            return s
    raise DesignError(f"no scenario {name!r} in {vehicle.source or vehicle.name}; "
                      f"it has {', '.join(s.name for s in vehicle.scenarios)}")
