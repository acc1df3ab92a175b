"""The compiled kernel (kernel.py) against the Python time loop of simulation.py.

Both integrate the same scheme; they differ in the order of floating-point
operations only, so every trace of every case of both bundled vehicles must agree
to 1e-9 of its scale: of the signal's own peak for the acceleration and y, of the
torques acting in the load change (the ICE torque step or the EM command's peak,
the larger) for the EM torques. A command is K times the measured y, and y
(omega_em / i_g - omega_wheel, a difference of speeds near 30 rad/s) carries
rounding of ~1e-13 of those speeds; on the EM command's own peak, where it
hardly acts (0.04 N m), that is ~1e-9 and says nothing about the kernel.
The lash's contact events (reversal.py) must be the same events: as many, at the
same times and relative speeds to 1e-9 (s, rad/s), made or lost alike, and so the
same reversal metrics.
The independent checks (solve_ivp, the energy balance, step halving) run on the
kernel in test_simulation.py and test_plant.py, since it is simulate's default.
"""

from pathlib import Path

import numpy as np
import pytest

from ajcli import kernel, lash_control, simulation, strategies
from ajcli.simulation import Case, _Commands, simulate, trace_metrics
from ajcli.structure import gear_structure
from ajcli.vehicle import load_vehicle

TOLERANCE = 1e-9
#: An untuned vehicle of this test's own: lash on the gearbox coupling (not the drive shaft), fractional dead times.
GEARBOX_LASH = Path(__file__).parent / "data" / "p2-pickup-6at-gearbox-lash.toml"
#: i11's untuned van of issue 11: two lashes in series, a grade, fractional dead times.
VAN = Path(__file__).parent / "data" / "p2-van-6at-lash.toml"


def all_cases(vehicle) -> list[Case]:
    """Every gear and registered strategy at the file's dead times, fractional ones, none, and a wrong design."""
    e = vehicle.ecu
    t0 = e.sample_time
    dead_times = [(e.measurement_dead_time, e.actuator_dead_time, None, None),
                  (3.37 * t0, 2.61 * t0, None, None),             # both dead times fractional
                  (0.0, 0.0, None, None),
                  (e.measurement_dead_time + 4 * t0, e.actuator_dead_time, e.measurement_dead_time,
                   e.actuator_dead_time)]                         # designed for other dead times (sweep --mode fixed)
    return [Case(g, s, m, a, vehicle.controller.feedback_gain, dm, da)
            for g in vehicle.gears for s in strategies.names() for m, a, dm, da in dead_times]


def assert_same_runs(v, cases, scenarios, tolerance: float = TOLERANCE) -> None:
    """simulate as by default (the kernel where a case's controller has a kernel form, the Python loop for the
    rest) against the Python loop alone: traces, lash events and metrics."""
    models = {g: gear_structure(v, g).three_mass for g in {c.gear for c in cases}}
    for scenario in scenarios:
        reference = simulate(v, cases, scenario, models, compiled=False)
        compiled = simulate(v, cases, scenario, models)
        assert_same_traces(cases, scenario, reference, compiled, tolerance)
        for i in range(len(cases)):
            a = trace_metrics(v, scenario, reference, i).to_dict()
            b = trace_metrics(v, scenario, compiled, i).to_dict()
            assert a.keys() == b.keys()
            for key in a:
                if isinstance(a[key], float):
                    assert b[key] == pytest.approx(a[key], rel=tolerance, abs=1e-12), (key, cases[i])
                else:
                    assert a[key] == b[key], (key, cases[i])


def assert_same_traces(cases, scenario, reference, compiled, tolerance: float = TOLERANCE) -> None:
    """Every trace to ``tolerance`` of its scale, the same lash contact events (module docstring)."""
    step = abs(scenario.ice_torque[1] - scenario.ice_torque[0])
    lash = ("lash_twist", "lash_torque") if reference.contacts is not None else ()
    for name in ("acceleration", "y", "y_measured", "u_em", "em_command", "final_acceleration") + lash:
        ref, new = np.atleast_2d(getattr(reference, name).T).T, np.atleast_2d(getattr(compiled, name).T).T
        scale = np.max(np.abs(ref), axis=1)
        if name in ("u_em", "em_command"):
            scale = np.maximum(scale, step)
        error = np.max(np.abs(new - ref), axis=1) / np.where(scale > 0, scale, 1.0)
        worst = int(np.argmax(error))
        assert error[worst] <= tolerance, (name, scenario.name, cases[worst], error[worst])
    assert np.array_equal(compiled.u_ice, reference.u_ice)
    assert (compiled.contacts is None) == (reference.contacts is None)
    if reference.contacts is None:
        return
    assert compiled.lash_width == reference.lash_width
    for case, ref, new in zip(cases, reference.contacts, compiled.contacts):
        assert new.time.size == ref.time.size, (scenario.name, case)
        assert np.array_equal(new.made, ref.made), (scenario.name, case)
        np.testing.assert_allclose(new.time, ref.time, rtol=0, atol=1e-9, err_msg=str(case))
        np.testing.assert_allclose(new.speed, ref.speed, rtol=0, atol=1e-9, err_msg=str(case))


@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_kernel_equals_the_python_loop_on_every_case(vehicle, request):
    v = request.getfixturevalue(vehicle)
    assert_same_runs(v, all_cases(v), v.scenarios)


def test_kernel_records_the_lash_on_another_coupling():
    """Lash on the gearbox coupling of a vehicle nobody tuned: the lash crossed in both scenarios, events equal."""
    v = load_vehicle(GEARBOX_LASH)
    cases = [c for c in all_cases(v) if c.gear == 2]
    models = {2: gear_structure(v, 2).three_mass}
    crossed = []
    for scenario in v.scenarios:
        compiled = simulate(v, cases, scenario, models)
        crossed.append(sum(trace_metrics(v, scenario, compiled, i).lash_crossings is not None
                           for i in range(len(cases))))
    assert min(crossed) > 0                 # the events compared below are not all empty
    assert_same_runs(v, cases, v.scenarios)


def test_a_lane_with_more_events_than_room_runs_again(suv, monkeypatch):
    """A lane that records more contact events than the kernel made room for loses none: the group runs again."""
    models = {1: gear_structure(suv, 1).three_mass}
    scenario = next(s for s in suv.scenarios if s.name == "tip-out")
    cases = [Case(1, s, 0.012, 0.010, suv.controller.feedback_gain) for s in ("none", "p_feedback")]
    wide = simulate(suv, cases, scenario, models, compiled=True)
    assert max(e.time.size for e in wide.contacts) > 2
    runs = []
    original = kernel._run_group_once
    monkeypatch.setattr(kernel, "_run_group_once", lambda *a: runs.append(a[-1]) or original(*a))
    monkeypatch.setattr(kernel, "EVENT_CAPACITY", 1)
    narrow = simulate(suv, cases, scenario, models, compiled=True)
    assert runs[0] == 1 and len(runs) == 2 and runs[1] == max(e.time.size for e in wide.contacts)
    for a, b in zip(wide.contacts, narrow.contacts):
        assert np.array_equal(a.time, b.time) and np.array_equal(a.speed, b.speed) and np.array_equal(a.made, b.made)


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


@pytest.mark.parametrize("path", [GEARBOX_LASH, VAN], ids=["pickup", "van"])
def test_lash_aware_through_the_lash_runs_on_the_kernel_equal_to_the_python_loop(path):
    """lash_aware where it crosses the lash (its switched observer and predictor, gap_kernel.py) on the kernel,
    every gear and dead-time setting of the untuned lash vehicles, both scenarios (the SUV: all_cases above)."""
    v = load_vehicle(path)
    cases = [c for c in all_cases(v) if c.strategy == "lash_aware"]
    models = {g: gear_structure(v, g).three_mass for g in v.gears}
    t = np.arange(11) * v.ecu.sample_time
    for scenario in v.scenarios:
        batch = _Commands(v, cases, scenario, models, t).controllers[0][1]
        assert batch.lash is not None and batch.rows_lash.size >= len(v.gears)     # reversal cases in both
        reference = simulate(v, cases, scenario, models, compiled=False)
        compiled = simulate(v, cases, scenario, models, compiled=True)              # no case left to Python
        assert_same_traces(cases, scenario, reference, compiled)
        for i in batch.rows_lash:
            a, b = trace_metrics(v, scenario, reference, i), trace_metrics(v, scenario, compiled, i)
            assert a.lash_crossings == b.lash_crossings
            for key, value in a.to_dict().items():
                if isinstance(value, float):
                    assert b.to_dict()[key] == pytest.approx(value, rel=TOLERANCE, abs=1e-12), (key, cases[i])


def test_a_mixed_batch_runs_on_the_kernel_but_the_cases_without_a_kernel_form(suv, monkeypatch):
    """A controller without a kernel form (lash_aware's "scheduled" gap feedback, crossing the lash) runs in
    Python, the rest of its batch on the kernel, merged in case order."""
    monkeypatch.setattr(lash_control, "GAP_FEEDBACK", "scheduled")
    models = {g: gear_structure(suv, g).three_mass for g in (1, 2)}
    scenario = next(s for s in suv.scenarios if s.name == "tip-out")
    cases = [Case(g, s, 0.012, 0.010, suv.controller.feedback_gain) for s in ("lash_aware", "p_feedback", "none")
             for g in (1, 2)]
    python, lanes = [], []
    run_python, run_group = simulation._run_python, kernel.run_group
    monkeypatch.setattr(simulation, "_run_python", lambda p, c, *a: python.append(c) or run_python(p, c, *a))
    monkeypatch.setattr(kernel, "run_group", lambda g, *a: lanes.append(g.u_ice.shape[0]) or run_group(g, *a))
    mixed = simulate(suv, cases, scenario, models)
    assert len(python) == 1 and python[0].u_ice.shape[0] == 2 and sum(lanes) == 4
    assert [type(c).__name__ for _, c in python[0].controllers] == ["LashAwareBatch"]
    assert not hasattr(python[0].controllers[0][1], "tapped_form")
    alone = simulate(suv, cases[:2], scenario, models, compiled=False)      # the lash_aware cases in Python
    assert np.allclose(mixed.acceleration[:2], alone.acceleration, rtol=0, atol=1e-9 * np.abs(alone.acceleration).max())
    assert all(a.time.size == b.time.size for a, b in zip(mixed.contacts[:2], alone.contacts))
    with pytest.raises(ValueError, match="no kernel form"):
        simulate(suv, cases, scenario, models, compiled=True)


@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_every_registered_strategy_runs_compiled(vehicle, request):
    """The registry's controllers all have a kernel form, so design and sweep never fall back to Python
    (on the SUV's tip-out, lash_aware crosses the lash)."""
    v = request.getfixturevalue(vehicle)
    models = {3: gear_structure(v, 3).three_mass}
    cases = [Case(3, s, 0.0123, 0.0071, 30.0) for s in strategies.names()]
    t = np.arange(11) * v.ecu.sample_time
    reversing = 0
    for scenario in v.scenarios:
        commands = _Commands(v, cases, scenario, models, t)
        assert commands.tapped_forms() is not None
        reversing += sum(getattr(c, "lash", None) is not None for _, c in commands.controllers)
    assert reversing == (vehicle == "suv")


def test_concatenated_controllers_keep_each_part_in_its_corner_and_zero_the_padding():
    rng = np.random.default_rng(7)

    def form(n, q, samples=20):
        return kernel.TappedController(
            rng.normal(size=n), rng.normal(size=(n, samples)), rng.normal(size=n), rng.normal(size=n),
            rng.normal(size=(n, q, q)), rng.normal(size=(n, q)), rng.normal(size=(n, q)), rng.normal(size=(n, q)),
            rng.normal(size=(n, q)), rng.integers(0, 5, size=(n, kernel.U_TAPS)),
            rng.normal(size=(n, kernel.U_TAPS, q)), rng.integers(0, 5, size=(n, kernel.ICE_TAPS)),
            rng.normal(size=(n, kernel.ICE_TAPS, q)))

    parts = [form(3, 8), kernel.TappedController.static(np.ones(2), np.zeros((2, 20))), form(1, 5)]
    both = kernel.TappedController.concatenate(parts)
    assert both.size == 6 and both.states == 8 and both.u_lags.dtype == np.int64
    last, static = both.take(np.array([5])), both.take(np.array([3, 4]))
    np.testing.assert_array_equal(last.a[0, :5, :5], parts[2].a[0])
    assert not last.a[0, 5:].any() and not last.a[0, :, 5:].any() and not static.a.any()
    np.testing.assert_array_equal(last.ice_taps[0, :, :5], parts[2].ice_taps[0])
    np.testing.assert_array_equal(both.reference, np.concatenate([p.reference for p in parts]))
    with pytest.raises(ValueError, match="reference"):
        kernel.TappedController.concatenate([parts[0], kernel.TappedController.static(np.ones(1), np.zeros((1, 9)))])


@pytest.mark.parametrize("strategy", ["p_feedback", "compensated"])
def test_a_one_lane_group_run_again_for_its_contact_events_starts_from_its_own_state(suv, monkeypatch, strategy):
    """A lane with more lash contact events than the room made for them runs again (run_group). With one lane
    the start state x0.T and the controller's q0.T are already contiguous: the kernel must not integrate them
    in place, or the second run starts where the first ended (SUV gear 7, p_feedback, tau_ms 35 ms, tip-out,
    alone: 72 events > EVENT_CAPACITY, and y[0] was 3.8 rad/s instead of 0)."""
    scenario = next(s for s in suv.scenarios if s.name == "tip-out")
    models = {1: gear_structure(suv, 1).three_mass}
    case = Case(1, strategy, suv.ecu.measurement_dead_time, suv.ecu.actuator_dead_time, suv.controller.feedback_gain)
    reference = simulate(suv, [case], scenario, models, compiled=False)
    assert reference.contacts[0].time.size >= 2
    monkeypatch.setattr(kernel, "EVENT_CAPACITY", 1)                  # every lane with 2 or more runs again
    alone = simulate(suv, [case], scenario, models)
    for name in ("y", "acceleration", "u_em"):
        ref = getattr(reference, name)[0]
        assert np.max(np.abs(getattr(alone, name)[0] - ref)) <= 1e-9 * np.max(np.abs(ref)), name
    np.testing.assert_allclose(alone.contacts[0].time, reference.contacts[0].time, rtol=0, atol=1e-9)



def test_a_lane_without_controller_states_skips_the_padded_state_work(sedan, monkeypatch):
    """P feedback has no controller states; in a kernel group beside compensated cases (8 states) it carried 8
    zero-padded ones through every state update. TappedController.own_states records each case's own count and
    the callers put the stateless cases last (simulation._kernel_groups, _per_lane_group): the kernel skips the
    state work of every lane after the last with states. So a stateless lane's run does not depend on the
    padding at all (shown with NaN in it: skipped, it cannot reach the lane) and is bit for bit its run alone,
    in a shared group (a sweep, a design) and in a per-lane one (robust samples)."""
    import dataclasses

    scenario, ecu = sedan.scenarios[0], sedan.ecu
    models = {3: gear_structure(sedan, 3).three_mass}
    cases = [Case(3, s, ecu.measurement_dead_time, ecu.actuator_dead_time, 30.0)
             for s in ("p_feedback", "compensated", "none", "compensated")]
    seen, run_group = [], kernel.run_group
    monkeypatch.setattr(kernel, "run_group", lambda g, *a, **k: seen.append(g) or run_group(g, *a, **k))
    together = simulate(sedan, cases, scenario, models)
    per_lane = simulation.simulate_plants([sedan, dataclasses.replace(sedan, mass=sedan.mass * 1.01)], [cases] * 2,
                                          scenario, models)
    monkeypatch.undo()
    shared, lanes = seen[0], seen[-1]
    assert shared.controller.states == 8 and list(shared.controller.case_states) == [8, 8, 0, 0]
    assert lanes.per_lane and list(lanes.controller.case_states) == [8, 8, 8, 8, 0, 0, 0, 0]
    for i, case in enumerate(cases):
        alone = simulate(sedan, [case], scenario, models)
        for trace in (together, per_lane[0]):
            for name in ("y", "acceleration", "u_em", "y_measured", "em_command"):
                assert np.array_equal(getattr(alone, name)[0], getattr(trace, name)[i]), (case.strategy, name)
    c = shared.controller
    poisoned = dataclasses.replace(c, q0=np.where(c.case_states[:, None] > 0, c.q0, np.nan),
                                   a=np.where(c.case_states[:, None, None] > 0, c.a, np.nan))
    clean, dirty = run_group(shared), run_group(dataclasses.replace(shared, controller=poisoned))
    assert np.array_equal(clean.y, dirty.y) and np.array_equal(clean.em_command, dirty.em_command)
    everything = run_group(dataclasses.replace(shared, controller=dataclasses.replace(poisoned, own_states=None)))
    assert np.isnan(everything.em_command[2:]).all() and np.isfinite(everything.em_command[:2]).all()
