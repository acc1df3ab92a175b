"""Closed-loop load-change simulation on the detailed nonlinear plant, batched over cases.

Each case is a gear, a strategy, the plant's two dead times and a gain; all cases
of one vehicle and scenario advance together as arrays. Per ECU sample T0:

- the ECU computes the EM command from the measurement ``y(t_k - tau_ms)``,
  recorded exactly at that instant (no rounding to samples);
- the plant integrates over the sample with the ICE torque held and the EM
  torque switching at ``t_j + tau_act`` inside the interval. Each interval is cut
  at the case's switching and measurement instants and integrated with an
  exponential Runge-Kutta scheme of order 2 (ETD2): the linear chain is
  propagated exactly by matrix exponentials, the nonlinear parts (damper
  characteristic, friction, lash, road load) explicitly. On a linear plant
  without road load the result is the exact solution.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numba import njit

from . import strategies
from .discretize import whole_and_fraction
from .bounds import MAX_SAMPLES, MIN_WINDOW
from .driveline import ROAD_STANDSTILL_SPEED, linear_driveline
from .errors import DesignError
from .metrics import LoadChangeMetrics, load_change_metrics_rows
from .modal import undamped_modes
from .plant import N_STATE, N_TWIST, Plant
from .reduction import ThreeMassModel
from .reversal import LashRecorder, contact_events, reversal_metrics
from .vehicle import EM_INDEX, Ecu, Scenario, Vehicle

__all__ = ["INITIAL_SPEED", "MAX_STEP", "CHUNK_CASES", "kernel_chunks", "Case", "Trace", "trace_metrics", "batch_metrics", "rate_limited", "simulate",
           "simulate_plants", "simulate_scenarios", "PLANT_LANES",
           "slowest_shuffle_period", "run_length", "window_start", "load_compiled"]

#: Vehicle speed when the load change starts (m/s).
INITIAL_SPEED = 10.0
#: Largest integration step (s); each sample is cut into at least this fine steps.
MAX_STEP = 0.5e-3
#: The step is also at most this over the case's highest stick frequency of a friction element
#: (Plant.stick_frequencies), which the scheme treats explicitly. Friction of 2 N m on the SUV's
#: gearbox (stick 3060 rad/s in 7th) rang in a numerical limit cycle at 0.5 ms (omega h = 1.5)
#: and not at 0.25 ms. Accuracy asks for less: 8 N m on an untuned van's gearbox (1470 rad/s in
#: 1st, its stick-slip in the jerk's peak) gave p_feedback's peak jerk 20 % low at omega h = 0.46
#: and 2 % at 0.25 (0.3 % at 0.12; oscillation and overshoot within 1e-3 at all three). Every
#: bundled and test vehicle keeps MAX_STEP (the SUV's damper friction: 207 rad/s).
STICK_STEP = 0.25
#: A scenario without ``duration`` runs this many periods of the slowest gear's first mode
#: after the nominal transition (at least MIN_RUN_LENGTH): enough turning points for the decay
#: fit of the stability verdict (metrics.py needs 5) in every gear. On the bundled sedan (slowest
#: shuffle 1.42 Hz) that is 3.2 s; letting `none` settle in 1st gear would take 12-14 s.
SHUFFLE_PERIODS = 4
#: Shortest default run (s).
MIN_RUN_LENGTH = 2.0


def slowest_shuffle_period(vehicle: Vehicle) -> float:
    """Period (s) of the lowest first mode (undamped) over all the vehicle's gears."""
    lowest = min(undamped_modes(linear_driveline(vehicle, g))[0][1] for g in vehicle.gears)
    return 2.0 * np.pi / float(np.sqrt(lowest))


def run_length(vehicle: Vehicle, scenario: Scenario) -> float:
    """Simulated time (s) of ``scenario``: its ``duration``, or the default rule.

    The default is ``start + transition_time + SHUFFLE_PERIODS`` periods of the slowest
    gear's first mode, rounded up to 0.1 s, at least MIN_RUN_LENGTH and at most
    bounds.MAX_SAMPLES samples: the same for every gear of the vehicle, so a run does
    not depend on which gears are simulated.
    """
    if scenario.duration is not None:
        return scenario.duration
    raw = scenario.start + vehicle.controller.transition_time + SHUFFLE_PERIODS * slowest_shuffle_period(vehicle)
    longest = MAX_SAMPLES * vehicle.ecu.sample_time
    return min(max(MIN_RUN_LENGTH, float(np.ceil(raw * 10.0 - 1e-9)) / 10.0), longest)


@dataclass(frozen=True)
class Case:
    """One simulated load change.

    ``strategy`` is the name of a registered strategy (strategies.py); dead times
    are in s, ``gain`` in N m s/rad. ``design_*_dead_time`` are the dead times the compensator is designed for
    (default: the plant's, i.e. a matched design).
    """

    gear: int
    strategy: str
    measurement_dead_time: float
    actuator_dead_time: float
    gain: float
    design_measurement_dead_time: float | None = None
    design_actuator_dead_time: float | None = None

    def __post_init__(self):
        strategies.get(self.strategy)              # a ValueError naming the registered ones

    def design_ecu(self, sample_time: float) -> Ecu:
        tau_ms = self.measurement_dead_time if self.design_measurement_dead_time is None \
            else self.design_measurement_dead_time
        tau_act = self.actuator_dead_time if self.design_actuator_dead_time is None \
            else self.design_actuator_dead_time
        return Ecu(sample_time, tau_ms, tau_act)


#: Cases per work item of the kernel: its lanes pay off up to a few dozen cases of a group, the
#: traces of an item stay small (about 160 KB per case), and a sweep of a few hundred cases
#: still makes enough items to keep every worker busy.
CHUNK_CASES = 32


def kernel_chunks(cases: Sequence[Case], sample_time: float, size: int = CHUNK_CASES) -> list[tuple[Case, ...]]:
    """``cases`` cut into work items of at most ``size`` cases, sized for the kernel.

    An item never mixes gears (which share no matrix exponentials), nor cases with and
    without a fractional part in either dead time (which have different sub-step counts:
    :func:`simulate` would run them as separate batches, each case with its own count;
    before it did, such items gave up to 2e-3 relative in ``oscillation`` between
    `--gear 2` and the full SUV sweep). Within one kind the cases that share the fractional parts of their dead
    times (one group of the kernel, the same matrix exponentials) are next to each
    other, and a kind's cases are spread evenly over its items (no item of 1 case
    beside full ones). The items do not depend on the number of workers, so neither
    do the results; within a kind, a case's bits do not depend on the other cases of
    its item either (each case's kernel form starts from its own history, not the padded one,
    strategies.CompensatedBatch.tapped_form). The order of the cases changes: key the
    results by case.
    """
    def group(case: Case) -> tuple:
        return (case.gear, whole_and_fraction(case.measurement_dead_time, sample_time)[1],
                whole_and_fraction(case.actuator_dead_time, sample_time)[1])

    kinds: dict[tuple, list[Case]] = {}
    for case in sorted(cases, key=group):
        gear, mu_ms, mu_act = group(case)
        kinds.setdefault((gear, mu_ms > 0, mu_act > 0), []).append(case)
    items = []
    for members in kinds.values():
        count = -(-len(members) // size)
        bounds = [i * len(members) // count for i in range(count + 1)]
        items += [tuple(members[lo:hi]) for lo, hi in zip(bounds[:-1], bounds[1:])]
    return items


@dataclass(frozen=True)
class Trace:
    """Simulated signals of a batch, one row per case, one column per ECU sample.

    ``acceleration`` is the vehicle's (m/s^2), ``y`` = omega_em / i_g - omega_wheel,
    ``u_ice`` and ``u_em`` the torques acting at each sample instant,
    ``final_acceleration`` the rigid-body acceleration at the end,
    ``y_measured`` what the ECU read at each sample (y at t_k - tau_ms) and
    ``em_command`` what it commanded (acting from t_k + tau_act). ``energy``
    (only when asked for) holds the balance terms of :func:`simulate`.
    ``transition_time`` is each case's own planned transition (s, 0 for a step);
    ``window_start`` the start of the oscillation window (s), one per gear and scenario
    for every strategy (:func:`window_start`).
    """

    t: np.ndarray
    acceleration: np.ndarray
    y: np.ndarray
    u_ice: np.ndarray
    u_em: np.ndarray
    transition_time: np.ndarray
    window_start: np.ndarray
    final_acceleration: np.ndarray
    y_measured: np.ndarray
    em_command: np.ndarray
    energy: dict[str, np.ndarray] | None = field(default=None)
    #: With lash: its coupling's twist (rad) and torque (N m) per sample, its width (rad) and
    #: the contact events of every case (reversal.py).
    lash_twist: np.ndarray | None = None
    lash_torque: np.ndarray | None = None
    lash_width: float | None = None
    contacts: tuple | None = None

    @property
    def jerk(self) -> np.ndarray:
        """da/dt (m/s^3), per case."""
        return np.gradient(self.acceleration, self.t, axis=1)


def trace_metrics(vehicle: Vehicle, scenario: Scenario, trace: Trace, row: int) -> LoadChangeMetrics:
    """The load-change metrics of one simulated case (metrics.py, the lash's in reversal.py), in the shared
    window of its gear.

    Parameters
    ----------
    vehicle : Vehicle
        The file the case was designed on (its ECU, EM limit and rate limit).
    scenario : Scenario
        The simulated scenario.
    trace : Trace
        The simulation of a batch the case is part of.
    row : int
        The case's row in ``trace``.

    Returns
    -------
    LoadChangeMetrics
        With the reversal metrics (``impact_speed`` and so on) where ``trace`` recorded
        lash contacts, ``None`` in them otherwise.

    Raises
    ------
    DesignError
        If the window (after the longest transition of the gear, lengthened by the ICE
        rate limit) leaves less than MIN_WINDOW of the run to judge the response on.
    """
    return batch_metrics(vehicle, scenario, trace, [row])[0]


def batch_metrics(vehicle: Vehicle, scenario: Scenario, trace: Trace,
                  rows: Sequence[int] | None = None) -> list[LoadChangeMetrics]:
    """:func:`trace_metrics` of the cases ``rows`` of ``trace`` (default every case), in one compiled pass.

    Parameters
    ----------
    vehicle, scenario, trace
        As for :func:`trace_metrics`.
    rows : sequence of int, optional
        The rows of ``trace`` to judge, in the order wanted; default every row.

    Returns
    -------
    list of LoadChangeMetrics
        One per entry of ``rows``, each equal to ``trace_metrics(vehicle, scenario, trace, row)``.

    Raises
    ------
    DesignError
        As :func:`trace_metrics`, for the first row whose window is too short.
    """
    rows = list(range(trace.acceleration.shape[0])) if rows is None else list(rows)
    run = float(trace.t[-1])
    for row in rows:
        end = float(trace.window_start[row])
        if end + MIN_WINDOW > run + 1e-9:
            transition, rate = end - scenario.start, vehicle.controller.ice_torque_rate_limit
            why = f", lengthened to {transition:.4g} s by the ICE torque rate limit of {rate:g} N m/s," if rate else ""
            raise DesignError(f"the transition{why} ends at {end:.4g} s, too late for a run of {run:g} s "
                              f"(at least {MIN_WINDOW:g} s must follow it): lengthen the scenario's duration"
                              + (" or raise controller.ice_torque_rate_limit" if rate else ""))
    every = rows == list(range(trace.acceleration.shape[0]))

    def picked(a: np.ndarray) -> np.ndarray:
        return a if every else a[rows]

    metrics = load_change_metrics_rows(
        trace.t, picked(trace.acceleration), picked(trace.y), scenario.start,
        picked(trace.window_start) - scenario.start, picked(trace.final_acceleration), picked(trace.u_em),
        vehicle.controller.em_torque_limit)
    if trace.contacts is None:
        return metrics
    return [dataclasses.replace(m, **dataclasses.asdict(reversal_metrics(trace.contacts[row], scenario.start, run)))
            for m, row in zip(metrics, rows)]


def window_start(context: strategies.StrategyContext, gear: int) -> float:
    """Start (s) of the oscillation window of ``gear``: one window for every strategy.

    The scenario's start plus the longest transition any registered strategy plans
    in this gear (for the file's dead times and gain), at least the file's
    ``transition_time``: the feedforward's transition, lengthened where the ICE
    rate limit needs it, for the bundled strategies. It depends neither on which
    strategies nor on which dead times a batch simulates.

    Parameters
    ----------
    context : strategies.StrategyContext
        The design file (``context.design``), scenario, gear models and time grid.
    gear : int

    Returns
    -------
    float
        The window's start in s, on the scenario's time axis.
    """
    v = context.design
    longest = v.controller.transition_time
    for entry in strategies.strategies():
        case = Case(gear, entry.name, v.ecu.measurement_dead_time, v.ecu.actuator_dead_time,
                    v.controller.feedback_gain)
        longest = max(longest, entry.plan(context, case).transition_time)
    return context.scenario.start + longest


def load_compiled(per_lane: bool = True) -> None:
    """Load every compiled function a simulation calls (the kernel's two layouts, kernel.load_compiled; the
    feedforward's transition; the ICE rate limit; the metrics' pass) from numba's cache, with the argument types
    of the simulations' calls: about 0.08 s of CPU that each worker forked after this call no longer spends at
    its first load change. ``per_lane=False``: not the kernel's per-lane-plant layout (only Monte Carlo tasks
    run it; about 0.03 s)."""
    from . import kernel
    from .feedforward import transition

    kernel.load_compiled(per_lane)
    transition(np.zeros(2), 5, 1)
    rate_limited(np.zeros((1, 2)), 1.0, 1.0)
    load_change_metrics_rows(np.arange(3.0), np.zeros((1, 3)), np.zeros((1, 3)), 0.0, np.zeros(1), np.zeros(1),
                             np.zeros((1, 3)), 1.0)


def rate_limited(u: np.ndarray, rate: float | None, sample_time: float) -> np.ndarray:
    """The sequence ``u`` (rows = cases) with steps of at most ``rate * T0``."""
    if rate is None:
        return u
    out = np.array(u, dtype=float)
    if out.size:
        _limit_steps(out.reshape(-1, out.shape[-1]), rate * sample_time)
    return out


@njit(cache=True)
def _limit_steps(out: np.ndarray, step: float) -> None:
    """``out[:, k] = out[:, k-1] + clip(out[:, k] - out[:, k-1], -step, step)`` in place, sample after sample."""
    for i in range(out.shape[0]):
        for k in range(1, out.shape[1]):
            change = out[i, k] - out[i, k - 1]
            if change < -step:
                change = -step
            elif change > step:
                change = step
            out[i, k] = out[i, k - 1] + change


def _sub_steps(t0: float, tau_ms: np.ndarray, tau_act: np.ndarray, stick: np.ndarray, max_step: float) -> np.ndarray:
    """Sub-steps per sample of each case: at least one per piece of its cut interval (cut at its EM switch and its
    measurement instant), none longer than ``max_step`` nor than STICK_STEP over its stick frequency ``stick``
    (rad/s, 0 without friction: the explicitly treated stick spring of a friction element)."""
    cuts = np.array([int(whole_and_fraction(m, t0)[1] > 0) + int(whole_and_fraction(a, t0)[1] > 0)
                     for m, a in zip(tau_ms, tau_act)], dtype=int)
    longest = np.full(stick.shape, float(max_step))
    friction = stick > 0
    longest[friction] = np.minimum(max_step, STICK_STEP / stick[friction])
    return np.ceil(t0 / longest - 1e-9).astype(int) + cuts


def _step_schedule(t0: float, tau_ms: np.ndarray, tau_act: np.ndarray, steps: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per case, cut [0, T0] at the EM switching and the measurement instants into ``steps`` steps.

    Returns step lengths (N, steps), whether each step lies after the EM switch
    and whether the measurement is taken at its end.
    """
    n = tau_ms.size
    h = np.empty((n, steps))
    after_switch = np.zeros((n, steps), dtype=bool)
    record = np.zeros((n, steps), dtype=bool)
    for i in range(n):
        mu_act = whole_and_fraction(tau_act[i], t0)[1]
        mu_ms = whole_and_fraction(tau_ms[i], t0)[1]
        switch = mu_act * t0
        measure = (1.0 - mu_ms) * t0 if mu_ms > 0 else t0
        cuts = sorted({0.0, t0, measure} | ({switch} if mu_act > 0 else set()))
        lengths = np.diff(cuts)
        counts = np.ones(lengths.size, dtype=int)
        for _ in range(steps - lengths.size):
            counts[np.argmax(lengths / counts)] += 1
        j = 0
        for start, length, count in zip(cuts[:-1], lengths, counts):
            h[i, j:j + count] = length / count
            after_switch[i, j:j + count] = mu_act == 0 or start >= switch - 1e-15
            j += count
            if abs(start + length - measure) < 1e-15 * max(t0, 1.0) + 1e-18:
                record[i, j - 1] = True
    return h, after_switch, record


#: Sub-step propagators kept per process (5.4 KB each): the scenarios of one plant (a design, a
#: robustness sample) and the equal sub-steps of one interval share theirs.
PROPAGATOR_CACHE = 512


@functools.lru_cache(maxsize=PROPAGATOR_CACHE)
def _step_propagators(a: bytes, h: float) -> np.ndarray:
    """e^{A h}, h phi1(A h), h phi2(A h) (3, 15, 15) of the chain matrix A (its bytes), read-only."""
    eye = np.eye(N_STATE)
    aug = np.zeros((3 * N_STATE, 3 * N_STATE))
    aug[:N_STATE, :N_STATE] = np.frombuffer(a).reshape(N_STATE, N_STATE) * h
    aug[:N_STATE, N_STATE:2 * N_STATE] = eye
    aug[N_STATE:2 * N_STATE, 2 * N_STATE:] = eye
    big = scipy.linalg.expm(aug)
    out = np.stack([big[:N_STATE, :N_STATE], h * big[:N_STATE, N_STATE:2 * N_STATE], h * big[:N_STATE, 2 * N_STATE:]])
    out.flags.writeable = False
    return out


class _Propagators:
    """e^{A h}, h phi1(A h), h phi2(A h) of every case and step, applied as batched products.

    Cases that share gear and step schedule share their matrices; when there are
    few such groups (a sweep over whole-sample dead times), each group is one
    dense matrix product, which beats a product per case.
    """

    def __init__(self, plant: Plant, h: np.ndarray):
        keys = [(int(g), tuple(np.round(row, 15))) for g, row in zip(plant.gears, h)]
        unique = list(dict.fromkeys(keys))
        index = {k: i for i, k in enumerate(unique)}
        self.group = np.array([index[k] for k in keys])
        steps = h.shape[1]
        mats = np.empty((len(unique), steps, 3, N_STATE, N_STATE))
        for u, (gear, row) in enumerate(unique):
            a = np.ascontiguousarray(plant.a[keys.index((gear, row))], dtype=float).tobytes()
            for j, hj in enumerate(row):
                mats[u, j] = _step_propagators(a, float(hj))
        self.matrices, self.schedules = mats, [row for _, row in unique]
        self.grouped = len(unique) * 16 <= plant.size      # dense products pay off for large groups only
        if self.grouped:
            self.members = [np.nonzero(self.group == u)[0] for u in range(len(unique))]
            self.transposed = np.ascontiguousarray(np.swapaxes(mats, -1, -2))
        else:
            self.per_case = mats[self.group]          # (N, steps, 3, 15, 15)

    def apply(self, step: int, which: int, v: np.ndarray) -> np.ndarray:
        """Matrix ``which`` (0: e^{Ah}, 1: h phi1, 2: h phi2) of step ``step`` times each case's vector."""
        if not self.grouped:
            return np.matmul(self.per_case[:, step, which], v[..., None])[..., 0]
        out = np.empty_like(v)
        for u, rows in enumerate(self.members):
            out[rows] = v[rows] @ self.transposed[u, step, which]
        return out


def simulate(vehicle: Vehicle, cases: list[Case], scenario: Scenario,
             models: dict[int, ThreeMassModel], max_step: float = MAX_STEP,
             track_energy: bool = False, compiled: bool | None = None,
             design_vehicle: Vehicle | None = None) -> Trace:
    """Simulate every case of one scenario on the detailed nonlinear plant.

    Parameters
    ----------
    vehicle : Vehicle
    cases : list of Case
    scenario : Scenario
    models : dict
        The identified three-mass model of every gear in ``cases`` (the
        controllers' design model).
    max_step : float
        Largest integration step (s); halve it to check convergence. With friction
        on a stiff coupling the step is also at most STICK_STEP over its stick frequency.
    track_energy : bool
        Also integrate the energy balance: ``work_ice + work_em = stored change +
        damping + road + friction`` (J) per case.
    compiled : bool, optional
        Run the compiled kernel (kernel.py) or step the arrays in Python (the
        reference it is tested against). Default: the kernel for the cases whose
        EM controller has a kernel form (strategies.KernelController: every registered
        strategy's, lash_aware's switched terms included), the numpy loop for the
        others, merged in case order.
        True: every case on the kernel (ValueError if a controller has no form).
        Both record the lash's contact events and traces (``Trace.contacts``).
    design_vehicle : Vehicle, optional
        The file the controllers and plans are designed on, when the simulated
        ``vehicle`` differs from it (a Monte Carlo sample, robust.py); default ``vehicle``.

    Returns
    -------
    Trace
    """
    return simulate_plants([vehicle], [cases], scenario, models, max_step, track_energy, compiled, design_vehicle)[0]


def simulate_plants(vehicles: Sequence[Vehicle], cases: Sequence[Sequence[Case]], scenario: Scenario,
                    models: dict[int, ThreeMassModel], max_step: float = MAX_STEP, track_energy: bool = False,
                    compiled: bool | None = None, design_vehicle: Vehicle | None = None) -> list[Trace]:
    """:func:`simulate` of several plants at once: ``vehicles[p]`` with its ``cases[p]``, one Trace per plant.

    Trace p is bit for bit ``simulate(vehicles[p], cases[p], scenario, models, ...)``
    (same parameters otherwise): each plant's batch is prepared exactly as simulate
    prepares it (its plans, controllers, sub-step schedule and propagators), and
    the kernel runs the cases of different plants as lanes of one call where their
    sub-step counts, run lengths and law structures agree (kernel.py, "Per-lane
    plants"); a lane's arithmetic does not depend on its neighbours. The cases
    without a kernel form run in the numpy loop, per plant. This is what a Monte
    Carlo study (robust.py) needs: many perturbed plants of a few cases each.

    Parameters
    ----------
    vehicles : sequence of Vehicle
        The simulated plants (for a Monte Carlo study: perturbed copies of one file).
    cases : sequence of sequences of Case
        ``cases[p]``: the cases simulated on ``vehicles[p]``; as many lists as vehicles.
    scenario : Scenario
    models : dict
        The identified three-mass model of every gear in ``cases`` (the controllers'
        design model), shared by every plant.
    max_step, track_energy, compiled, design_vehicle
        As for :func:`simulate`, the same for every plant.

    Returns
    -------
    list of Trace
        One per plant, in the order of ``vehicles``; trace p has a row per case of ``cases[p]``.

    Raises
    ------
    ValueError
        If ``vehicles`` and ``cases`` differ in length.
    """
    return simulate_scenarios(vehicles, cases, [scenario], models, max_step, track_energy, compiled,
                              design_vehicle)[0]


def simulate_scenarios(vehicles: Sequence[Vehicle], cases: Sequence[Sequence[Case]], scenarios: Sequence[Scenario],
                       models: dict[int, ThreeMassModel], max_step: float = MAX_STEP, track_energy: bool = False,
                       compiled: bool | None = None, design_vehicle: Vehicle | None = None) -> list[list[Trace]]:
    """:func:`simulate_plants` of each of ``scenarios``: ``traces[s][p]`` is bit for bit
    ``simulate(vehicles[p], cases[p], scenarios[s], models, ...)``.

    A plant's set-up that does not depend on the scenario (its chain, sub-step schedule and
    propagators) is prepared once for all scenarios, and the kernel runs the cases of every
    scenario and plant as lanes of the same calls where their sample grids agree (the same
    run length) as well as their sub-step counts and law structures. With ``design_vehicle``,
    every plan is the design vehicle's, so the plants of a scenario share its window starts
    (:func:`window_start`, found once per gear).

    Parameters
    ----------
    vehicles, cases, models, max_step, track_energy, compiled, design_vehicle
        As for :func:`simulate_plants`.
    scenarios : sequence of Scenario
        Every plant runs every one of them with the same cases.

    Returns
    -------
    list of lists of Trace
        ``traces[s][p]``: scenario s (in the order of ``scenarios``) on plant p.

    Raises
    ------
    ValueError
        If ``vehicles`` and ``cases`` differ in length.
    """
    if len(vehicles) != len(cases):
        raise ValueError(f"simulate_plants: {len(vehicles)} vehicles but {len(cases)} lists of cases")
    setups: list[dict] = [{} for _ in vehicles]
    # the plants of a scenario share its window starts when their plans are all the design vehicle's
    batches = []
    for scenario in scenarios:
        shared = None if design_vehicle is None else _Shared()
        batches.append([_Batch(v, list(c), scenario, models, max_step, compiled, design_vehicle, setup, shared)
                        for v, c, setup in zip(vehicles, cases, setups)])
    kernel_parts = [part for row in batches for batch in row for part in batch.kernel_parts]
    outputs = _run_groups([group for part in kernel_parts for group in part.groups], track_energy)
    at = 0
    for part in kernel_parts:
        part.trace = _compiled_trace(part, outputs[at:at + len(part.groups)], track_energy)
        at += len(part.groups)
    return [[batch.trace(track_energy) for batch in row] for row in batches]


class _Part:
    """Some cases of a batch (``rows``) on one plant, with their commands, propagators and sub-steps."""

    def __init__(self, rows, plant, commands, prop, schedule, x, t, laws=None):
        self.rows, self.plant, self.commands, self.prop, self.schedule, self.x, self.t = \
            rows, plant, commands, prop, schedule, x, t
        self.laws = laws               # the kernel's arrays of the plant's laws (None: made when needed)
        self.groups = []
        self.trace = None

    def run_python(self, track_energy: bool) -> Trace:
        return _run_python(self.plant, self.commands, self.prop, *self.schedule, self.x, self.t, track_energy)


class _Setup:
    """What a plant's batch needs that does not depend on the scenario: its chain (Plant), each case's
    sub-step count, step schedule and propagators, the laws in the kernel's arrays. ``counts`` lists the
    rows of each sub-step count where the cases need different ones (then the rest is None)."""

    def __init__(self, vehicle, cases, max_step):
        t0 = vehicle.ecu.sample_time
        self.vehicle = vehicle
        plant = Plant.build(vehicle, [c.gear for c in cases])
        tau_ms = np.array([c.measurement_dead_time for c in cases])
        tau_act = np.array([c.actuator_dead_time for c in cases])
        counts = _sub_steps(t0, tau_ms, tau_act, plant.stick_frequencies(), max_step)
        self.counts = None
        if (counts != counts[0]).any():
            self.counts = [np.nonzero(counts == count)[0] for count in np.unique(counts)]
            return
        steps = int(counts[0])
        n_ms = np.array([whole_and_fraction(x, t0)[0] for x in tau_ms])
        n_act = np.array([whole_and_fraction(x, t0)[0] for x in tau_act])
        mu_act = np.array([whole_and_fraction(x, t0)[1] for x in tau_act])
        h, after_switch, record = _step_schedule(t0, tau_ms, tau_act, steps)
        self.plant, self.prop = plant, _Propagators(plant, h)
        self.schedule = (h, after_switch, record, n_ms, n_act, mu_act)
        self._laws = None
        self._parts: dict[bytes, tuple] = {}

    @property
    def laws(self):
        """The plant's laws as the kernel's arrays (:func:`_chain_laws`), made when first asked for."""
        if self._laws is None:
            self._laws = _chain_laws(self.plant)
        return self._laws

    def part(self, rows: np.ndarray) -> tuple:
        """The plant, propagators and kernel laws of the cases ``rows`` alone (a mixed batch's part)."""
        key = rows.tobytes()
        if key not in self._parts:
            part = Plant.build(self.vehicle, self.plant.gears[rows])
            self._parts[key] = (part, _Propagators(part, self.schedule[0][rows]), None)
        return self._parts[key]


class _Shared:
    """What the plants of one scenario share when their plans and controllers are designed on a design vehicle
    (a Monte Carlo study's samples, :func:`simulate_scenarios` with ``design_vehicle``).

    The ECU knows the file, not the sampled car: a batch's commands (plans, rate-limited ICE torques,
    controllers) are built on the design vehicle (the context's ``vehicle`` and ``design_vehicle`` both) for
    cases whose dead times are their design dead times (:meth:`design_cases`), so they are a function of
    :meth:`key` alone: the scenario, the time grid and each case's gear, strategy, gain and design ECU. The
    window starts of a gear and the commands of a batch are found once for every plant with the same key.
    Only commands whose controllers all run on the kernel are shared (nothing steps them, so none keeps
    state for one plant); the others are built per plant, the same way."""

    def __init__(self):
        self.windows: dict = {}
        self.commands: dict = {}

    @staticmethod
    def key(cases: Sequence[Case], samples: int, t0: float) -> tuple:
        return samples, t0, tuple((c.gear, c.strategy, c.gain, c.design_ecu(t0)) for c in cases)

    @staticmethod
    def design_cases(cases: Sequence[Case], t0: float) -> list[Case]:
        """The cases as the ECU sees them: their dead times replaced by their design dead times."""
        out = []
        for c in cases:
            ecu = c.design_ecu(t0)
            out.append(Case(c.gear, c.strategy, ecu.measurement_dead_time, ecu.actuator_dead_time, c.gain,
                            ecu.measurement_dead_time, ecu.actuator_dead_time))
        return out


class _Batch:
    """One plant's batch as :func:`simulate` prepares it: the kernel's part and the numpy loop's.

    Each case is integrated with its own number of sub-steps (:func:`_sub_steps`), whatever else
    is in the batch: cases that need different numbers are batches of their own (``subs``),
    merged back in case order. (Friction behind the gearbox has a stick frequency per gear; a
    batch integrated with its stiffest gear's steps gave gear 1 of an untuned van another peak
    jerk in a design of every gear than in ``--gear 1``.)

    ``setup``: the scenario-independent set-up of this vehicle's batches, keyed by their cases
    (:func:`simulate_scenarios` shares it between the scenarios of a plant; the same arrays either way);
    ``shared``: what the plants of one design share in this scenario (:class:`_Shared`), or None.
    """

    def __init__(self, vehicle, cases, scenario, models, max_step, compiled, design_vehicle, setup=None,
                 shared=None):
        t0 = vehicle.ecu.sample_time
        self.n = n = len(cases)
        setup = {} if setup is None else setup
        known = setup.get(tuple(cases))
        if known is None:
            known = setup[tuple(cases)] = _Setup(vehicle, cases, max_step)
        if known.counts is not None:
            self.subs = [(rows, _Batch(vehicle, [cases[i] for i in rows], scenario, models, max_step, compiled,
                                       design_vehicle, setup, shared)) for rows in known.counts]
            self.kernel_parts = [part for _, sub in self.subs for part in sub.kernel_parts]
            return
        self.subs = []
        plant = known.plant
        samples = int(round(run_length(vehicle, scenario) / t0))
        t = np.arange(samples + 1) * t0
        if shared is None:
            commands = _Commands(vehicle, cases, scenario, models, t)
        else:
            key = shared.key(cases, samples, t0)
            commands = shared.commands.get(key)
            if commands is None:
                commands = _Commands(design_vehicle, _Shared.design_cases(cases, t0), scenario, models, t,
                                     design_vehicle, shared.windows)
        x = plant.quasi_steady_state(commands.u_ice[:, 0], INITIAL_SPEED)
        kernel = commands.kernel_rows() if compiled is not False else np.zeros(n, dtype=bool)
        if compiled and not kernel.all():
            raise ValueError("a controller of this batch has no kernel form; simulate with compiled=False or None")
        if shared is not None and kernel.all():     # nothing steps the controllers: their kernel forms are shared
            shared.commands[key] = commands
        schedule = known.schedule
        self.kernel_parts, self.python_parts = [], []
        for rows, parts in ((np.nonzero(kernel)[0], self.kernel_parts), (np.nonzero(~kernel)[0], self.python_parts)):
            if rows.size == n:
                parts.append(_Part(rows, plant, commands, known.prop, schedule, x, t,
                                   known.laws if parts is self.kernel_parts else None))
            elif rows.size:              # a mixed batch: each part on its own plant, commands and propagators
                part, prop, laws = known.part(rows)
                parts.append(_Part(rows, part, commands.take(rows), prop, tuple(a[rows] for a in schedule),
                                   x[rows], t, laws))
        for part in self.kernel_parts:
            part.groups = _kernel_groups(part)

    def trace(self, track_energy: bool) -> Trace:
        if self.subs:
            return _merged([(rows, sub.trace(track_energy)) for rows, sub in self.subs], self.n)
        parts = [(part.rows, part.trace) for part in self.kernel_parts]
        parts += [(part.rows, part.run_python(track_energy)) for part in self.python_parts]
        return parts[0][1] if len(parts) == 1 else _merged(parts, self.n)


def _run_python(plant: Plant, commands: _Commands, prop: _Propagators, h: np.ndarray, after_switch: np.ndarray,
                record: np.ndarray, n_ms: np.ndarray, n_act: np.ndarray, mu_act: np.ndarray, x: np.ndarray,
                t: np.ndarray, track_energy: bool) -> Trace:
    """:func:`simulate`'s time loop in numpy: every case of the batch at once (the kernel's reference)."""
    n, samples, steps = h.shape[0], t.size - 1, h.shape[1]
    friction = np.zeros((n, N_TWIST))
    y0 = plant.y(x)
    em_cmd = np.zeros((n, samples + 1))
    y_rec = np.zeros((n, samples + 1))
    y_seen = np.empty((n, samples + 1))
    limit = plant.vehicle.controller.em_torque_limit or np.inf
    out = {name: np.empty((n, samples + 1)) for name in ("acceleration", "y", "u_ice", "u_em")}
    energy = {k: np.zeros(n) for k in ("work_ice", "work_em", "damping", "road", "friction")} if track_energy else None
    e0 = plant.stored_energy(x, friction) if track_energy else None
    rows = np.arange(n)
    recorder = LashRecorder(plant, plant.lash_coupling) if plant.lash_coupling is not None else None
    if recorder is not None:
        lash_out = {name: np.empty((n, samples + 1)) for name in ("twist", "torque")}
        step_offsets = np.cumsum(h, axis=1) - h

    def em_at(k_index: np.ndarray) -> np.ndarray:
        return np.where(k_index >= 0, em_cmd[rows, np.maximum(k_index, 0)], 0.0)

    for k in range(samples + 1):
        y_meas = np.where(k - n_ms - 1 >= 0, y_rec[rows, np.maximum(k - n_ms - 1, 0)], y0)
        y_seen[:, k] = y_meas
        em_cmd[:, k] = np.clip(commands.em_command(y_meas), -limit, limit)
        em_before = em_at(k - n_act - 1)
        em_after = em_at(k - n_act)
        out["acceleration"][:, k] = plant.vehicle_acceleration(x, friction)
        out["y"][:, k] = plant.y(x)
        out["u_ice"][:, k] = commands.u_ice[:, k]
        out["u_em"][:, k] = np.where(mu_act > 0, em_before, em_after)
        if recorder is not None:
            lash_out["twist"][:, k], lash_out["torque"][:, k] = recorder.sample(x, friction)
        if k == samples:
            final = plant.rigid_acceleration(x, np.stack([commands.u_ice[:, k], out["u_em"][:, k]], axis=1))
            break
        for j in range(steps):
            u = np.stack([commands.u_ice[:, k], np.where(after_switch[:, j], em_after, em_before)], axis=1)
            bu = plant.input_force(u)
            f0 = bu + plant.nonlinear_force(x, friction)
            mid = prop.apply(j, 0, x) + prop.apply(j, 1, f0)
            f1 = bu + plant.nonlinear_force(mid, friction)
            new = mid + prop.apply(j, 2, f1 - f0)
            if track_energy:
                _accumulate(energy, plant, x, new, friction, u, h[:, j])
            friction = plant.update_friction(friction, x, new)
            if recorder is not None:
                recorder.step(x, new, t[k] + step_offsets[:, j], h[:, j])
            x = new
            if record[:, j].any():
                y_rec[:, k] = np.where(record[:, j], plant.y(x), y_rec[:, k])
    if track_energy:
        energy["stored_change"] = plant.stored_energy(x, friction) - e0
    lash = ({} if recorder is None else
            {"lash_twist": lash_out["twist"], "lash_torque": lash_out["torque"],
             "lash_width": plant.laws[plant.lash_coupling].backlash,
             "contacts": recorder.events()})
    return Trace(t, out["acceleration"], out["y"], out["u_ice"], out["u_em"], commands.transition_time,
                 commands.window_start, final, y_seen, em_cmd, energy, **lash)


def _accumulate(energy: dict, plant: Plant, x0: np.ndarray, x1: np.ndarray, friction: np.ndarray,
                u: np.ndarray, h: np.ndarray) -> None:
    """Trapezoidal powers over one step; the friction torques are constant over it."""
    def powers(x):
        omega = x[:, N_TWIST:]
        return (u[:, 0] * omega[:, 0], u[:, 1] * omega[:, EM_INDEX], plant.damping_power(x),
                plant.load_torque(omega[:, -1]) * omega[:, -1])

    for name, a, b in zip(("work_ice", "work_em", "damping", "road"), powers(x0), powers(x1)):
        energy[name] += 0.5 * h * (a + b)
    energy["friction"] += plant.friction_work(friction, x0, x1)


class _Commands:
    """ICE torques and EM controllers of every case, from the strategies' registry entries."""

    def __init__(self, vehicle: Vehicle, cases: list[Case], scenario: Scenario,
                 models: dict[int, ThreeMassModel], t: np.ndarray, design_vehicle: Vehicle | None = None,
                 windows: dict | None = None):
        """``windows``: the window starts already found for this scenario, models and design vehicle (each
        depends on them, the gear and the time grid only, :func:`window_start`), filled in here."""
        context = strategies.StrategyContext(vehicle, scenario, models, t, design_vehicle)
        plans = [strategies.get(c.strategy).plan(context, c) for c in cases]
        rate, t0 = vehicle.controller.ice_torque_rate_limit, vehicle.ecu.sample_time
        self.u_ice = rate_limited(np.array([p.ice_torque for p in plans], dtype=float), rate, t0)
        self.transition_time = np.array([p.transition_time for p in plans], dtype=float)
        windows = {} if windows is None else windows
        for g in sorted({c.gear for c in cases}):
            if (g, t.size, t0) not in windows:
                windows[g, t.size, t0] = window_start(context, g)
        self.window_start = np.array([windows[c.gear, t.size, t0] for c in cases])
        plans = [dataclasses.replace(p, ice_torque=u) for p, u in zip(plans, self.u_ice)]
        self.controllers = []                 # (rows, controller) per strategy with an EM controller
        for entry in strategies.strategies():
            rows = np.array([i for i, c in enumerate(cases) if c.strategy == entry.name], dtype=int)
            if rows.size and entry.controller is not None:
                self.controllers.append((rows, entry.controller(context, [cases[i] for i in rows],
                                                                [plans[i] for i in rows])))

    def kernel_rows(self) -> np.ndarray:
        """Whether each case's EM controller has a kernel form (True where the case has none)."""
        rows = np.ones(self.u_ice.shape[0], dtype=bool)
        for r, controller in self.controllers:
            rows[r] = hasattr(controller, "tapped_form")
        return rows

    def take(self, rows: np.ndarray) -> _Commands:
        """The commands of cases ``rows`` (in that order): whole controllers only, none shared with other rows."""
        position = np.full(self.u_ice.shape[0], -1)
        position[rows] = np.arange(rows.size)
        part = object.__new__(_Commands)
        part.u_ice, part.transition_time = self.u_ice[rows], self.transition_time[rows]
        part.window_start = self.window_start[rows]
        part.controllers = []
        for r, controller in self.controllers:
            inside = position[r] >= 0
            if inside.any():
                if not inside.all():
                    raise ValueError("a batch controller cannot be split between parts of a batch")
                part.controllers.append((position[r], controller))
        return part

    def tapped_forms(self):
        """Every case's controller in the kernel's form (no EM torque where none), or None if one has none;
        found once (the controllers' forms are of the whole run, before any step)."""
        if "_forms" not in vars(self):
            self._forms = self._tapped_forms()
        return self._forms

    def forms_of(self, rows: np.ndarray):
        """:meth:`tapped_forms` of cases ``rows`` (kernel.TappedController.take), found once per set of rows."""
        taken = vars(self).setdefault("_taken", {})
        key = rows.tobytes()
        if key not in taken:
            taken[key] = self.tapped_forms().take(rows)
        return taken[key]

    def _tapped_forms(self):
        from .kernel import TappedController

        n, samples = self.u_ice.shape
        parts, rows_of = [], []
        for rows, controller in self.controllers:
            if not hasattr(controller, "tapped_form"):
                return None
            parts.append(controller.tapped_form())
            rows_of.append(rows)
        rest = np.setdiff1d(np.arange(n), np.concatenate(rows_of) if rows_of else [])
        if rest.size:
            parts.append(TappedController.static(np.zeros(rest.size), np.zeros((rest.size, samples))))
            rows_of.append(rest)
        order = np.empty(n, dtype=int)
        order[np.concatenate(rows_of)] = np.arange(n)
        return TappedController.concatenate(parts).take(order)

    def em_command(self, y_meas: np.ndarray) -> np.ndarray:
        """The EM commands of this sample (call once per sample, in order)."""
        u = np.zeros(y_meas.shape)
        for rows, controller in self.controllers:
            u[rows] = controller.step(y_meas[rows])
        return u



#: Lanes of one kernel call when the lanes have their own plants (robust.py's samples). Each lane reads its own
#: matrices (about 12 KB of them per lane at 4 sub-steps); measured on the sedan's robust samples, CPU per
#: sample: 16 lanes 0.060 s, 32 lanes 0.053 s, 64 lanes 0.049 s, 128 lanes 0.060 s (the matrices no longer
#: stay in the core's 1.25 MB cache).
PLANT_LANES = 64


def _stateful_first(stateless: np.ndarray) -> np.ndarray:
    """The order of a group's lanes with the cases whose controllers have states first, each side in its own
    order: the kernel skips the state work of the lanes after the last stateful one (TappedController.own_states)."""
    return np.argsort(stateless, kind="stable")


def _kernel_groups(part: _Part) -> list:
    """The kernel's inputs of a part: one group of its cases per gear and sub-step schedule (shared plant)."""
    from .kernel import GroupInputs

    plant, commands, prop, t = part.plant, part.commands, part.prop, part.t
    h, after_switch, record, n_ms, n_act, mu_act = part.schedule
    lash = plant.lash_coupling
    step_starts = np.cumsum(h, axis=1) - h          # as the Python loop's LashRecorder is given them
    laws = _chain_laws(plant) if part.laws is None else part.laws
    limit = plant.vehicle.controller.em_torque_limit or np.inf
    groups = []
    stateless = commands.tapped_forms().case_states == 0
    for u, schedule in enumerate(prop.schedules):
        rows = np.nonzero(prop.group == u)[0]
        rows = rows[_stateful_first(stateless[rows])]
        first = rows[0]
        groups.append((rows, GroupInputs(
            prop.matrices[u], np.array(schedule), after_switch[rows], record[rows], n_ms[rows], n_act[rows],
            mu_act[rows] > 0, plant.inertias[first], plant.ratios[first], plant.stiffness[first],
            plant.damping[first], float(plant.total_ratio[first]), EM_INDEX, commands.u_ice[rows], part.x[rows],
            limit, laws, commands.forms_of(rows), -1 if lash is None else lash, t, h[rows], step_starts[rows])))
    return groups


def _lane_key(g) -> tuple:
    """Groups with equal keys can share a kernel call as per-lane plants (kernel.py, "Per-lane plants")."""
    laws = g.laws
    structure = (tuple(laws.nonlinear), tuple(laws.table_size > 0), tuple(laws.half_lash > 0),
                 tuple(laws.hysteresis > 0))
    return (g.step_lengths.size, g.u_ice.shape[1], structure, g.lash_coupling, g.em_index, g.controller.states,
            g.sample_times.tobytes())


def _run_groups(groups: list, track_energy: bool) -> list:
    """kernel.run_group's outputs of every (rows, group), in order. Groups of one plant run alone (shared matrices);
    groups of different plants with equal :func:`_lane_key` run together as per-lane plants, PLANT_LANES at a time."""
    from . import kernel

    plants = {id(g.laws) for _, g in groups}
    if len(plants) <= 1:
        return [kernel.run_group(g, track_energy) for _, g in groups]
    outputs = [None] * len(groups)
    by_key: dict[tuple, list[int]] = {}
    for i, (_, g) in enumerate(groups):
        by_key.setdefault(_lane_key(g), []).append(i)
    for members in by_key.values():
        lanes = [(i, lane) for i in members for lane in range(groups[i][1].u_ice.shape[0])]
        for start in range(0, len(lanes), PLANT_LANES):
            chunk = lanes[start:start + PLANT_LANES]
            parts = {}                   # the chunk's lanes of each group, in order
            for i, lane in chunk:
                parts.setdefault(i, []).append(lane)
            group, order = _per_lane_group([(groups[i][1], np.array(at)) for i, at in parts.items()])
            result = kernel.run_group(group, track_energy)
            place = np.empty(order.size, dtype=int)        # where each lane of the chunk is in the call
            place[order] = np.arange(order.size)
            for i in dict.fromkeys(i for i, _ in chunk):
                at = [int(place[j]) for j, (m, _) in enumerate(chunk) if m == i]
                piece = _lanes_of(result, at)
                outputs[i] = piece if outputs[i] is None else _joined(outputs[i], piece)
    return outputs


def _per_lane_group(parts: list):
    """One kernel group of lanes ``rows`` of each group of ``parts`` ((group, rows), each group of one plant):
    every lane with its own plant; and ``order``, the lanes of ``parts`` in the group's order: in the order of
    ``parts`` but the lanes whose controllers have states first (kernel.TappedController.own_states: the kernel
    skips the state work of the rest)."""
    from .kernel import ChainLaws, GroupInputs, TappedController

    first = parts[0][0]
    per_case = {"after_switch", "record", "n_ms", "n_act", "fractional_act", "u_ice", "x0", "lane_steps",
                "step_starts"}
    per_plant = {"propagators", "step_lengths", "inertias", "ratios", "stiffness", "damping", "total_ratio",
                 "em_limit"}
    whole = [rows.size == g.u_ice.shape[0] and (rows == np.arange(rows.size)).all() for g, rows in parts]
    sizes = [rows.size for _, rows in parts]
    fields = {}
    for name in GroupInputs.__dataclass_fields__:
        if name in per_case:
            fields[name] = np.concatenate([getattr(g, name) if every else getattr(g, name)[rows]
                                           for (g, rows), every in zip(parts, whole)])
        elif name in per_plant:          # each group's value once per lane
            fields[name] = np.repeat(np.stack([np.asarray(getattr(g, name), dtype=float) for g, _ in parts]),
                                     sizes, axis=0)
        else:
            fields[name] = getattr(first, name)
    fields["laws"] = ChainLaws.stack([g.laws for g, _ in parts]).take(np.repeat(np.arange(len(parts)), sizes))
    fields["controller"] = TappedController.concatenate([g.controller if every else g.controller.take(rows)
                                                         for (g, rows), every in zip(parts, whole)])
    order = _stateful_first(fields["controller"].case_states == 0)
    if (order == np.arange(order.size)).all():
        return GroupInputs(**fields), order
    for name in per_case | per_plant:
        fields[name] = fields[name][order]
    fields["laws"] = fields["laws"].take(order)
    fields["controller"] = fields["controller"].take(order)
    return GroupInputs(**fields), order


def _lanes_of(result, at: list[int]):
    """The outputs of lanes ``at`` of a kernel call (kernel.GroupOutputs)."""
    from .kernel import GroupOutputs

    fields = {}
    for name in GroupOutputs.__dataclass_fields__:
        value = getattr(result, name)
        fields[name] = None if value is None else (value[:, at] if name == "energy" else value[at])
    return GroupOutputs(**fields)


def _joined(a, b):
    """Outputs ``a`` then ``b`` (kernel.GroupOutputs of one group run in two calls); events padded to the wider."""
    from .kernel import GroupOutputs

    fields = {}
    for name in GroupOutputs.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if x is None:
            fields[name] = None
        elif name == "energy":
            fields[name] = np.concatenate([x, y], axis=1)
        elif name in ("event_time", "event_speed", "event_made"):
            width = max(x.shape[1], y.shape[1])
            fields[name] = np.concatenate([np.pad(x, ((0, 0), (0, width - x.shape[1]))),
                                           np.pad(y, ((0, 0), (0, width - y.shape[1])))])
        else:
            fields[name] = np.concatenate([x, y])
    return GroupOutputs(**fields)


def _compiled_trace(part: _Part, results: list, track_energy: bool) -> Trace:
    """The Trace of a part from the kernel's outputs of its groups (:func:`_kernel_groups`)."""
    from .kernel import ENERGY_TERMS

    plant, commands, x0, t = part.plant, part.commands, part.x, part.t
    n, samples = commands.u_ice.shape
    lash = plant.lash_coupling
    names = ("acceleration", "y", "u_em", "y_measured", "em_command") + (() if lash is None else
                                                                          ("lash_twist", "lash_torque"))
    contacts = [None] * n
    out = {name: np.empty((n, samples)) for name in names}
    x_end, friction_end = np.empty_like(x0), np.zeros((n, N_TWIST))
    energy = {k: np.zeros(n) for k in ENERGY_TERMS} if track_energy else None
    for (rows, _), result in zip(part.groups, results):
        for name in names:
            out[name][rows] = getattr(result, name)
        if lash is not None:
            for i, row in enumerate(rows):
                m = result.event_count[i]
                contacts[row] = contact_events(result.event_time[i, :m], result.event_speed[i, :m],
                                               result.event_made[i, :m])
        x_end[rows], friction_end[rows] = result.x, result.friction
        if track_energy:
            for i, name in enumerate(ENERGY_TERMS):
                energy[name][rows] = result.energy[i]
    final = plant.rigid_acceleration(x_end, np.stack([commands.u_ice[:, -1], out["u_em"][:, -1]], axis=1))
    if track_energy:
        energy["stored_change"] = plant.stored_energy(x_end, friction_end) - plant.stored_energy(x0, np.zeros((n, N_TWIST)))
    extra = ({} if lash is None else
             {"lash_twist": out["lash_twist"], "lash_torque": out["lash_torque"],
              "lash_width": plant.laws[lash].backlash, "contacts": tuple(contacts)})
    return Trace(t, out["acceleration"], out["y"], commands.u_ice.copy(), out["u_em"], commands.transition_time.copy(),
                 commands.window_start.copy(), final, out["y_measured"], out["em_command"], energy, **extra)


def _merged(parts: list[tuple[np.ndarray, Trace]], n: int) -> Trace:
    """One Trace of ``n`` cases from the Traces of its parts (their rows of the batch)."""
    first = parts[0][1]

    def rows_of(get):
        out = np.empty((n,) + np.shape(get(first))[1:])
        for rows, trace in parts:
            out[rows] = get(trace)
        return out

    fields = {}
    for f in dataclasses.fields(Trace):
        value = getattr(first, f.name)
        if f.name in ("t", "lash_width") or value is None:
            fields[f.name] = value
        elif f.name == "energy":
            fields[f.name] = {key: rows_of(lambda trace, key=key: trace.energy[key]) for key in value}
        elif f.name == "contacts":
            contacts = [None] * n
            for rows, trace in parts:
                for row, events in zip(rows, trace.contacts):
                    contacts[row] = events
            fields[f.name] = tuple(contacts)
        else:
            fields[f.name] = rows_of(lambda trace, name=f.name: getattr(trace, name))
    return Trace(**fields)


def _chain_laws(plant: Plant):
    """The plant's coupling laws (couplings.py) and road load as the kernel's arrays."""
    from .kernel import ChainLaws
    from .vehicle import GRAVITY

    laws = plant.laws
    knots = max([law.table_twist.size for law in laws if law.has_table] + [2])
    size = np.zeros(N_TWIST, dtype=np.int64)
    twist, torque = np.zeros((N_TWIST, knots)), np.zeros((N_TWIST, knots))
    for k, law in enumerate(laws):
        if law.has_table:
            size[k] = law.table_twist.size
            twist[k, :size[k]], torque[k, :size[k]] = law.table_twist, law.table_torque
    v, r = plant.vehicle, plant.vehicle.road
    road = np.array([v.mass * GRAVITY * r.rolling_resistance * np.cos(r.grade), v.mass * GRAVITY * np.sin(r.grade),
                     0.5 * r.air_density * r.drag_area, ROAD_STANDSTILL_SPEED, v.wheel_radius])
    return ChainLaws(
        nonlinear=np.array([not law.is_linear for law in laws]), law_stiffness=np.array([law.stiffness for law in laws]),
        law_damping=np.array([law.damping for law in laws]), table_size=size, table_twist=twist, table_torque=torque,
        hysteresis=np.array([law.hysteresis for law in laws]),
        stick_stiffness=np.array([law.stick_stiffness for law in laws]),
        half_lash=np.array([law.half_lash for law in laws]),
        rounding=np.array([law.rounding_width if law.has_lash else 1.0 for law in laws]), road=road)
