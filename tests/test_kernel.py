"""The compiled kernel (kernel.py) against the Python time loop of simulation.py.

Both integrate the same scheme; they differ in the order of floating-point
operations only, so every trace of every case of both bundled vehicles must agree
to 1e-9 of its scale: of the signal's own peak for the acceleration and y, of the
torques acting in the load change (the ICE torque step or the EM command's peak,
the larger) for the EM torques. A command is K times the measured y, and y
(omega_em / i_g - omega_wheel, a difference of speeds near 30 rad/s) carries
rounding of ~1e-13 of those speeds; on the EM command's own peak, where it
hardly acts (0.04 N m), that is ~1e-9 and says nothing about the kernel.
The independent checks (solve_ivp, the energy balance, step halving) run on the
kernel in test_simulation.py and test_plant.py, since it is simulate's default.
"""

import numpy as np
import pytest

from ajcli import strategies
from ajcli.reversal import REVERSAL_NAMES
from ajcli.simulation import Case, _Commands, simulate, trace_metrics
from ajcli.structure import gear_structure

TOLERANCE = 1e-9


def all_cases(vehicle) -> list[Case]:
    """Every gear and registered strategy at the file's dead times, fractional ones, none, and a wrong design."""
    e = vehicle.ecu
    t0 = e.sample_time
    dead_times = [(e.measurement_dead_time, e.actuator_dead_time, None, None),
                  (3.37 * t0, 2.61 * t0, None, None),             # both dead times fractional
                  (0.0, 0.0, None, None),
                  (e.measurement_dead_time + 4 * t0, e.actuator_dead_time, e.measurement_dead_time,
                   e.actuator_dead_time)]                         # designed for other dead times (sweep --mode fixed)
    # lash_aware has no kernel form where it crosses a lash (its switched observer runs in Python)
    return [Case(g, s, m, a, vehicle.controller.feedback_gain, dm, da)
            for g in vehicle.gears for s in strategies.names() if s != "lash_aware" for m, a, dm, da in dead_times]


def assert_same_runs(v, cases, scenarios, tolerance: float = TOLERANCE) -> None:
    """simulate on the kernel and on the Python loop: traces and metrics to ``tolerance`` of their scales."""
    models = {g: gear_structure(v, g).three_mass for g in {c.gear for c in cases}}
    for scenario in scenarios:
        reference = simulate(v, cases, scenario, models, compiled=False)
        compiled = simulate(v, cases, scenario, models, compiled=True)
        step = abs(scenario.ice_torque[1] - scenario.ice_torque[0])
        for name in ("acceleration", "y", "y_measured", "u_em", "em_command", "final_acceleration"):
            ref, new = np.atleast_2d(getattr(reference, name).T).T, np.atleast_2d(getattr(compiled, name).T).T
            scale = np.max(np.abs(ref), axis=1)
            if name in ("u_em", "em_command"):
                scale = np.maximum(scale, step)
            error = np.max(np.abs(new - ref), axis=1) / np.where(scale > 0, scale, 1.0)
            worst = int(np.argmax(error))
            assert error[worst] <= tolerance, (name, scenario.name, cases[worst], error[worst])
        assert np.array_equal(compiled.u_ice, reference.u_ice)
        for i in range(len(cases)):
            a = trace_metrics(v, scenario, reference, i).to_dict()
            b = trace_metrics(v, scenario, compiled, i).to_dict()
            assert a.keys() == b.keys()
            for key in a:
                if key in REVERSAL_NAMES:           # the kernel records no lash contacts (simulate's docstring)
                    continue
                if isinstance(a[key], float):
                    assert b[key] == pytest.approx(a[key], rel=tolerance, abs=1e-12), (key, cases[i])
                else:
                    assert a[key] == b[key], (key, cases[i])


@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_kernel_equals_the_python_loop_on_every_case(vehicle, request):
    v = request.getfixturevalue(vehicle)
    assert_same_runs(v, all_cases(v), v.scenarios)


def test_kernel_equals_the_python_loop_with_laws_on_any_coupling(suv, with_couplings):
    """Lash and friction together on the damper (friction behind a lash), friction on the gearbox too.

    This plant is ill-conditioned beyond the 1e-9 level: friction that sticks or slips behind
    a lash turns rounding into visible differences (the Python loop itself moves by 2e-9 of
    the acceleration's range when the damper's damping changes by one ulp). So each trace
    must be as close to the Python loop as 10 x what that one-ulp change does to the Python
    loop, or 1e-9 of its scale.
    """
    v = with_couplings(suv, torsional_damper={"backlash": 0.02}, gearbox={"hysteresis": 5.0})
    damping = next(c.damping for c in v.couplings if c.name == "torsional_damper")
    nudged = with_couplings(v, torsional_damper={"damping": np.nextafter(damping, np.inf)})
    cases = [c for c in all_cases(v) if c.gear in (1, 5)]
    models = {g: gear_structure(v, g).three_mass for g in (1, 5)}
    scenario = v.scenarios[0]
    reference = simulate(v, cases, scenario, models, compiled=False)
    compiled = simulate(v, cases, scenario, models, compiled=True)
    ulp = simulate(nudged, cases, scenario, models, compiled=False)
    for name in ("acceleration", "y", "y_measured", "u_em", "em_command"):
        ref = getattr(reference, name)
        scale = np.max(np.abs(ref), axis=1)
        spread = np.max(np.abs(getattr(ulp, name) - ref), axis=1)
        error = np.max(np.abs(getattr(compiled, name) - ref), axis=1)
        assert np.all(error <= np.maximum(TOLERANCE * scale, 10 * spread)), name


def test_every_registered_strategy_runs_compiled(sedan):
    """The registry's controllers all have a kernel form, so design and sweep never fall back to Python."""
    models = {3: gear_structure(sedan, 3).three_mass}
    cases = [Case(3, s, 0.0123, 0.0071, 30.0) for s in strategies.names()]
    t = np.arange(11) * sedan.ecu.sample_time
    assert _Commands(sedan, cases, sedan.scenarios[0], models, t).tapped_forms() is not None
