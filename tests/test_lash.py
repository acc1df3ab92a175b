"""Through the lash: the plant's gap crossing, the reversal metrics, the plan and lash_aware.

References the code does not produce: the closed-form gap crossing of two
inertias under a constant torque, the energy balance, step refinement, the
lash-free chain, an independent integration of the planned trajectory.
"""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from ajcli.lash import (LashModel, lash_model, plan_reversal, reverses, steady_lash_torque)
from ajcli.plant import Plant
from ajcli.reversal import ContactEvents, reversal_metrics
from ajcli.simulation import INITIAL_SPEED, Case, simulate, trace_metrics
from ajcli.structure import gear_structure
from ajcli.vehicle import Road, Scenario

TIP_OUT = Scenario("tip-out", (250.0, -40.0), 0.05, 0.9)


def _with_couplings(vehicle, **changes):
    """``vehicle`` with coupling fields replaced: {name: {field: value}}."""
    return dataclasses.replace(vehicle, couplings=tuple(
        dataclasses.replace(c, **changes.get(c.name, {})) for c in vehicle.couplings))


def _models(vehicle, gears):
    return {g: gear_structure(vehicle, g).three_mass for g in gears}


# ------------------------------------------------------------------ the plant through the gap

def test_gap_crossing_matches_the_closed_form(suv):
    """Two inertias (a rigid chain up to the drive shaft, the vehicle) and a dead zone of width 2b.

    From rest in the middle of the gap, a constant torque u on the ICE accelerates the
    upstream side alone (no road load): relative acceleration a = u i / J_up (J_up the
    upstream inertia reflected to the wheel), so contact after t = sqrt(2 b / a) at the
    speed sqrt(2 a b). The chain ahead of the drive shaft is made stiff (near rigid).
    """
    stiff = {name: {"stiffness": 5e7, "characteristic": None, "hysteresis": 0.0}
             for name in ("torsional_damper", "separation_clutch", "em_shaft", "gear_clutch", "gearbox",
                          "propeller_shaft")}
    vehicle = dataclasses.replace(_with_couplings(suv, **stiff), road=Road(0.0, 0.0, 1.2, 0.0),
                                  controller=dataclasses.replace(suv.controller, ice_torque_rate_limit=None))
    gear, u, start = 3, 60.0, 0.01
    scenario = Scenario("from the middle of the gap", (0.0, u), start, 0.08)
    trace = simulate(vehicle, [Case(gear, "none", 0.0, 0.0, 0.0)], scenario, _models(vehicle, [gear]),
                     max_step=0.05e-3)
    i = suv.gear_ratios[gear - 1] * suv.final_drive_ratio
    ratios = np.array([i] * 5 + [suv.final_drive_ratio, 1.0])           # inertia k to the wheel
    j_up = float(np.sum(np.array(suv.inertias) * ratios ** 2))
    a = u * i / j_up
    b = 0.5 * suv.coupling("drive_shaft").backlash
    events = trace.contacts[0]
    made = events.made & (events.time > start)
    assert made.sum() == 1
    assert_allclose(events.time[made][0] - start, np.sqrt(2 * b / a), rtol=2e-3)
    assert_allclose(abs(events.speed[made][0]), np.sqrt(2 * a * b), rtol=2e-3)


def test_energy_balance_through_impacts(suv):
    """Work of ICE and EM = stored change + damping + road + friction, through gap and contact."""
    models = _models(suv, (1, 7))
    cases = [Case(g, s, 0.012, 0.010, 60.0) for g in (1, 7) for s in ("none", "lash_aware")]
    trace = simulate(suv, cases, TIP_OUT, models, max_step=0.25e-3, track_energy=True)
    e = trace.energy
    work = e["work_ice"] + e["work_em"]
    balance = e["stored_change"] + e["damping"] + e["road"] + e["friction"]
    scale = np.abs(e["work_ice"]) + np.abs(e["stored_change"]) + e["damping"] + np.abs(e["road"])
    assert np.all(np.abs(work - balance) / scale < 2e-4)
    assert all(m.lash_crossings >= 1 for m in (trace_metrics(suv, TIP_OUT, trace, r) for r in range(4)))


def test_contacts_converge_under_step_refinement(suv):
    """Contact instant and impact speed of an uncontrolled tip-out converge as the step halves."""
    models = _models(suv, (2,))
    cases = [Case(2, "none", 0.0, 0.0, 60.0), Case(2, "lash_aware", 0.012, 0.010, 60.0)]
    results = []
    for step in (1e-3, 0.5e-3, 0.25e-3):
        trace = simulate(suv, cases, TIP_OUT, models, max_step=step)
        m = [trace_metrics(suv, TIP_OUT, trace, r) for r in range(2)]
        results.append(np.array([[x.impact_speed, x.gap_time] for x in m]))
    first, second = np.abs(results[1] - results[0]), np.abs(results[2] - results[1])
    assert np.all(second <= 0.6 * first + 1e-6)
    assert np.all(second <= 5e-2 * np.abs(results[2]) + 1e-5)     # 3 % for the hard impact of "none"


def test_a_tiny_lash_gives_the_lash_free_response(suv):
    models = _models(suv, (1, 6))
    cases = [Case(g, s, 0.012, 0.010, 60.0) for g in (1, 6) for s in ("feedforward", "compensated")]
    free = simulate(_with_couplings(suv, drive_shaft={"backlash": 0.0}), cases, TIP_OUT, models)
    tiny = simulate(_with_couplings(suv, drive_shaft={"backlash": 1e-9}), cases, TIP_OUT, models)
    assert free.contacts is None and tiny.contacts is not None
    assert_allclose(tiny.acceleration, free.acceleration, rtol=0, atol=1e-6 * np.abs(free.acceleration).max())
    assert_allclose(tiny.y, free.y, rtol=0, atol=1e-6 * np.abs(free.y).max())


# ------------------------------------------------------------------ reversal detection and metrics

def test_reversal_follows_the_rigid_torque_flow(suv):
    """The steady drive-shaft torque of a rigid chain: the vehicle's share of ICE torque and road load."""
    plant = Plant.build(suv, suv.gears)
    for u in (-40.0, 20.0, 250.0):
        torque = steady_lash_torque(plant, u, INITIAL_SPEED)
        i = np.array(suv.gear_ratios) * suv.final_drive_ratio
        ratios = np.column_stack([i] * 5 + [np.full(i.size, suv.final_drive_ratio), np.ones(i.size)])
        j_up = np.sum(np.array(suv.inertias) * ratios ** 2, axis=1)
        load = float(plant.load_torque(np.array([INITIAL_SPEED / suv.wheel_radius]))[0])
        j3 = suv.vehicle_inertia
        assert_allclose(torque, (j3 * u * i + j_up * load) / (j3 + j_up), rtol=1e-3)
    assert not reverses(plant, Scenario("tip-in", (20.0, 250.0)), INITIAL_SPEED).any()
    assert reverses(plant, Scenario("tip-out", (250.0, -40.0)), INITIAL_SPEED).all()


def test_reversal_metrics_count_rebounds_and_gap_time():
    events = ContactEvents(np.array([0.05, 0.2, 0.3, 0.32, 0.35]), np.array([-0.1, -0.5, 0.2, -0.1, 9.0]),
                           np.array([False, False, True, False, True]))
    m = reversal_metrics(events, 0.1, 1.0)       # the opening at 0.05 is before the load change
    assert m.impact_speed == 0.2
    assert m.lash_crossings == 2
    assert_allclose(m.gap_time, (0.3 - 0.2) + (0.35 - 0.32))
    assert reversal_metrics(ContactEvents(np.zeros(0), np.zeros(0), np.zeros(0, bool)), 0.1, 1.0).impact_speed is None
    still_open = reversal_metrics(ContactEvents(np.array([0.5]), np.array([0.3]), np.array([False])), 0.1, 1.0)
    assert still_open.impact_speed is None and still_open.lash_crossings == 0 and still_open.gap_time == 0.5


def test_no_lash_crossed_gives_null(sedan):
    scenario = Scenario("tip-out", (150.0, -30.0), 0.05, 0.6)
    trace = simulate(sedan, [Case(3, "compensated", 0.01, 0.01, 30.0)], scenario, _models(sedan, [3]))
    m = trace_metrics(sedan, scenario, trace, 0)
    assert trace.contacts is None and m.impact_speed is None and m.lash_crossings is None


# ------------------------------------------------------------------ the plan

@pytest.mark.parametrize("gear", [1, 7])
def test_plan_replayed_on_the_lash_model_reaches_contact_at_the_planned_speed(suv, gear):
    """An independent integration (adaptive RK45, event at the far edge of the gap) of the planned inputs."""
    lm = lash_model(suv, gear, gear_structure(suv, gear).three_mass, INITIAL_SPEED)
    plan = plan_reversal(lm, *TIP_OUT.ice_torque, TIP_OUT.start, suv.controller)

    def rhs(t, x):
        u_ice, u_em, _ = plan.evaluate(np.array([t]))
        return lm.derivative(x, u_ice[0], u_em[0])

    def far_edge(t, x):
        return x[1] + lm.half_gap
    far_edge.terminal = True
    x0 = lm.equilibrium(TIP_OUT.ice_torque[0])
    sol = solve_ivp(rhs, (plan.start, plan.contact_time + 0.05), x0, events=far_edge, rtol=1e-8, atol=1e-11,
                    max_step=4e-3)
    assert_allclose(sol.t_events[0][0], plan.contact_time, atol=2e-4)
    assert_allclose(-sol.y_events[0][0][3], plan.contact_speed, rtol=2e-2)
    end = solve_ivp(rhs, (sol.t_events[0][0], plan.end), sol.y_events[0][0], rtol=1e-8, atol=1e-11,
                    max_step=4e-3)
    # at rest in the target equilibrium: twists to 0.1 %, speeds to 1e-3 rad/s (the contact speed is 0.1)
    target = lm.equilibrium(TIP_OUT.ice_torque[1])
    assert_allclose(end.y[:2, -1], target[:2], rtol=1e-3)
    assert_allclose(end.y[2:, -1], 0.0, atol=1e-3)


def test_plan_replayed_open_loop_on_the_plant(suv):
    """The planned inputs on the detailed plant, no dead time, no feedback: contact near the planned speed.

    The three-mass model is identified in contact; on the detailed chain the crossing
    is off by what the model misses, most in the high gears (the note of issue 11).
    """
    gears = (1, 2)
    models = _models(suv, gears)
    trace = simulate(suv, [Case(g, "lash_aware", 0.0, 0.0, 0.0) for g in gears], TIP_OUT, models)
    for row in range(len(gears)):
        m = trace_metrics(suv, TIP_OUT, trace, row)
        assert m.lash_crossings == 1
        assert_allclose(m.impact_speed, 0.1, rtol=0.15)


@pytest.mark.parametrize("rate", [None, 600.0])
def test_plan_respects_the_limits(suv, rate):
    # 600 N m/s: the crossing's own ICE step (from the unload's end to the torque without lash
    # torque) exceeded it by up to 52 % in 7th gear before the crossing was checked against it
    controller = suv.controller if rate is None else dataclasses.replace(suv.controller, ice_torque_rate_limit=rate)
    for gear in suv.gears:
        lm = lash_model(suv, gear, gear_structure(suv, gear).three_mass, INITIAL_SPEED)
        plan = plan_reversal(lm, *TIP_OUT.ice_torque, TIP_OUT.start, controller)
        t = np.linspace(plan.start, plan.end, 8001)
        u_ice, u_em, _ = plan.evaluate(t)
        assert np.max(np.abs(np.diff(u_ice) / np.diff(t))) <= 1.001 * controller.ice_torque_rate_limit
        assert np.max(np.abs(u_em)) <= 0.5 * suv.controller.em_torque_limit * 1.001
        assert_allclose(u_ice[[0, -1]], TIP_OUT.ice_torque, atol=1e-6)
        assert abs(u_em[-1]) < 1e-6


# ------------------------------------------------------------------ the strategy

def test_lash_aware_is_compensated_where_nothing_reverses(suv, sedan):
    for vehicle, scenario in ((suv, Scenario("tip-in", (20.0, 250.0), 0.05, 0.5)),
                              (sedan, Scenario("tip-out", (150.0, -30.0), 0.05, 0.5))):
        models = _models(vehicle, (2, 5))
        cases = [Case(g, s, 0.012, 0.010, 40.0) for g in (2, 5) for s in ("compensated", "lash_aware")]
        trace = simulate(vehicle, cases, scenario, models)
        for signal in (trace.u_ice, trace.em_command, trace.y, trace.acceleration):
            assert_allclose(signal[1::2], signal[0::2], rtol=0, atol=1e-9)


def test_lash_aware_crosses_softly(suv):
    """Against compensated on the SUV (1st and 7th gear): smaller impact, less oscillation.

    The oscillation is compared after each strategy's own transition (the gear's shared
    window starts after lash_aware's longer plan, when compensated has settled too).
    """
    models = _models(suv, (1, 7))
    cases = [Case(g, s, 0.012, 0.010, 60.0) for g in (1, 7) for s in ("compensated", "lash_aware")]
    trace = simulate(suv, cases, TIP_OUT, models)
    m = [trace_metrics(suv, TIP_OUT, trace, r) for r in range(4)]
    for row in (0, 2):
        comp, lash = m[row], m[row + 1]
        assert lash.stable
        assert lash.impact_speed <= 0.5 * comp.impact_speed
        own = [np.ptp(trace.y[r, trace.t >= TIP_OUT.start + trace.transition_time[r]]) for r in (row, row + 1)]
        assert own[1] <= 0.5 * own[0]
        assert lash.overshoot <= 0.05


def test_lash_model_without_lash_is_none(sedan):
    assert lash_model(sedan, 1, gear_structure(sedan, 1).three_mass, INITIAL_SPEED) is None


def test_lash_model_gap_dynamics(suv):
    """In the gap the vehicle coasts on the road load alone; in contact the linear model holds."""
    m = gear_structure(suv, 3).three_mass
    lm = LashModel(m, 0.01, 100.0)
    x = np.array([0.001, 0.0, 0.2, -0.3])
    d = lm.derivative(x, 50.0, 10.0)
    # w3' = -load / J3 and w2' from the upstream two-mass alone
    w2_dot = (m.c1 * x[0] + m.d1 * x[2] + 10.0) / m.J2
    assert_allclose(d[3], w2_dot / m.ig + 100.0 / m.J3)
    shifted = np.array([0.001, 0.02, 0.2, -0.3])
    linear = m.A @ (shifted - [0, 0.01, 0, 0]) + m.B @ [50.0, 10.0] + lm.load_vector * 100.0
    assert_allclose(lm.derivative(shifted, 50.0, 10.0), linear)


def test_an_untuned_van_with_two_lashes_in_series():
    """tests/data/p2-van-6at-lash.toml: propeller-shaft and drive-shaft lash, fractional dead times, grade."""
    from pathlib import Path

    from ajcli.vehicle import load_vehicle
    van = load_vehicle(Path(__file__).parent / "data" / "p2-van-6at-lash.toml")
    lm = lash_model(van, 3, gear_structure(van, 3).three_mass, INITIAL_SPEED)
    assert_allclose(lm.half_gap, 0.5 * (0.04 + 0.01))           # both at the wheel side of the final drive
    # tip-out in 5th: settles after a few irregular half-waves (judged unstable before the stability
    # verdict measured the window's tail about its own trend, metrics.is_settling)
    for scenario, gear in ((van.scenarios[0], 3), (van.scenarios[1], 4), (van.scenarios[0], 5)):
        models = _models(van, (gear,))
        cases = [Case(gear, s, van.ecu.measurement_dead_time, van.ecu.actuator_dead_time, van.controller.feedback_gain)
                 for s in ("p_feedback", "compensated", "lash_aware")]
        trace = simulate(van, cases, scenario, models)
        p, comp, lash = (trace_metrics(van, scenario, trace, r) for r in range(3))
        assert lash.stable and lash.overshoot <= 0.05
        assert lash.impact_speed <= 0.5 * comp.impact_speed
        assert lash.oscillation <= 0.5 * min(m.oscillation for m in (p, comp) if m.stable)


def test_the_scheduled_variant_measured_against_the_switched_one(suv, monkeypatch):
    """The alternative kept for the comparison (lash_control.GAP_FEEDBACK): linear law, gain off in the gap.

    On the SUV it leaves more oscillation than the switched model's prediction (the note of issue 11).
    """
    import ajcli.lash_control as lash_control
    models = _models(suv, (6,))
    results = {}
    for variant in ("hybrid", "scheduled"):
        monkeypatch.setattr(lash_control, "GAP_FEEDBACK", variant)
        trace = simulate(suv, [Case(6, "lash_aware", 0.012, 0.010, 60.0)], TIP_OUT, models)
        results[variant] = trace_metrics(suv, TIP_OUT, trace, 0)
    assert results["scheduled"].stable and results["hybrid"].stable
    assert results["hybrid"].oscillation < 0.5 * results["scheduled"].oscillation
