"""A scenario's ICE torque and feedback reference at the ECU rate, as the closed loop uses them.

The same signals :mod:`ajcli.simulation` feeds the compensated controller: the
feedforward's interval means (rate limited) as the ICE torque of each sample,
r at ``t_k + tau_act`` as the reference once the load change is known, r(t_k)
before. They are sampled until every signal has reached its final value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..feedforward import fit_transition
from ..reduction import ThreeMassModel
from ..simulation import rate_limited
from ..vehicle import Scenario, Vehicle

__all__ = ["Schedule", "scenario_schedule"]


@dataclass(frozen=True)
class Schedule:
    """See :class:`ajcli.export.model.ScenarioTable` for the meaning of the fields."""

    start_sample: int
    ice_torque_before: float
    reference_before: float
    ice_torque: np.ndarray
    reference: np.ndarray


def scenario_schedule(vehicle: Vehicle, scenario: Scenario, model: ThreeMassModel, plan_length: int) -> Schedule:
    """Sample ``scenario`` for the controller of ``model`` at the vehicle's ECU rate."""
    ctrl, ecu = vehicle.controller, vehicle.ecu
    t0 = ecu.sample_time
    u0, u1 = scenario.ice_torque
    ff = fit_transition(model, u0, u1, scenario.start, ctrl.transition_time, ctrl.ice_torque_rate_limit)
    # long enough for the transition, the look-ahead and a rate-limited tail to have settled
    end = max(scenario.duration, scenario.start + ff.duration) + ecu.actuator_dead_time + (plan_length + 2) * t0
    if ctrl.ice_torque_rate_limit:
        end += abs(u1 - u0) / ctrl.ice_torque_rate_limit
    t = np.arange(int(np.ceil(end / t0)) + 1) * t0
    known = t >= scenario.start - 1e-12
    u_ice = rate_limited(np.where(known, ff.interval_means(t, t0), u0)[None], ctrl.ice_torque_rate_limit, t0)[0]
    r_now = ff.evaluate(t).r
    r_ahead = ff.evaluate(t + ecu.actuator_dead_time).r
    k0 = int(np.argmax(known))
    ice, ref = u_ice[k0:], r_ahead[k0:]
    varying = np.nonzero((ice != ice[-1]) | (ref != ref[-1]))[0]
    length = int(varying[-1]) + 2 if varying.size else 1
    return Schedule(k0, float(u0), float(r_now[0]), ice[:length].copy(), ref[:length].copy())
