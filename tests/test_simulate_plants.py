"""simulate_plants: several plants as lanes of the same kernel calls, each bit for bit its simulate() alone.

The reference is simulate() of each plant on its own (the kernel with the plant's matrices
broadcast to its lanes, itself held to the numpy loop in test_kernel.py); the plants are Monte
Carlo samples (uncertainty.draw / perturbed: every inertia, stiffness, damping, the damper table,
friction, lash, road and both dead times differ), so each lane has its own matrices, sub-step
schedule, chain and laws. Nothing may differ in any bit: the kernel's per-lane layout does the
same operations in the same order for a lane as the shared one.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ajcli import kernel
from ajcli.robust import make_plan, run_one_sample, run_samples
from ajcli.simulation import Case, simulate, simulate_plants, simulate_scenarios
from ajcli.structure import gear_structure
from ajcli.uncertainty import DEFAULT_UNCERTAINTY, draw, perturbed
from ajcli.vehicle import DamperCharacteristic, load_vehicle

ROOT = Path(__file__).parent.parent
#: An untuned vehicle: lash on the stiff gearbox coupling, a damper table, fractional dead times.
PICKUP = ROOT / "tests" / "data" / "p2-pickup-6at-gearbox-lash.toml"
ARRAYS = ("t", "acceleration", "y", "u_ice", "u_em", "transition_time", "window_start", "final_acceleration",
          "y_measured", "em_command", "lash_twist", "lash_torque")


def assert_identical(alone, together) -> None:
    """Every array of the two Traces equal, energy terms, lash traces and contact events included."""
    for name in ARRAYS:
        a, b = getattr(alone, name), getattr(together, name)
        assert (a is None) == (b is None), name
        assert a is None or np.array_equal(a, b), name
    assert alone.lash_width == together.lash_width
    assert alone.energy.keys() == together.energy.keys()
    for key in alone.energy:
        assert np.array_equal(alone.energy[key], together.energy[key]), key
    assert (alone.contacts is None) == (together.contacts is None)
    for a, b in zip(alone.contacts or (), together.contacts or ()):
        assert np.array_equal(a.time, b.time) and np.array_equal(a.speed, b.speed) and np.array_equal(a.made, b.made)


def samples_of(vehicle, n: int, seed: int = 5) -> list:
    """The nominal vehicle and ``n`` Monte Carlo samples of its default uncertainty."""
    draws = draw(vehicle, vehicle.uncertainty or DEFAULT_UNCERTAINTY, n, seed)
    return [vehicle] + [perturbed(vehicle, draws.row(i)) for i in range(n)]


def check_plants(vehicle, plants, strategies, gears, monkeypatch) -> None:
    models = {g: gear_structure(vehicle, g).three_mass for g in gears}
    cases = [[Case(g, s, p.ecu.measurement_dead_time, p.ecu.actuator_dead_time, vehicle.controller.feedback_gain,
                   vehicle.ecu.measurement_dead_time, vehicle.ecu.actuator_dead_time) for g in gears for s in strategies]
             for p in plants]
    calls, run_group = [], kernel.run_group
    monkeypatch.setattr(kernel, "run_group", lambda g, *a: calls.append(g) or run_group(g, *a))
    for scenario in vehicle.scenarios:
        calls.clear()
        together = simulate_plants(plants, cases, scenario, models, track_energy=True, design_vehicle=vehicle)
        # not vacuous: the plants did share kernel calls, with a lane of each plant in one of them
        assert any(g.per_lane and g.u_ice.shape[0] > len(cases[0]) for g in calls), scenario.name
        for plant, plant_cases, trace in zip(plants, cases, together):
            assert_identical(simulate(plant, plant_cases, scenario, models, track_energy=True,
                                      design_vehicle=vehicle), trace)


def test_samples_of_the_sedan_are_each_their_own_simulation(sedan, monkeypatch):
    check_plants(sedan, samples_of(sedan, 3), ("none", "p_feedback", "compensated"), (1, 8), monkeypatch)


def test_samples_of_the_suv_through_its_lash_with_lash_aware(suv, monkeypatch):
    """The SUV's tip-out reverses the drive-shaft lash: lash_aware's switched terms (gap_kernel.py) and the
    contact events run on the per-lane kernel as well."""
    check_plants(suv, samples_of(suv, 2)[1:], ("p_feedback", "compensated", "lash_aware"), (1,), monkeypatch)


def test_samples_of_an_untuned_pickup_and_damper_tables_of_different_lengths(monkeypatch):
    """The pickup's lash sits on the gearbox; one more plant has a damper table with two more knots (on the
    same line segments), so the group's tables are zero-padded for the shorter ones."""
    pickup = load_vehicle(PICKUP)
    damper = next(c for c in pickup.couplings if c.characteristic is not None)
    twist, torque = damper.characteristic.twist, damper.characteristic.torque
    finer = DamperCharacteristic((2 * twist[0],) + twist + (2 * twist[-1],),
                                 (torque[0] + (torque[0] - torque[1]) / (twist[0] - twist[1]) * twist[0],)
                                 + torque + (torque[-1] + (torque[-1] - torque[-2]) / (twist[-1] - twist[-2])
                                             * twist[-1],))
    longer = dataclasses.replace(pickup, couplings=tuple(
        dataclasses.replace(c, characteristic=finer) if c is damper else c for c in pickup.couplings))
    check_plants(pickup, samples_of(pickup, 2) + [longer], ("p_feedback", "compensated"), (1, 6), monkeypatch)


def test_a_kernel_group_refuses_lanes_of_different_law_structures(sedan):
    """The laws' branches are the group's (kernel.py, "Per-lane plants"): lanes with friction next to lanes
    without are refused, not computed with the wrong branch."""
    captured, run_group = [], kernel.run_group
    kernel.run_group = lambda g, *a: captured.append(g) or run_group(g, *a)
    try:
        plants = samples_of(sedan, 3)
        models = {1: gear_structure(sedan, 1).three_mass}
        cases = [[Case(1, "p_feedback", p.ecu.measurement_dead_time, p.ecu.actuator_dead_time, 20.0)] for p in plants]
        simulate_plants(plants, cases, sedan.scenarios[0], models, design_vehicle=sedan)
    finally:
        kernel.run_group = run_group
    group = next(g for g in captured if g.per_lane and g.u_ice.shape[0] > 1)
    friction = group.laws.hysteresis.copy()
    friction[0] = np.where(friction[0] > 0, 0.0, 1.0)    # lane 0 rubs where the others do not, and vice versa
    with pytest.raises(ValueError, match="differ in their friction"):
        kernel.run_group(dataclasses.replace(group, laws=dataclasses.replace(group.laws, hysteresis=friction)))


def test_robust_samples_run_together_give_each_sample_s_rows_alone(sedan):
    plan = make_plan(sedan, gears=(2, 5))
    draws = draw(sedan, DEFAULT_UNCERTAINTY, 4, 11)
    values = [draws.row(i) for i in range(4)]
    for alone, together in zip([run_one_sample(plan, v) for v in values], run_samples(plan, values)):
        assert np.array_equal(alone, together, equal_nan=True)


def test_the_scenarios_of_samples_run_together_are_each_their_own_simulation(sedan, monkeypatch):
    """simulate_scenarios: both scenarios of every plant in the same kernel calls (the sedan's have one run
    length), each trace bit for bit simulate() of its plant and scenario alone."""
    plants = samples_of(sedan, 2)
    gears = (3, 7)
    models = {g: gear_structure(sedan, g).three_mass for g in gears}
    cases = [[Case(g, s, p.ecu.measurement_dead_time, p.ecu.actuator_dead_time, sedan.controller.feedback_gain,
                   sedan.ecu.measurement_dead_time, sedan.ecu.actuator_dead_time)
              for g in gears for s in ("p_feedback", "compensated")] for p in plants]
    calls, run_group = [], kernel.run_group
    monkeypatch.setattr(kernel, "run_group", lambda g, *a: calls.append(g) or run_group(g, *a))
    together = simulate_scenarios(plants, cases, sedan.scenarios, models, track_energy=True, design_vehicle=sedan)
    # not vacuous: a call holds lanes of both scenarios (their initial ICE torques differ)
    assert any(g.per_lane and len({float(u) for u in g.u_ice[:, 0]}) == 2 for g in calls)
    assert len(together) == len(sedan.scenarios)
    for scenario, traces in zip(sedan.scenarios, together):
        for plant, plant_cases, trace in zip(plants, cases, traces):
            assert_identical(simulate(plant, plant_cases, scenario, models, track_energy=True,
                                      design_vehicle=sedan), trace)


def test_robust_rows_do_not_depend_on_the_order_or_company_of_the_samples(sedan):
    """A task's samples in another order, or with other samples beside them, give every sample the same
    rows bit for bit: no lane reads another lane's plant, controller or traces."""
    plan = make_plan(sedan, gears=(1, 6))
    draws = draw(sedan, DEFAULT_UNCERTAINTY, 6, 3)
    values = [draws.row(i) for i in range(6)]
    forward = run_samples(plan, values)
    backward = run_samples(plan, values[::-1])[::-1]
    pairs = run_samples(plan, values[4:]) + run_samples(plan, values[:4])
    for a, b, c in zip(forward, backward, pairs[2:] + pairs[:2]):
        assert np.array_equal(a, b, equal_nan=True) and np.array_equal(a, c, equal_nan=True)
    assert not np.array_equal(forward[0], forward[1], equal_nan=True)       # the samples do differ


def test_the_plants_of_one_design_share_their_window_starts(sedan, monkeypatch):
    """With a design vehicle every plan is the design's: window_start runs once per scenario and gear, not per
    plant (and the traces keep the values simulate() finds alone, test above)."""
    import ajcli.simulation as simulation
    plants = samples_of(sedan, 3)
    models = {g: gear_structure(sedan, g).three_mass for g in (2, 5)}
    cases = [[Case(g, "p_feedback", p.ecu.measurement_dead_time, p.ecu.actuator_dead_time, 30.0,
                   sedan.ecu.measurement_dead_time, sedan.ecu.actuator_dead_time) for g in (2, 5)] for p in plants]
    calls, window_start = [], simulation.window_start
    monkeypatch.setattr(simulation, "window_start", lambda context, gear: calls.append(gear) or window_start(context, gear))
    together = simulate_scenarios(plants, cases, sedan.scenarios, models, design_vehicle=sedan)
    assert sorted(calls) == sorted([2, 5] * len(sedan.scenarios))
    for scenario, traces in zip(sedan.scenarios, together):
        alone = simulate(plants[-1], cases[-1], scenario, models, design_vehicle=sedan)
        assert np.array_equal(alone.window_start, traces[-1].window_start)


def test_the_plants_of_one_design_share_their_commands(sedan, monkeypatch):
    """With a design vehicle every plan and controller is the design's (it reads neither the plant nor its dead
    times): a batch's commands (plans, ICE torques, the controllers' kernel forms) are built once per scenario for
    every plant, and each plant's traces stay those of simulate() alone, bit for bit. On the numpy
    loop (compiled=False) the controllers are stepped, so every plant builds its own."""
    import ajcli.simulation as simulation
    plants = samples_of(sedan, 3)
    models = {g: gear_structure(sedan, g).three_mass for g in (2, 5)}
    cases = [[Case(g, s, p.ecu.measurement_dead_time, p.ecu.actuator_dead_time, 30.0,
                   sedan.ecu.measurement_dead_time, sedan.ecu.actuator_dead_time)
              for g in (2, 5) for s in ("p_feedback", "compensated")] for p in plants]
    built, init = [], simulation._Commands.__init__
    monkeypatch.setattr(simulation._Commands, "__init__", lambda self, *a, **k: built.append(1) or init(self, *a, **k))
    together = simulate_scenarios(plants, cases, sedan.scenarios, models, track_energy=True, design_vehicle=sedan)
    assert len(built) == len(sedan.scenarios)
    for scenario, traces in zip(sedan.scenarios, together):
        for plant, case, trace in zip(plants, cases, traces):
            assert_identical(simulate(plant, case, scenario, models, track_energy=True, design_vehicle=sedan), trace)
        assert len({id(trace.window_start) for trace in traces}) == len(traces)     # each trace its own arrays
    built.clear()
    simulate_scenarios(plants, cases, sedan.scenarios[:1], models, design_vehicle=sedan, compiled=False)
    assert len(built) == len(plants)


def test_a_design_and_its_robustness_section_load_no_compiled_code_after_load_compiled_code():
    """pipeline.load_compiled_code (ajcli design, before it forks its workers) loads every compiled function of
    ajcli that a design of the sedan, its scenarios and its robustness section's tasks call, with their argument
    types (both kernel layouts: a shared plant, per-lane plants): in the same fresh process, the design and a
    task of two samples (per-lane plants) add no signature to any of them (each worker would load its own, about
    0.09 s of CPU)."""
    import subprocess
    import sys

    from references import SEDAN

    code = ("import sys\nimport ajcli.pipeline as p\nfrom numba.core.dispatcher import Dispatcher\n"
            "from ajcli import robust\nfrom ajcli.uncertainty import DEFAULT_UNCERTAINTY, draw\n"
            "from ajcli.vehicle import load_vehicle\n"
            "p.load_compiled_code()\n"
            "def signatures():\n"
            "    return {f'{n}.{k}': len(f.signatures) for n, m in list(sys.modules.items()) if n.startswith('ajcli')\n"
            "            for k, f in vars(m).items() if isinstance(f, Dispatcher)}\n"
            "before = signatures()\n"
            f"v = load_vehicle({str(SEDAN)!r})\n"
            "p.design(v, gears=(3,), jobs=1)\n"
            "plan = robust.make_plan(v, gears=(3,))\n"
            "values = draw(v, DEFAULT_UNCERTAINTY, 2, 1)\n"
            "robust.run_samples(plan, [values.row(0), values.row(1)])\n"
            "after = signatures()\n"
            "print(sorted(k for k in after if after[k] != before.get(k, 0)))\n"
            "print(before['ajcli.kernel._loop'])\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split("\n")[:2] == ["[]", "2"], done.stdout


def test_load_compiled_code_without_the_per_lane_layout():
    """load_compiled_code(per_lane=False) (a sweep's parent: a sweep runs shared plants only) loads the kernel's
    shared layout alone; the default loads both."""
    import subprocess
    import sys

    code = ("import ajcli.pipeline as p\nfrom ajcli import kernel\np.load_compiled_code(per_lane=False)\n"
            "print(len(kernel._loop.signatures))\np.load_compiled_code()\nprint(len(kernel._loop.signatures))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["1", "2"]
