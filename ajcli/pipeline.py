"""Vehicle -> per-gear results. Pure: no files, no printing."""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from .comfort import ComfortMetrics, comfort_metrics, frequency_weighted, kick
from .discretize import SampledPLoop, spectral_radius
from .errors import design_step
from .feedback import CompensatedFeedback
from .metrics import LoadChangeMetrics
from .executor import Executor, shared_pool
from .jsonout import envelope
from .margins import GainFamily
from .export.cost import PRECISIONS, StepCost, step_cost
from .rating import Rating, Recommendation, rate, recommend
from .ploop import (LoopResponse, MarginCurve, PLoopAnalysis, SampledVerdict, affordable_gain, analyse_p_loop,
                    default_gain_grid, detailed_family, loop_response, margin_curve, sampled_plant)
from .reduction import ThreeMassModel
from . import strategies
from .simulation import Case, Trace, load_compiled, run_length, simulate, trace_metrics
from .structure import GearStructure, gear_structure, select_gears
from .vehicle import Scenario, Vehicle

__all__ = ["GearStructure", "GearControl", "GearDesign", "DesignResult", "CompensatedSummary", "design",
           "gear_structure", "gear_control", "compensated_summary", "select_gears",
           "ecu_header", "linear_verdicts", "bode_frequencies", "scenario_header", "load_compiled_code"]


def scenario_header(vehicle: Vehicle, scenario: Scenario) -> dict:
    """results.json ``scenarios`` entry: the load change and the simulated time (s) it ran for."""
    return {"name": scenario.name, "ice_torque": list(scenario.ice_torque), "start": scenario.start,
            "duration": run_length(vehicle, scenario), "duration_from_file": scenario.duration is not None}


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
                 safety_factor: float = 1.5, curve: bool = False, scan_gains: bool = True) -> GearControl:
    """P-loop margins at the file's gain and at ``gains``, the affordable gain, optionally the curve.

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle file as read: its gain K, ECU and dead times.
    structure : GearStructure
        The gear's models (:func:`ajcli.structure.gear_structure`).
    gains : iterable of float
        Further gains (N m s/rad) to analyse, in this order (the file's K among them as well).
    safety_factor : float
        The affordable gain keeps the detailed delay margin above this times the total dead time.
    curve : bool
        Also compute the delay margin over a log grid of gains from K/10 to 30 K.
    scan_gains : bool
        False: no stable-interval scan of the sampled loop for ``gains`` (their verdicts at the file's dead
        times are still computed).

    Returns
    -------
    GearControl
        ``p_control`` at the file's K, ``by_gain`` one analysis per entry of ``gains``, the affordable gain
        and the curve (None unless asked for).

    Raises
    ------
    DesignError
        If a numerical step fails; the message names the gear.
    """

    k = vehicle.controller.feedback_gain
    with design_step(f"gear {structure.gear}"):
        zoh = sampled_plant(structure, vehicle.ecu.sample_time)          # shared by every gain's sampled loop
        p_control = analyse_p_loop(structure, k, vehicle.ecu, zoh=zoh)
        detailed = detailed_family(structure)                 # shared by the affordable gain and the curve
        return GearControl(
            structure=structure,
            p_control=p_control,
            by_gain=tuple(_at_file_gain(p_control, scan_gains) if g == k else
                          analyse_p_loop(structure, g, vehicle.ecu, scan=scan_gains, zoh=zoh) for g in gains),
            affordable_gain=affordable_gain(structure, vehicle.ecu.total_dead_time, safety_factor, detailed=detailed),
            safety_factor=safety_factor,
            curve=margin_curve(structure, default_gain_grid(k), detailed) if curve else None,
        )


def _at_file_gain(p_control: PLoopAnalysis, scan: bool) -> PLoopAnalysis:
    """``analyse_p_loop`` at the file's gain again (the first of the paper's gains K, 10 K, 20 K):
    the same numbers, taken from ``p_control`` (without the stable intervals unless ``scan``)."""
    if scan:
        return p_control
    s = p_control.sampled
    return dataclasses.replace(p_control, sampled=SampledVerdict(s.stable, s.spectral_radius, (), 0.0))


@dataclass(frozen=True)
class CompensatedSummary:
    """The dead-time compensated loop of one gear (results.json ``compensated``).

    ``closed_loop_eigenvalues`` are the nominal loop's (state feedback and
    observer, z-plane), the same for every dead time; ``stable`` is the verdict
    on the detailed linear chain at the file's dead times (spectral radius).
    ``target_cost`` is what its exported C step costs (``ajcli export``), per precision.
    """

    stable: bool
    spectral_radius_detailed: float
    closed_loop_eigenvalues: np.ndarray
    observer_poles: np.ndarray
    observer_gain: np.ndarray
    target_cost: tuple[StepCost, ...] = ()

    def to_dict(self) -> dict:
        def pairs(z):
            return [[float(v.real), float(v.imag)] for v in z]
        return {"stable": self.stable, "spectral_radius_detailed": self.spectral_radius_detailed,
                "closed_loop_eigenvalues": pairs(self.closed_loop_eigenvalues),
                "observer_poles": pairs(self.observer_poles), "observer_gain": self.observer_gain.tolist(),
                "target_cost": {c.precision: c.to_dict() for c in self.target_cost}}


def compensated_summary(vehicle: Vehicle, structure: GearStructure) -> CompensatedSummary:
    """Design the compensated feedback of one gear and check it on the detailed chain."""
    c = vehicle.controller
    cf = CompensatedFeedback(structure.three_mass, vehicle.ecu, c.feedback_gain, c.observer_bandwidth,
                             c.em_torque_limit)
    rho = spectral_radius(cf.closed_loop_matrix(*structure.driveline.relative_state_space()))
    return CompensatedSummary(bool(rho < 1.0), rho, cf.expected_eigenvalues(), cf.poles,
                              np.asarray(cf.design.observer_gain),
                              tuple(step_cost(cf.design, p) for p in PRECISIONS))


@dataclass(frozen=True)
class GearDesign:
    """Everything ``ajcli design`` finds for one gear."""

    control: GearControl
    compensated: CompensatedSummary
    scenarios: dict[str, dict[str, LoadChangeMetrics]]
    loop_response: LoopResponse | None = None
    comfort: dict[str, dict[str, ComfortMetrics]] = dataclasses.field(default_factory=dict)
    ratings: dict[str, dict[str, Rating]] = dataclasses.field(default_factory=dict)
    recommendation: Recommendation | None = None

    @property
    def structure(self) -> GearStructure:
        return self.control.structure

    def to_dict(self) -> dict:
        out = self.structure.to_dict()
        control = self.control.to_dict()
        out["p_control"] = control["p_control"]
        out["p_control_by_gain"] = control.get("p_control_by_gain", [])
        out["affordable_gain"] = control["affordable_gain"]
        out["margin_curve"] = control.get("margin_curve")
        out["compensated"] = self.compensated.to_dict()
        out["scenarios"] = {name: {k: m.to_dict() for k, m in by_strategy.items()}
                            for name, by_strategy in self.scenarios.items()}
        out["comfort"] = {name: {k: m.to_dict() for k, m in by_strategy.items()}
                          for name, by_strategy in self.comfort.items()}
        out["ratings"] = {name: {k: r.to_dict() for k, r in by_strategy.items()}
                          for name, by_strategy in self.ratings.items()}
        out["recommendation"] = self.recommendation.to_dict() if self.recommendation else None
        return out


@dataclass(frozen=True)
class DesignResult:
    """The whole design of a vehicle: per gear results and the simulated traces."""

    vehicle: Vehicle
    gears: tuple[GearDesign, ...]
    traces: dict[str, tuple[tuple[Case, ...], Trace]]

    def to_dict(self) -> dict:
        """results.json, format 1."""
        return envelope(self.vehicle, ecu=ecu_header(self.vehicle),
                        controller=dataclasses.asdict(self.vehicle.controller),
                        strategies={s.name: s.definition for s in strategies.strategies()},
                        scenarios=[scenario_header(self.vehicle, sc) for sc in self.vehicle.scenarios],
                        gears=[g.to_dict() for g in self.gears])


def _analyse_gear(job: tuple[Vehicle, int] | tuple[Vehicle, int, GearStructure | None]
                  ) -> tuple[GearControl, CompensatedSummary, LoopResponse]:
    """Structure, P-loop and compensated analysis of one gear (one parallel work item); the structure is the
    job's third item where given (computed elsewhere: the same numbers)."""
    vehicle, gear = job[:2]
    k = vehicle.controller.feedback_gain
    structure = job[2] if len(job) > 2 and job[2] is not None else gear_structure(vehicle, gear)
    gains = (k, 10 * k, 20 * k)
    with design_step(f"gear {gear}"):
        control = gear_control(vehicle, structure, gains, curve=True, scan_gains=False)
        return (control, compensated_summary(vehicle, structure),
                loop_response(structure, gains, bode_frequencies(control)))


#: Points per decade of the Bode diagram's frequency grid.
BODE_POINTS_PER_DECADE = 150


def bode_frequencies(control: GearControl, low_hz: float = 0.1, high_hz: float = 200.0) -> np.ndarray:
    """The Bode grid (Hz): ``low_hz`` to past the highest gain crossover of every analysed gain.

    The crossovers that set the margins at 10 K and 20 K can lie far above the
    shuffle modes (365-683 Hz on the SUV); the grid ends at 1.5 times the highest.
    """
    top = max([high_hz / 1.5] + [c.frequency / (2 * np.pi) for q in control.by_gain or (control.p_control,)
                                 for m in (q.three_mass, q.detailed) for c in m.crossovers])
    high = 1.5 * top
    return np.geomspace(low_hz, high, int(BODE_POINTS_PER_DECADE * np.log10(high / low_hz)) + 1)


def linear_verdicts(control: GearControl, compensated: CompensatedSummary) -> dict[str, bool]:
    """Per strategy with a linear verdict on the detailed chain at the file's dead times, that verdict.

    The P-loop strategy has the sampled P loop's; a strategy designed for the dead time
    (the compensated feedback) the compensated loop's on the detailed chain.
    """
    out = {s.name: compensated.stable for s in strategies.strategies() if s.designed_for_dead_time}
    p_loop = strategies.p_loop_strategy()
    if p_loop is not None:
        out[p_loop.name] = control.p_control.sampled.stable
    return out


def _verdicts(vehicle: Vehicle, control: GearControl, compensated: CompensatedSummary,
              metrics: dict[str, dict[str, LoadChangeMetrics]], comfort: dict[str, dict[str, ComfortMetrics]]
              ) -> tuple[dict[str, dict[str, Rating]], Recommendation]:
    """The ratings of every load change of one gear and the gear's recommendation (rating.py)."""
    ratings = {name: {k: rate(m, comfort[name][k], vehicle.report) for k, m in per.items()}
               for name, per in metrics.items()}
    p_loop = strategies.p_loop_strategy()
    return ratings, recommend(ratings, vehicle.controller.feedback_gain, control.affordable_gain,
                              control.safety_factor, [s.name for s in strategies.strategies() if "gain" in s.swept],
                              p_loop.name if p_loop else None, linear_verdicts(control, compensated))


def _simulate_scenario(job: tuple[Vehicle, tuple[Case, ...], Scenario, dict[int, ThreeMassModel]]
                       | tuple[Vehicle, tuple[Case, ...], Scenario, dict[int, ThreeMassModel], bool]
                       ) -> tuple[Trace | None, list[LoadChangeMetrics], list[ComfortMetrics]]:
    """One scenario's load changes and their metrics and comfort (one parallel work item); the trace is
    returned unless the job's fifth item is False (then None: 4 MB less to send back for the sedan)."""
    vehicle, cases, scenario, models = job[:4]
    keep = job[4] if len(job) > 4 else True
    with design_step(f"scenario {scenario.name!r}"):
        trace = simulate(vehicle, list(cases), scenario, models)
    metrics, comfort = [], []
    for i, case in enumerate(cases):
        with design_step(f"gear {case.gear}, scenario {scenario.name!r}, {case.strategy}"):
            m = trace_metrics(vehicle, scenario, trace, i)
            metrics.append(m)
            comfort.append(comfort_metrics(trace.t, trace.acceleration[i], scenario.start,
                                           float(trace.final_acceleration[i]), float(trace.window_start[i]),
                                           m.stable))
    return (trace if keep else None), metrics, comfort


def load_compiled_code(per_lane: bool = True) -> None:
    """Load numba's compiler target in this process (about 0.15 s of CPU, what a process's first
    compiled call costs) and import the simulation's compiled kernel (its modules: about 0.03 s, the
    numba functions they define): called before forking workers, they share both instead of each
    loading them (each worker imported the kernel at its first load change). ``per_lane=False``: without
    the kernel's per-lane-plant layout, which only Monte Carlo tasks run (simulation.load_compiled)."""
    kick(np.zeros(1), 1.0, 0.0)
    from . import kernel, lash_control  # noqa: F401
    # the crossover search's and the comfort filters' compiled functions, with the argument types of the
    # gear analyses and the scenarios (about 0.015 s of loading that each worker would repeat)
    resonance = np.array([[0.0, 1.0], [-1.0, -0.1]]), np.array([0.0, 1.0]), np.array([1.0, 0.0])   # complex poles,
    GainFamily.of(*resonance).crossover_frequencies(2.0)                                     # as every driveline's
    frequency_weighted(np.arange(4) * 1e-3, np.zeros(4))
    # the sampled loops' root scan (the gear analyses) and everything a load change calls compiled, both kernel
    # layouts included (about 0.09 s of loading in each worker: simulation.load_compiled)
    SampledPLoop(*resonance, 1e-3).radius(5e-4, 1.0)
    load_compiled(per_lane)


def design(vehicle: Vehicle, gears: Iterable[int] | None = None,
           progress: Callable[[str], None] | None = None, jobs: int | None = None,
           executor: Executor | None = None, while_gears: Callable[[], object] | None = None,
           traces: bool = True, structures: dict[int, GearStructure] | None = None) -> DesignResult:
    """Run the whole pipeline for ``vehicle``.

    Per gear: modal analysis, three-mass identification, P-loop margins (file's
    gain K, 10 K and 20 K, the curve over the gain, the affordable gain), the
    compensated feedback; then every scenario with every registered strategy
    (strategies.py) on the detailed nonlinear plant.

    Parameters
    ----------
    vehicle : Vehicle
    gears : iterable of int, optional
        Default: every gear.
    progress : callable, optional
        Called with a short label after each gear and each scenario.
    jobs : int, optional
        Processes to use (default: the machine's cores); results are identical.
    executor : Executor, optional
        Where to run the gear analyses and the scenarios instead (``jobs`` is then
        ignored): e.g. a command's :func:`~ajcli.executor.shared_pool`, whose workers
        later batches reuse.
    while_gears : callable, optional
        Called once, when every gear's analysis is handed to the executor (:meth:`Executor.submit`)
        and before any has returned: what it hands to the same executor runs after the gears and
        before the scenarios (which wait for every gear), e.g. ``ajcli design``'s robustness
        section (robust.queue).
    traces : bool
        Keep the simulated traces (the reports' plots); False: ``traces`` is empty, for a caller that
        needs only the numbers (``ajcli design --format json``: the workers do not send back the
        scenarios' traces, 3.9 MB each for the sedan, at the very end of the design).
    structures : dict of int to GearStructure, optional
        Gears' structures already computed (:func:`gear_structure` of ``vehicle``; ``ajcli design`` has them
        from the process that draws its robustness samples): not computed again.

    Returns
    -------
    DesignResult
        The vehicle, a GearDesign per chosen gear (ascending: its analysis, control and
        the metrics of every scenario and strategy) and the simulated traces per scenario;
        ``to_dict()`` is results.json's content.

    Raises
    ------
    DesignError
        If a gear does not exist, or a gear or load change cannot be designed (the message
        says which gear, scenario and strategy).
    """
    chosen = select_gears(vehicle, gears)
    k = vehicle.controller.feedback_gain
    with contextlib.ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(shared_pool(jobs))
        jobs = [(vehicle, g) if structures is None or g not in structures else (vehicle, g, structures[g])
                for g in chosen]
        if while_gears is None:
            results = executor.map(_analyse_gear, jobs)
        else:
            # every gear handed over before while_gears's tasks (map's window of 2 x workers + 2 would hold the
            # last gears back behind them, and the scenarios, which wait for every gear, behind those)
            waits = [executor.submit(_analyse_gear, job) for job in jobs]
            while_gears()
            results = (wait() for wait in waits)
        analysed = []
        for g, result in zip(chosen, results):
            analysed.append(result)
            if progress:
                progress(f"gear {g}")
        models = {c.structure.gear: c.structure.three_mass for c, _, _ in analysed}
        cases = tuple(Case(g, s, vehicle.ecu.measurement_dead_time, vehicle.ecu.actuator_dead_time, k)
                      for g in chosen for s in strategies.names())
        kept, metrics, comfort = {}, {g: {} for g in chosen}, {g: {} for g in chosen}
        work = [(vehicle, cases, scenario, models, traces) for scenario in vehicle.scenarios]
        for scenario, (trace, by_case, comfort_by_case) in zip(vehicle.scenarios,
                                                               executor.map(_simulate_scenario, work)):
            if trace is not None:
                kept[scenario.name] = (cases, trace)
            for case, m, c in zip(cases, by_case, comfort_by_case):
                metrics[case.gear].setdefault(scenario.name, {})[case.strategy] = m
                comfort[case.gear].setdefault(scenario.name, {})[case.strategy] = c
            if progress:
                progress(f"scenario {scenario.name}")
    gears_out = []
    for c, comp, response in analysed:
        g = c.structure.gear
        ratings, recommendation = _verdicts(vehicle, c, comp, metrics[g], comfort[g])
        gears_out.append(GearDesign(c, comp, metrics[g], response, comfort[g], ratings, recommendation))
    return DesignResult(vehicle, tuple(gears_out), kept)
