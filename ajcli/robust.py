"""Monte Carlo over the uncertain plant: how likely the nominal design is to hold on a real car.

The feedforward and the controllers are designed once per gear on the nominal
file (the nominal three-mass models and dead times); every sample perturbs only
the plant that is simulated (ajcli.uncertainty). Each sample is its own batch
(gears x strategies per scenario); the samples of a task are simulated together, every
scenario at once (simulation.simulate_scenarios: their cases are lanes of the same kernel
calls, each lane with its own plant), which gives every sample the rows it has alone, bit for
bit. So its result does not depend on how samples are grouped into tasks or where
the tasks run: the same seed gives byte-identical files for any ``--jobs`` and any
scheduler.

Per gear, strategy and scenario the summary gives the probability of instability
with its Wilson 95 % interval, 5/50/95 % percentiles of every metric over the
stable samples, the worst sample, and the rank correlation (Spearman) of every
parameter with the oscillation and with instability.
"""

from __future__ import annotations

import contextlib
import math
import statistics
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from . import strategies as registry
from .errors import DesignError
from .executor import Executor, open_executor
from .metrics import METRIC_NAMES
from .pipeline import DesignResult, select_gears
from .reduction import ThreeMassModel
from .reversal import REVERSAL_NAMES
from .simulation import PLANT_LANES, Case, batch_metrics, load_compiled, simulate_scenarios
from .structure import gear_structure
from .tables import csv_cell
from .uncertainty import DEFAULT_SEED, DEFAULT_UNCERTAINTY, Draws, Uncertainty, draw, parameters, perturbed
from .vehicle import Scenario, Vehicle

__all__ = ["RobustResult", "CaseSummary", "robust", "run_one_sample", "run_samples", "wilson_interval",
           "rank_correlation", "average_ranks", "nominal_rows", "DEFAULT_STRATEGIES", "DEFAULT_SEED", "TASK_SECONDS",
           "PERCENTILES", "VALUE_METRICS", "csv_header",
           "make_plan", "one_sample", "queue", "significant_correlation", "DRIVER_LEVEL"]

DEFAULT_STRATEGIES = ("p_feedback", "compensated")
#: A task holds enough samples to take about this long (s): Dask's overhead stays small.
TASK_SECONDS = 0.5
#: A sample costs about this many times less CPU when its cases share the kernel's calls with other samples' (a
#: task's samples, :func:`run_samples`) than alone (the timed nominal sample); measured: sedan 0.173 -> 0.049 s.
#: Only the task sizes depend on it, not the results.
GROUPED_SPEEDUP = 3.5
PERCENTILES = (5, 50, 95)
#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054
#: Family-wise level at which a parameter is named as a driver: the chance that any of the parameters is named
#: although none has an effect (the metric independent of every parameter) is at most this.
DRIVER_LEVEL = 0.05
#: Metrics summarised by percentiles: every load-change metric but the stable flag, and the reversal
#: metrics (reversal.py; null for a sample whose load change crosses no lash).
VALUE_METRICS = tuple(m for m in METRIC_NAMES if m != "stable") + REVERSAL_NAMES


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default).

    Parameters
    ----------
    successes : int
        Counted events (unstable samples).
    trials : int
        Samples.
    z : float
        The normal quantile of the interval (1.96 for 95 %).

    Returns
    -------
    tuple of float
        The interval's ends, within [0, 1] and around the observed proportion; (0, 1) for no trials.
    """
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z / denominator * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    # exact ends where rounding could put them a hair beyond the observed proportion
    lo = 0.0 if successes == 0 else max(0.0, min(p, centre - half))
    hi = 1.0 if successes == trials else min(1.0, max(p, centre + half))
    return lo, hi


def average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks of the finite values ``x``, ties given the mean of their ranks (scipy.stats.rankdata's
    ``average``, with the same arithmetic)."""
    order = np.argsort(x, kind="stable")
    ordered = x[order]
    first = np.concatenate(([True], ordered[1:] != ordered[:-1]))    # a new value starts here
    starts = np.flatnonzero(first)
    ends = np.append(starts[1:], x.size)                           # one past each run of ties
    ranks = np.empty(x.size)
    ranks[order] = (0.5 * (starts + ends + 1))[np.cumsum(first) - 1]
    return ranks


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman's rank correlation of finite ``x`` and ``y`` (ties averaged).

    Parameters
    ----------
    x, y : numpy.ndarray
        Paired finite values.

    Returns
    -------
    float or None
        rho in [-1, 1]; None when either side is constant or has fewer than 3 values.
    """

    return _correlation(_centred_ranks(x), _centred_ranks(y))


def _centred_ranks(x: np.ndarray) -> np.ndarray | None:
    """``average_ranks(x)`` minus their mean (None for fewer than 3 values): one side of :func:`rank_correlation`,
    computed once where a side is shared (a parameter's draws, by every gear, strategy and scenario)."""
    if x.size < 3:
        return None
    r = average_ranks(x)
    return r - r.mean()


def _correlation(rx: np.ndarray | None, ry: np.ndarray | None) -> float | None:
    if rx is None or ry is None:
        return None
    norm = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return float(rx @ ry) / norm if norm > 0 else None


def significant_correlation(values: int, parameters: int, level: float = DRIVER_LEVEL) -> float | None:
    """The |rank correlation| beyond which a parameter is named as a driver.

    Under independence Spearman's rho of ``values`` pairs has mean 0 and variance 1 / (values - 1)
    exactly, and is close to normal; with Bonferroni's correction over ``parameters`` parameters the
    chance that any of them passes by chance is at most ``level``. At 16 samples and 26 parameters
    the threshold is 0.80, at 100 samples 0.31: the largest of 26 chance correlations at 16 samples
    has a median of 0.56 (simulated), so naming the largest one would often name chance.

    Parameters
    ----------
    values : int
        Pairs the correlation is computed from (the stable samples for the oscillation).
    parameters : int
        Parameters tested together (every sampled one).
    level : float
        Family-wise significance level.

    Returns
    -------
    float or None
        The threshold (above 1 where nothing can be significant), None for fewer than 3 values.
    """
    if values < 3 or parameters < 1:
        return None
    return statistics.NormalDist().inv_cdf(1.0 - level / (2 * parameters)) / math.sqrt(values - 1)


@dataclass(frozen=True)
class _Plan:
    """What a worker needs: the nominal vehicle, its design models and the cases of a sample."""

    vehicle: Vehicle
    models: dict[int, ThreeMassModel]
    cases: tuple[Case, ...]
    scenarios: tuple[Scenario, ...]


def _metric_row(m) -> list[float]:
    return [float(bool(m.stable))] + [math.nan if getattr(m, k) is None else float(getattr(m, k))
                                      for k in VALUE_METRICS]


def run_one_sample(plan: _Plan, values: dict[str, float]) -> np.ndarray:
    """Metrics of one sample: (scenarios x cases, 1 + metrics), stable as 0/1, None as NaN.

    The plant is the perturbed vehicle; the controllers see the nominal models and
    the nominal dead times (``design_*`` of each case).

    Parameters
    ----------
    plan : the result of :func:`make_plan`
        The nominal vehicle, its design models, the cases and the scenarios.
    values : dict of str to float
        The sample: parameter name (:func:`ajcli.uncertainty.parameters`) to its factor or
        offset, as ``Draws.row`` gives it; ``{}`` is the nominal plant.

    Returns
    -------
    numpy.ndarray
        Shape (scenarios x cases, 1 + len(VALUE_METRICS)), scenario-major: column 0 is
        ``stable`` as 1.0/0.0, then the metrics of VALUE_METRICS in their order, NaN where
        a metric is None.
    """
    return run_samples(plan, [values])[0]


def run_samples(plan: _Plan, samples: list[dict[str, float]]) -> list[np.ndarray]:
    """:func:`run_one_sample` of each of ``samples``, their plants and the plan's scenarios simulated together
    (simulation.simulate_scenarios: the same rows, bit for bit, as each sample alone).

    Parameters
    ----------
    plan : the result of :func:`make_plan`
    samples : list of dict of str to float
        The samples, each as :func:`run_one_sample` takes it.

    Returns
    -------
    list of numpy.ndarray
        One array per sample, in the order of ``samples``, each as :func:`run_one_sample` returns it.
    """
    plants = [perturbed(plan.vehicle, values) for values in samples]
    cases = [[Case(c.gear, c.strategy, p.ecu.measurement_dead_time, p.ecu.actuator_dead_time, c.gain,
                   c.measurement_dead_time, c.actuator_dead_time) for c in plan.cases] for p in plants]
    rows: list[list] = [[] for _ in plants]
    every = simulate_scenarios(plants, cases, plan.scenarios, plan.models, design_vehicle=plan.vehicle)
    for scenario, traces in zip(plan.scenarios, every):
        for out, plant, trace in zip(rows, plants, traces):
            out += [_metric_row(m) for m in batch_metrics(plant, scenario, trace)]
    return [np.array(r) for r in rows]


def _run_chunk(job: tuple[_Plan, tuple[tuple[int, dict[str, float]], ...]]) -> list[tuple[int, np.ndarray]]:
    """A task: several samples, simulated together."""
    plan, samples = job
    return list(zip((index for index, _ in samples), run_samples(plan, [values for _, values in samples])))


@dataclass(frozen=True)
class CaseSummary:
    """The Monte Carlo summary of one gear, strategy and scenario."""

    gear: int
    strategy: str
    scenario: str
    samples: int
    unstable: int
    interval: tuple[float, float]
    nominal: dict[str, float | bool | None]
    percentiles: dict[str, dict[str, float] | None]
    worst: dict
    sensitivity: dict[str, dict[str, float | None]]
    #: Per target, :func:`significant_correlation` of its number of values (None: fewer than 3).
    significance: dict[str, float | None]

    @property
    def probability(self) -> float:
        return self.unstable / self.samples

    def driver(self, target: str) -> tuple[str, float] | None:
        """The parameter with the largest |rank correlation| with ``target`` (oscillation or instability), if
        it is significant (beyond ``significance[target]``), with its correlation; else None."""
        threshold = self.significance[target]
        ranked = [(name, rho) for name, rho in self.sensitivity[target].items() if rho is not None]
        if threshold is None or not ranked:
            return None
        name, rho = max(ranked, key=lambda item: (abs(item[1]), item[0]))
        return (name, rho) if abs(rho) > threshold else None

    def to_dict(self) -> dict:
        return {"gear": self.gear, "strategy": self.strategy, "scenario": self.scenario,
                "samples": self.samples, "unstable": self.unstable, "instability_probability": self.probability,
                "confidence_interval_95": list(self.interval), "nominal": self.nominal,
                "percentiles": self.percentiles, "worst": self.worst, "sensitivity": self.sensitivity,
                "significant_correlation": self.significance}


@dataclass(frozen=True)
class RobustResult:
    """Everything ``ajcli robust`` reports (robust.json), without the per-sample rows."""

    vehicle: Vehicle
    uncertainty: Uncertainty
    draws: Draws
    seed: int
    summaries: tuple[CaseSummary, ...]

    @property
    def samples(self) -> int:
        return int(self.draws.values.shape[0])

    @property
    def crosses_lash(self) -> bool:
        """Whether some summarised case crosses a lash (its impact speed has percentiles)."""
        return any(s.percentiles["impact_speed"] for s in self.summaries)

    def to_dict(self) -> dict:
        """robust.json, format 1."""
        from .jsonout import envelope
        return envelope(self.vehicle, samples=self.samples, seed=self.seed,
                        uncertainty={**self.uncertainty.to_dict(),
                                     "parameters": [p.to_dict() for p in self.draws.parameters]},
                        truncated={"samples": self.draws.truncated_samples,
                                   "by_parameter": self.draws.truncated_by_parameter()},
                        results=[s.to_dict() for s in self.summaries])


def csv_header(draws: Draws) -> list[str]:
    """Columns of robust.csv: the case, its metrics, the sample's parameters."""
    return ["sample", "gear", "strategy", "scenario", "stable"] + list(VALUE_METRICS) + [p.name for p in draws.parameters]


#: The value metrics that are not real numbers (the metrics array holds every metric as a float).
_VALUE_TYPES = {"settled": bool, "lash_crossings": int}


def _csv_lines(index: int, metrics: np.ndarray, labels: list[tuple[int, str, str]], params: list[str]) -> str:
    types = [_VALUE_TYPES.get(name, float) for name in VALUE_METRICS]
    out = []
    for (gear, strategy, scenario), row in zip(labels, metrics):
        cells = ["" if math.isnan(v) else csv_cell(kind(v)) for kind, v in zip(types, row[1:])]
        out.append(",".join([str(index), str(gear), strategy, scenario, csv_cell(bool(row[0]))] + cells + params))
    return "\n".join(out) + "\n"


def _select_scenarios(vehicle: Vehicle, names: Iterable[str] | None) -> tuple[Scenario, ...]:
    if not names:
        return vehicle.scenarios
    known = {s.name: s for s in vehicle.scenarios}
    for name in names:
        if name not in known:
            raise DesignError(f"no scenario {name!r} in {vehicle.source or vehicle.name}; "
                              f"it has {', '.join(known)}")
    return tuple(known[n] for n in dict.fromkeys(names))


def _select_strategies(names: Iterable[str] | None) -> tuple[str, ...]:
    chosen = tuple(dict.fromkeys(names)) if names else DEFAULT_STRATEGIES
    for name in chosen:
        if name not in registry.names():
            raise DesignError(f"unknown strategy {name!r}; one of {', '.join(registry.names())}")
    return chosen


def make_plan(vehicle: Vehicle, gears: Iterable[int] | None = None, strategies: Iterable[str] | None = None,
              scenarios: Iterable[str] | None = None, structures: dict | None = None) -> _Plan:
    """The nominal design (three-mass model per gear) and the cases every sample simulates.

    Parameters
    ----------
    vehicle : Vehicle
        The nominal file.
    gears, strategies, scenarios : iterable, optional
        As for :func:`robust`: default every gear, ``p_feedback`` and ``compensated``,
        every scenario of the file.
    structures : dict of int to GearStructure, optional
        Gears' :func:`~ajcli.structure.gear_structure` of ``vehicle`` already computed (not again).

    Returns
    -------
    _Plan
        A frozen plan (vehicle, models, cases, scenarios) that :func:`run_samples` and the
        workers take; it pickles.

    Raises
    ------
    DesignError
        For an unknown gear, strategy or scenario.
    """
    chosen = select_gears(vehicle, gears)
    ecu, k = vehicle.ecu, vehicle.controller.feedback_gain
    known = structures or {}
    models = {g: (known[g] if g in known else gear_structure(vehicle, g)).three_mass for g in chosen}
    cases = tuple(Case(g, s, ecu.measurement_dead_time, ecu.actuator_dead_time, k)
                  for g in chosen for s in _select_strategies(strategies))
    return _Plan(vehicle, models, cases, _select_scenarios(vehicle, scenarios))


def nominal_rows(plan: _Plan, design: DesignResult | None) -> np.ndarray | None:
    """The nominal sample's rows (as :func:`run_one_sample` gives them) from ``design``'s metrics, or
    None when ``design`` is None, of another vehicle or lacks one of the plan's load changes.

    A design simulates the same cases on the same plant with the same design models, and each
    case's arithmetic does not depend on the batch it runs in: the rows are bit-identical to
    simulating the nominal sample again (tested on the bundled vehicles).

    Parameters
    ----------
    plan : the result of :func:`make_plan`
    design : DesignResult or None
        A design (:func:`ajcli.pipeline.design`), or None.

    Returns
    -------
    numpy.ndarray or None
        As :func:`run_one_sample` returns it for ``{}``, or None.
    """
    if design is None or design.vehicle != plan.vehicle:
        return None
    by_gear = {g.structure.gear: g.scenarios for g in design.gears}
    try:
        return np.array([_metric_row(by_gear[c.gear][sc.name][c.strategy])
                         for sc in plan.scenarios for c in plan.cases])
    except KeyError:
        return None


def _labels(plan: _Plan) -> list[tuple[int, str, str]]:
    return [(c.gear, c.strategy, sc.name) for sc in plan.scenarios for c in plan.cases]


def robust(vehicle: Vehicle, samples: int, seed: int = DEFAULT_SEED, gears: Iterable[int] | None = None,
           strategies: Iterable[str] | None = None, scenarios: Iterable[str] | None = None,
           jobs: int | None = None, scheduler: str | None = None, csv_out: TextIO | None = None,
           progress: Callable[[int], None] | None = None, executor: Executor | None = None,
           design: DesignResult | None = None, draws: Draws | None = None) -> RobustResult:
    """Monte Carlo of the nominal design over the vehicle's ``[uncertainty]``.

    Parameters
    ----------
    vehicle : Vehicle
        Its ``uncertainty`` (the defaults when None) says what is sampled.
    samples : int
        Number of samples (>= 1).
    seed : int
        Seed of the scrambled Sobol sequence or Latin hypercube.
    gears, strategies, scenarios : iterable, optional
        Default: every gear, ``p_feedback`` and ``compensated``, every scenario.
    jobs : int, optional
        Local processes (default: the cores); ignored with ``scheduler``.
    scheduler : str, optional
        ``local[:N]`` or ``tcp://HOST:PORT`` (ajcli.executor).
    csv_out : text file, optional
        Receives robust.csv (header, then rows as samples finish, in sample order).
    progress : callable, optional
        Called with the number of samples finished after each task.
    executor : Executor, optional
        An open executor to run the samples on (``jobs`` and ``scheduler`` are then
        ignored), e.g. ``ajcli design``'s :func:`~ajcli.executor.shared_pool`.
    design : DesignResult, optional
        The design of ``vehicle`` (:func:`ajcli.pipeline.design`), whose load changes are
        the nominal sample where it has them all (:func:`nominal_rows`); otherwise the
        nominal sample is simulated.
    draws : Draws, optional
        ``uncertainty.draw(vehicle, uncertainty, samples, seed)`` if already drawn (``ajcli
        design`` draws them in another process while it starts, :class:`~ajcli.executor.Prefetch`);
        ValueError if they are not ``samples`` draws of the vehicle's uncertain parameters.

    Returns
    -------
    RobustResult
    """
    if samples < 1:
        raise DesignError(f"the number of samples must be at least 1, got {samples}")
    plan = make_plan(vehicle, gears, strategies, scenarios)
    uncertainty = vehicle.uncertainty or DEFAULT_UNCERTAINTY
    draws = _checked_draws(vehicle, uncertainty, samples, seed, draws)
    labels = _labels(plan)
    with contextlib.ExitStack() as stack:
        # a cluster first, so that an unreachable one fails fast; local processes after the timed
        # nominal run: only if the work pays for them, forked from a process that has run a sample
        if executor is None and scheduler:
            executor = stack.enter_context(open_executor(scheduler=scheduler))
        per_sample, nominal = None, nominal_rows(plan, design)
        if nominal is None:
            started = time.perf_counter()
            nominal = run_one_sample(plan, {})
            per_sample = max(time.perf_counter() - started, 1e-3)
        work = None if per_sample is None else per_sample * samples
        if executor is None:
            if samples > 1:          # the tasks' per-lane kernel: loaded here, not again in each forked worker
                load_compiled()
            executor = stack.enter_context(open_executor(jobs, work=work))
        if csv_out is not None:
            csv_out.write(",".join(csv_header(draws)) + "\n")
        results = np.empty((samples,) + nominal.shape)
        size = _task_size(per_sample, len(plan.cases), samples, executor.workers)
        for chunk in executor.map(_run_chunk, _tasks(plan, draws, size), work):
            for index, metrics in chunk:
                results[index] = metrics
                if csv_out is not None:
                    csv_out.write(_csv_lines(index, metrics, labels,
                                             [repr(float(v)) for v in draws.values[index]]))
            if progress:
                progress(len(chunk))
    return _result(vehicle, uncertainty, draws, seed, labels, nominal, results)


def _result(vehicle: Vehicle, uncertainty: Uncertainty, draws: Draws, seed: int, labels: list, nominal: np.ndarray,
            results: np.ndarray) -> RobustResult:
    ranks = [_centred_ranks(draws.values[:, i]) for i in range(len(draws.parameters))]
    percentiles = _percentiles(results)
    summaries = tuple(_summary(label, nominal[j], results[:, j], draws, ranks, percentiles[j])
                      for j, label in enumerate(labels))
    return RobustResult(vehicle, uncertainty, draws, seed, summaries)


def _percentiles(results: np.ndarray) -> list[dict[str, dict[str, float] | None]]:
    """Per case (``results[:, j]``, samples x (stable, metrics)), PERCENTILES of every metric over its
    stable samples with a finite value (None where there is none), as :func:`_summary` reports them.

    Every metric of every case that is finite on all samples, all stable (most of them), takes one
    ``np.percentile`` call along the samples, which does for each column what it does for the column
    alone (bit for bit, tested); the others are taken one by one.
    """
    values = results[:, :, 1:]
    usable = (results[:, :, :1] > 0.5) & np.isfinite(values)
    whole = usable.all(axis=0)                                    # (cases, metrics)
    found: dict[tuple[int, int], np.ndarray] = {}
    if whole.any():
        together = np.percentile(values[:, whole], PERCENTILES, axis=0)
        found.update(zip(zip(*np.nonzero(whole)), together.T))
    for j, m in zip(*np.nonzero(~whole & usable.any(axis=0))):
        found[j, m] = np.percentile(values[usable[:, j, m], j, m], PERCENTILES)
    return [{name: ({f"p{q}": float(v) for q, v in zip(PERCENTILES, found[j, m])} if (j, m) in found else None)
             for m, name in enumerate(VALUE_METRICS)} for j in range(results.shape[1])]


def queue(vehicle: Vehicle, samples: int, executor: Executor, seed: int = DEFAULT_SEED,
          gears: Iterable[int] | None = None, strategies: Iterable[str] | None = None,
          scenarios: Iterable[str] | None = None, draws: Draws | None = None,
          structures: dict | None = None) -> Callable[[DesignResult | None], RobustResult]:
    """:func:`robust` with its samples handed to ``executor`` now (:meth:`Executor.submit`, one task per
    worker's share, as :func:`robust` cuts them for a given design); the returned function takes the
    design of ``vehicle`` (its load changes are the nominal sample, :func:`nominal_rows`; without them
    the nominal sample is simulated here), waits for the samples and returns what :func:`robust` returns.

    For ``ajcli design``: queued while the workers analyse the gears, the samples run before the
    scenarios, so no worker waits for the design's last gear or scenario before its robustness task.

    Parameters
    ----------
    vehicle, samples, seed, gears, strategies, scenarios, draws
        As for :func:`robust`.
    executor : Executor
        An open executor; the tasks are submitted to it before this returns.
    structures : dict of int to GearStructure, optional
        Gears' :func:`~ajcli.structure.gear_structure` of ``vehicle`` already computed (their three-mass
        models are the plan's).

    Returns
    -------
    callable
        ``finish(design)``: takes the DesignResult of ``vehicle`` or None, waits for the
        queued samples and returns the :class:`RobustResult` that :func:`robust` returns.

    Raises
    ------
    DesignError
        If ``samples`` < 1, or for an unknown gear, strategy or scenario.
    """
    if samples < 1:
        raise DesignError(f"the number of samples must be at least 1, got {samples}")
    plan = make_plan(vehicle, gears, strategies, scenarios, structures)
    uncertainty = vehicle.uncertainty or DEFAULT_UNCERTAINTY
    draws = _checked_draws(vehicle, uncertainty, samples, seed, draws)
    size = _task_size(None, len(plan.cases), samples, executor.workers)
    pending = [executor.submit(_run_chunk, task) for task in _tasks(plan, draws, size)]

    def finish(design: DesignResult | None) -> RobustResult:
        nominal = nominal_rows(plan, design)
        if nominal is None:
            nominal = run_one_sample(plan, {})
        results = np.empty((samples,) + nominal.shape)
        for wait in pending:
            for index, metrics in wait():
                results[index] = metrics
        return _result(vehicle, uncertainty, draws, seed, _labels(plan), nominal, results)
    return finish


def _checked_draws(vehicle: Vehicle, uncertainty: Uncertainty, samples: int, seed: int,
                   draws: Draws | None) -> Draws:
    """``draws``, or drawn when None; ValueError if they are not ``samples`` draws of the vehicle's parameters."""
    if draws is None:
        return draw(vehicle, uncertainty, samples, seed)
    count = len(parameters(vehicle, uncertainty))
    if draws.values.shape != (samples, count):
        raise ValueError(f"robust: {draws.values.shape[0]} draws of {draws.values.shape[1]} parameters given "
                         f"for {samples} samples of {count}")
    return draws


def _task_size(per_sample: float | None, cases: int, samples: int, workers: int) -> int:
    """Samples per task: about TASK_SECONDS of work, whole kernel calls, at most an equal share per worker.

    ``per_sample`` is the nominal sample's time alone (None: not timed, the share per worker). A task's samples
    share the kernel's calls (PLANT_LANES lanes of ``cases`` per sample), where each costs about
    1 / GROUPED_SPEEDUP of its time alone; the size is rounded up to fill the calls' lanes.
    """
    share = max(1, math.ceil(samples / workers))
    if per_sample is None:
        return share
    per_call = max(1, math.ceil(PLANT_LANES / cases))
    size = math.ceil(TASK_SECONDS * GROUPED_SPEEDUP / per_sample / per_call) * per_call
    return min(max(size, per_call), share)


def _tasks(plan: _Plan, draws: Draws, size: int) -> Iterator[tuple[_Plan, tuple]]:
    n = draws.values.shape[0]
    for start in range(0, n, size):
        yield plan, tuple((i, draws.row(i)) for i in range(start, min(start + size, n)))


def _metric_dict(row: np.ndarray) -> dict[str, float | int | bool | None]:
    out: dict[str, float | int | bool | None] = {"stable": bool(row[0])}
    # settled a boolean and lash_crossings a count, as in results.json (they were 1.0 / 0.0 and 2.0)
    out.update({k: None if math.isnan(v) else _VALUE_TYPES.get(k, float)(v) for k, v in zip(VALUE_METRICS, row[1:])})
    return out


def _summary(label: tuple[int, str, str], nominal: np.ndarray, rows: np.ndarray, draws: Draws,
             ranks: list[np.ndarray | None], percentiles: dict | None = None) -> CaseSummary:
    """``ranks``: the centred ranks of every parameter's draws (shared by every case's summary);
    ``percentiles``: the case's :func:`_percentiles` if computed with the other cases' (else here)."""
    gear, strategy, scenario = label
    stable = rows[:, 0] > 0.5
    unstable = int(np.count_nonzero(~stable))
    if percentiles is None:
        percentiles = _percentiles(rows[:, None])[0]
    oscillation = rows[:, 1 + VALUE_METRICS.index("oscillation")]
    if unstable:
        worst = int(np.argmax(~stable))           # the first unstable sample
    else:
        worst = int(np.nanargmax(oscillation)) if np.isfinite(oscillation).any() else 0
    finite = stable & np.isfinite(oscillation)
    every = bool(finite.all())
    by_oscillation, by_instability = _centred_ranks(oscillation[finite]), _centred_ranks((~stable).astype(float))
    sensitivity = {
        "oscillation": {p.name: _correlation(ranks[i] if every else _centred_ranks(draws.values[finite, i]),
                                             by_oscillation) for i, p in enumerate(draws.parameters)},
        "instability": {p.name: _correlation(ranks[i], by_instability) for i, p in enumerate(draws.parameters)},
    }
    count = len(draws.parameters)
    significance = {"oscillation": significant_correlation(int(np.count_nonzero(finite)), count),
                    "instability": significant_correlation(rows.shape[0], count)}
    return CaseSummary(gear, strategy, scenario, rows.shape[0], unstable, wilson_interval(unstable, rows.shape[0]),
                       _metric_dict(nominal), percentiles,
                       {"sample": worst, **_metric_dict(rows[worst]), "parameters": draws.row(worst)}, sensitivity,
                       significance)


def one_sample(vehicle: Vehicle, samples: int, index: int, seed: int = DEFAULT_SEED,
               gears: Iterable[int] | None = None, strategies: Iterable[str] | None = None,
               scenarios: Iterable[str] | None = None) -> tuple[dict[str, float], list[dict]]:
    """Sample ``index`` of a run of ``samples`` alone: its parameters and its metrics per case.

    Parameters
    ----------
    vehicle : Vehicle
    samples : int
        The run's number of samples (the draws depend on it).
    index : int
        The sample, 0 to ``samples - 1``.
    seed, gears, strategies, scenarios
        As for :func:`robust`.

    Returns
    -------
    tuple of (dict of str to float, list of dict)
        The sample's parameters, and per gear, strategy and scenario a dict with those
        three keys and the sample's metrics (None where a metric has no value).

    Raises
    ------
    DesignError
        If ``index`` is not a sample of the run, or for an unknown gear, strategy or scenario.
    """
    if not 0 <= index < samples:
        raise DesignError(f"sample {index} does not exist: a run of {samples} samples has 0 to {samples - 1}")
    plan = make_plan(vehicle, gears, strategies, scenarios)
    draws = draw(vehicle, vehicle.uncertainty or DEFAULT_UNCERTAINTY, samples, seed)
    values = draws.row(index)
    metrics = run_one_sample(plan, values)
    return values, [{"gear": g, "strategy": s, "scenario": sc, **_metric_dict(m)}
                    for (g, s, sc), m in zip(_labels(plan), metrics)]
