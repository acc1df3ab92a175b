import numpy as np
import pytest

from ajcli.ploop import (affordable_gain, analyse_p_loop, default_gain_grid, detailed_margin, margin_curve,
                         sampled_plant, sampled_radius, sampled_verdict, three_mass_margin)
from ajcli.structure import gear_structure
from ajcli.vehicle import Ecu


def test_stability_returns_after_an_unstable_band(sedan):
    """Sedan, gear 1, K = 300: stable, unstable, stable again, unstable (docs/method.md section 3)."""
    s = gear_structure(sedan, 1)
    ecu = sedan.ecu
    v = sampled_verdict(s, 300.0, ecu)
    assert len(v.stable_delay_intervals) == 2
    (a0, a1), (b0, b1) = v.stable_delay_intervals
    assert a0 == pytest.approx(0.5 * ecu.sample_time) and a1 < b0 < b1 < v.scan_limit
    # each boundary is a real change of stability of the sampled loop
    half = 0.5 * ecu.sample_time
    for edge, inside in ((a1, -1), (b0, +1), (b1, -1)):
        d = edge - half                       # back to tau_ms + tau_act
        eps = 2e-6
        assert sampled_radius(s, 300.0, ecu.sample_time, d + inside * eps) < 1.0
        assert sampled_radius(s, 300.0, ecu.sample_time, d - inside * eps) > 1.0


def test_shared_zero_order_hold_gives_the_same_radius(sedan):
    """sampled_verdict hands every dead time the one (Ad, Bd) of the gear: the same bits as computing it each time."""
    for gear in (1, 8):
        s = gear_structure(sedan, gear)
        zoh = sampled_plant(s, 0.001)
        for dead in (0.0, 0.004, 0.0187, 0.0225, 0.05):          # whole samples and fractions
            assert sampled_radius(s, 300.0, 0.001, dead, zoh) == sampled_radius(s, 300.0, 0.001, dead)


def test_verdict_is_evaluated_at_the_dead_time(sedan):
    s = gear_structure(sedan, 1)
    for dead in (0.015, 0.027, 0.040):     # unstable band, returned stability, unstable
        ecu = Ecu(0.001, dead - 0.005, 0.005)
        v = sampled_verdict(s, 300.0, ecu)
        total = ecu.total_dead_time
        inside = any(lo < total < hi for lo, hi in v.stable_delay_intervals)
        assert v.stable == inside == (sampled_radius(s, 300.0, 0.001, dead) < 1.0)


def test_first_interval_ends_near_the_continuous_margin(sedan):
    """For crossovers far below Nyquist the sampled loop first fails near the continuous margin."""
    s = gear_structure(sedan, 2)
    dm = detailed_margin(s, 100.0).delay_margin
    v = sampled_verdict(s, 100.0, Ecu(0.0005, 0.01, 0.01), scan_to=1.2 * dm)
    # in total dead time (the hold's half sample included) the two agree closely
    assert v.stable_delay_intervals[0][1] == pytest.approx(dm, rel=1e-3)


def test_three_mass_margin_optimistic_at_high_gain(suv):
    s = gear_structure(suv, 5)
    m3, m8 = three_mass_margin(s, 60.0), detailed_margin(s, 60.0)
    assert m3.delay_margin > 1.8 * m8.delay_margin
    assert three_mass_margin(s, 5.0).delay_margin == pytest.approx(detailed_margin(s, 5.0).delay_margin, rel=0.02)


def test_affordable_gain(sedan):
    s = gear_structure(sedan, 4)
    need = 1.5 * sedan.ecu.total_dead_time
    k = affordable_gain(s, sedan.ecu.total_dead_time, 1.5)
    assert detailed_margin(s, k).delay_margin >= need
    assert detailed_margin(s, k * 1.001).delay_margin < need
    for g in np.geomspace(0.1, k, 15):
        assert detailed_margin(s, g).delay_margin > need


def test_margin_curve_falls_with_gain(sedan):
    s = gear_structure(sedan, 3)
    curve = margin_curve(s, [10.0, 30.0, 100.0, 300.0])
    assert np.all(np.diff(curve.detailed) < 0) and np.all(np.diff(curve.three_mass) < 0)


@pytest.mark.parametrize("vehicle,gear", [("sedan", 1), ("sedan", 8), ("suv", 3)])
def test_margin_curve_equals_the_margin_of_each_gain(vehicle, gear, request):
    """Gain-independent work shared over the curve: the numbers of a full analysis per gain."""
    v = request.getfixturevalue(vehicle)
    s = gear_structure(v, gear)
    gains = np.concatenate([default_gain_grid(v.controller.feedback_gain, 9), [1e-3, 1e5]])
    curve = margin_curve(s, gains)
    for k, m3, m8 in zip(gains, curve.three_mass, curve.detailed):
        assert m3 == pytest.approx(three_mass_margin(s, k).delay_margin, rel=1e-9, abs=0)
        assert m8 == pytest.approx(detailed_margin(s, k).delay_margin, rel=1e-9, abs=0)
    assert np.isfinite(curve.detailed).any()


def test_analysis_fields(sedan):
    p = analyse_p_loop(gear_structure(sedan, 2), 30.0, sedan.ecu).to_dict()
    for key in ("gain", "delay_margin", "crossover", "delay_margin_detailed", "stable_with_dead_time",
                "stable_delay_intervals"):
        assert key in p
    assert p["stable_with_dead_time"] is True and p["delay_margin"] > p["total_dead_time"]
