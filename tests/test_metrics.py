import numpy as np
import pytest

from ajcli.errors import DesignError
from ajcli.metrics import (FINAL_WINDOW, HALF_DECAY, MIN_DECAY_RATE, NEGLIGIBLE, RESPONSE_LEVEL, SETTLED_HOLD,
                           SETTLING_BAND, TURN_FRACTION, METRIC_NAMES, LoadChangeMetrics, is_settling, load_change_metrics,
                           turning_points)

T = np.linspace(0.0, 12.0, 12001)
START = 0.5


def second_order_step(zeta, wn=2 * np.pi * 2.0, gain=2.0):
    tau = np.maximum(T - START, 0.0)
    wd = wn * np.sqrt(1 - zeta ** 2)
    s = 1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * tau))
    return gain * np.where(T >= START, s, 0.0)


@pytest.mark.parametrize("zeta", [0.1, 0.3, 0.6])
def test_damped_second_order_step(zeta):
    wn = 2 * np.pi * 2.0
    a = second_order_step(zeta, wn)
    m = load_change_metrics(T, a, np.gradient(a, T), START, 0.0)
    assert m.stable
    assert m.overshoot == pytest.approx(np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2)), rel=2e-3)
    # 5 % settling: last time the envelope-bounded response leaves the band; close to the envelope estimate
    envelope = -np.log(0.05 * np.sqrt(1 - zeta ** 2)) / (zeta * wn)
    assert m.settling_time == pytest.approx(envelope, rel=0.15)
    assert m.settling_time <= envelope + 1e-3
    # jerk = gain x impulse response, largest at wd t = acos(zeta): gain wn exp(-zeta acos(zeta) / sqrt(1 - zeta^2))
    assert m.peak_jerk == pytest.approx(2.0 * wn * np.exp(-zeta * np.arccos(zeta) / np.sqrt(1 - zeta ** 2)), rel=1e-3)


def test_first_order_response_time():
    tau = 0.2
    a = np.where(T >= START, 1 - np.exp(-(T - START) / tau), 0.0)
    m = load_change_metrics(T, a, np.zeros_like(a), START, 0.0, final=1.0)
    assert m.response_time == pytest.approx(tau * np.log(10), abs=2e-3)
    assert m.overshoot == 0.0
    assert m.settling_time == pytest.approx(tau * np.log(20), abs=2e-3)


def test_growing_oscillation_is_unstable():
    g = np.where(T >= START, np.exp(0.3 * (T - START)) * np.sin(20 * (T - START)), 0.0)
    m = load_change_metrics(T, 1 + g, g, START, 0.0)
    assert not m.stable and m.overshoot is None and m.oscillation is None


def test_sustained_oscillation_is_unstable():
    y = np.where(T >= START, 0.1 * np.sin(25 * T), 0.0)
    assert not load_change_metrics(T, 1 + y, y, START, 0.0).stable


def test_growth_until_overflow_is_unstable():
    with np.errstate(over="ignore"):
        y = np.sin(30 * T) * np.exp(80.0 * T)        # overflows near T = 8.9 s after passing 1e30
    assert np.isinf(y).any() and np.abs(y[np.isfinite(y)]).max() > 1e30
    assert not load_change_metrics(T, y, y, START, 0.0).stable


@pytest.mark.parametrize("bad", [np.inf, np.nan])
def test_non_finite_without_growth_is_a_numerical_failure_not_a_verdict(bad):
    y = np.where(T > 3, bad, np.sin(30 * T))
    with pytest.raises(DesignError, match="not finite"):
        load_change_metrics(T, y, y, START, 0.0)


def test_slow_drift_is_not_an_oscillation():
    y = 1e-3 * np.exp(-(T - START) * 5) * np.sin(30 * T) * (T >= START) + 1e-6 * T
    assert is_settling(T[T >= 1.0], y[T >= 1.0], scale=1e-3)


def test_a_flat_tail_after_a_few_irregular_half_waves_is_settled():
    """The shape of a lash reversal (the untuned van's 5th gear tip-out, tests/data): five irregular
    turns in the window's first 0.25 s, flat from 0.4 s to 2 s. A trend fitted to the whole window
    bends around the transient and leaves a residual of 3 % of the swing in the flat tail, which
    made the few swings' decay fit (+0.6 1/s) the verdict: unstable."""
    t = np.arange(0.0, 2.0, 2.5e-3)
    knots_t = [0.0, 0.0225, 0.04, 0.0525, 0.1425, 0.2325, 0.3, 0.4]
    knots_y = [0.0118, -0.0462, -0.0265, -0.0302, 0.0082, -0.0014, -0.0002, 0.0]
    y = np.interp(t, knots_t, knots_y)
    assert is_settling(t, y, scale=1.18)
    # the same start followed by an oscillation that does not die out is not settled
    assert not is_settling(t, y + 0.01 * np.sin(2 * np.pi * 5.5 * t) * (t > 0.3), scale=1.18)


def test_oscillation_window():
    y = np.where((T > START) & (T < 1.5), 1.0, 0.0) + 0.01 * np.sin(40 * T) * np.exp(-T)
    m = load_change_metrics(T, y, y, START, 1.5, final=0.0)
    assert m.oscillation == pytest.approx(np.ptp(y[T >= START + 1.5]))


def test_two_periods_of_a_slow_light_mode_are_judged():
    """A 1.4 Hz mode with 2.8 % damping seen for 1.5 s decays; the same mode undamped does not."""
    t = np.linspace(0, 1.5, 1501)
    w = 2 * np.pi * 1.4
    decaying = np.exp(-0.028 * w * t) * np.sin(w * t + 0.3)
    sustained = np.sin(w * t + 0.3)
    assert is_settling(t, decaying)
    assert not is_settling(t, sustained)
    assert not is_settling(t, np.exp(0.05 * t) * np.sin(w * t))


def test_a_response_that_has_not_settled_says_so():
    """A first-order response cut before it reaches the 5 % band: settling time null, settled false."""
    tau = 0.2
    settles_at = START + tau * np.log(20)                                  # 1.099 s
    for end, settled in ((settles_at - 0.05, False), (settles_at + 0.05, False), (settles_at + 0.2, True)):
        keep = T <= end
        a = np.where(T >= START, 1 - np.exp(-(T - START) / tau), 0.0)[keep]
        m = load_change_metrics(T[keep], a, np.zeros_like(a), START, 0.0, final=1.0)
        assert m.stable and m.settled == settled, end       # inside the band for 0.05 s is not seen to stay
        if settled:
            assert m.settling_time == pytest.approx(tau * np.log(20), abs=2e-3)
        else:
            assert m.settling_time is None
    unstable = load_change_metrics(T, np.exp(T), np.exp(0.5 * T) * np.sin(20 * T), START, 0.0)
    assert not unstable.stable and not unstable.settled and unstable.settling_time is None


def test_turning_points_of_a_sampled_cosine():
    """cos(2 pi k / 40): extremes every 20 samples; the start and the last, unfinished swing are no turns."""
    k = np.arange(401)
    y = np.cos(2 * np.pi * k / 40)
    assert np.array_equal(turning_points(y, 0.5), np.arange(20, 381, 20))
    assert np.array_equal(turning_points(np.repeat(y, 2), 0.5), np.arange(40, 761, 40))   # plateaus of two
    assert turning_points(y, 2.5).size == 0 and turning_points(y[:1], 0.1).size == 0


def test_detrending_equals_the_least_squares_line():
    """The closed-form trend against numpy's polyfit (an SVD least squares) and an exact line."""
    from ajcli.metrics import _detrended_peak

    rng = np.random.default_rng(3)
    for n in (2, 9, 1001, 4000):
        k = np.arange(n)
        y = 3.0 + 1e-3 * k + np.sin(0.05 * k) + 0.1 * rng.standard_normal(n)
        slope, offset = np.polyfit(k, y, 1)
        reference = y - (slope * k + offset)
        assert abs(_detrended_peak(y) - np.max(np.abs(reference))) <= 1e-12 * np.max(np.abs(y - y.mean()))
        line = -2.0 + 0.25 * k
        assert _detrended_peak(line) <= 1e-12 * np.ptp(line)


def test_peak_jerk_equals_numpys_gradient():
    """The compiled peak |da/dt| against max |numpy.gradient| bit for bit, on even and uneven grids."""
    from ajcli.metrics import _peak_rate

    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(2, 2500))
        t = np.unique(rng.uniform(0.0, 3.0, n)) if trial % 3 == 0 else 0.1 + np.arange(n) * (0.001, 0.5)[trial % 2]
        a = rng.standard_normal(t.size).cumsum()
        assert _peak_rate(a, t) == float(np.max(np.abs(np.gradient(a, t))))


def _numpy_metrics(t, acceleration, y, start, transition, final, u_em, limit):
    """The metrics by whole-array numpy operations, as the module docstring defines them: the
    compiled pass's reference (the verdict's trend and decay fitted by numpy.polyfit)."""
    window, after = t >= start + transition, t >= start
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(acceleration))):
        return None
    transient = y[after]
    scale = np.max(np.abs(transient - transient[-1]))
    yw, tw = y[window], t[window]
    tail = yw[-max(yw.size // 4, 2):]
    k = np.arange(tail.size)
    trend = np.polyval(np.polyfit(k, tail, 1), k)
    settling = yw.size < 9 or np.max(np.abs(tail - trend)) <= NEGLIGIBLE * max(scale, 1e-300)
    if not settling:
        turns = turning_points(yw, max(NEGLIGIBLE * scale, TURN_FRACTION * np.ptp(yw[yw.size // 3:])))
        if turns.size < 5:
            settling = np.ptp(yw[yw.size // 2:]) < HALF_DECAY * np.ptp(yw[:yw.size // 2])
        else:
            swing, times = 0.5 * np.abs(np.diff(yw[turns])), 0.5 * (tw[turns[1:]] + tw[turns[:-1]])
            if swing.size >= 6:
                swing, times = swing[swing.size // 2:], times[times.size // 2:]
            settling = np.polyfit(times, np.log(swing), 1)[0] < -MIN_DECAY_RATE
    held = limit is not None and np.any(np.abs(u_em[window][-max(window.sum() // 3, 1):]) >= (1 - 1e-9) * limit)
    if not settling or held:
        return LoadChangeMetrics(stable=False)
    ta, a = t[after], acceleration[after]
    change = final - a[0]
    jerk, oscillation = float(np.max(np.abs(np.gradient(a, ta)))), float(np.ptp(yw))
    if change == 0:
        return LoadChangeMetrics(True, 0.0, 0.0, 0.0, jerk, oscillation, settled=True)
    size, direction = abs(change), np.sign(change)
    outside = np.nonzero(np.abs(a - final) > SETTLING_BAND * size)[0]
    last = outside[-1] + 1 if outside.size else 0
    entered = ta[last] if last < ta.size and ta[-1] - ta[last] >= SETTLED_HOLD - 1e-12 else None
    reached = np.nonzero(direction * (a - a[0]) >= RESPONSE_LEVEL * size)[0]
    return LoadChangeMetrics(True, max(float(np.max(direction * (a - final))) / size, 0.0),
                             None if entered is None else float(entered - start),
                             float(ta[reached[0]] - start) if reached.size else None, jerk, oscillation,
                             settled=entered is not None)


@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_compiled_metrics_equal_the_numpy_formulas_on_simulated_load_changes(vehicle, request):
    """Every case of a chunk (stable, unstable and saturating P loops, every strategy) of two gears and both
    scenarios: the metrics of one compiled pass over the chunk equal the numpy formulas' exactly."""
    from ajcli.simulation import Case, batch_metrics, simulate
    from ajcli.structure import gear_structure

    v = request.getfixturevalue(vehicle)
    gears = (v.gears[0], v.gears[-1])
    models = {g: gear_structure(v, g).three_mass for g in gears}
    cases = [Case(g, s, tau, v.ecu.actuator_dead_time, gain) for g in gears for s in ("none", "p_feedback",
             "compensated") for tau in (0.0, 0.0135, 0.06) for gain in (30.0, 400.0)]
    verdicts = set()
    for scenario in v.scenarios:
        trace = simulate(v, cases, scenario, models)
        for i, m in enumerate(batch_metrics(v, scenario, trace)):
            expected = _numpy_metrics(trace.t, trace.acceleration[i], trace.y[i], scenario.start,
                                      float(trace.window_start[i]) - scenario.start,
                                      float(trace.final_acceleration[i]), trace.u_em[i],
                                      v.controller.em_torque_limit)
            assert expected is None or all(getattr(m, k) == getattr(expected, k) for k in METRIC_NAMES), \
                (scenario.name, cases[i])
            verdicts.add(expected is None or expected.stable)
    assert verdicts == {True, False}                  # both verdicts were compared


def test_compiled_metrics_equal_the_numpy_formulas_on_synthetic_responses():
    """Damped, growing, sustained, drifting and saturating responses with noise, with and without final."""
    rng = np.random.default_rng(11)
    rows = []
    for rate in (-3.0, -0.5, -0.01, 0.0, 0.2):
        for noise in (0.0, 1e-4, 1e-2):
            g = np.exp(rate * (T - START)) * np.sin(20 * (T - START)) * (T >= START)
            rows.append((1.0 - np.exp(-np.maximum(T - START, 0) / 0.2) + 0.05 * g + noise * rng.standard_normal(T.size),
                         g + 1e-3 * T + noise * rng.standard_normal(T.size)))
    acceleration, y = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    u_em = 50.0 * np.clip(y, -1.0, 1.0)
    transition = rng.uniform(0.0, 2.0, len(rows))
    from ajcli.metrics import load_change_metrics_rows
    for final in (None, rng.uniform(0.9, 1.1, len(rows))):
        for limit in (None, 40.0):
            got = load_change_metrics_rows(T, acceleration, y, START, transition, final, u_em, limit)
            for i, m in enumerate(got):
                a_final = final[i] if final is not None else float(np.mean(acceleration[i][T >= T[-1] - FINAL_WINDOW]))
                expected = _numpy_metrics(T, acceleration[i], y[i], START, transition[i], a_final, u_em[i], limit)
                assert m == expected, i
                assert m == load_change_metrics(T, acceleration[i], y[i], START, transition[i],
                                                None if final is None else final[i], u_em[i], limit)
