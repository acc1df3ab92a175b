"""Ratings from absolute thresholds, the [report] keys, and the recommendation rule."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ajcli.comfort import ComfortMetrics
from ajcli.errors import VehicleFileError
from ajcli.metrics import LoadChangeMetrics
from ajcli.rating import Rating, best_strategy, rate, recommend
from ajcli.vehicle import ReportThresholds, default_vehicle_path, parse_vehicle

T = ReportThresholds()


def metrics(oscillation=0.01, overshoot=0.01, stable=True):
    return LoadChangeMetrics(stable, overshoot, 0.3, 0.1, 10.0, oscillation)


def comfort(residual=0.01):
    return ComfortMetrics(0.3, 0.4, 0.5, residual, 10.0, 1.0, 0.05)


def test_levels_follow_each_threshold():
    assert rate(metrics(), comfort(), T).level == "good"
    assert rate(metrics(oscillation=0.2), comfort(), T).level == "acceptable"
    assert rate(metrics(oscillation=0.6), comfort(), T).level == "poor"
    assert rate(metrics(overshoot=0.07), comfort(), T).level == "acceptable"
    assert rate(metrics(overshoot=0.117), comfort(), T).level == "poor"
    assert rate(metrics(), comfort(0.1), T).level == "acceptable"
    assert rate(metrics(), comfort(0.4), T).level == "poor"
    assert rate(LoadChangeMetrics(False), ComfortMetrics(), T).level == "unstable"


def test_reasons_name_the_criterion_and_the_limit():
    r = rate(metrics(oscillation=0.445, overshoot=0.188), comfort(), T)
    assert r.level == "poor"
    assert r.reasons == ("oscillation 0.445 rad/s > 0.1 rad/s", "overshoot 18.8 % > 10 %")


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 2), st.floats(0, 0.5), st.floats(0, 1))
def test_no_load_change_is_good_beyond_a_good_threshold(oscillation, overshoot, residual):
    # the finding: SUV tip-out, compensated overshooting 11.7-18.8 % was green
    r = rate(metrics(oscillation, overshoot), comfort(residual), T)
    beyond = oscillation > T.oscillation_good or overshoot > T.overshoot_good or residual > T.residual_mtvv_good
    assert (r.level == "good") == (not beyond)
    if overshoot > T.overshoot_acceptable:
        assert r.level == "poor"


def test_best_strategy_prefers_the_better_level_then_the_lower_score():
    ratings = {"none": Rating("poor", 50.0), "feedforward": Rating("good", 0.5),
               "p_feedback": Rating("acceptable", 1.2), "compensated": Rating("good", 0.2)}
    assert best_strategy(ratings) == "compensated"
    assert best_strategy({"a": Rating("unstable", float("inf"))}) is None


GAIN = ("p_feedback", "compensated")


def test_recommendation_of_a_feedback_strategy_keeps_the_file_gain_when_affordable():
    ratings = {"tip-in": {"none": Rating("poor", 9.0), "feedforward": Rating("acceptable", 2.0),
                          "p_feedback": Rating("good", 0.5), "compensated": Rating("acceptable", 1.5)}}
    r = recommend(ratings, 30.0, 40.0, 1.5, GAIN, "p_feedback", {"p_feedback": True, "compensated": True})
    assert (r.strategy, r.gain, r.rating, r.gain_simulated) == ("p_feedback", 30.0, "good", True)


def test_recommendation_lowers_p_feedback_to_the_affordable_gain():
    ratings = {"tip-out": {"none": Rating("poor", 9.0), "feedforward": Rating("poor", 10.0),
                           "p_feedback": Rating("acceptable", 3.2), "compensated": Rating("poor", 4.4)}}
    r = recommend(ratings, 60.0, 50.96, 1.5, GAIN, "p_feedback", {"p_feedback": False, "compensated": True})
    assert r.strategy == "p_feedback" and r.gain <= 50.96 and not r.gain_simulated
    assert "safety factor" in r.reason


def test_worst_scenario_decides_and_linear_instability_excludes():
    ratings = {"tip-in": {"feedforward": Rating("good", 0.1), "compensated": Rating("good", 0.1)},
               "tip-out": {"feedforward": Rating("poor", 10.0), "compensated": Rating("acceptable", 4.0)}}
    assert recommend(ratings, 60.0, 80.0, 1.5, GAIN, "p_feedback", {"compensated": True}).strategy == "compensated"
    r = recommend(ratings, 60.0, 80.0, 1.5, GAIN, "p_feedback", {"compensated": False})
    assert (r.strategy, r.gain) == ("feedforward", None)


def test_nothing_settles_nothing_recommended():
    r = recommend({"s": {"none": Rating("unstable", float("inf"))}}, 1.0, 1.0, 1.5, GAIN, "p_feedback", {})
    assert r.strategy is None and r.rating == "unstable"


def _sedan_with(report: str) -> str:
    return default_vehicle_path().read_text(encoding="utf-8") + "\n[report]\n" + report


def test_report_thresholds_are_read_with_defaults():
    v = parse_vehicle(_sedan_with("overshoot_good = 0.02\n"), "x.toml")
    assert v.report.overshoot_good == 0.02 and v.report.oscillation_acceptable == T.oscillation_acceptable
    assert parse_vehicle(default_vehicle_path().read_text(encoding="utf-8"), "x.toml").report == T


@pytest.mark.parametrize("text, key, message", [
    ("overshoot_good = 0.2\n", "report.overshoot_good", "must not exceed overshoot_acceptable"),
    ("oscillation_good = -1.0\n", "report.oscillation_good", "must be positive"),
    ("residual_mtvv_good = 'a'\n", "report.residual_mtvv_good", "must be a number"),
    ("overshot_good = 0.1\n", "report.overshot_good", "did you mean"),
])
def test_bad_report_thresholds_name_the_key(text, key, message):
    with pytest.raises(VehicleFileError) as err:
        parse_vehicle(_sedan_with(text), "x.toml")
    assert any(k == key and message in m for k, m in err.value.problems), err.value.problems
