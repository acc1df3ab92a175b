import json

import numpy as np
import pytest

from ajcli.errors import DesignError
from ajcli.pipeline import design, gear_control
from ajcli.reversal import REVERSAL_NAMES
from ajcli.strategies import names
from ajcli.jsonout import dumps
from ajcli.ploop import analyse_p_loop
from ajcli.structure import gear_structure
from ajcli.vehicle import parse_vehicle

from references import SUV, edited


@pytest.fixture(scope="module")
def hard_vehicle():
    """The SUV with fractional dead times and a gain P feedback cannot stand there."""
    text = SUV.read_text()
    text = edited(text, "measurement_dead_time = 0.012", "measurement_dead_time = 0.0123")
    text = edited(text, "actuator_dead_time = 0.010", "actuator_dead_time = 0.0071")
    text = edited(text, "feedback_gain = 60.0", "feedback_gain = 150.0")
    return parse_vehicle(text, "hard.toml")


@pytest.fixture(scope="module")
def hard_result(hard_vehicle):
    return design(hard_vehicle, gears=(1, 4, 7), jobs=1)


def test_results_json_fields(hard_result):
    data = json.loads(dumps(hard_result.to_dict()))
    assert data["format"] == 1 and data["ajcli_version"]
    assert data["vehicle"] == {"name": hard_result.vehicle.name, "file": "hard.toml"}
    assert data["ecu"]["total_dead_time"] == pytest.approx(0.0123 + 0.0071 + 0.001)
    assert [g["gear"] for g in data["gears"]] == [1, 4, 7]
    for g in data["gears"]:
        assert {"gear", "gear_ratio", "total_ratio", "modes", "three_mass", "p_control", "compensated",
                "scenarios"} <= set(g)
        assert {"gain", "delay_margin", "crossover", "delay_margin_detailed", "stable_with_dead_time",
                "stable_delay_intervals"} <= set(g["p_control"])
        assert [p["gain"] for p in g["p_control_by_gain"]] == [150.0, 1500.0, 3000.0]
        assert {"stable", "closed_loop_eigenvalues"} <= set(g["compensated"])
        assert set(g["scenarios"]) == {"tip-in", "tip-out"}
        for strategies in g["scenarios"].values():
            assert set(strategies) == set(names())
            for m in strategies.values():
                assert set(m) == {"stable", "overshoot", "settling_time", "settled", "response_time", "peak_jerk",
                                  "oscillation", "impact_speed", "lash_crossings", "gap_time"}
                if not m["stable"]:                # the reversal's figures are facts of the response either way
                    assert all(m[k] is None for k in m if k not in ("stable", "settled") + REVERSAL_NAMES)
                    assert not m["settled"]
                assert (m["settling_time"] is None) == (not m["settled"])
    runs = {sc["name"]: sc["duration"] for sc in data["scenarios"]}
    for g in data["gears"]:             # no settling time is the run length: it is null then, settled false
        for name, strategies in g["scenarios"].items():
            start = next(sc["start"] for sc in data["scenarios"] if sc["name"] == name)
            assert all(m["settling_time"] is None or m["settling_time"] < runs[name] - start - 0.099
                       for m in strategies.values())


def test_compensated_holds_where_p_feedback_cannot(hard_result):
    """Done-when of the simulation issue: lash, nonlinear damper, fractional dead times, high gain."""
    unstable_p = 0
    for gear in hard_result.gears:
        assert gear.compensated.stable
        unstable_p += not gear.control.p_control.sampled.stable
        for strategies in gear.scenarios.values():
            comp, none = strategies["compensated"], strategies["none"]
            assert comp.stable
            assert comp.oscillation <= 0.5 * none.oscillation
    assert unstable_p >= 2


def test_compensated_eigenvalues_inside_unit_circle(hard_result):
    for gear in hard_result.gears:
        assert np.all(np.abs(gear.compensated.closed_loop_eigenvalues) < 1.0)


def test_feedforward_alone_on_a_linear_vehicle(sedan):
    """On a linear vehicle the feedforward removes >= 80 % of the oscillation with < 10 % overshoot."""
    result = design(sedan, jobs=1)
    for gear in result.gears:
        for strategies in gear.scenarios.values():
            ff, none = strategies["feedforward"], strategies["none"]
            assert ff.stable and ff.oscillation <= 0.2 * none.oscillation
            assert ff.overshoot < 0.10


def test_parallel_and_serial_designs_are_identical(sedan):
    one = dumps(design(sedan, gears=(2, 6), jobs=1).to_dict())
    two = dumps(design(sedan, gears=(2, 6), jobs=2).to_dict())
    assert one == two


def test_results_json_has_comfort_ratings_and_a_recommendation(hard_result):
    data = json.loads(dumps(hard_result.to_dict()))
    for g, gear in zip(data["gears"], hard_result.gears):
        for name, per in g["scenarios"].items():
            assert set(g["comfort"][name]) == set(per) == set(g["ratings"][name])
            for strategy, m in per.items():
                rating = g["ratings"][name][strategy]["rating"]
                assert rating in ("good", "acceptable", "poor", "unstable")
                assert (rating == "unstable") == (not m["stable"])
                assert (g["comfort"][name][strategy]["mtvv"] is None) == (not m["stable"])
        rec = g["recommendation"]
        assert set(rec) == {"strategy", "gain", "rating", "reason", "gain_simulated"}
        # K = 150 is far above what P feedback affords on the SUV: never recommended above the affordable gain
        if rec["strategy"] == "p_feedback":
            assert rec["gain"] <= gear.control.affordable_gain


# --------------------------------------------------------------- degenerate physics (issue 10)
def _assert_honest(result):
    """stable: true always comes with every metric, and no number of results.json is NaN."""
    data = json.loads(dumps(result.to_dict()))
    text = json.dumps(data)
    assert "NaN" not in text and "Infinity" not in text.replace('"inf"', "")
    for gear in data["gears"]:
        for strategies in gear["scenarios"].values():
            for m in strategies.values():
                if m["stable"]:
                    numbers = {k: v for k, v in m.items() if k != "stable" and not isinstance(v, bool)}
                    assert all(isinstance(v, float) and np.isfinite(v) for v in numbers.values()
                               if v is not None), m
    return data


def test_overdamped_mode_is_designed(sedan_text):
    """Drive-shaft damping 242 makes the first mode overdamped in 7th and 8th gear."""
    vehicle = parse_vehicle(edited(sedan_text, "damping = 38.0", "damping = 242.0"), "od.toml")
    data = _assert_honest(design(vehicle, gears=[8], jobs=1))
    (gear,) = data["gears"]
    assert gear["modes"][0]["damping_ratio"] > 1.0
    assert gear["compensated"]["stable"]
    assert all(m["stable"] for s in gear["scenarios"].values() for m in s.values())


def test_undamped_chain_is_designed(sedan_text):
    text = sedan_text
    for old in ("damping = 4.0", "damping = 5.0", "damping = 2.0", "damping = 10.0", "damping = 38.0"):
        text = text.replace(old, "damping = 0.0")
    data = _assert_honest(design(parse_vehicle(text, "zd.toml"), gears=[1], jobs=1))
    (gear,) = data["gears"]
    assert all(abs(m["damping_ratio"]) < 1e-9 for m in gear["modes"])
    # without damping the open chain keeps swinging: the verdict, not a crash
    assert gear["scenarios"]["tip-in"]["none"]["stable"] is False


def test_transition_lengthened_past_the_run_is_a_design_error(sedan_text):
    vehicle = parse_vehicle(edited(sedan_text, "ice_torque_rate_limit = 2000.0", "ice_torque_rate_limit = 5.0"),
                            "slow.toml")
    # every strategy of the gear shares the window after the longest transition: the first one reports it
    expected = (r"gear 1, scenario 'tip-in', none: the transition, lengthened to .* by the ICE torque "
                r"rate limit of 5 N m/s.*too late for a run of 2 s")
    with pytest.raises(DesignError, match=expected):
        design(vehicle, gears=[1], jobs=1)


def test_the_file_gain_among_the_extra_gains_is_its_own_analysis(sedan):
    """gear_control takes the file's gain in ``gains`` from p_control: the numbers analyse_p_loop gives."""
    structure = gear_structure(sedan, 2)
    k = sedan.controller.feedback_gain
    control = gear_control(sedan, structure, (k, 10 * k), scan_gains=False)
    assert control.by_gain[0] == analyse_p_loop(structure, k, sedan.ecu, scan=False)
    assert control.by_gain[1] == analyse_p_loop(structure, 10 * k, sedan.ecu, scan=False)
    scanned = gear_control(sedan, structure, (k,))
    assert scanned.by_gain[0] == scanned.p_control == analyse_p_loop(structure, k, sedan.ecu)
    assert scanned.p_control.sampled.stable_delay_intervals


def test_load_compiled_code_loads_what_the_workers_call():
    """pipeline.load_compiled_code (ajcli design, before it forks its workers) loads the crossover search's and
    the comfort filters' compiled functions with the argument types a design calls them with: a design in
    the same fresh process loads no other version of them (each worker would have loaded its own)."""
    import subprocess
    import sys

    from references import SEDAN

    code = ("import ajcli.pipeline as p\nfrom ajcli import comfort, margins\nfrom ajcli.vehicle import load_vehicle\n"
            "p.load_compiled_code()\n"
            "fns = (margins._log_gain_error, margins._brentq_log_gain_error, comfort._state_space_response,"
            " comfort._first_peak)\n"
            "before = [len(f.signatures) for f in fns]\n"
            f"p.design(load_vehicle({str(SEDAN)!r}), gears=(3,), jobs=1)\n"
            "print(before, [len(f.signatures) for f in fns])\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[1, 1, 1, 1] [1, 1, 1, 1]"


def test_every_gear_is_handed_over_before_while_gears_tasks(sedan):
    """design(while_gears=...): every gear's analysis goes to the executor before what while_gears hands it (ajcli
    design's robustness tasks), so the scenarios, which wait for every gear, never wait for a gear queued behind
    them (map's window of 2 x workers + 2 held the last gears back); the results are the same."""
    from ajcli.executor import Executor

    order = []

    class Recording(Executor):
        workers = 2

        def submit(self, func, item):
            order.append(func.__name__)
            return super().submit(func, item)

    executor = Recording()
    result = design(sedan, executor=executor, while_gears=lambda: order.append("while_gears"))
    assert order == ["_analyse_gear"] * len(sedan.gears) + ["while_gears"]
    assert dumps(result.to_dict()) == dumps(design(sedan, jobs=1).to_dict())


def test_a_design_without_traces_has_the_same_numbers(sedan):
    """design(traces=False) (ajcli design --format json: the workers do not send the scenarios' traces back) gives
    the same results.json and no traces; with them, a trace per scenario."""
    kept = design(sedan, gears=(2, 6), jobs=2)
    dropped = design(sedan, gears=(2, 6), jobs=2, traces=False)
    assert dropped.traces == {} and set(kept.traces) == {s.name for s in sedan.scenarios}
    assert dumps(dropped.to_dict()) == dumps(kept.to_dict())


def test_a_design_with_given_structures_has_the_same_numbers(sedan):
    """design(structures=...) (ajcli design: computed in the process that draws the robustness samples) gives the same
    results.json as computing them in the gear analyses; a gear not given is computed there."""
    structures = {g: gear_structure(sedan, g) for g in (2,)}
    assert dumps(design(sedan, gears=(2, 6), jobs=1, structures=structures).to_dict()) == \
        dumps(design(sedan, gears=(2, 6), jobs=1).to_dict())
