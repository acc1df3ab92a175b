"""The anti-jerk strategies, each declared once: the registry everything else reads.

A strategy is a :class:`Strategy` entry of :data:`REGISTRY`: its name, a one-line
definition for reports, which swept values change its result, how it plans the
ICE torque of a case, how it builds the EM controller of a batch of cases, and
how plots draw it. The simulation, the design pipeline, sweeps, the CLI, the
report and results.json take the list of strategies, their order and their
looks from here; adding a strategy is a new entry in this module.

How the simulation uses an entry (simulation.py), per scenario and batch of cases:

1. ``plan(context, case) -> Plan``: the ICE torque per ECU sample (held over the
   sample), the reference r of y and the length of the planned transition. The
   simulation then applies the ICE rate limit to every plan's ICE torque.
2. ``controller(context, cases, plans) -> EmController`` (``None``: no EM torque),
   once for all cases of this strategy in the batch, with the rate-limited plans.
3. Every ECU sample: ``em = controller.step(y_measured)``, one value per case, from
   ``y(t_k - tau_ms)``; the simulation clips it to the EM torque limit and applies
   it from ``t_k + tau_act``.

   A controller that is linear in y and its own commands (:class:`KernelController`:
   it has ``tapped_form()``) is run by the compiled kernel instead (kernel.py), with
   the same results; the registry's controllers all are (tests/test_kernel.py), and
   a batch with any other controller is stepped in Python.

A strategy that needs more than a :class:`Plan` (an EM feedforward part, the
planned lash crossing, ...) returns a subclass of :class:`Plan` from its ``plan``
and reads the extra fields in its own ``controller``; a controller may keep any
state of its own and reads the vehicle (lash, gear ratios) from the context's ``design``.

>>> [s.name for s in strategies()]
['none', 'feedforward', 'p_feedback', 'compensated', 'lash_aware']
>>> sorted(get("p_feedback").swept), get("compensated").designed_for_dead_time
(['dead_time', 'gain'], True)
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Protocol

import numpy as np

from .feedback import CompensatedFeedbackBatch
from .feedforward import Feedforward, fit_transition
from .reduction import ThreeMassModel
from .vehicle import Scenario, Vehicle

if TYPE_CHECKING:                    # simulation.py imports this module
    from .simulation import Case

__all__ = ["SWEPT_VALUES", "Strategy", "Plan", "EmController", "KernelController", "StrategyContext",
           "PFeedbackBatch", "p_feedback_controller", "CompensatedBatch", "REGISTRY", "strategies", "names", "get",
           "baseline", "p_loop_strategy", "step_plan", "feedforward_plan"]

#: The swept values a strategy's result may depend on (``ajcli sweep``).
SWEPT_VALUES = frozenset({"dead_time", "gain"})


@dataclass(frozen=True)
class Plan:
    """What a strategy plans for one case, per ECU sample ``t_k``.

    ``ice_torque`` (N m) is held over ``[t_k, t_k+1)``; ``reference`` is r(t_k),
    the reference of y = omega_em / i_g - omega_wheel (rad/s) from the plan;
    ``transition_time`` is the length of the planned transition (s), 0 for a step.
    """

    ice_torque: np.ndarray
    reference: np.ndarray
    transition_time: float = 0.0


class EmController(Protocol):
    """The EM feedback of a batch of cases, stepped like an ECU task.

    ``step`` is called once per ECU sample, in order from the first, with
    ``y(t_k - tau_ms)`` of each case (rad/s, shape (cases,)) and returns each case's
    EM torque command (N m) for ``t_k``; the object keeps its own state.
    """

    def step(self, y_measured: np.ndarray) -> np.ndarray: ...


class KernelController(EmController, Protocol):
    """An EM controller the compiled simulation kernel can run (kernel.py): a linear one.

    ``tapped_form()`` returns its :class:`ajcli.kernel.TappedController` for the whole
    run (called instead of ``step``). The simulation takes the compiled path when
    every controller of a batch has one, and steps the others in Python.
    """

    def tapped_form(self): ...


@dataclass
class StrategyContext:
    """What the factories of a strategy may read: one vehicle, one scenario, one time grid.

    ``t`` are the ECU sample instants (s); ``known`` marks the samples at which the
    ECU knows the load change (from its start on); ``models`` the identified
    three-mass model (the controllers' design model) of every simulated gear.
    ``vehicle`` is the simulated plant; ``design_vehicle`` the file the controllers
    and plans are designed on (default the same; robust.py's samples perturb only
    the plant). Plans and controllers read the vehicle through ``design`` (and
    ``sample_time``) and of a case its gear, strategy, gain and ``design_ecu``: with a
    design vehicle the simulation builds the context on it (``vehicle`` is the design
    vehicle too, the cases' dead times their design ones) and shares a batch's
    commands across the Monte Carlo samples of a task (simulation._Shared). Work
    shared by strategies (the feedforward of a gear) is done once per context.
    """

    vehicle: Vehicle
    scenario: Scenario
    models: Mapping[int, ThreeMassModel]
    t: np.ndarray
    design_vehicle: Vehicle | None = None
    _feedforwards: dict = field(default_factory=dict, repr=False)
    #: Work a strategy's factories share across its cases (keyed by the strategy's own tuples).
    shared: dict = field(default_factory=dict, repr=False)

    @property
    def design(self) -> Vehicle:
        """The vehicle the controllers and plans are designed on (never a Monte Carlo sample)."""
        return self.vehicle if self.design_vehicle is None else self.design_vehicle

    @property
    def sample_time(self) -> float:
        return self.vehicle.ecu.sample_time

    @cached_property
    def known(self) -> np.ndarray:
        return self.t >= self.scenario.start - 1e-12

    def feedforward(self, gear: int) -> tuple[Feedforward, Plan]:
        """The flatness feedforward of ``gear`` and its plan (method.md section 4), computed once.

        Once per process, in fact: every chunk of a sweep has its own context, and the plan
        depends only on the model, the scenario, the controller's transition and the time grid.
        """
        if gear not in self._feedforwards:
            self._feedforwards[gear] = _flat_plan(*self._feedforward_key(gear))
        return self._feedforwards[gear]

    def reference_ahead(self, gear: int, horizon: float) -> np.ndarray:
        """r(t_k + ``horizon``) of the feedforward of ``gear`` at every sample (read-only, computed once)."""
        return _reference_ahead(self._feedforward_key(gear), float(horizon))

    def _feedforward_key(self, gear: int) -> tuple:
        """The key of the gear's plan in the process-wide caches (built once per context and gear)."""
        key = ("feedforward key", gear)
        if key not in self.shared:
            ctrl = self.design.controller
            u0, u1 = self.scenario.ice_torque
            self.shared[key] = (self.models[gear], float(u0), float(u1), float(self.scenario.start),
                                float(ctrl.transition_time), ctrl.ice_torque_rate_limit, float(self.sample_time),
                                np.ascontiguousarray(self.t, dtype=float).tobytes())
        return self.shared[key]


#: Feedforward plans kept per process: one per model, scenario and time grid (a few 10 KB each).
FEEDFORWARD_CACHE = 128


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=FEEDFORWARD_CACHE)
def _flat_plan(model: ThreeMassModel, u0: float, u1: float, start: float, duration: float,
               rate_limit: float | None, sample_time: float, grid: bytes) -> tuple[Feedforward, Plan]:
    """:meth:`StrategyContext.feedforward` for the time grid ``grid`` (the bytes of ``t``)."""
    t = np.frombuffer(grid)
    known = t >= start - 1e-12                # StrategyContext.known
    ff = fit_transition(model, u0, u1, start, duration, rate_limit)
    held = np.where(known, ff.interval_means(t, sample_time), u0)
    return ff, Plan(_read_only(held), _read_only(ff.evaluate(t).r), ff.duration)


@functools.lru_cache(maxsize=4 * FEEDFORWARD_CACHE)
def _reference_ahead(key: tuple, horizon: float) -> np.ndarray:
    t = np.frombuffer(key[-1])
    return _read_only(_flat_plan(*key)[0].evaluate(t + horizon).r)


@dataclass(frozen=True)
class Strategy:
    """One registry entry.

    Parameters
    ----------
    name : str
        The key in results.json, sweep rows and reports.
    definition : str
        One line for reports and the README: what the strategy does.
    swept : frozenset of str
        The swept values (:data:`SWEPT_VALUES`) that change its result; a sweep
        simulates it once per combination of these only.
    plan : callable
        ``plan(context, case) -> Plan``.
    controller : callable or None
        ``controller(context, cases, plans) -> EmController``; ``None``: the EM stays at 0.
    colour, line_style : str
        Matplotlib colour and line style in every plot.
    line_width : float
        Relative line width in plots (the recommended strategy drawn bolder).
    designed_for_dead_time : bool
        Its controller is designed for a dead time (a predictor): ``sweep --mode
        fixed`` builds it for the file's dead times while the plant's vary.
    p_loop : bool
        Its closed loop is the P loop of the margin analysis: the sweep's exact
        verdict (spectral radius) and the delay margin go on its rows.
    baseline : bool
        The uncontrolled reference others are compared with in reports.
    """

    name: str
    definition: str
    swept: frozenset[str]
    plan: Callable[[StrategyContext, Case], Plan]
    controller: Callable[[StrategyContext, Sequence[Case], Sequence[Plan]], EmController] | None
    colour: str
    line_style: str = "-"
    line_width: float = 1.0
    designed_for_dead_time: bool = False
    p_loop: bool = False
    baseline: bool = False

    def __post_init__(self):
        unknown = set(self.swept) - SWEPT_VALUES
        if unknown:
            raise ValueError(f"strategy {self.name!r}: unknown swept values {sorted(unknown)}")
        if self.controller is None and self.swept:
            raise ValueError(f"strategy {self.name!r} has no EM controller, so no swept value can matter")


# ---------------------------------------------------------------------------- plans
def step_plan(context: StrategyContext, case: Case) -> Plan:
    """The ICE torque steps to its new value when the load change starts; r stays 0."""
    u0, u1 = context.scenario.ice_torque
    return Plan(np.where(context.known, u1, u0), np.zeros(context.t.size))


def feedforward_plan(context: StrategyContext, case: Case) -> Plan:
    """The flat ICE transition of the case's gear and the reference r it implies."""
    return context.feedforward(case.gear)[1]


# ---------------------------------------------------------------------------- controllers
class PFeedbackBatch:
    """``u_EM[k] = K (r(t_k) - y(t_k - tau_ms))`` for each case: P feedback on the delayed measurement."""

    def __init__(self, gains: np.ndarray, references: np.ndarray):
        self.gains = np.asarray(gains, dtype=float)
        self.references = np.asarray(references, dtype=float)       # (cases, samples)
        self.k = 0

    def step(self, y_measured: np.ndarray) -> np.ndarray:
        u = self.gains * (self.references[:, self.k] - y_measured)
        self.k += 1
        return u

    def tapped_form(self):
        """The compiled kernel's form (kernel.py): no state, ``u = K (r - y_meas)``."""
        from .kernel import TappedController

        return TappedController.static(self.gains, self.references)


def p_feedback_controller(context: StrategyContext, cases: Sequence[Case], plans: Sequence[Plan]
                          ) -> PFeedbackBatch:
    return PFeedbackBatch(np.array([c.gain for c in cases]), np.array([p.reference for p in plans]))


class CompensatedBatch:
    """The dead-time compensated feedback (feedback.py) of a batch of cases, fed with its plans.

    Each step hands the compensator the ICE torque applied now and planned for
    the next ``tau_act`` and the reference at ``t_k + tau_act``; before the ECU
    knows of the load change, nothing is planned: the ICE torque stays.
    """

    def __init__(self, context: StrategyContext, cases: Sequence[Case], plans: Sequence[Plan]):
        ctrl, t0, t = context.design.controller, context.sample_time, context.t
        self.known = context.known
        self.ice = np.array([p.ice_torque for p in plans])
        self.reference = np.array([p.reference for p in plans])
        ecus = [c.design_ecu(t0) for c in cases]
        self.bank = CompensatedFeedbackBatch.designed([context.models[c.gear] for c in cases], ecus,
                                                      [c.gain for c in cases], ctrl.observer_bandwidth,
                                                      ctrl.em_torque_limit)
        self.bank.reset(self.ice[:, 0])
        samples = t.size
        self.reference_ahead = np.empty((len(cases), samples))
        for row, (c, ecu) in enumerate(zip(cases, ecus)):
            self.reference_ahead[row] = context.reference_ahead(c.gear, ecu.actuator_dead_time)
        length = self.bank.plan_length
        padded = np.concatenate([self.ice, np.repeat(self.ice[:, -1:], length, 1)], 1)
        self.ice_plan = np.lib.stride_tricks.sliding_window_view(padded, length, axis=1)[:, :samples]
        self.k = 0

    def step(self, y_measured: np.ndarray) -> np.ndarray:
        k = self.k
        self.k += 1
        if self.known[k]:
            plan, r = self.ice_plan[:, k], self.reference_ahead[:, k]
        else:
            plan, r = np.repeat(self.ice[:, k:k + 1], self.bank.plan_length, 1), self.reference[:, k]
        return self.bank.step(y_measured, plan, r)

    def tapped_form(self):
        """The compiled kernel's form (kernel.py) of the whole run, before the first :meth:`step`.

        What :meth:`step` hands the compensator is known in advance, so its part of
        the command, ``r - c plan_matrix plan``, is computed here for every sample.
        """
        d = self.bank.design
        known = self.known[None, :]
        r = np.where(known, self.reference_ahead, self.reference)
        # from the sample on which every case's ICE torque stays at its last value, every plan is that
        # value repeated (known or not), so its product is the same: computed once, repeated
        changes = np.nonzero(np.any(self.ice != self.ice[:, -1:], axis=0))[0]
        held = int(changes[-1]) + 1 if changes.size else 0
        # each case's product over its own plan (the batch pads shorter ones), so that it does not depend on its batch
        weights = np.einsum("ni,nip->np", d.c, d.plan_matrix)
        planned = np.empty_like(r)
        own = self.bank.plan_lengths
        for length in np.unique(own):
            rows = np.nonzero(own == length)[0]
            rows = slice(None) if rows.size == own.size else rows
            ice, ice_plan = self.ice[rows, :held + 1], self.ice_plan[rows, :held + 1]
            plan = np.empty(ice.shape + (length,))                  # the plan of every sample, one entry at a time
            for j in range(length):
                plan[:, :, j] = np.where(known[:, :held + 1], ice_plan[:, :, j], ice)
            planned[rows, :held + 1] = np.einsum("nkp,np->nk", plan, weights[rows, :length])
        planned[:, held + 1:] = planned[:, held:held + 1]
        return self.bank.tapped_form(r - planned, self.ice[:, 0])


def _lash_aware_plan(context: StrategyContext, case: Case) -> Plan:
    from .lash_control import lash_aware_plan        # lash_control builds on this module
    return lash_aware_plan(context, case)


def _lash_aware_controller(context: StrategyContext, cases: Sequence[Case], plans: Sequence[Plan]) -> EmController:
    from .lash_control import LashAwareBatch
    return LashAwareBatch(context, cases, plans)


# ---------------------------------------------------------------------------- the registry
REGISTRY: dict[str, Strategy] = {s.name: s for s in (
    Strategy("none", "no anti-jerk control: the ICE torque steps, the EM gives no torque",
             frozenset(), step_plan, None, colour="#7f7f7f", baseline=True),
    Strategy("feedforward", "flatness-based ICE transition (paper eq. 8/9) alone, no EM torque",
             frozenset(), feedforward_plan, None, colour="#1f77b4", line_style="--"),
    Strategy("p_feedback", "the ICE feedforward plus P feedback on the EM, u_EM = K (r - y) on the delayed "
             "measurement, no dead-time compensation", frozenset({"dead_time", "gain"}), feedforward_plan,
             p_feedback_controller, colour="#d62728", p_loop=True),
    Strategy("compensated", "the ICE feedforward plus P feedback on the EM applied to the output predicted "
             "over the dead times by an observer of the delayed state", frozenset({"dead_time", "gain"}),
             feedforward_plan, CompensatedBatch, colour="#2ca02c", line_width=1.6, designed_for_dead_time=True),
    Strategy("lash_aware", "where the load change reverses the lash torque: unload to the gap, cross it on the "
             "EM at a planned contact speed, flat re-load after contact, with compensated feedback on a model "
             "with the dead zone; elsewhere exactly compensated", frozenset({"dead_time", "gain"}),
             _lash_aware_plan, _lash_aware_controller, colour="#9467bd", line_style="--", line_width=1.6,
             designed_for_dead_time=True),
)}


def strategies() -> tuple[Strategy, ...]:
    """Every registered strategy, in the order reports show them."""
    return tuple(REGISTRY.values())


def names() -> tuple[str, ...]:
    """The registered strategies' names, in order."""
    return tuple(REGISTRY)


def get(name: str) -> Strategy:
    """The entry called ``name``.

    Raises
    ------
    ValueError
        If no strategy has that name.
    """
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown strategy {name!r}; one of {', '.join(REGISTRY)}") from None


def baseline() -> Strategy | None:
    """The strategy reports compare the others with (no control), if one is registered."""
    return next((s for s in REGISTRY.values() if s.baseline), None)


def p_loop_strategy() -> Strategy | None:
    """The strategy whose loop the P-loop analysis describes, if one is registered."""
    return next((s for s in REGISTRY.values() if s.p_loop), None)
