import numpy as np
import pytest

from ajcli import strategies
from ajcli.errors import DesignError
from ajcli.feedback import CompensatedFeedback
from ajcli.jsonout import dumps
from ajcli.ploop import sampled_verdict
from ajcli.structure import gear_structure
from ajcli import strategies
from ajcli.sweeps import COLUMNS, sweep
from ajcli.sweep_table import stability_map, to_csv
from ajcli.vehicle import Ecu

TAU = [i * 0.005 for i in range(11)]       # 0 to 50 ms


@pytest.fixture(scope="module")
def band_sweep(sedan):
    """Gear 1 at K = 300: P feedback is stable, unstable, stable again, unstable over the dead time."""
    return sweep(sedan, measurement_dead_times=TAU, gains=[300.0], gears=[1], jobs=1)


def test_rows_cover_the_grid(band_sweep):
    rows = band_sweep.rows
    assert len(rows) == len(TAU) * len(strategies.names())
    assert {r.strategy for r in rows} == set(strategies.names())
    assert list(band_sweep.columns()) == list(COLUMNS)
    # strategies that do not depend on the dead time are the same in every row
    none = [r for r in rows if r.strategy == "none"]
    assert len({(r.oscillation, r.overshoot) for r in none}) == 1


def test_p_feedback_matches_the_sampled_loop_at_every_dead_time(band_sweep, sedan):
    p = [r for r in band_sweep.rows if r.strategy == "p_feedback"]
    assert [r.stable for r in p] == [r.analysis_stable for r in p]
    # the analysis itself: stability returns after an unstable band
    marks = "".join("o" if r.analysis_stable else "X" for r in p)
    assert "oX" in marks and "Xo" in marks and marks.endswith("X")
    intervals = sampled_verdict(gear_structure(sedan, 1), 300.0, sedan.ecu).stable_delay_intervals
    for r in p:
        assert r.analysis_stable == any(lo < r.total_dead_time < hi for lo, hi in intervals)


def test_matched_compensated_stable_across_the_grid(band_sweep):
    assert all(r.stable for r in band_sweep.rows if r.strategy == "compensated")


def test_fixed_mode_robustness_ends(sedan):
    """Designed for tau_ms = 10 ms, gear 4, K = 100: holds up to 34 ms of real measurement dead time,
    fails from 36 ms, as the closed loop with the detailed chain's eigenvalues says."""
    taus = [0.030, 0.034, 0.036, 0.040]
    result = sweep(sedan, measurement_dead_times=taus, gains=[100.0], gears=[4], mode="fixed", jobs=1)
    comp = [r.stable for r in result.rows if r.strategy == "compensated"]
    assert comp == [True, True, False, False]
    s = gear_structure(sedan, 4)
    cf = CompensatedFeedback(s.three_mass, sedan.ecu, 100.0)
    a, b, c = s.driveline.relative_state_space()
    rho = [np.max(np.abs(np.linalg.eigvals(cf.closed_loop_matrix(a, b, c, Ecu(0.001, t, 0.008))))) for t in taus]
    assert [x < 1 for x in rho] == comp
    matched = sweep(sedan, measurement_dead_times=taus, gains=[100.0], gears=[4], mode="matched", jobs=1)
    assert all(r.stable for r in matched.rows if r.strategy == "compensated")


def test_jobs_do_not_change_results(sedan):
    kwargs = dict(measurement_dead_times=[0.0, 0.012], actuator_dead_times=[0.004, 0.0071], gains=[30.0, 120.0], gears=[2, 7])
    assert dumps(sweep(sedan, jobs=1, **kwargs).to_dict()) == dumps(sweep(sedan, jobs=2, **kwargs).to_dict())


def test_a_sweep_hands_over_work_after_one_gears_structure_and_builds_rows_while_it_runs(sedan, monkeypatch):
    """One stream of work items per sweep, gear by gear: the first chunk is simulated after the first
    gear's structure only (with processes, the workers start at once instead of after every gear's
    structure), and a gear's rows are built before the last gear's chunks run (not all at the end)."""
    from ajcli import sweeps

    events = []
    real_structure, real_chunk, real_rows = sweeps.gear_structure, sweeps._simulate_chunk, sweeps._Work._block_rows
    monkeypatch.setattr(sweeps, "gear_structure", lambda v, g: events.append(("structure", g)) or real_structure(v, g))
    monkeypatch.setattr(sweeps, "_simulate_chunk", lambda job: events.append(("chunk", job[1][0].gear)) or real_chunk(job))
    monkeypatch.setattr(sweeps._Work, "_block_rows",
                        lambda self, b: events.append(("rows", self.blocks[b][1])) or real_rows(self, b))
    args = dict(measurement_dead_times=[0.0, 0.0125], gains=[30.0, 100.0], gears=[2, 5, 7], scenario="all")
    result = sweep(sedan, jobs=1, **args)
    assert events[:2] == [("structure", 2), ("chunk", 2)]
    assert [e for e in events if e[0] == "structure"] == [("structure", g) for g in (2, 5, 7)]   # once per gear
    assert events.index(("rows", 2)) < max(i for i, e in enumerate(events) if e == ("chunk", 7))
    assert len([e for e in events if e[0] == "rows"]) == 3 * len(sedan.scenarios)
    monkeypatch.undo()
    assert result.rows == sweep(sedan, jobs=2, **args).rows
    assert [(r.scenario, r.gear, r.measurement_dead_time, r.gain, r.strategy) for r in result.rows] == [
        (sc.name, g, m, k, s) for sc in sedan.scenarios for g in (2, 5, 7) for m in (0.0, 0.0125) for k in (30.0, 100.0)
        for s in strategies.names()]


def test_work_items_group_a_gears_chunks_except_at_the_end(sedan):
    """With 2 workers: up to GROUP_CHUNKS chunks of one gear per item (a worker designs the gear's shared
    parts once), its radii with the last; the last 2 gears chunk by chunk, then their radii alone."""
    from ajcli import sweeps
    from ajcli.simulation import kernel_chunks

    grid = sweeps._Grid.of(sedan, [0.001 * i for i in range(20)], None, [30.0, 100.0], [1, 3, 5, 8], "matched")
    work = sweeps._Work(sedan, grid, [sedan.scenarios[0]], None)
    items = [(part, analysis) for _, part, _, _, analysis in work.tasks(2)]
    gears = [{c.gear for chunk in part for c in chunk} | ({next(iter(a[0]))} if a else set()) for part, a in items]
    assert all(len(g) == 1 for g in gears)
    by_gear = {g: [item for item, gs in zip(items, gears) if gs == {g}] for g in (1, 3, 5, 8)}
    for g in (1, 3):
        assert all(1 <= len(part) <= sweeps.GROUP_CHUNKS for part, _ in by_gear[g])
        assert [a is not None for _, a in by_gear[g]] == [False] * (len(by_gear[g]) - 1) + [True]
    for g in (5, 8):
        assert [len(part) for part, _ in by_gear[g]] == [1] * (len(by_gear[g]) - 1) + [0]
        assert by_gear[g][-1][1] is not None
    assert len(by_gear[1]) < len(kernel_chunks(work.gear_cases[1], sedan.ecu.sample_time))  # some grouped
    simulated = [c for part, _ in items for chunk in part for c in chunk]
    assert len(simulated) == len(set(simulated))
    assert set(simulated) == {c for g in (1, 3, 5, 8) for c in work.gear_cases[g]} - {
        c for twins in work.twins.values() for c in twins}


def test_outputs(band_sweep):
    text = stability_map(band_sweep)
    assert "gear 1 K=300" in text and "|" in text
    lines = to_csv(band_sweep).splitlines()
    assert lines[0] == ",".join(COLUMNS) and len(lines) == 1 + len(band_sweep.rows)
    # booleans as in sweep.json and robust.csv (true/false, not Python's True/False), empty for null
    cells = [dict(zip(COLUMNS, line.split(","))) for line in lines[1:]]
    assert {c["stable"] for c in cells} == {"true", "false"} and {c["settled"] for c in cells} <= {"true", "false"}
    assert {c["analysis_stable"] for c in cells} == {"true", "false", ""}
    data = band_sweep.to_dict()
    assert data["format"] == 1 and len(data["rows"]) == len(band_sweep.rows)


def test_unknown_scenario_and_mode(sedan):
    with pytest.raises(DesignError, match="no scenario 'kickdown'"):
        sweep(sedan, scenario="kickdown", gears=[1])
    with pytest.raises(ValueError, match="mode"):
        sweep(sedan, mode="loose", gears=[1])


def test_sweep_on_a_local_dask_cluster_equals_the_local_run(sedan):
    pytest.importorskip("distributed", reason="the dask extra is not installed")
    args = dict(measurement_dead_times=[0.005, 0.02], gains=[300.0], gears=[1])
    here = sweep(sedan, jobs=2, **args)
    assert dumps(sweep(sedan, scheduler="local:2", **args).to_dict()) == dumps(here.to_dict())


def test_sweep_all_scenarios(sedan):
    one = sweep(sedan, measurement_dead_times=[0.01], gears=[8], jobs=1)
    every = sweep(sedan, measurement_dead_times=[0.01], gears=[8], scenario="all", jobs=1)
    assert {r.scenario for r in every.rows} == {s.name for s in sedan.scenarios}
    assert len(every.rows) == len(sedan.scenarios) * len(one.rows)
    assert [r for r in every.rows if r.scenario == one.scenario] == list(one.rows)


def test_sweep_simulates_in_bounded_chunks(sedan, monkeypatch):
    """Traces live per chunk of at most CHUNK_CASES cases, so a sweep's memory does not grow with its size."""
    from ajcli import sweeps
    from ajcli.simulation import CHUNK_CASES

    sizes = []
    real = sweeps.simulate

    def spy(vehicle, cases, *args, **kwargs):
        sizes.append(len(cases))
        return real(vehicle, cases, *args, **kwargs)

    monkeypatch.setattr(sweeps, "simulate", spy)
    args = dict(measurement_dead_times=[0.001 * i for i in range(20)], gains=[30.0, 100.0], gears=[2])
    result = sweep(sedan, jobs=1, **args)
    cases = sweeps.sweep_cases(sedan, **args)
    twins = sum(c.strategy == "lash_aware" for c in cases)           # at most these are not simulated again
    assert len(cases) - twins <= sum(sizes) <= len(cases) and len(cases) > 2 * CHUNK_CASES
    assert max(sizes) <= CHUNK_CASES and len(result.rows) == 20 * 2 * len(strategies.names())


def test_lash_aware_twins_of_compensated_cases_are_not_simulated_again(suv, monkeypatch):
    """Where no lash is reversed, the lash_aware cases are the compensated cases: their rows are the
    same whether they are simulated or take their twins' metrics, wherever the twins are simulated
    (tip-in has twins, tip-out reverses)."""
    from ajcli import lash_control, sweeps

    args = dict(measurement_dead_times=[0.003 * i for i in range(10)], gears=[2], scenario="all", jobs=1)
    calls = []
    real = lash_control.compensated_twins

    def counted(*a):
        calls.append(real(*a))
        return calls[-1]

    monkeypatch.setattr(lash_control, "compensated_twins", counted)
    shared = sweep(suv, **args)
    assert any(calls) and not all(calls)                      # some chunks took twins' metrics, some did not
    monkeypatch.setattr(lash_control, "compensated_twins", lambda *a: {})
    assert sweep(suv, **args).rows == shared.rows


@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_a_cases_rows_do_not_depend_on_the_work_item_it_is_simulated_in(vehicle, request, monkeypatch):
    """Rows are equal, bit for bit, whether the cases run in work items of 3 cases or of CHUNK_CASES:
    whole and fractional dead times of both kinds, several gains, the SUV's reversal (tip-out) too.

    A batch pads its cases' histories and plans to its longest; each case's kernel form starts from
    its own (CompensatedFeedbackBatch.tapped_form, CompensatedBatch.tapped_form). Before, a case's
    window start was summed over the padded history and its rows moved by up to 3.4e-11 relative
    with the cases beside it."""
    import functools

    from ajcli import simulation, sweeps

    v = request.getfixturevalue(vehicle)
    for args in (dict(measurement_dead_times=[0.005 * i for i in range(21)], gears=[1, 2, 8][:len(v.gears) - 5]),
                 dict(measurement_dead_times=[0.0, 0.003, 0.0075, 0.03], actuator_dead_times=[0.0, 0.004, 0.012],
                      gains=[15.0, 60.0], gears=[2, 5], scenario="all")):
        monkeypatch.setattr(sweeps, "kernel_chunks", simulation.kernel_chunks)
        default = sweep(v, jobs=1, **args).rows
        monkeypatch.setattr(sweeps, "kernel_chunks", functools.partial(simulation.kernel_chunks, size=7))
        assert sweep(v, jobs=1, **args).rows == default


def test_compensated_kernel_forms_of_a_batch_are_each_cases_own(suv):
    """The kernel form of each case of a compensated batch (window start, planned reference and every
    other array) equals, bit for bit, that of the case in a batch of its own, though the batch pads
    histories and plans to its longest case."""
    from ajcli.simulation import Case, run_length
    from ajcli.strategies import CompensatedBatch, StrategyContext

    models = {g: gear_structure(suv, g).three_mass for g in (1, 4)}
    scenario = suv.scenarios[0]
    t0 = suv.ecu.sample_time
    t = np.arange(int(round(run_length(suv, scenario) / t0)) + 1) * t0
    context = StrategyContext(suv, scenario, models, t)
    cases = [Case(g, "compensated", m, a, k) for g, m, a, k in
             [(1, 0.0, 0.0, 30.0), (4, 0.031, 0.012, 60.0), (1, 0.005, 0.004, 15.0), (4, 0.1, 0.0071, 30.0)]]
    plans = [strategies.get("compensated").plan(context, c) for c in cases]
    bank = CompensatedBatch(context, cases, plans)
    assert len(set(bank.bank.plan_lengths)) > 1 and len(set(bank.bank.design.ice_n)) > 1      # padded
    batch = bank.tapped_form()
    for row, (case, plan) in enumerate(zip(cases, plans)):
        alone = CompensatedBatch(context, [case], [plan]).tapped_form()
        for name, value in vars(alone).items():
            if isinstance(value, np.ndarray) and value.ndim:
                assert np.array_equal(getattr(batch, name)[row], value[0]), (row, name)


def test_kernel_chunks_never_mix_gears_or_whole_with_fractional_dead_times(suv):
    """Each item holds one gear and one kind of dead time (whole or fractional, each), evenly filled."""
    from ajcli.discretize import whole_and_fraction
    from ajcli.simulation import CHUNK_CASES, kernel_chunks
    from ajcli import sweeps

    t0 = suv.ecu.sample_time
    cases = sweeps.sweep_cases(suv, measurement_dead_times=[0.001 * i for i in range(23)], gears=[1, 2, 3])

    def kind(c):
        return (c.gear, whole_and_fraction(c.measurement_dead_time, t0)[1] > 0,
                whole_and_fraction(c.actuator_dead_time, t0)[1] > 0)

    items = kernel_chunks(cases, t0)
    assert sorted(map(repr, (c for item in items for c in item))) == sorted(map(repr, cases))
    assert all(len({kind(c) for c in item}) == 1 for item in items)
    for k in {kind(c) for c in cases}:
        sizes = [len(item) for item in items if kind(item[0]) == k]
        assert max(sizes) <= CHUNK_CASES and max(sizes) - min(sizes) <= 1


def test_a_sweep_row_does_not_depend_on_what_else_is_swept(suv):
    """`--gear 2` alone and beside gear 1 give gear 2's rows bit for bit (whole and fractional dead times
    mixed: a batch integrated all its cases with the sub-steps of its most demanding one; measured 2.3e-4
    relative when items could mix them, and last-bit differences while a case's kernel form started from
    its batch's padded history)."""
    from ajcli.simulation import CHUNK_CASES

    taus = [0.002 * j for j in range(16)] + [0.003]     # 2 ms samples: 16 whole dead times, 1 fractional
    alone = sweep(suv, measurement_dead_times=taus, gears=[2], jobs=1)
    beside = [r for r in sweep(suv, measurement_dead_times=taus, gears=[1, 2], jobs=1).rows if r.gear == 2]
    assert len(alone.rows) == len(beside) > CHUNK_CASES           # more than one item of gear 2
    assert alone.rows == tuple(beside)


def test_lash_aware_takes_no_twin_where_a_chunk_pads_its_strategies_differently(suv, monkeypatch):
    """Twins' metrics are exact wherever the work items cut (gear 2's tip-in row at tau_ms = 26 ms had another
    overshoot at 1e-12 relative and another oscillation while a case's kernel form started from its batch's
    padded history and a twin was taken from another padding)."""
    from ajcli import lash_control

    args = dict(measurement_dead_times=[0.001 * i for i in range(41)], gears=[2], scenario="tip-in", jobs=1)
    calls = []
    real = lash_control.compensated_twins
    monkeypatch.setattr(lash_control, "compensated_twins", lambda *a: calls.append(real(*a)) or calls[-1])
    shared = sweep(suv, **args)
    assert any(calls)                                          # twins were taken in some chunks
    monkeypatch.setattr(lash_control, "compensated_twins", lambda *a: {})
    assert sweep(suv, **args).rows == shared.rows


def test_csv_cells_are_spelled_as_in_json():
    import numpy as np
    from ajcli.tables import csv_cell
    assert [csv_cell(v) for v in (True, np.bool_(False), None, float("nan"), np.float64("nan"))] == [
        "true", "false", "", "", ""]
    assert [csv_cell(v) for v in (3, np.int64(2), 0.1 + 0.2, np.float64(1.5), 2.0, "tip-in")] == [
        "3", "2", "0.30000000000000004", "1.5", "2.0", "tip-in"]
