import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from ajcli.ploop import sampled_radius, sampled_verdict
from ajcli.plant import Plant
from ajcli import strategies
from ajcli.simulation import INITIAL_SPEED, Case, rate_limited, run_length, simulate, trace_metrics
from ajcli.structure import gear_structure
from ajcli.vehicle import Ecu, Road, Scenario

SHORT = Scenario("tip-in", (0.0, 150.0), 0.02, 0.3)


def models_of(vehicle, gears):
    return {g: gear_structure(vehicle, g).three_mass for g in gears}


@pytest.fixture(scope="module")
def linear_sedan(sedan):
    """The sedan without road load: a linear plant."""
    return dataclasses.replace(sedan, road=Road(0.0, 0.0, 0.0, 0.0))


def test_linear_plant_against_an_independent_integration(linear_sedan):
    v = linear_sedan
    cases = [Case(2, "none", 0.0, 0.0, 30.0), Case(7, "feedforward", 0.0, 0.0, 30.0)]
    tr = simulate(v, cases, SHORT, models_of(v, (2, 7)))
    plant = Plant.build(v, [2, 7])
    x = plant.quasi_steady_state(tr.u_ice[:, 0], INITIAL_SPEED)
    t0 = v.ecu.sample_time
    for i in range(2):
        xi = x[i:i + 1].copy()
        p = Plant.build(v, [cases[i].gear])
        ref = [p.y(xi)[0]]
        for k in range(tr.t.size - 1):
            u = np.array([[tr.u_ice[i, k], 0.0]])
            sol = solve_ivp(lambda t, s: p.derivative(s[None], np.zeros((1, 7)), u)[0], (0, t0), xi[0],
                            method="DOP853", rtol=1e-11, atol=1e-12)
            xi = sol.y[:, -1][None]
            ref.append(p.y(xi)[0])
        assert_allclose(tr.y[i], ref, rtol=0, atol=1e-7 * np.max(np.abs(ref)))


def test_step_halving_converges_on_the_nonlinear_plant(suv):
    scenario = Scenario("tip-out", (250.0, -40.0), 0.05, 0.5)
    cases = [Case(1, "compensated", 0.0123, 0.0071, 60.0), Case(6, "none", 0.0, 0.0, 60.0)]
    models = models_of(suv, (1, 6))
    steps = (1e-3, 0.5e-3, 0.25e-3, 0.03125e-3)
    runs = {h: simulate(suv, cases, scenario, models, max_step=h) for h in steps}
    ref = runs[steps[-1]].acceleration
    errors = [np.max(np.abs(runs[h].acceleration - ref), axis=1) for h in steps[:-1]]
    for coarse, fine in zip(errors[:-1], errors[1:]):
        assert np.all(fine < coarse / 1.5)                  # converges through lash and friction
    # the default step (0.5 ms) is within 0.2 % of the range: measured 0.008 % (gear 1, cut at its dead times into
    # 6 sub-steps) and 0.17 % (gear 6, 4 whole sub-steps; 0.1 % while it took gear 1's 6 in one batch)
    assert np.all(errors[1] < 2e-3 * np.ptp(ref, axis=1))


def test_actuator_dead_time_shifts_the_command_exactly(sedan):
    """The EM torque acting at t_k is the command of t_k - tau_act (the one before the switch)."""
    t0 = sedan.ecu.sample_time
    for tau_act in (0.0, 0.003, 0.0047):
        tr = simulate(sedan, [Case(3, "p_feedback", 0.002, tau_act, 100.0)], SHORT, models_of(sedan, (3,)))
        n = int(np.floor(tau_act / t0 + 1e-9))
        shift = n + (1 if tau_act / t0 - n > 1e-9 else 0)
        applied, command = tr.u_em[0], tr.em_command[0]
        assert_allclose(applied[shift:], command[:command.size - shift], rtol=0, atol=0)
        assert np.all(applied[:shift] == 0.0)


@pytest.mark.parametrize("tau_ms", [0.003, 0.0034, 0.0007])
def test_measurement_dead_time_reads_the_past_exactly(linear_sedan, tau_ms):
    """y read at t_k equals y(t_k - tau_ms) of a run sampled ten times finer."""
    v = linear_sedan.with_controller(ice_torque_rate_limit=None)   # the same held input on both grids
    case = Case(4, "none", tau_ms, 0.0, 30.0)
    tr = simulate(v, [case], SHORT, models_of(v, (4,)))
    fine_v = v.with_ecu(sample_time=v.ecu.sample_time / 10)
    fine = simulate(fine_v, [Case(4, "none", 0.0, 0.0, 30.0)], SHORT, models_of(v, (4,)))
    read_at = tr.t - tau_ms
    late = read_at >= 0.03                        # the raw torque step is held alike on both grids after it
    ref = np.interp(read_at[late], fine.t, fine.y[0])
    assert_allclose(tr.y_measured[0, late], ref, rtol=0, atol=1e-6 * np.ptp(fine.y[0]))


def test_zero_dead_time_p_feedback_and_compensated_agree(sedan):
    cases = [Case(g, s, 0.0, 0.0, 100.0) for g in (1, 8) for s in ("p_feedback", "compensated")]
    tr = simulate(sedan, cases, sedan.scenarios[0], models_of(sedan, (1, 8)))
    for i in (0, 2):
        change = np.ptp(tr.acceleration[i])
        assert np.max(np.abs(tr.acceleration[i] - tr.acceleration[i + 1])) < 0.01 * change


def test_simulated_p_feedback_stability_equals_the_sampled_loop_analysis(linear_sedan):
    """Gear 1, K = 300: stable, unstable, stable again, unstable over the dead time; compensated always stable."""
    from ajcli.metrics import load_change_metrics
    v = linear_sedan.with_controller(em_torque_limit=None)
    s = gear_structure(v, 1)
    intervals = sampled_verdict(s, 300.0, v.ecu).stable_delay_intervals
    assert len(intervals) == 2
    dead_times = [0.005, 0.015, 0.5 * (intervals[1][0] + intervals[1][1]) - 0.0005, 0.045]
    expected = [sampled_radius(s, 300.0, v.ecu.sample_time, d) < 1.0 for d in dead_times]
    assert expected == [True, False, True, False]
    scenario = Scenario("tip-in", (0.0, 150.0), 0.1, 2.0)
    cases = [Case(1, strategy, 0.6 * d, 0.4 * d, 300.0) for d in dead_times for strategy in ("p_feedback", "compensated")]
    tr = simulate(v, cases, scenario, models_of(v, (1,)))
    for i, case in enumerate(cases):
        m = load_change_metrics(tr.t, tr.acceleration[i], tr.y[i], scenario.start, float(tr.transition_time[i]),
                                float(tr.final_acceleration[i]))
        want = expected[i // 2] if case.strategy == "p_feedback" else True
        assert m.stable == want, (case, m)


def test_rate_limit():
    out = rate_limited(np.array([[0.0, 100.0, 100.0, 100.0, -100.0]]), 50.0, 1.0)
    assert_allclose(out, [[0.0, 50.0, 100.0, 100.0, 50.0]])


def test_rate_limit_equals_the_sample_by_sample_clip():
    """The compiled limiter against the numpy loop it replaced, bit for bit, on any leading shape."""
    def reference(u, rate, t0):
        out = np.array(u, dtype=float)
        for k in range(1, out.shape[-1]):
            out[..., k] = out[..., k - 1] + np.clip(out[..., k] - out[..., k - 1], -rate * t0, rate * t0)
        return out

    rng = np.random.default_rng(7)
    for shape in [(6, 400), (400,), (2, 3, 40), (3, 1)]:
        u = 100.0 * rng.standard_normal(shape)
        for rate in (2000.0, 1e-3, 0.0, 1e9):
            assert np.array_equal(rate_limited(u, rate, 0.001), reference(u, rate, 0.001))
    assert rate_limited(u, None, 0.001) is u


def test_unknown_strategy():
    with pytest.raises(ValueError, match="unknown strategy"):
        Case(1, "magic", 0.0, 0.0, 1.0)


def test_one_oscillation_window_per_gear_and_scenario(suv):
    """Every strategy of a gear is judged in one window, from start + the longest planned transition."""
    scenario = Scenario("tip-out", (250.0, -40.0), 0.1, 1.3)     # the ICE rate limit lengthens the transition
    models = models_of(suv, (1, 2))
    k = suv.controller.feedback_gain
    cases = [Case(g, s, 0.012, 0.010, k) for g in (1, 2) for s in strategies.names()]
    tr = simulate(suv, cases, scenario, models)
    alone = simulate(suv, [Case(2, "none", 0.0, 0.0, k)], scenario, models)   # another batch, another dead time
    judged = 0
    for g in (1, 2):
        rows = [i for i, c in enumerate(cases) if c.gear == g]
        planned = tr.transition_time[rows]
        assert planned.max() > suv.controller.transition_time + 0.03        # lengthened: 0.421 s and 0.337 s
        assert np.all(tr.window_start[rows] == scenario.start + planned.max())
        for i in rows:
            window = tr.t >= tr.window_start[i]
            m = trace_metrics(suv, scenario, tr, i)
            judged += m.stable
            assert not m.stable or m.oscillation == pytest.approx(np.ptp(tr.y[i, window]), rel=1e-12)
    assert judged >= 4
    assert alone.window_start[0] == tr.window_start[-1]


def test_scenario_duration_is_honoured_and_the_default_shows_the_slowest_shuffle(vehicle_from):
    v = vehicle_from(("duration = 2.0\n\n[[scenario]]", "duration = 0.7\n\n[[scenario]]"),
                     ("start = 0.1\nduration = 2.0\n", "start = 0.1\n"))
    timed, free = v.scenarios
    assert (timed.duration, free.duration) == (0.7, None)
    models = models_of(v, (8,))
    assert simulate(v, [Case(8, "none", 0.0, 0.0, 30.0)], timed, models).t[-1] == pytest.approx(0.7)
    # default: start + transition_time + 4 periods of the lowest first mode of all gears (1st: 1.424 Hz)
    f1 = min(gear_structure(v, g).modal.frequencies_hz[0] for g in v.gears)
    expected = np.ceil((free.start + v.controller.transition_time + 4 / f1) * 10) / 10
    assert expected == pytest.approx(3.2)
    assert run_length(v, free) == pytest.approx(expected)
    assert simulate(v, [Case(8, "none", 0.0, 0.0, 30.0)], free, models).t[-1] == pytest.approx(expected)


def test_step_propagators_satisfy_their_defining_identities(sedan):
    """E = e^{Ah}, P1 = h phi1(Ah), P2 = h phi2(Ah): A P1 = E - I and A P2 = P1 / h - I (phi_k's recursion),
    E against a separate matrix exponential; a second call returns the cached arrays."""
    import scipy.linalg

    from ajcli.simulation import _step_propagators

    a = Plant.build(sedan, [1]).a[0]
    eye = np.eye(a.shape[0])
    for h in (1e-4, 2.5e-4, 5e-4):
        e, p1, p2 = _step_propagators(np.ascontiguousarray(a).tobytes(), h)
        assert_allclose(e, scipy.linalg.expm(a * h), rtol=0, atol=1e-12 * np.abs(e).max())
        assert_allclose(a @ p1, e - eye, rtol=0, atol=1e-10 * np.abs(e).max())
        assert_allclose(a @ p2, p1 / h - eye, rtol=0, atol=1e-10 * np.abs(p1 / h).max())
        assert _step_propagators(np.ascontiguousarray(a).tobytes(), h) is _step_propagators(
            np.ascontiguousarray(a).tobytes(), h)


@pytest.fixture(scope="module")
def van_with_gearbox_friction():
    """The untuned van of tests/data with 8 N m of friction on its gearbox (i.e. behind the gear ratio):
    its stick frequency is 1470 rad/s in 1st and 2880 rad/s in 6th."""
    from ajcli.vehicle import load_vehicle

    from references import ROOT

    van = load_vehicle(ROOT / "tests" / "data" / "p2-van-6at-lash.toml")
    return dataclasses.replace(van, couplings=tuple(
        dataclasses.replace(c, hysteresis=8.0) if c.name == "gearbox" else c for c in van.couplings))


def test_a_case_takes_its_own_sub_steps_whatever_else_is_simulated(van_with_gearbox_friction):
    """Gear 1 needs fewer sub-steps for its friction than gear 6; beside gear 6 it used to get gear 6's (another
    peak jerk by 23 % for p_feedback: a design of every gear and `--gear 1` disagreed)."""
    v = van_with_gearbox_friction
    scenario = v.scenarios[1]                                   # tip-in from coasting
    ecu = v.ecu
    gear1 = [Case(1, s, ecu.measurement_dead_time, ecu.actuator_dead_time, v.controller.feedback_gain) for s in ("none", "p_feedback")]
    gear6 = [Case(6, "p_feedback", ecu.measurement_dead_time, ecu.actuator_dead_time, v.controller.feedback_gain)]
    stick = Plant.build(v, [1, 6]).stick_frequencies()
    assert stick[0] < 0.6 * stick[1]                            # so their step counts differ
    alone = simulate(v, gear1, scenario, models_of(v, (1,)))
    beside = simulate(v, gear6 + gear1, scenario, models_of(v, (1, 6)))
    for name in ("acceleration", "y", "u_em"):
        assert np.array_equal(getattr(beside, name)[1:], getattr(alone, name)), name


def test_the_stick_step_rule_resolves_the_peak_jerk_of_stick_slip(van_with_gearbox_friction):
    """The default step (STICK_STEP over the stick frequency: 15 sub-steps of 2.5 ms in 1st) against 8 x finer
    steps: p_feedback's peak jerk (its stick-slip is in the peak) within 3 % (measured 1.9 %; 20 % at the
    former omega h <= 0.5); oscillation and overshoot within 1e-3."""
    v = van_with_gearbox_friction
    scenario = v.scenarios[1]
    ecu = v.ecu
    cases = [Case(1, "p_feedback", ecu.measurement_dead_time, ecu.actuator_dead_time, v.controller.feedback_gain)]
    models = models_of(v, (1,))
    default = trace_metrics(v, scenario, simulate(v, cases, scenario, models), 0)
    fine = trace_metrics(v, scenario, simulate(v, cases, scenario, models, max_step=ecu.sample_time / 120), 0)
    assert default.peak_jerk == pytest.approx(fine.peak_jerk, rel=0.03)
    assert default.oscillation == pytest.approx(fine.oscillation, rel=1e-3)
    assert default.overshoot == pytest.approx(fine.overshoot, rel=1e-3)
