"""ajcli robust: the [uncertainty] table, the draws, the Monte Carlo and its reproducibility.

References the Monte Carlo did not produce: the nominal design (zero spreads), the sampled
P loop's spectral radius (an eigenvalue verdict per sample and the dead time where it
crosses 1, found by root finding), the Wilson interval's closed form.
"""

import dataclasses
import io
import json
import math
import time

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.optimize import brentq

from ajcli.cli import main
from ajcli.errors import DesignError, VehicleFileError
from ajcli.jsonout import dumps
from ajcli.pipeline import design
from ajcli.report.build import robust_report_html
from ajcli.ploop import sampled_radius
from ajcli.executor import Executor, shared_pool
from ajcli.robust import (make_plan, nominal_rows, queue, rank_correlation, robust, run_one_sample,
                          wilson_interval)
from ajcli.structure import gear_structure
from ajcli.uncertainty import (DEFAULT_UNCERTAINTY, MIN_FACTOR, Uncertainty, draw, parameters, perturbed,
                               unit_draws)
from ajcli.vehicle import load_vehicle, parse_vehicle
from ajcli.reversal import REVERSAL_NAMES

from references import ROOT, assert_headed_tables

COUPE = ROOT / "tests" / "data" / "robust-coupe.toml"
ONLY = ["inertias = 0.0", "stiffnesses = 0.0", "dampings = 0.0", "road = 0.0", "mass = 0.0", "dead_times = 0.0"]


def coupe_with(*lines: str, gain: float | None = None) -> str:
    """The coupe's text with its [uncertainty] table replaced by ``lines``."""
    text = COUPE.read_text().split("[uncertainty]")[0] + "[uncertainty]\n" + "\n".join(lines) + "\n"
    return text.replace("feedback_gain = 25.0", f"feedback_gain = {gain}") if gain else text


@pytest.fixture(scope="module")
def coupe():
    return load_vehicle(COUPE)


# ------------------------------------------------------------------ the table

def test_defaults_when_the_file_has_no_table(sedan, suv):
    assert sedan.uncertainty == DEFAULT_UNCERTAINTY and not sedan.uncertainty.from_file
    names = [p.name for p in parameters(sedan, DEFAULT_UNCERTAINTY)]
    assert "stiffness_drive_shaft" in names and "measurement_dead_time" in names and "mass" in names
    assert not {"lash", "friction", "damper_table"} & set(names)       # the sedan has none of them
    suv_names = [p.name for p in parameters(suv, DEFAULT_UNCERTAINTY)]
    assert {"lash", "friction", "damper_table"} <= set(suv_names)
    assert "stiffness_torsional_damper" not in suv_names                # the table is the damper's spring


def test_member_keys_beat_their_group(coupe):
    u = coupe.uncertainty
    assert u.from_file and u.distribution == "normal" and u.sampling == "sobol"
    assert u.spread("stiffness_drive_shaft") == 0.15 and u.spread("stiffness_gearbox") == 0.08
    assert u.spread("measurement_dead_time") == 0.002 and u.spread("mass") == 0.10      # a default


@pytest.mark.parametrize("lines, words", [
    (["stiffnesses = -0.1"], ["uncertainty.stiffnesses: must not be negative"]),
    (["stifness_drive_shaft = 0.1"], ["uncertainty.stifness_drive_shaft: unknown key",
                                       "did you mean 'stiffness_drive_shaft'"]),
    (["distribution = \"gauss\""], ["uncertainty.distribution: must be one of uniform, normal"]),
    (["sampling = \"random\""], ["uncertainty.sampling: must be one of sobol, lhs"]),
    (["mass = 1.5"], ["uncertainty.mass: must be at most 1"]),
    (["dead_times = 0.5"], ["uncertainty.dead_times: must be at most 0.1 s"]),
    (["lash = \"big\""], ["uncertainty.lash: must be a number"]),
])
def test_bad_tables_are_refused_with_the_key(lines, words):
    with pytest.raises(VehicleFileError) as err:
        parse_vehicle(coupe_with(*lines), "bad.toml")
    for word in words:
        assert word in str(err.value)


# ------------------------------------------------------------------ the draws

def test_uniform_draws_stay_in_their_band_and_are_reproducible(coupe):
    u = dataclasses.replace(coupe.uncertainty, distribution="uniform")
    d = draw(coupe, u, 64, seed=3)
    for j, p in enumerate(d.parameters):
        centre = 1.0 if p.relative else p.nominal
        assert np.all(np.abs(d.values[:, j] - centre) <= p.spread + 1e-15)
        assert np.ptp(d.values[:, j]) > 1.5 * p.spread        # Sobol fills the band
    assert np.array_equal(draw(coupe, u, 64, seed=3).values, d.values)
    assert not np.array_equal(draw(coupe, u, 64, seed=4).values, d.values)
    # the Sobol prefix does not depend on the sample count: sample I is the same in every run
    assert np.array_equal(draw(coupe, u, 40, seed=3).values, d.values[:40])
    lhs = unit_draws(3, 10, "lhs", 1)
    assert all(sorted(np.floor(lhs[:, j] * 10).astype(int)) == list(range(10)) for j in range(3))


def test_the_sampler_can_load_in_the_background():
    """``ajcli design`` imports scipy.stats in a thread while its workers run; a fresh process shows the
    thread does the import (ajcli.uncertainty itself does not) and that draws work after it."""
    import subprocess
    import sys

    code = ("import sys\nfrom ajcli.uncertainty import import_in_background\n"
            "before = 'scipy.stats' in sys.modules\nthread = import_in_background()\nthread.join()\n"
            "print(before, thread.daemon, 'scipy.stats' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "True", "True"]


def test_normal_draws_are_truncated_at_the_physical_bound_and_counted():
    v = parse_vehicle(coupe_with(*ONLY, "distribution = \"normal\"", "inertia_em = 0.9",
                                 "measurement_dead_time = 0.01"), "wide.toml")
    d = draw(v, v.uncertainty, 512, seed=1)
    names = [p.name for p in d.parameters]
    assert names == ["inertia_em", "measurement_dead_time"]
    em, ms = d.values[:, 0], d.values[:, 1]
    assert em.min() == MIN_FACTOR and ms.min() == 0.0
    # P(1 + 0.9 z < 0.1) = P(z < -1) = 15.9 %; P(0.006 + 0.01 z < 0) = P(z < -0.6) = 27.4 %
    assert abs(np.mean(d.truncated[:, 0]) - 0.1587) < 0.02
    assert abs(np.mean(d.truncated[:, 1]) - 0.2743) < 0.02
    assert d.truncated_samples == np.count_nonzero(d.truncated.any(axis=1))
    assert d.truncated_by_parameter() == {"inertia_em": int(d.truncated[:, 0].sum()),
                                          "measurement_dead_time": int(d.truncated[:, 1].sum())}
    # the draws kept follow the normal above the bound: mean 1 + 0.9 phi(1) / (1 - Phi(1)) = 1.2589
    assert abs(np.mean(em[~d.truncated[:, 0]]) - 1.2589) < 0.02


def test_perturbed_applies_factors_and_dead_times(suv):
    values = {"inertia_em": 1.1, "stiffness_gearbox": 0.9, "damping_drive_shaft": 0.5, "mass": 1.2,
              "damper_table": 1.05, "friction": 0.5, "lash": 2.0, "drag_area": 0.8, "actuator_dead_time": 0.003}
    p = perturbed(suv, values)
    assert p.inertias[2] == suv.inertias[2] * 1.1 and p.mass == suv.mass * 1.2
    assert p.coupling("gearbox").stiffness == suv.coupling("gearbox").stiffness * 0.9
    assert p.coupling("drive_shaft").damping == suv.coupling("drive_shaft").damping * 0.5
    assert p.coupling("drive_shaft").backlash == suv.coupling("drive_shaft").backlash * 2.0
    damper, nominal = p.coupling("torsional_damper"), suv.coupling("torsional_damper")
    assert damper.hysteresis == nominal.hysteresis * 0.5
    assert damper.characteristic.torque == tuple(t * 1.05 for t in nominal.characteristic.torque)
    assert damper.stiffness == nominal.stiffness * 1.05
    assert p.road.drag_area == suv.road.drag_area * 0.8 and p.ecu.actuator_dead_time == 0.003
    assert p.ecu.measurement_dead_time == suv.ecu.measurement_dead_time
    assert perturbed(suv, {}) is suv


def test_wilson_interval_and_rank_correlation():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)       # 3.84 / 13.84
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    x = np.arange(10.0)
    assert rank_correlation(x, x ** 3) == pytest.approx(1.0)
    assert rank_correlation(x, -np.exp(x)) == pytest.approx(-1.0)
    assert rank_correlation(x, np.ones(10)) is None


def test_rank_correlation_equals_scipy_spearman_with_ties():
    from scipy.stats import rankdata, spearmanr

    from ajcli.robust import average_ranks

    rng = np.random.default_rng(7)
    for size in (3, 4, 16, 101):
        for levels in (2, 3, size):                       # heavy ties, some ties, (almost) none
            x = rng.integers(0, levels, size).astype(float) * 0.37
            y = rng.integers(0, 3, size).astype(float) + 0.1 * x
            assert np.array_equal(average_ranks(x), rankdata(x))
            if np.ptp(x) > 0 and np.ptp(y) > 0:
                assert rank_correlation(x, y) == pytest.approx(spearmanr(x, y).statistic, rel=1e-12, abs=1e-15)
    assert rank_correlation(np.array([1.0, 1.0, 1.0]), np.array([1.0, 2.0, 3.0])) is None


def test_sensitivities_from_the_shared_ranks_equal_rank_correlation_of_the_rows(coupe):
    """The summaries rank each parameter's draws once per run; with unstable and non-finite samples
    (the oscillation over a subset) every value is still ``rank_correlation`` of the rows themselves."""
    import ajcli.robust as robust_module

    d = draw(coupe, DEFAULT_UNCERTAINTY, 12, 3)
    rows = np.random.default_rng(1).random((12, 1 + len(robust_module.VALUE_METRICS)))
    osc = 1 + robust_module.VALUE_METRICS.index("oscillation")
    for unstable, non_finite in (([], []), ([2, 5], [7])):
        rows[:, 0] = 1.0
        rows[unstable, 0], rows[non_finite, osc] = 0.0, np.nan
        ranks = [robust_module._centred_ranks(d.values[:, i]) for i in range(len(d.parameters))]
        summary = robust_module._summary((1, "p_feedback", "tip-in"), rows[0], rows, d, ranks)
        finite = (rows[:, 0] > 0.5) & np.isfinite(rows[:, osc])
        for i, p in enumerate(d.parameters):
            assert summary.sensitivity["oscillation"][p.name] == rank_correlation(d.values[finite, i], rows[finite, osc])
            assert summary.sensitivity["instability"][p.name] == rank_correlation(
                d.values[:, i], (rows[:, 0] <= 0.5).astype(float))
        assert (summary.sensitivity["instability"][d.parameters[0].name] is None) == (not unstable)


def _spearman_by_brute_force(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's rho of every column block of ``x`` (trials, n, d) with ``y`` (trials, n, 1): ranks by double
    argsort (continuous draws, no ties), then Pearson's r of the ranks; none of ajcli's code."""
    rx = x.argsort(axis=1).argsort(axis=1).astype(float)
    ry = y.argsort(axis=1).argsort(axis=1).astype(float)
    rx -= rx.mean(axis=1, keepdims=True)
    ry -= ry.mean(axis=1, keepdims=True)
    return (rx * ry).sum(axis=1) / np.sqrt((rx * rx).sum(axis=1) * (ry * ry).sum(axis=1))


@pytest.mark.parametrize("values", [16, 32, 100])
def test_a_driver_is_named_by_chance_in_at_most_5_percent_of_runs(values):
    """Reference: brute-force Monte Carlo of the null hypothesis (26 parameters, none of which affects the
    metric): the chance that the largest |rho| passes significant_correlation is at most DRIVER_LEVEL (plus
    3 standard errors of the 4,000 trials), while the largest |rho| alone is far from 0: naming it, as
    before, named a chance parameter in every run. At 100 samples the normal approximation is close, so
    the rate is near the level (not vacuously small)."""
    from ajcli.robust import DRIVER_LEVEL, significant_correlation

    rng = np.random.default_rng(values)
    trials, parameters = 4000, 26
    rho = _spearman_by_brute_force(rng.random((trials, values, parameters)), rng.random((trials, values, 1)))
    largest = np.abs(rho).max(axis=1)
    rate = float(np.mean(largest > significant_correlation(values, parameters)))
    assert rate <= DRIVER_LEVEL + 3 * math.sqrt(DRIVER_LEVEL * (1 - DRIVER_LEVEL) / trials)
    assert np.median(largest) > 0.2                      # what the old table named as "the driver"
    if values == 100:
        assert rate > 0.025
    assert significant_correlation(16, 26) == pytest.approx(0.8009, abs=1e-4)   # z(1 - 0.05/52) / sqrt(15)
    assert significant_correlation(2, 26) is None


def test_the_summary_names_a_real_driver_and_no_chance_one(coupe):
    """A metric that depends on one parameter names it (in the summary, the table and robust.json); a metric
    independent of every parameter names none, although one of its chance correlations is the largest."""
    import ajcli.robust as robust_module
    from ajcli.robust_table import summary_table

    n = 32
    d = draw(coupe, DEFAULT_UNCERTAINTY, n, 5)
    osc = 1 + robust_module.VALUE_METRICS.index("oscillation")
    ranks = [robust_module._centred_ranks(d.values[:, i]) for i in range(len(d.parameters))]
    rng = np.random.default_rng(2)
    rows = rng.random((n, 1 + len(robust_module.VALUE_METRICS)))
    rows[:, 0] = 1.0
    real, chance = rows.copy(), rows.copy()
    real[:, osc] = d.values[:, 3] + 0.01 * rng.random(n)
    real_summary = robust_module._summary((1, "p_feedback", "tip-in"), real[0], real, d, ranks)
    chance_summary = robust_module._summary((1, "p_feedback", "tip-in"), chance[0], chance, d, ranks)
    assert real_summary.driver("oscillation")[0] == d.parameters[3].name
    largest = max(abs(r) for r in chance_summary.sensitivity["oscillation"].values())
    assert 0.2 < largest < chance_summary.significance["oscillation"]
    assert chance_summary.driver("oscillation") is None
    assert chance_summary.driver("instability") is None          # every sample stable: no correlation at all
    assert chance_summary.to_dict()["significant_correlation"]["oscillation"] == pytest.approx(0.5571, abs=1e-4)
    result = robust_module.RobustResult(coupe, DEFAULT_UNCERTAINTY, d, 5, (real_summary, chance_summary))
    table = summary_table(result).splitlines()
    real_row, chance_row = table[2].split(), table[3].split()       # under the header and its rule
    assert real_row[-3:-1] == [d.parameters[3].name, f"({real_summary.driver('oscillation')[1]:+.2f})"]
    assert chance_row[-2:] == ["-", "-"]
    assert f"|rho| > {robust_module.significant_correlation(n, len(d.parameters)):.2f} at {n} samples" in table[-1]


def _percentiles_one_by_one(rows):
    """The summaries' percentiles as they were taken before robust._percentiles (kept as the reference):
    per metric, np.percentile of its stable, finite samples alone."""
    import ajcli.robust as robust_module

    stable = rows[:, 0] > 0.5
    out = {}
    for j, name in enumerate(robust_module.VALUE_METRICS, start=1):
        values = rows[stable, j]
        values = values[np.isfinite(values)]
        out[name] = ({f"p{q}": float(v) for q, v in zip(robust_module.PERCENTILES,
                                                         np.percentile(values, robust_module.PERCENTILES))}
                     if values.size else None)
    return out


@pytest.mark.parametrize("samples", [1, 2, 5, 16, 37])
def test_percentiles_of_every_case_at_once_equal_each_case_s_alone(samples):
    """robust._percentiles takes the columns that are stable and finite on every sample in one np.percentile
    call: bit for bit what each column gives alone, also beside unstable samples, NaNs, infinities and
    columns with nothing usable."""
    import ajcli.robust as robust_module

    rng = np.random.default_rng(samples)
    metrics = len(robust_module.VALUE_METRICS)
    results = rng.lognormal(0.0, 3.0, (samples, 12, 1 + metrics)) * rng.choice([-1.0, 1.0], (samples, 12, 1 + metrics))
    results[:, :, 0] = 1.0
    results[rng.random((samples, 12)) < 0.1, 0] = 0.0          # unstable samples here and there
    results[:, 3, 0] = 0.0                                     # a case with no stable sample
    results[rng.random(results.shape) < 0.05] = np.nan
    results[:, 5, 2] = np.nan                                  # a metric null on every sample
    results[0, 6, 3] = np.inf
    results[:, 7, 4] = 2.5                                     # ties
    results[:, 8, 1:] = results[:, 9, 1:]
    got = robust_module._percentiles(results)
    assert got == [_percentiles_one_by_one(results[:, j]) for j in range(results.shape[1])]
    assert got[3] == dict.fromkeys(robust_module.VALUE_METRICS)


def test_percentiles_of_a_design_s_robustness_section_equal_each_case_s_alone(coupe):
    import ajcli.robust as robust_module

    plan = make_plan(coupe, gears=[1, 2])
    d = draw(coupe, coupe.uncertainty or DEFAULT_UNCERTAINTY, 6, 3)
    results = np.array([run_one_sample(plan, d.row(i)) for i in range(6)])
    assert robust_module._percentiles(results) == [_percentiles_one_by_one(results[:, j])
                                                   for j in range(results.shape[1])]


# ------------------------------------------------------------------ the Monte Carlo

def test_zero_spreads_give_the_nominal_design_exactly(coupe):
    zero = Uncertainty(tuple((k, 0.0) for k, _ in DEFAULT_UNCERTAINTY.spreads), from_file=True)
    vehicle = dataclasses.replace(coupe, uncertainty=zero)
    strategies = ["none", "feedforward", "p_feedback", "compensated"]
    result = robust(vehicle, 2, gears=[2], strategies=strategies, jobs=1)
    nominal = design(coupe, gears=[2], jobs=1).gears[0].scenarios
    assert result.draws.parameters == ()
    for s in result.summaries:
        expected = nominal[s.scenario][s.strategy].to_dict()         # the reversal metrics too (null here)
        assert set(REVERSAL_NAMES) <= set(expected)
        assert s.nominal == expected
        assert {k: v for k, v in s.worst.items() if k in expected} == expected
        for name, q in s.percentiles.items():
            assert q is None if expected[name] is None else set(q.values()) == {expected[name]}


def test_instability_probability_of_a_p_loop_whose_radius_crosses_one():
    """Gear 1, K = 200: the sampled P loop turns unstable where tau_ms + tau_act crosses d* ~ 9.7 ms.

    tau_ms is uniform in 6 +- 4 ms (tau_act 4 ms), so P(unstable) = (14 ms - d*) / 8 ms; every
    sample's simulated verdict must also equal the eigenvalue verdict at its own dead time.
    """
    v = parse_vehicle(coupe_with(*ONLY, "distribution = \"uniform\"", "measurement_dead_time = 0.004",
                                 gain=200.0), "band.toml")
    structure = gear_structure(v, 1)

    def excess(dead: float) -> float:
        return sampled_radius(structure, 200.0, v.ecu.sample_time, dead) - 1.0

    crossing = brentq(excess, 0.007, 0.012, xtol=1e-10)
    expected = (0.014 - crossing) / 0.008
    assert 0.3 < expected < 0.7
    rows = io.StringIO()
    result = robust(v, 16, gears=[1], strategies=["p_feedback"], jobs=2, csv_out=rows)
    s = result.summaries[0]
    assert s.interval[0] <= expected <= s.interval[1]
    assert abs(s.probability - expected) <= 1.0 / 16 + 1e-12        # 1-D Sobol points are evenly spread
    lines = rows.getvalue().splitlines()
    header = lines[0].split(",")
    for line in lines[1:]:
        row = dict(zip(header, line.split(",")))
        dead = float(row["measurement_dead_time"]) + 0.004
        assert (row["stable"] == "true") == (excess(dead) < 0), dead
    assert s.sensitivity["instability"]["measurement_dead_time"] > 0.5
    html = robust_report_html(result)              # a report with unstable samples draws too
    assert html.count("<svg") == 3 and "P(unstable)" in html
    assert assert_headed_tables(html) == 2


def test_every_sample_gives_finite_metrics_or_unstable(coupe):
    result = robust(coupe, 4, jobs=1)
    for s in result.summaries:
        for q in s.percentiles.values():
            assert q is None or all(math.isfinite(v) for v in q.values())
        assert 0 <= s.unstable <= s.samples == 4


def test_bad_arguments(coupe):
    with pytest.raises(DesignError, match="at least 1"):
        robust(coupe, 0)
    with pytest.raises(DesignError, match="unknown strategy 'pid'"):
        robust(coupe, 2, strategies=["pid"])
    with pytest.raises(DesignError, match="no scenario 'brake'"):
        robust(coupe, 2, scenarios=["brake"])
    with pytest.raises(DesignError, match="gear 7 does not exist"):
        robust(coupe, 2, gears=[7])


# ------------------------------------------------------------------ reproducible anywhere

ARGS = dict(gears=[1], strategies=["p_feedback", "compensated"])


def _files(vehicle, **kwargs) -> tuple[str, str]:
    rows = io.StringIO()
    result = robust(vehicle, 6, seed=5, csv_out=rows, **ARGS, **kwargs)
    return dumps(result.to_dict()), rows.getvalue()


@pytest.fixture(scope="module")
def local_files(coupe):
    return _files(coupe, jobs=1)


def test_same_results_for_any_jobs_and_a_local_cluster(coupe, local_files):
    pytest.importorskip("distributed", reason="the dask extra is not installed")
    assert _files(coupe, jobs=2) == local_files
    assert _files(coupe, scheduler="local:2") == local_files
    summary, rows = local_files
    assert len(rows.splitlines()) == 1 + 6 * 2
    assert json.loads(summary)["samples"] == 6


def test_robust_csv_spells_booleans_and_counts_as_sweep_csv(local_files):
    """settled and lash_crossings, floats in the metrics array, are written as true/false and integers."""
    from ajcli.robust import VALUE_METRICS, _csv_lines
    row = np.full(1 + len(VALUE_METRICS), np.nan)
    row[0] = 1.0
    row[1 + VALUE_METRICS.index("settled")] = 0.0
    row[1 + VALUE_METRICS.index("lash_crossings")] = 2.0
    row[1 + VALUE_METRICS.index("oscillation")] = 0.25
    cells = _csv_lines(7, row[None, :], [(3, "compensated", "tip-in")], ["0.5"]).rstrip("\n").split(",")
    named = dict(zip(["sample", "gear", "strategy", "scenario", "stable", *VALUE_METRICS, "p"], cells))
    assert (named["stable"], named["settled"], named["lash_crossings"], named["oscillation"]) == (
        "true", "false", "2", "0.25")
    assert named["overshoot"] == "" and named["p"] == "0.5"
    lines = local_files[1].splitlines()
    header = lines[0].split(",")
    assert {dict(zip(header, line.split(",")))["settled"] for line in lines[1:]} <= {"true", "false"}
    for case in json.loads(local_files[0])["results"]:          # robust.json too (settled was 1.0)
        assert type(case["worst"]["settled"]) is bool and type(case["nominal"]["settled"]) is bool


@pytest.mark.parametrize("name, gears", [("sedan", [1, 8]), ("suv", [1, 7])])
def test_a_design_s_load_changes_are_the_nominal_sample_bit_for_bit(request, name, gears):
    """What lets ``ajcli design`` skip the robustness section's nominal run: the design's batch
    (every strategy) and the sample's (two) give the same bits for the cases they share."""
    vehicle = request.getfixturevalue(name)
    result = design(vehicle, gears=gears, jobs=1)
    plan = make_plan(vehicle, gears)
    rows = nominal_rows(plan, result)
    assert rows is not None and np.array_equal(rows, run_one_sample(plan, {}), equal_nan=True)
    assert np.isfinite(rows).any(axis=1).all()
    # not reused: no design, a gear or a scenario it did not simulate, another vehicle
    assert nominal_rows(plan, None) is None
    assert nominal_rows(make_plan(vehicle, gears + [2]), result) is None
    assert nominal_rows(make_plan(vehicle, gears, scenarios=[vehicle.scenarios[0].name]), result) is not None
    other = dataclasses.replace(vehicle, mass=vehicle.mass * 1.01)
    assert nominal_rows(make_plan(other, gears), result) is None


def test_queued_samples_give_what_robust_gives(coupe, local_files):
    """robust.queue (ajcli design's robustness section, handed to the workers during the gear analyses) with
    and without a design, here and on a started pool: robust.json byte for byte robust's."""
    summary, _ = local_files
    nominal = design(coupe, gears=ARGS["gears"], jobs=1)
    with shared_pool(2) as executor:
        executor.start()
        queued = [queue(coupe, 6, executor, seed=5, **ARGS) for _ in range(2)]
        assert dumps(queued[0](nominal).to_dict()) == summary
        assert dumps(queued[1](None).to_dict()) == summary
    assert dumps(queue(coupe, 6, Executor(), seed=5, **ARGS)(nominal).to_dict()) == summary
    with pytest.raises(DesignError, match="at least 1"):
        queue(coupe, 0, Executor())


def test_a_design_s_nominal_and_a_shared_pool_change_no_byte(coupe, local_files):
    nominal = design(coupe, gears=ARGS["gears"], jobs=1)
    with shared_pool(2) as executor:
        assert _files(coupe, executor=executor, design=nominal) == local_files


# ------------------------------------------------------------------ the command line

@pytest.fixture
def run():
    def invoke(*args):
        return CliRunner().invoke(main, [str(a) for a in args])
    return invoke


def test_cli_writes_every_file_and_one_sample_reruns(run, tmp_path, local_files):
    out = tmp_path / "out"
    result = run("robust", COUPE, "--samples", 6, "--seed", 5, "--gear", 1, "--strategy", "p_feedback",
                 "--strategy", "compensated", "--out", out, "--jobs", 1)
    assert result.exit_code == 0, result.output
    assert "P(unstable)" in result.output and "6 samples, seed 5" in result.output
    assert sorted(p.name for p in out.iterdir()) == ["robust.csv", "robust.html", "robust.json", "robust.pdf"]
    summary, rows = local_files
    assert (out / "robust.csv").read_text() == rows
    assert (out / "robust.json").read_text() == summary + "\n"
    html = (out / "robust.html").read_text()
    assert "Uncertain parameters" in html and "Gear 1: sensitivity" in html and html.count("<svg") == 3
    assert "≥ 0.1 × nominal" in html and "≥ 0<" in html and "≥ 0 × nominal" not in html     # damping: ≥ 0
    assert (out / "robust.pdf").read_bytes().startswith(b"%PDF")
    # sample 3 alone: the same parameters and metrics as its rows in the run
    alone = run("robust", COUPE, "--samples", 6, "--seed", 5, "--gear", 1, "--strategy", "p_feedback",
                "--strategy", "compensated", "--sample", 3, "--format", "json")
    assert alone.exit_code == 0, alone.output
    data = json.loads(alone.output)
    header, *lines = rows.splitlines()
    mine = [dict(zip(header.split(","), line.split(","))) for line in lines if line.startswith("3,")]
    assert [r["oscillation"] for r in mine] == [repr(r["oscillation"]) for r in data["results"]]
    assert float(mine[0]["stiffness_drive_shaft"]) == data["parameters"]["stiffness_drive_shaft"]
    # the common head of every JSON document, and the metrics typed as in results.json (settled was 1.0)
    assert list(data)[:3] == ["format", "ajcli_version", "vehicle"] and data["vehicle"]["file"] == str(COUPE)
    assert {type(r["settled"]) for r in data["results"]} == {bool}
    assert [r["settled"] for r in data["results"]] == [r["settled"] == "true" for r in mine]
    table = run("robust", COUPE, "--samples", 6, "--seed", 5, "--gear", 1, "--sample", 3)
    assert table.exit_code == 0 and "stiffness_drive_shaft" in table.output and "sample 3" in table.output
    rows_of_table = [line.split() for line in table.output.splitlines() if line.startswith("   1 ")]
    assert rows_of_table and {r[6] for r in rows_of_table} <= {"yes", "no"}          # settled, not 1 / 0


def test_given_draws_are_the_drawn_ones(coupe):
    uncertainty = coupe.uncertainty or DEFAULT_UNCERTAINTY
    kwargs = dict(gears=[1], strategies=["p_feedback"], scenarios=[coupe.scenarios[0].name], jobs=1)
    drawn = robust(coupe, 4, 3, **kwargs)
    given = robust(coupe, 4, 3, draws=draw(coupe, uncertainty, 4, 3), **kwargs)
    assert dumps(given.to_dict()) == dumps(drawn.to_dict())
    with pytest.raises(ValueError, match="5 samples"):
        robust(coupe, 5, 3, draws=draw(coupe, uncertainty, 4, 3), **kwargs)


def test_design_s_robustness_section_is_the_same_for_any_jobs(run, tmp_path):
    """With --jobs 2 the samples are drawn in a forked process while the command starts (executor.Prefetch)."""
    files = []
    for jobs in (1, 2):
        result = run("design", COUPE, "--gear", 1, "--robust-samples", 3, "--format", "json", "--jobs", jobs,
                     "--out", tmp_path / str(jobs))
        assert result.exit_code == 0, result.output
        files.append((tmp_path / str(jobs) / COUPE.stem / "results.json").read_text())
    assert files[0] == files[1] and json.loads(files[1])["robustness"]["samples"] == 3


def test_the_prefetched_draws_need_neither_numba_nor_the_pipeline():
    """ajcli design's Prefetch child draws and computes the gear structures while the command imports numba:
    it must not import it too."""
    import subprocess
    import sys

    code = ("import sys\nfrom ajcli.cli import _robust_draws\nfrom ajcli.vehicle import load_vehicle\n"
            f"draws, structures = _robust_draws([load_vehicle({str(COUPE)!r})], 3, (2, 1, 2))\n"
            "assert draws[0].values.shape[0] == 3 and sorted(structures[0]) == [1, 2]\n"
            "print(sorted(m for m in ('numba', 'ajcli.pipeline', 'ajcli.robust') if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_design_report_has_a_robustness_section(run, tmp_path):
    result = run("design", COUPE, "--gear", 1, "--robust-samples", 3, "--format", "json,html", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / COUPE.stem / "results.json").read_text())
    robustness = data["robustness"]
    assert robustness["samples"] == 3 and robustness["uncertainty"]["from_file"]
    assert {(r["gear"], r["strategy"]) for r in robustness["results"]} == {(1, "p_feedback"), (1, "compensated")}
    html = (tmp_path / COUPE.stem / "report.html").read_text()
    assert "Robustness: how likely the design is to hold" in html and "Uncertain parameters" in html


def assert_clean_error(result, *words):
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit)
    for word in words:
        assert word in result.output


def test_cli_bad_input(run, tmp_path):
    assert run("robust", COUPE, "--samples", 0).exit_code == 2
    assert run("robust", COUPE).exit_code == 2                          # --samples is required
    assert_clean_error(run("robust", COUPE, "--samples", 2, "--strategy", "pid"), "unknown strategy 'pid'")
    assert_clean_error(run("robust", COUPE, "--samples", 2, "--scenario", "brake"), "no scenario 'brake'")
    assert_clean_error(run("robust", COUPE, "--samples", 2, "--sample", 2), "sample 2 does not exist")
    bad = tmp_path / "bad.toml"
    bad.write_text(coupe_with("dampings = -1", "lash_ = 0.1"))
    assert_clean_error(run("robust", bad, "--samples", 2, "--out", tmp_path / "out"),
                       "uncertainty.dampings: must not be negative", "uncertainty.lash_: unknown key",
                       "did you mean 'lash'")
    assert not (tmp_path / "out").exists()


def test_cli_a_run_too_large_is_refused_before_anything_is_drawn(run, monkeypatch):
    """10^9 samples once asked numpy for 209 GB of draws (a MemoryError traceback), --sample I too."""
    import ajcli.uncertainty

    def no_draws(*args, **kwargs):
        raise AssertionError("drew samples")
    monkeypatch.setattr(ajcli.uncertainty, "unit_draws", no_draws)
    for extra in ((), ("--sample", "3")):
        result = run("robust", COUPE, "--samples", 10 ** 9, *extra)
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
        assert "load changes (samples x gear x strategy x scenario), more than --max-cases 1,000,000" in result.output
    result = run("robust", COUPE, "--samples", 10, "--gear", 1, "--strategy", "none", "--max-cases", 9)
    assert result.exit_code == 2 and "the run has 10 load changes" in result.output     # one gear, strategy, scenario


def test_cli_out_of_memory_is_one_line(run, monkeypatch):
    import ajcli.robust

    def huge(*args, **kwargs):
        raise MemoryError("Unable to allocate 209. GiB for an array")
    monkeypatch.setattr(ajcli.robust, "robust", huge)
    assert_clean_error(run("robust", COUPE, "--samples", 2), "Error: out of memory (Unable to allocate 209. GiB")


def test_cli_unreachable_scheduler_fails_within_ten_seconds(run, tmp_path):
    start = time.monotonic()
    result = run("robust", COUPE, "--samples", 2, "--gear", 1, "--scheduler", "tcp://127.0.0.1:9",
                 "--out", tmp_path / "out")
    assert time.monotonic() - start < 10
    assert_clean_error(result, "cannot reach the Dask scheduler at tcp://127.0.0.1:9")
    assert not (tmp_path / "out").exists()


def test_lash_aware_plans_on_the_file_not_on_the_sample(suv):
    """A sample doubles the lash and raises the mass: the reversal plan stays the nominal one."""
    from ajcli import strategies
    from ajcli.simulation import Case, run_length

    tip_out, gear = suv.scenarios[1], 3
    sample = perturbed(suv, {"lash": 2.0, "mass": 1.2})
    models = {gear: gear_structure(suv, gear).three_mass}
    t = np.arange(int(round(run_length(suv, tip_out) / suv.ecu.sample_time)) + 1) * suv.ecu.sample_time
    case = Case(gear, "lash_aware", suv.ecu.measurement_dead_time, suv.ecu.actuator_dead_time,
                suv.controller.feedback_gain)
    entry = strategies.get("lash_aware")

    def plan(vehicle, design=None):
        return entry.plan(strategies.StrategyContext(vehicle, tip_out, models, t, design), case)

    nominal, seen, designed = plan(suv), plan(sample), plan(sample, suv)
    assert seen.transition_time != nominal.transition_time           # the sample's lash would change it
    assert designed.transition_time == nominal.transition_time
    np.testing.assert_array_equal(designed.ice_torque, nominal.ice_torque)


def test_every_sample_is_simulated_against_the_nominal_design(coupe, monkeypatch):
    import ajcli.robust as robust_module
    seen = []
    real = robust_module.simulate_scenarios

    def spy(vehicles, cases, scenarios, models, *args, **kwargs):
        seen.extend((vehicle, kwargs.get("design_vehicle")) for vehicle in vehicles)
        return real(vehicles, cases, scenarios, models, *args, **kwargs)

    monkeypatch.setattr(robust_module, "simulate_scenarios", spy)
    robust(coupe, 2, jobs=1, gears=[coupe.gears[0]])
    assert seen and all(design == coupe for _, design in seen)
    assert any(vehicle != coupe for vehicle, _ in seen)             # the samples themselves differ


def test_the_reversal_metrics_are_summarised_where_a_lash_is_crossed(suv):
    """SUV tip-out in 7th: every sample crosses the drive-shaft lash; the nominal impact speed is the
    design's, the percentiles are ordered, the table and the report show the impact column."""
    from ajcli.report.robust_view import _summary_rows
    from ajcli.robust_table import summary_table

    result = robust(suv, 3, gears=[7], strategies=["compensated"], scenarios=["tip-out"], jobs=1)
    (s,) = result.summaries
    nominal = design(suv, gears=[7], jobs=1).gears[0].scenarios["tip-out"]["compensated"]
    assert s.nominal["impact_speed"] == nominal.impact_speed > 0 and s.nominal["lash_crossings"] >= 1
    q = s.percentiles["impact_speed"]
    assert q["p5"] <= q["p50"] <= q["p95"] and s.percentiles["gap_time"]["p50"] > 0
    assert result.crosses_lash and "impact p95" in summary_table(result)
    assert "impact speed p95 rad/s" in _summary_rows(result)["headers"]


def test_tasks_fill_whole_kernel_calls_and_share_the_work():
    """A task's samples share the kernel's calls (PLANT_LANES lanes): sizes are whole calls' worth of samples,
    about TASK_SECONDS of grouped work, never more than an equal share per worker."""
    from ajcli.robust import GROUPED_SPEEDUP, TASK_SECONDS, _task_size
    from ajcli.simulation import PLANT_LANES
    per_call = PLANT_LANES // 16
    size = _task_size(0.17, 16, 1000, 2)
    assert size % per_call == 0 and (size - per_call) * 0.17 / GROUPED_SPEEDUP < TASK_SECONDS <= size * 0.17 / GROUPED_SPEEDUP
    assert _task_size(30.0, 16, 1000, 2) == per_call          # a slow sample: still one call's worth
    assert _task_size(1e-4, 16, 1000, 2) == 500                # a fast one: at most the share of a worker
    assert _task_size(None, 16, 16, 2) == 8                    # untimed (the design's nominal rows): the share
    assert _task_size(0.17, 16, 3, 2) == 2


def test_the_oscillation_plot_labels_its_log_axis_in_plain_numbers(coupe):
    """The plots draw no mathtext (names stay plain text), so matplotlib's own log labels ($10^{-1}$) showed raw."""
    import re

    from ajcli.report.robust_plots import oscillation_ranges

    result = robust(coupe, 3, gears=[1], jobs=1)
    svg = oscillation_ranges(result.summaries, "tip-in")
    labels = re.findall(r"<text\b[^>]*>([^<]*)</text>", svg)
    assert "oscillation of y (rad/s)" in labels
    assert not [t for t in labels if "$" in t or "^{" in t or "mathdefault" in t], labels
    assert any(re.fullmatch(r"[0-9.e-]+", t) for t in labels)


def test_the_tornado_s_legend_and_title_sit_next_to_its_axes(coupe, monkeypatch):
    """The legend sat 0.7 inch below the axis label of a two-strategy tornado (its margins were fractions of a
    figure that grows with the bars): a blank band in the report. Now at most 0.2 inch, for one or two
    strategies, and the title as close to the top."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from ajcli.report import robust_plots

    figures = []
    real = robust_plots._svg

    def keep(fig, **kwargs):
        figures.append(fig)
        return real(fig, **kwargs)

    monkeypatch.setattr(robust_plots, "_svg", keep)
    result = robust(coupe, 3, gears=[1], jobs=1)
    first = [s for s in result.summaries if s.scenario == result.summaries[0].scenario]
    assert len(first) == 2
    for summaries in (first[:1], first):
        robust_plots.tornado(summaries, "Gear 1: sensitivity")
        fig = figures[-1]
        FigureCanvasAgg(fig)
        fig.draw_without_rendering()
        renderer, dpi = fig.canvas.get_renderer(), fig.dpi
        ax = fig.axes[0]
        label, legend = ax.xaxis.label.get_window_extent(renderer), fig.legends[0].get_window_extent(renderer)
        title = ax.title.get_window_extent(renderer)
        assert 0.0 < (label.y0 - legend.y1) / dpi < 0.2 and legend.y0 >= 0.0
        assert 0.0 < fig.get_figheight() - title.y1 / dpi < 0.2
