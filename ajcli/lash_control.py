"""The ``lash_aware`` strategy: the phased reversal plan (lash.py) and feedback that knows the gap.

Where a load change reverses the lash torque, the ICE follows the reversal plan,
the EM its planned crossing torque (commanded ``tau_act`` ahead) plus feedback;
elsewhere, and on vehicles without lash, the strategy *is* ``compensated``: the
same plan and the same controller.

The feedback is the dead-time compensated P feedback (feedback.py) with a
switched model: the observer of the delayed state and the predictor over the
dead times run the three-mass model with the dead zone (and the road load). The
linear parts stay exact (modified z-transform); what the dead zone changes is
added per sample, a torque correction on c2 held over the sample (``w``, see
:func:`ajcli.gap_kernel.dead_zone_torque`), the gap position being the observer's ``dphi2``.
Two ways to use it were measured (the note of issue 11 has the figures):

- ``hybrid``: the P law acts on the output the switched predictor predicts;
- ``scheduled``: the linear observer and predictor of ``compensated``, the gain
  switched off while the switched predictor says the gap is open.

:data:`GAP_FEEDBACK` is the one kept.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .discretize import propagate, whole_and_fraction
from .feedback import CompensatedFeedbackBatch
from .gap_kernel import GapForm, contact_offsets, gap_terms
from .lash import LashModel, ReversalPlan, lash_model, plan_reversal, reverses
from .plant import Plant
from .strategies import CompensatedBatch, Plan, StrategyContext, feedforward_plan

__all__ = ["GAP_FEEDBACK", "ReversalSamples", "lash_aware_plan", "LashAwareBatch", "reversal_plan",
           "compensated_twins"]

#: Which gap-aware feedback ``lash_aware`` uses: "hybrid" or "scheduled" (module docstring).
GAP_FEEDBACK = "hybrid"
#: Speed (m/s) at which the load change starts: the road load of the plan (simulation.INITIAL_SPEED).
PLAN_SPEED = 10.0


@dataclass(frozen=True)
class ReversalSamples(Plan):
    """A :class:`Plan` with the reversal plan behind it (``reversal`` None: not a reversal)."""

    reversal: ReversalPlan | None = None


def reversal_plan(context: StrategyContext, gear: int) -> ReversalPlan | None:
    """The reversal plan of ``gear`` in the context's scenario; None when it does not reverse the lash.

    Computed once per context and gear, and once per process for equal design vehicles, models and scenarios.

    Parameters
    ----------
    context : StrategyContext
        The design file, scenario and gear models of the batch.
    gear : int

    Returns
    -------
    ReversalPlan or None
        The three phases (unload, cross, re-load) planned on the three-mass model with the
        lash's dead zone (ajcli.lash.plan_reversal); None where nothing reverses or the gear
        has no lash.
    """
    key = ("reversal", gear)
    if key not in context.shared:
        context.shared[key] = _reversal_plan(context.design, gear, context.models[gear], context.scenario)
    return context.shared[key]


#: Reversal plans kept per process (:func:`reversal_plan`): the work items of a sweep and the
#: scenarios of a design each have their own context.
REVERSAL_CACHE = 64


@functools.lru_cache(maxsize=REVERSAL_CACHE)
def _reversal_plan(vehicle, gear: int, model, scenario) -> ReversalPlan | None:
    """:func:`reversal_plan` of ``vehicle`` (the design's) with ``model`` of ``gear``, once per process."""
    if not reverses(Plant.build(vehicle, [gear]), scenario, PLAN_SPEED)[0]:
        return None
    lm = lash_model(vehicle, gear, model, PLAN_SPEED)
    return None if lm is None else plan_reversal(lm, *scenario.ice_torque, scenario.start, vehicle.controller)


def lash_aware_plan(context: StrategyContext, case) -> Plan:
    """The reversal plan where the load change reverses the lash torque, else ``compensated``'s.

    The samples of a gear's reversal plan are computed once per context (its cases share them, read-only).

    Parameters
    ----------
    context : StrategyContext
        The batch's context (its time grid, ECU sample time and scenario).
    case : Case
        A ``lash_aware`` case (its gear).

    Returns
    -------
    Plan
        A :class:`ReversalSamples` (the ICE torque held per ECU interval, the reference and the
        plan) where the gear reverses, else ``compensated``'s flat feedforward plan.
    """
    plan = reversal_plan(context, case.gear)
    if plan is None:
        return feedforward_plan(context, case)
    key = ("reversal samples", case.gear)
    if key not in context.shared:
        t, t0 = context.t, context.sample_time
        held = np.where(context.known, plan.interval_means(t, t0)[0], context.scenario.ice_torque[0])
        reference = np.array(plan.evaluate(t)[2][:, 3])
        for array in (held, reference):
            array.flags.writeable = False
        context.shared[key] = ReversalSamples(held, reference, plan.duration, plan)
    return context.shared[key]


def compensated_twins(context: StrategyContext, cases: Sequence) -> dict[int, int]:
    """Rows of ``cases`` whose ``lash_aware`` result is exactly a ``compensated`` row's.

    Where the load change reverses no lash in a gear, ``lash_aware`` is ``compensated``: the same
    plans, designs and controller arrays. A case's kernel form does not depend on the batch it runs
    in (:meth:`ajcli.feedback.CompensatedFeedbackBatch.tapped_form` starts from its own history) and
    neither do its sub-steps within a work item of one kind of dead time (kernel_chunks), so such a
    ``lash_aware`` case simulates to the bits of its ``compensated`` twin wherever the twin runs.

    Parameters
    ----------
    context : StrategyContext
        The batch's context (design file, scenario, gear models); the reversal plans are read from it.
    cases : sequence of Case
        The cases of the batch.

    Returns
    -------
    dict of int to int
        {lash_aware row: compensated row} of the cases that need not be simulated: a
        ``lash_aware`` case whose gear reverses no lash, with a ``compensated`` case equal
        to it but for the strategy in ``cases``.
    """
    plain = {dataclasses.replace(c, strategy="lash_aware"): j for j, c in enumerate(cases) if c.strategy == "compensated"}
    return {i: plain[c] for i, c in enumerate(cases)
            if c.strategy == "lash_aware" and c in plain and reversal_plan(context, c.gear) is None}


class LashAwareBatch:
    """The EM controller of ``lash_aware`` for a batch of cases (strategies.EmController)."""

    def __init__(self, context: StrategyContext, cases: Sequence, plans: Sequence[Plan],
                 variant: str | None = None):
        self.variant = variant or GAP_FEEDBACK
        if self.variant not in ("hybrid", "scheduled"):
            raise ValueError(f"unknown gap feedback {self.variant!r}")
        rev = np.array([isinstance(p, ReversalSamples) and p.reversal is not None for p in plans])
        self.rows_plain = np.nonzero(~rev)[0]
        self.rows_lash = np.nonzero(rev)[0]
        self.size = len(cases)
        self.plain = (CompensatedBatch(context, [cases[i] for i in self.rows_plain],
                                       [plans[i] for i in self.rows_plain]) if self.rows_plain.size else None)
        self.lash = (_GapAwareBank(context, [cases[i] for i in self.rows_lash], [plans[i] for i in self.rows_lash],
                                   self.variant) if self.rows_lash.size else None)
        if self.lash is None:                 # compensated alone: the compiled kernel may run it
            self.tapped_form = self.plain.tapped_form
        elif self.variant == "hybrid":        # the kernel runs the switched terms too (gap_kernel.py)
            self.tapped_form = self._tapped_form

    def _tapped_form(self):
        """Both parts in the kernel's form (kernel.TappedController), in case order, before the first step."""
        from .kernel import TappedController

        parts = [(rows, part.tapped_form()) for rows, part in ((self.rows_plain, self.plain), (self.rows_lash, self.lash))
                 if part is not None]
        order = np.empty(self.size, dtype=int)
        order[np.concatenate([rows for rows, _ in parts])] = np.arange(self.size)
        return TappedController.concatenate([form for _, form in parts]).take(order)

    def step(self, y_measured: np.ndarray) -> np.ndarray:
        u = np.zeros(self.size)
        if self.plain is not None:
            u[self.rows_plain] = self.plain.step(y_measured[self.rows_plain])
        if self.lash is not None:
            u[self.rows_lash] = self.lash.step(y_measured[self.rows_lash])
        return u


class _GapAwareBank(CompensatedBatch):
    """Compensated feedback with the switched (dead-zone) observer and predictor, for reversal cases.

    A :class:`CompensatedBatch` whose reference, planned EM torque and observer start come from
    the reversal plan, with the switched terms of gap_kernel.py added in each step.
    """

    def __init__(self, context: StrategyContext, cases: Sequence, plans: Sequence[ReversalSamples], variant: str):
        ctrl, t0, t = context.design.controller, context.sample_time, context.t
        self.variant = variant
        self.known = context.known
        self.ice = np.array([p.ice_torque for p in plans])
        self.reference = np.array([p.reference for p in plans])
        ecus = [c.design_ecu(t0) for c in cases]
        models = [context.models[c.gear] for c in cases]
        self.bank = CompensatedFeedbackBatch.designed(models, ecus, [c.gain for c in cases], ctrl.observer_bandwidth,
                                                      ctrl.em_torque_limit)
        self.bank.reset(self.ice[:, 0])
        lashes: list[LashModel] = [p.reversal.lash for p in plans]
        # the ECU's own command ahead: the planned EM torque over [t_k + tau_act, t_k+1 + tau_act]
        self.feedforward = np.array([p.reversal.interval_means(t + e.actuator_dead_time, t0)[1]
                                     for p, e in zip(plans, ecus)])
        self.feedforward[:, ~self.known] = 0.0
        self.reference_ahead = np.array([p.reversal.evaluate(t + e.actuator_dead_time)[2][:, 3]
                                         for p, e in zip(plans, ecus)])
        length = self.bank.plan_length
        padded = np.concatenate([self.ice, np.repeat(self.ice[:, -1:], length, 1)], 1)
        self.ice_plan = np.lib.stride_tricks.sliding_window_view(padded, length, axis=1)[:, :t.size]
        # the switched model per case, sampled: x+ = Ad x + Bd u + gamma_w w(x) + gamma_l load
        self.ad = np.empty((len(cases), 4, 4))
        self.bd = np.empty((len(cases), 4, 2))
        self.gamma_w = np.empty((len(cases), 4))
        self.gamma_l = np.empty((len(cases), 4))
        for i, (m, lm) in enumerate(zip(models, lashes)):
            coupling = lm.coupling_vector                                      # a unit c2 torque in x'
            ad, bd = propagate(m.A, np.column_stack([m.B, coupling, lm.load_vector * lm.load]), t0)
            self.ad[i], self.bd[i], self.gamma_w[i], self.gamma_l[i] = ad, bd[:, :2], bd[:, 2], bd[:, 3]
        half_gap = np.array([lm.half_gap for lm in lashes])
        c2, d2 = np.array([m.c2 for m in models]), np.array([m.d2 for m in models])
        n_ms = np.array([whole_and_fraction(e.measurement_dead_time, t0)[0] for e in ecus], dtype=np.int64)
        horizon = np.array([int(round(e.dead_time / t0)) for e in ecus], dtype=np.int64)
        d = self.bank.design
        # the switched model, its firm-contact offsets and the compensator's arrays it reads: gap_kernel.py
        self.form = GapForm(
            np.ones(len(cases), bool), self.feedforward, self.ad, self.bd, self.gamma_w, self.gamma_l, half_gap, c2, d2,
            n_ms, horizon, contact_offsets(self.ad, self.gamma_w, self.gamma_l, half_gap, c2, d2, horizon),
            np.array(d.c), np.array(d.e_horizon), np.array(d.plan_matrix), np.broadcast_to(self.known, self.ice.shape))
        self.arrays = self.form.arrays()
        self.hybrid = self.bank if variant == "hybrid" else _copy_bank(self.bank)
        # the switched observer starts at the switched model's equilibrium (on its side of the gap)
        self.hybrid.xi = np.array([lm.equilibrium(u) for lm, u in zip(lashes, self.ice[:, 0])])
        self.commands = np.zeros(self.ice.shape)          # the EM commands given, per sample
        self.k = 0

    def step(self, y_measured: np.ndarray) -> np.ndarray:
        k = self.k
        self.k += 1
        if self.known[k]:
            plan, r, ff = self.ice_plan[:, k], self.reference_ahead[:, k], self.feedforward[:, k]
        else:
            plan, r, ff = np.repeat(self.ice[:, k:k + 1], self.bank.plan_length, 1), self.reference[:, k], 0.0
        offset, observer = gap_terms(k, self.hybrid.xi, self.hybrid.window, self.ice, self.commands, *self.arrays)
        if self.variant == "hybrid":
            u = self.bank.step(y_measured, plan, r, ff, 1.0, offset, observer)
        else:                   # scheduled: the linear law, off while the switched prediction is in the gap
            predicted = self.hybrid.predict(plan) + offset
            contact = (np.abs(predicted[:, 1]) > self.form.half_gap).astype(float)
            u = self.bank.step(y_measured, plan, r, ff, contact)
            self.hybrid.step(y_measured, plan, r, u, 0.0, offset, observer)      # holds the command given
        self.commands[:, k] = u
        return u

    def tapped_form(self):
        """The kernel's form (before the first :meth:`step`; variant "hybrid"): the compensator's tapped
        form from the switched observer's start, with the switched terms (:class:`GapForm`)."""
        if self.variant != "hybrid":
            raise ValueError("only the hybrid gap feedback has a kernel form")
        form = super().tapped_form()
        q0 = form.q0.copy()
        q0[:, :4] = self.hybrid.xi
        return dataclasses.replace(form, q0=q0, gap=self.form)


def _copy_bank(bank: CompensatedFeedbackBatch) -> CompensatedFeedbackBatch:
    """A second batch controller with the same design and state."""
    other = CompensatedFeedbackBatch.__new__(CompensatedFeedbackBatch)
    other.__dict__.update({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in bank.__dict__.items()})
    return other
