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
:func:`_dead_zone_torque`), the gap position being the observer's ``dphi2``.
Two ways to use it were measured (the note of issue 11 has the figures):

- ``hybrid``: the P law acts on the output the switched predictor predicts;
- ``scheduled``: the linear observer and predictor of ``compensated``, the gain
  switched off while the switched predictor says the gap is open.

:data:`GAP_FEEDBACK` is the one kept.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .discretize import propagate, whole_and_fraction
from .feedback import CompensatedFeedback, CompensatedFeedbackBatch
from .lash import LashModel, ReversalPlan, lash_model, plan_reversal, reverses
from .plant import Plant
from .strategies import CompensatedBatch, Plan, StrategyContext, feedforward_plan

__all__ = ["GAP_FEEDBACK", "ReversalSamples", "lash_aware_plan", "LashAwareBatch", "reversal_plan"]

#: Which gap-aware feedback ``lash_aware`` uses: "hybrid" or "scheduled" (module docstring).
GAP_FEEDBACK = "hybrid"
#: The prediction takes the constant contact offset when the observer's and the predicted gap
#: position are beyond the gap by this share of its half width (firm contact over the horizon).
CONTACT_MARGIN = 0.5
#: Speed (m/s) at which the load change starts: the road load of the plan (simulation.INITIAL_SPEED).
PLAN_SPEED = 10.0


@dataclass(frozen=True)
class ReversalSamples(Plan):
    """A :class:`Plan` with the reversal plan behind it (``reversal`` None: not a reversal)."""

    reversal: ReversalPlan | None = None


def reversal_plan(context: StrategyContext, gear: int) -> ReversalPlan | None:
    """The reversal plan of ``gear`` in the context's scenario; None when it does not reverse the lash.

    Computed once per context and gear.
    """
    key = ("reversal", gear)
    if key not in context.shared:
        plan = None
        vehicle, scenario = context.design, context.scenario
        if reverses(Plant.build(vehicle, [gear]), scenario, PLAN_SPEED)[0]:
            lm = lash_model(vehicle, gear, context.models[gear], PLAN_SPEED)
            if lm is not None:
                plan = plan_reversal(lm, *scenario.ice_torque, scenario.start, vehicle.controller)
        context.shared[key] = plan
    return context.shared[key]


def lash_aware_plan(context: StrategyContext, case) -> Plan:
    """The reversal plan where the load change reverses the lash torque, else ``compensated``'s."""
    plan = reversal_plan(context, case.gear)
    if plan is None:
        return feedforward_plan(context, case)
    t, t0 = context.t, context.sample_time
    u0 = context.scenario.ice_torque[0]
    held = np.where(context.known, plan.interval_means(t, t0)[0], u0)
    return ReversalSamples(held, plan.evaluate(t)[2][:, 3], plan.duration, plan)


def _dead_zone_torque(x: np.ndarray, half_gap: np.ndarray, c2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """What the dead zone changes in the c2 torque against the linear spring-damper (N m), per case."""
    g, rate = x[:, 1], x[:, 3]
    contact = np.abs(g) > half_gap
    spring = np.sign(g) * np.maximum(np.abs(g) - half_gap, 0.0)
    return c2 * (spring - g) + d2 * (contact - 1.0) * rate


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

    def step(self, y_measured: np.ndarray) -> np.ndarray:
        u = np.zeros(self.size)
        if self.plain is not None:
            u[self.rows_plain] = self.plain.step(y_measured[self.rows_plain])
        if self.lash is not None:
            u[self.rows_lash] = self.lash.step(y_measured[self.rows_lash])
        return u


class _GapAwareBank:
    """Compensated feedback with the switched (dead-zone) observer and predictor, for reversal cases."""

    def __init__(self, context: StrategyContext, cases: Sequence, plans: Sequence[ReversalSamples], variant: str):
        ctrl, t0, t = context.design.controller, context.sample_time, context.t
        self.variant = variant
        self.known = context.known
        self.ice = np.array([p.ice_torque for p in plans])
        self.reference = np.array([p.reference for p in plans])
        ecus = [c.design_ecu(t0) for c in cases]
        models = [context.models[c.gear] for c in cases]
        self.bank = CompensatedFeedbackBatch.of([
            CompensatedFeedback(m, ecu, c.gain, ctrl.observer_bandwidth, ctrl.em_torque_limit)
            for m, c, ecu in zip(models, cases, ecus)])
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
            coupling = np.array([0.0, 0.0, 1.0 / (m.J2 * m.ig), -m.a2])       # a unit c2 torque in x'
            ad, bd = propagate(m.A, np.column_stack([m.B, coupling, lm.load_vector * lm.load]), t0)
            self.ad[i], self.bd[i], self.gamma_w[i], self.gamma_l[i] = ad, bd[:, :2], bd[:, 2], bd[:, 3]
        self.half_gap = np.array([lm.half_gap for lm in lashes])
        self.c2 = np.array([m.c2 for m in models])
        self.d2 = np.array([m.d2 for m in models])
        self.n_ms = np.array([whole_and_fraction(e.measurement_dead_time, t0)[0] for e in ecus])
        self.n_act = np.array([int(round(e.actuator_dead_time / t0)) for e in ecus])
        self.horizon = np.array([int(round(e.dead_time / t0)) for e in ecus])
        # in firm contact the dead zone only shifts the spring: a constant offset per side of the gap
        self.contact_offset = {}
        for side in (1.0, -1.0):
            x = np.zeros((len(cases), 4))
            x[:, 1] = side * 2.0 * self.half_gap
            per_step = self._switched_terms(x)
            total = np.zeros_like(per_step)
            for _ in range(int(self.horizon.max())):
                total = np.einsum("nij,nj->ni", self.ad, total) + per_step
            self.contact_offset[side] = total
        self.hybrid = self.bank if variant == "hybrid" else _copy_bank(self.bank)
        # the switched observer starts at the switched model's equilibrium (on its side of the gap)
        self.hybrid.xi = np.array([lm.equilibrium(u) for lm, u in zip(lashes, self.ice[:, 0])])
        self.k = 0

    def _switched_terms(self, x: np.ndarray) -> np.ndarray:
        """What the dead zone and the road load add to one sample step from ``x`` (per case)."""
        w = _dead_zone_torque(x, self.half_gap, self.c2, self.d2)
        return w[:, None] * self.gamma_w + self.gamma_l

    def _prediction_offset(self, bank: CompensatedFeedbackBatch, plan: np.ndarray) -> np.ndarray:
        """Switched minus linear prediction over the dead times, sample by sample from the observer's state."""
        rows = np.arange(self.horizon.size)
        g = bank.xi[:, 1]
        side = np.where(g >= 0, 1.0, -1.0)
        constant = np.where(side[:, None] > 0, self.contact_offset[1.0], self.contact_offset[-1.0])
        quick = bank.predict(plan) + constant
        margin = (1.0 + CONTACT_MARGIN) * self.half_gap
        if np.all(side * g > margin) and np.all(side * quick[:, 1] > margin):
            return constant
        x_s = bank.xi.copy()
        x_l = bank.xi.copy()
        for j in range(int(self.horizon.max())):
            active = j < self.horizon
            index = self.n_ms - j - 1                  # the ICE torque of sample k - n_ms + j
            u_ice = np.where(index >= 0, bank.ice_hist[rows, np.maximum(index, 0)],
                             plan[rows, np.minimum(np.maximum(-index - 1, 0), plan.shape[1] - 1)])
            u_em = bank.em_hist[rows, np.minimum(self.horizon - j - 1, bank.em_hist.shape[1] - 1)]
            inputs = self.bd[:, :, 0] * u_ice[:, None] + self.bd[:, :, 1] * u_em[:, None]
            step_s = np.einsum("nij,nj->ni", self.ad, x_s) + inputs + self._switched_terms(x_s)
            step_l = np.einsum("nij,nj->ni", self.ad, x_l) + inputs
            x_s = np.where(active[:, None], step_s, x_s)
            x_l = np.where(active[:, None], step_l, x_l)
        return x_s - x_l

    def step(self, y_measured: np.ndarray) -> np.ndarray:
        k = self.k
        self.k += 1
        if self.known[k]:
            plan, r, ff = self.ice_plan[:, k], self.reference_ahead[:, k], self.feedforward[:, k]
        else:
            plan, r, ff = np.repeat(self.ice[:, k:k + 1], self.bank.plan_length, 1), self.reference[:, k], 0.0
        offset = self._prediction_offset(self.hybrid, plan)
        observer = self._switched_terms(self.hybrid.xi)
        if self.variant == "hybrid":
            return self.bank.step(y_measured, plan, r, ff, 1.0, offset, observer)
        # scheduled: the linear law, off while the switched prediction is in the gap
        predicted = self.hybrid.predict(plan) + offset
        contact = (np.abs(predicted[:, 1]) > self.half_gap).astype(float)
        u = self.bank.step(y_measured, plan, r, ff, contact)
        self.hybrid.step(y_measured, plan, r, u, 0.0, offset, observer)      # holds the command given
        return u


def _copy_bank(bank: CompensatedFeedbackBatch) -> CompensatedFeedbackBatch:
    """A second batch controller with the same design and state."""
    other = CompensatedFeedbackBatch.__new__(CompensatedFeedbackBatch)
    other.__dict__.update({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in bank.__dict__.items()})
    return other
