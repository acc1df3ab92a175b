"""A scenario's ICE torque and feedback reference at the ECU rate, as the closed loop feeds them.

The signals come from the compensated strategy's registry entry, exactly as
:mod:`ajcli.simulation` builds them for its controller: the strategy's ICE
plan, rate limited, and the controller batch's reference at ``t_k + tau_act``
(r(t_k) before the ECU knows of the load change). They are sampled until every
signal has reached its final value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .. import strategies
from ..feedforward import fit_transition
from ..reduction import ThreeMassModel
from ..simulation import Case, rate_limited, run_length
from ..vehicle import Scenario, Vehicle

__all__ = ["STRATEGY", "ScenarioTable", "scenario_schedule"]

#: The registry entry whose controller is exported.
STRATEGY = "compensated"


@dataclass(frozen=True)
class ScenarioTable:
    """A scenario's ICE plan and reference at the ECU rate, for one gear.

    Before ``start_sample`` the ECU knows nothing of the load change: it plans
    ``ice_torque_before`` and uses ``reference_before``. From then on sample
    ``start_sample + j`` applies ``ice_torque[j]`` and uses ``reference[j]``
    (r at t_k + tau_act); past the end the last entries hold.
    """

    name: str
    start: float                 # s
    start_sample: int            # first sample k with t_k >= start
    ice_torque_before: float     # N m
    reference_before: float      # rad/s
    ice_torque: np.ndarray       # N m, (J,)
    reference: np.ndarray        # rad/s, (J,)

    def sequence(self, samples: int, plan_length: int) -> tuple[np.ndarray, np.ndarray]:
        """ICE plans (samples, plan_length) and references (samples,) of samples 0 .. samples-1.

        Row k holds the ICE torque of sample k and of the next ``plan_length - 1`` samples.
        """
        j = np.arange(samples) - self.start_sample
        last = self.ice_torque.size - 1
        index = np.minimum(np.maximum(j, 0)[:, None] + np.arange(plan_length), last)
        before = j < 0
        plans = np.where(before[:, None], self.ice_torque_before, self.ice_torque[index])
        references = np.where(before, self.reference_before, self.reference[np.minimum(np.maximum(j, 0), last)])
        return plans, references


def _settled_time(vehicle: Vehicle, scenario: Scenario, model: ThreeMassModel, plan_length: int) -> float:
    """A time after which the plan, the look-ahead and a rate-limited tail hold their final values."""
    ctrl, ecu = vehicle.controller, vehicle.ecu
    u0, u1 = scenario.ice_torque
    ff = fit_transition(model, u0, u1, scenario.start, ctrl.transition_time, ctrl.ice_torque_rate_limit)
    end = max(run_length(vehicle, scenario), scenario.start + ff.duration) + ecu.actuator_dead_time
    if ctrl.ice_torque_rate_limit:
        end += abs(u1 - u0) / ctrl.ice_torque_rate_limit
    return end + (plan_length + 2) * ecu.sample_time


def scenario_schedule(vehicle: Vehicle, scenario: Scenario, gear: int, model: ThreeMassModel,
                      plan_length: int) -> ScenarioTable:
    """Sample ``scenario`` for the controller of ``gear`` (design model ``model``) at the ECU rate."""
    ecu, ctrl = vehicle.ecu, vehicle.controller
    t0 = ecu.sample_time
    t = np.arange(int(np.ceil(_settled_time(vehicle, scenario, model, plan_length) / t0)) + 1) * t0
    context = strategies.StrategyContext(vehicle, scenario, {gear: model}, t)
    entry = strategies.get(STRATEGY)
    case = Case(gear, STRATEGY, ecu.measurement_dead_time, ecu.actuator_dead_time, ctrl.feedback_gain)
    plan = entry.plan(context, case)
    plan = dataclasses.replace(plan, ice_torque=rate_limited(plan.ice_torque[None], ctrl.ice_torque_rate_limit,
                                                             t0)[0])
    batch = entry.controller(context, [case], [plan])
    k0 = int(np.argmax(context.known))
    ice, ref = batch.ice[0, k0:], batch.reference_ahead[0, k0:]
    varying = np.nonzero((ice != ice[-1]) | (ref != ref[-1]))[0]
    length = int(varying[-1]) + 2 if varying.size else 1
    return ScenarioTable(scenario.name, scenario.start, k0, float(batch.ice[0, 0]), float(batch.reference[0, 0]),
                         ice[:length].copy(), ref[:length].copy())
