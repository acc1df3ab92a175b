"""The strategies registry: every other module reads it, so a new entry is all a strategy takes."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from ajcli import strategies
from ajcli.cli import main
from ajcli.simulation import Case, simulate
from ajcli.structure import gear_structure
from ajcli.sweeps import sweep, sweep_cases
from ajcli.vehicle import Scenario

from references import SEDAN


class DelayedCopy:
    """A controller with state of its own: P feedback that remembers its last command (for the test only)."""

    def __init__(self, gains, references):
        self.inner = strategies.PFeedbackBatch(gains, references)
        self.last = None

    def step(self, y_measured):
        self.last = self.inner.step(y_measured)
        return self.last


def _copy_controller(context, cases, plans):
    return DelayedCopy(np.array([c.gain for c in cases]), np.array([p.reference for p in plans]))


P = strategies.REGISTRY["p_feedback"]
#: A sixth strategy: behaves as p_feedback, through a controller class and factory of its own.
SIXTH = dataclasses.replace(P, name="p_copy", definition="a copy of p_feedback for the registry test",
                            controller=_copy_controller, colour="#9467bd", line_style="--", p_loop=False)
#: A seventh that the gain changes but the dead time does not (it is simulated at the file's dead times).
GAIN_ONLY = dataclasses.replace(SIXTH, name="gain_only", definition="P feedback at the file's dead times",
                                swept=frozenset({"gain"}), colour="#8c564b")


@pytest.fixture
def sixth(monkeypatch):
    monkeypatch.setitem(strategies.REGISTRY, SIXTH.name, SIXTH)
    monkeypatch.setitem(strategies.REGISTRY, GAIN_ONLY.name, GAIN_ONLY)


def assert_same_metrics(a: dict, b: dict) -> None:
    """Metrics of results.json equal, numbers to 1e-9 relative (p_copy in numpy, p_feedback on the kernel)."""
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], float):
            assert b[key] == pytest.approx(a[key], rel=1e-9, abs=1e-12), key
        elif isinstance(a[key], dict):
            assert_same_metrics(a[key], b[key])
        else:
            assert a[key] == b[key], key


def test_the_registry_defines_the_five_strategies():
    assert strategies.names() == ("none", "feedforward", "p_feedback", "compensated", "lash_aware")
    assert strategies.baseline().name == "none" and strategies.p_loop_strategy().name == "p_feedback"
    for s in strategies.strategies():
        assert s.definition and s.colour
        assert (s.controller is None) == (not s.swept)
    # p_feedback and compensated both include the ICE feedforward (the README and report say so)
    for name in ("feedforward", "p_feedback", "compensated"):
        assert strategies.get(name).plan is strategies.feedforward_plan
        assert name == "feedforward" or "feedforward" in strategies.get(name).definition


def test_the_readme_states_every_definition():
    readme = (SEDAN.parents[1] / "README.md").read_text()
    for s in strategies.strategies():
        assert f"| `{s.name}` | {s.definition} |" in readme


def test_unknown_strategies_are_refused_with_the_registered_names():
    with pytest.raises(ValueError, match="unknown strategy 'pid'; one of none, feedforward"):
        Case(1, "pid", 0.01, 0.01, 30.0)
    with pytest.raises(ValueError, match="unknown swept values"):
        dataclasses.replace(P, swept=frozenset({"dead_time", "mass"}))


def test_a_sixth_strategy_through_design_results_json_and_the_report(sixth, tmp_path):
    out = tmp_path / "out"
    run = CliRunner().invoke(main, ["design", str(SEDAN), "--gear", "2", "--format", "json,html",
                                    "--jobs", "1", "--robust-samples", "0", "--out", str(out)])
    assert run.exit_code == 0, run.output
    data = json.loads((out / SEDAN.stem / "results.json").read_text())
    assert data["strategies"]["p_copy"] == SIXTH.definition
    for by_strategy in data["gears"][0]["scenarios"].values():
        assert list(by_strategy) == ["none", "feedforward", "p_feedback", "compensated", "lash_aware", "p_copy",
                                   "gain_only"]
        # the new path (own factory and controller class) reproduces p_feedback: exactly where both run in the
        # numpy loop, to the kernel's 1e-9 (test_kernel.py) where p_feedback runs on the kernel (it has a form)
        assert by_strategy["p_copy"] == by_strategy["gain_only"]
        assert_same_metrics(by_strategy["p_copy"], by_strategy["p_feedback"])
    html = (out / SEDAN.stem / "report.html").read_text()
    assert SIXTH.definition in html
    assert html.count("<td class=\"\">p_copy</td>") == len(data["gears"][0]["scenarios"])   # a metrics row each
    assert html.count(">p_copy</th>") == 1                                                 # a comfort column
    assert "stroke: #9467bd" in html and "stroke-dasharray" in html                         # drawn in its style


def test_a_sixth_strategy_in_the_sweep(sixth, sedan):
    taus, gains = [0.0, 0.03], [60.0, 300.0]
    cases = sweep_cases(sedan, taus, None, gains, [1])
    per_strategy = {name: sum(c.strategy == name for c in cases) for name in strategies.names()}
    assert per_strategy == {"none": 1, "feedforward": 1, "p_feedback": 4, "compensated": 4, "lash_aware": 4,
                            "p_copy": 4, "gain_only": 2}
    result = sweep(sedan, taus, None, gains, gears=[1], jobs=1)
    rows = {(r.strategy, r.measurement_dead_time, r.gain): r for r in result.rows}
    for m in taus:
        for k in gains:
            p, copy = rows[("p_feedback", m, k)], rows[("p_copy", m, k)]
            assert_same_metrics({"stable": copy.stable, "oscillation": copy.oscillation, "peak_jerk": copy.peak_jerk},
                                {"stable": p.stable, "oscillation": p.oscillation, "peak_jerk": p.peak_jerk})
            assert copy.analysis_stable is None and p.analysis_stable is not None
            assert rows[("gain_only", m, k)].to_dict() | {"measurement_dead_time": 0, "total_dead_time": 0} == \
                rows[("gain_only", taus[0], k)].to_dict() | {"measurement_dead_time": 0, "total_dead_time": 0}
    assert {c.measurement_dead_time for c in cases if c.strategy == "gain_only"} == \
        {sedan.ecu.measurement_dead_time}
    # unstable at 30 ms with K = 300 (the sweep tests' band), so the stability map must show it
    assert not rows[("p_copy", 0.03, 300.0)].stable
    run = CliRunner().invoke(main, ["sweep", str(SEDAN), "--tau-ms", "0,30", "--gain", "60,300", "--gear", "1",
                                    "--jobs", "1"])
    assert run.exit_code == 0, run.output
    assert "gear 1 K=300 p_copy" in run.output and "K=60 gain_only" in run.output


def test_a_controller_receives_the_rate_limited_plan_and_steps_once_per_sample(sedan, monkeypatch):
    seen = {}

    def recording(context, cases, plans):
        seen["plans"] = plans
        seen["controller"] = controller = DelayedCopy(np.zeros(len(cases)), np.zeros((len(cases), context.t.size)))
        return controller

    monkeypatch.setitem(strategies.REGISTRY, "recorded", dataclasses.replace(SIXTH, name="recorded",
                                                                              controller=recording))
    scenario = Scenario("tip-in", (0.0, 150.0), 0.02, 0.2)
    models = {3: gear_structure(sedan, 3).three_mass}
    trace = simulate(sedan, [Case(3, "recorded", 0.01, 0.008, 30.0), Case(3, "feedforward", 0.01, 0.008, 30.0)],
                     scenario, models)
    (plan,) = seen["plans"]
    np.testing.assert_array_equal(plan.ice_torque, trace.u_ice[0])       # what acted on the plant
    np.testing.assert_array_equal(trace.u_ice[0], trace.u_ice[1])
    assert seen["controller"].inner.k == trace.t.size                  # one step per ECU sample
    np.testing.assert_array_equal(trace.u_em[0], 0.0)


def test_the_feedforward_plan_is_computed_once_per_process_and_equals_a_fresh_fit(sedan):
    """Every context (a sweep's chunks) shares the plan of a gear; its values are the direct computation's."""
    from ajcli.feedforward import fit_transition

    scenario, models = sedan.scenarios[0], {2: gear_structure(sedan, 2).three_mass}
    t = np.arange(2001) * sedan.ecu.sample_time
    first, second = (strategies.StrategyContext(sedan, scenario, models, t.copy()) for _ in range(2))
    ff, plan = first.feedforward(2)
    assert second.feedforward(2)[1] is plan and not plan.reference.flags.writeable
    ctrl = sedan.controller
    fresh = fit_transition(models[2], *scenario.ice_torque, scenario.start, ctrl.transition_time,
                           ctrl.ice_torque_rate_limit)
    assert fresh == ff
    held = np.where(t >= scenario.start - 1e-12, fresh.interval_means(t, sedan.ecu.sample_time), scenario.ice_torque[0])
    np.testing.assert_array_equal(plan.ice_torque, held)
    np.testing.assert_array_equal(plan.reference, fresh.evaluate(t).r)
    np.testing.assert_array_equal(second.reference_ahead(2, 0.008), fresh.evaluate(t + 0.008).r)
    shorter = strategies.StrategyContext(sedan, scenario, models, t[:1000])
    assert shorter.feedforward(2)[1].reference.size == 1000
