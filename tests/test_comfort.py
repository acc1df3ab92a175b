"""ISO 2631-1 comfort figures against the standard's table and closed-form integrals."""

import math

import numpy as np
import pytest

from ajcli.comfort import (JERK_LOWPASS_HZ, MTVV_WINDOW, comfort_metrics, frequency_weighted, kick, low_passed,
                           residual_mtvv, response_delay, running_rms, vibration_dose_value, wd_weighting)

# ISO 2631-1:1997, Table 3 (principal frequency weightings, Wd column, factors x 1000) at the
# nominal one-third-octave band centres 0.1 Hz to 250 Hz. The same values are reproduced in ISO 8041
# and VDI 2057-1. The table's 10 Hz entry (212) is a known misprint of the standard: the filter of
# its own Annex A (Table A.2) gives 202 there, as do ISO 8041's tables; it is checked separately.
WD_TABLE_3 = {
    0.1: 62.4, 0.125: 97.3, 0.16: 158, 0.2: 243, 0.25: 365, 0.315: 530, 0.4: 713, 0.5: 853,
    0.63: 944, 0.8: 992, 1.0: 1011, 1.25: 1008, 1.6: 968, 2.0: 890, 2.5: 776, 3.15: 642, 4.0: 512,
    5.0: 409, 6.3: 323, 8.0: 253, 12.5: 161, 16: 125, 20: 100, 25: 80.0, 31.5: 63.2, 40: 49.4,
    50: 38.8, 63: 29.5, 80: 21.1, 100: 14.1, 125: 8.63, 160: 4.55, 200: 2.43, 250: 1.26,
}


@pytest.mark.parametrize("frequency, factor", sorted(WD_TABLE_3.items()))
def test_wd_weighting_matches_iso_2631_table_3(frequency, factor):
    # the table gives three significant figures: within 0.4 % (the 100 and 250 Hz entries round to 0.31 %)
    assert wd_weighting(frequency) * 1000 == pytest.approx(factor, rel=4e-3)


def test_wd_weighting_at_10_hz_follows_the_filter_not_the_misprint():
    assert wd_weighting(10.0) * 1000 == pytest.approx(202, rel=3e-3)


def test_wd_has_unit_gain_near_1_hz_and_falls_off_outside_the_band():
    assert wd_weighting(1.0) == pytest.approx(1.011, rel=1e-3)
    assert wd_weighting(0.01) < 1e-3 and wd_weighting(1000) < 1e-2


def _sine(frequency, amplitude=1.0, duration=20.0, dt=1e-3):
    t = np.arange(0.0, duration, dt)
    return t, amplitude * np.sin(2 * math.pi * frequency * t)


@pytest.mark.parametrize("frequency", [0.8, 4.0, 25.0])
def test_weighted_sine_has_the_weighted_rms(frequency):
    t, a = _sine(frequency, amplitude=2.0, dt=2e-4)     # linear interpolation between samples: sinc² error
    w = frequency_weighted(t, a)
    late = t >= 10.0                       # the 0.4 Hz high-pass has settled
    rms = math.sqrt(np.mean(w[late] ** 2))
    assert rms == pytest.approx(2.0 * wd_weighting(frequency) / math.sqrt(2), rel=2e-3)


def test_running_rms_of_a_sine_over_whole_periods():
    t, a = _sine(5.0, amplitude=3.0, duration=4.0)
    r = running_rms(t, a, MTVV_WINDOW)
    assert r.size == t.size - round(MTVV_WINDOW / 1e-3)
    np.testing.assert_allclose(r, 3.0 / math.sqrt(2), rtol=1e-4)


def test_running_rms_of_a_short_record_is_its_rms():
    t = np.arange(0.0, 0.5, 1e-3)
    r = running_rms(t, np.full(t.size, 2.0))
    np.testing.assert_allclose(r, [2.0])


def test_vdv_of_a_sine_is_closed_form():
    # integral of sin^4 over whole periods is 3/8 of the time
    t, a = _sine(2.0, amplitude=1.5, duration=5.0)
    t, a = np.append(t, 5.0), np.append(a, 0.0)
    assert vibration_dose_value(t, a) == pytest.approx(1.5 * (3 * 5.0 / 8) ** 0.25, rel=1e-6)


def test_vdv_weights_peaks_more_than_rms():
    # same r.m.s. (1), one signal constant, one with short bursts: VDV of the bursts is larger
    t = np.linspace(0.0, 10.0, 10001)
    steady = np.ones_like(t)
    bursts = np.where((t % 1.0) < 0.1, math.sqrt(10.0), 0.0)
    assert vibration_dose_value(t, bursts) > 1.5 * vibration_dose_value(t, steady)


def test_low_pass_is_the_butterworth_steady_state():
    t = np.arange(0.0, 3.0, 1e-4)
    w_c = 2 * math.pi * JERK_LOWPASS_HZ
    out = low_passed(t, np.sin(2 * math.pi * 0.5 * t) + 0.5 * np.sin(2 * math.pi * 10 * JERK_LOWPASS_HZ * t))
    expected = np.zeros_like(t)
    for amplitude, f in ((1.0, 0.5), (0.5, 10 * JERK_LOWPASS_HZ)):
        h = w_c ** 2 / ((2j * math.pi * f) ** 2 + math.sqrt(2) * w_c * 2j * math.pi * f + w_c ** 2)
        expected += amplitude * abs(h) * np.sin(2 * math.pi * f * t + np.angle(h))
    late = t > 1.0
    np.testing.assert_allclose(out[late], expected[late], atol=2e-4)


def test_kick_and_delay_of_a_ramp_with_overshoot():
    t = np.arange(0.0, 2.0, 1e-3)
    # a = 0 until 0.1 s, then 1 - exp(-zeta w t) cos(...) : an underdamped step to 1
    tau = np.clip(t - 0.1, 0.0, None)
    zeta, w = 0.2, 2 * math.pi * 3.0
    wd = w * math.sqrt(1 - zeta ** 2)
    a = np.where(t >= 0.1, 1 - np.exp(-zeta * w * tau) * (np.cos(wd * tau) + zeta / math.sqrt(1 - zeta ** 2)
                                                          * np.sin(wd * tau)), 0.0)
    first_peak = 1 + math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert kick(a, 1.0, 0.05) == pytest.approx(first_peak, rel=1e-3)
    assert kick(-a, -1.0, 0.05) == pytest.approx(first_peak, rel=1e-3)
    m = comfort_metrics(t, a, 0.1, 1.0)
    assert m.kick == pytest.approx(first_peak, rel=1e-3)
    delay = response_delay(t[t >= 0.1], a[t >= 0.1], 1.0, 0.1)
    assert m.response_delay == delay and 0.0 < delay < 1 / 3.0 / 4


def test_comfort_of_a_decaying_oscillation_is_larger_when_less_damped():
    t = np.arange(0.0, 3.0, 1e-3)
    tau = np.clip(t - 0.1, 0.0, None)
    def response(zeta):
        return np.where(t >= 0.1, 1 - np.exp(-zeta * 20 * tau) * np.cos(20 * tau), 0.0)
    soft, harsh = comfort_metrics(t, response(0.7), 0.1, 1.0), comfort_metrics(t, response(0.05), 0.1, 1.0)
    soft, harsh = (comfort_metrics(t, response(z), 0.1, 1.0, transition_end=0.4) for z in (0.7, 0.05))
    assert soft.residual_mtvv < 0.01 < 0.1 < harsh.residual_mtvv
    for name in ("a_w", "mtvv", "vdv", "residual_mtvv", "peak_jerk_filtered", "kick"):
        assert getattr(harsh, name) > getattr(soft, name), name


def test_unstable_or_non_finite_gives_no_figures():
    t = np.arange(0.0, 1.0, 1e-3)
    assert comfort_metrics(t, np.ones_like(t), 0.1, 1.0, stable=False).a_w is None
    bad = np.ones_like(t)
    bad[5] = np.nan
    assert comfort_metrics(t, bad, 0.1, 1.0).vdv is None


def test_non_uniform_samples_are_refused():
    with pytest.raises(ValueError, match="uniformly"):
        frequency_weighted(np.array([0.0, 0.1, 0.3]), np.zeros(3))
    with pytest.raises(ValueError, match="uniformly"):                # checked once there, before any filter
        comfort_metrics(np.array([0.0, 0.1, 0.3, 0.4]), np.zeros(4), 0.0, 1.0)


def test_the_compiled_kick_equals_its_definition():
    """The kick's scan is compiled; its definition in numpy (the largest value before the first sample
    that falls more than ``retrace`` below the maximum so far) gives the same value."""
    def definition(along, retrace):
        drops = np.flatnonzero(np.maximum.accumulate(along)[:-1] - along[1:] > retrace)
        return float(along[:drops[0] + 1 if drops.size else along.size].max())

    rng = np.random.default_rng(3)
    for n in (1, 2, 50, 3000):
        x = np.cumsum(rng.standard_normal(n))
        for direction in (1.0, -1.0):
            for retrace in (0.0, 0.5, 5.0, math.inf):
                assert kick(x, direction, retrace) == definition(direction * x, retrace)
    assert kick(np.arange(5.0), 1.0, 0.1) == 4.0 and kick(np.array([0.0, 2.0, 1.0, 3.0]), 1.0, 0.5) == 2.0


def test_residual_mtvv_of_a_decaying_sine_after_settling_is_its_weighted_rms_bound():
    # a constant final value and nothing else: no residual; a 3 Hz sine of 0.2 m/s^2 on top: its weighted
    # running r.m.s. once the filter has settled (MTVV is at least that, a bit more from the start transient)
    t = np.arange(0.0, 6.0, 1e-3)
    assert residual_mtvv(t, np.full(t.size, 2.0), 2.0) == pytest.approx(0.0, abs=1e-12)
    value = residual_mtvv(t, 2.0 + 0.2 * np.sin(2 * math.pi * 3.0 * t), 2.0)
    steady = 0.2 * wd_weighting(3.0) / math.sqrt(2)
    assert steady * 0.999 < value < steady * 1.1


def _scipy_signal_response(sections, t, u):
    """The reference the filters were first written with: scipy.signal's tf2ss and first-order hold."""
    import scipy.signal

    a, b, c, d = (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1)))
    for num, den in sections:
        a2, b2, c2, d2 = scipy.signal.tf2ss(num, den)
        n, m = a.shape[0], a2.shape[0]
        a = np.block([[a, np.zeros((n, m))], [b2 @ c, a2]])
        b, c, d = np.vstack([b, b2 @ d]), np.hstack([d2 @ c, c2]), d2 @ d
    ad, bd, cd, dd, _ = scipy.signal.cont2discrete((a, b, c, d), float(t[1] - t[0]), method="foh")
    x, out = np.zeros(ad.shape[0]), np.empty(u.size)
    for k in range(u.size):
        out[k] = cd[0] @ x + dd[0, 0] * u[k]
        x = ad @ x + bd[:, 0] * u[k]
    return out


@pytest.mark.parametrize("dt", [2e-4, 1e-3, 2e-3])
def test_filters_equal_scipy_signal_realisation_and_first_order_hold(dt):
    from ajcli import comfort

    t = np.arange(0.0, 3.0, dt)
    u = np.sin(2 * math.pi * 1.3 * t) + 0.3 * np.sign(np.sin(2 * math.pi * 7.0 * t)) + (t > 0.5)
    w = 2 * math.pi * JERK_LOWPASS_HZ
    for sections in (comfort._sections(), [([w ** 2], [1.0, math.sqrt(2) * w, w ** 2])]):
        expected = _scipy_signal_response(sections, t, u)
        assert np.max(np.abs(comfort._filtered(sections, t, u) - expected)) <= 1e-12 * np.max(np.abs(expected))


def test_the_uniformity_check_decides_as_allclose():
    """comfort._uniform refuses what np.allclose(steps, steps[0], rtol=1e-6, atol=0) refused (finite steps), without
    its cost: uniform, jittered within and beyond 1e-6 of the first step, descending, NaN, inf, two samples."""
    from ajcli.comfort import _uniform

    rng = np.random.default_rng(7)
    base = np.arange(3200) * 1e-3 + 0.25
    records = [base, base[:2], -base, np.array([0.0, 0.1, 0.3]), base * 1e6]
    for jitter in (1e-12, 4e-10, 9e-10, 1.1e-9, 1e-8):
        records.append(base + rng.uniform(-jitter, jitter, base.size))
    for bad in (np.nan, np.inf):
        t = base.copy()
        t[100] = bad
        records.append(t)
    for t in records:
        steps = np.diff(t)
        expected = np.allclose(steps, steps[0], rtol=1e-6, atol=0.0)
        try:
            _uniform(t)
            accepted = True
        except ValueError:
            accepted = False
        assert accepted == expected
    for short in (np.zeros(0), np.zeros(1)):
        with pytest.raises(ValueError, match="uniformly"):
            _uniform(short)


@pytest.mark.parametrize("path", ["SEDAN", "SUV"])
def test_the_vibration_dose_value_of_every_design_load_change_is_the_pow_one(path):
    """vibration_dose_value takes x^4 as (x^2)^2 instead of numpy's pow (60 times longer on a 2,000-sample record):
    on every load change of the bundled vehicles' designs (both scenarios, every gear and strategy, the Wd-weighted
    acceleration as comfort_metrics takes it) the same VDV as (trapz x**4)^(1/4) to 1e-12 relative
    (measured: 1.9e-16 at most here, 2.1e-16 on the test vehicles)."""
    import references
    from ajcli import strategies
    from ajcli.pipeline import gear_structure
    from ajcli.simulation import Case, simulate
    from ajcli.vehicle import load_vehicle

    vehicle = load_vehicle(getattr(references, path))
    models = {g: gear_structure(vehicle, g).three_mass for g in vehicle.gears}
    e, k = vehicle.ecu, vehicle.controller.feedback_gain
    cases = [Case(g, s, e.measurement_dead_time, e.actuator_dead_time, k) for g in vehicle.gears
             for s in strategies.names()]
    worst = 0.0
    for scenario in vehicle.scenarios:
        trace = simulate(vehicle, cases, scenario, models)
        after = trace.t >= scenario.start
        ta = trace.t[after]
        for a in trace.acceleration[:, after]:
            if not np.all(np.isfinite(a)):
                continue
            weighted = frequency_weighted(ta, a - a[0], True)
            reference = float(np.trapezoid(weighted ** 4, ta) ** 0.25)
            worst = max(worst, abs(vibration_dose_value(ta, weighted) - reference) / reference)
    assert worst <= 1e-12
