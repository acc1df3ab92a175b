import numpy as np
import pytest
from numpy.testing import assert_allclose

from ajcli.discretize import p_loop_closed, spectral_radius
from ajcli.feedback import CompensatedFeedback, MeasuredTimeModel
from ajcli.structure import gear_structure
from ajcli.vehicle import Ecu

DEAD_TIMES = [(0.0, 0.0), (0.010, 0.008), (0.0123, 0.0071), (0.0005, 0.0), (0.1, 0.05)]


@pytest.fixture(scope="module")
def sedan3(sedan):
    return gear_structure(sedan, 3)


@pytest.mark.parametrize("tau_ms, tau_act", DEAD_TIMES)
def test_closed_loop_eigenvalues_independent_of_dead_time(sedan3, tau_ms, tau_act):
    """Perfect model: eig = eig(Ad - Bd K C) and the observer's, plus zeros of the delay chains."""
    cf = CompensatedFeedback(sedan3.three_mass, Ecu(0.001, tau_ms, tau_act), gain=100.0)
    eig = np.linalg.eigvals(cf.closed_loop_matrix())
    expected = cf.expected_eigenvalues()
    for z in expected:
        assert np.min(np.abs(eig - z)) < 1e-7
    # nothing else outside the (numerically smeared) nilpotent part
    assert spectral_radius(cf.closed_loop_matrix()) == pytest.approx(np.max(np.abs(expected)), abs=1e-7)
    # the same for every dead time
    reference = CompensatedFeedback(sedan3.three_mass, Ecu(0.001, 0.0, 0.0), gain=100.0).expected_eigenvalues()
    assert_allclose(np.sort_complex(expected), np.sort_complex(reference), rtol=1e-12)


def test_uncompensated_p_feedback_fails_where_compensation_holds(sedan3):
    ecu = Ecu(0.001, 0.030, 0.020)
    a, b, c = sedan3.driveline.relative_state_space()
    assert spectral_radius(p_loop_closed(a, b[:, 1], c, ecu.sample_time, ecu.dead_time, 100.0)) > 1.0
    cf = CompensatedFeedback(sedan3.three_mass, ecu, gain=100.0)
    assert spectral_radius(cf.closed_loop_matrix(a, b, c)) < 1.0


@pytest.mark.parametrize("gear", [1, 4, 8])
def test_compensated_on_detailed_chain_long_dead_times(sedan, gear):
    """docs/method.md: stable on the detailed linear plant up to 100 ms + 50 ms with K = 100."""
    s = gear_structure(sedan, gear)
    cf = CompensatedFeedback(s.three_mass, Ecu(0.001, 0.100, 0.050), gain=100.0)
    assert spectral_radius(cf.closed_loop_matrix(*s.driveline.relative_state_space())) < 1.0


def test_observer_error_decays_at_the_observer_poles(sedan3):
    ecu = Ecu(0.001, 0.0123, 0.0071)
    cf = CompensatedFeedback(sedan3.three_mass, ecu, gain=100.0)
    m = sedan3.three_mass
    plant = MeasuredTimeModel.build(m.A, m.B, m.C, ecu)
    cf.reset(50.0)
    xi = m.equilibrium(50.0) + np.array([1e-3, -2e-3, 0.5, 0.2])      # the plant is somewhere else
    ice_hist = np.full(cf.ice_length, 50.0)
    errors = []
    rng = np.random.default_rng(7)
    for k in range(400):
        plan = 50.0 + rng.normal(size=cf.plan_length)
        cf.step(plant.c @ xi, plan, 0.0)
        ice_hist = cf.ice_hist                           # the plant received what the ECU applied
        xi = plant.ad @ xi + plant.input_term(ice_hist, cf.em_hist)
        errors.append(np.linalg.norm(xi - cf.xi))
    rate = np.max(np.abs(cf.poles))
    assert errors[-1] < 1e-6 * errors[0]
    assert errors[300] / errors[100] < 50 * rate ** 200


def test_running_window_equals_direct_sum(sedan3):
    cf = CompensatedFeedback(sedan3.three_mass, Ecu(0.001, 0.0123, 0.0071), gain=100.0, em_limit=5.0)
    cf.reset(30.0)
    rng = np.random.default_rng(1)
    for _ in range(500):
        cf.step(rng.normal(), 30 + 10 * rng.normal(size=cf.plan_length), rng.normal())
    direct = cf.window_from_history(cf.ice_hist, cf.em_hist)
    assert_allclose(cf.window, direct, rtol=1e-9, atol=1e-12 * np.abs(direct).max())
    assert np.max(np.abs(cf.em_hist)) <= 5.0


def test_at_rest_nothing_moves(sedan3):
    cf = CompensatedFeedback(sedan3.three_mass, Ecu(0.001, 0.010, 0.008), gain=100.0)
    cf.reset(80.0)
    y_eq = sedan3.three_mass.equilibrium(80.0) @ sedan3.three_mass.C[0]
    r = 0.0 + y_eq
    for _ in range(50):
        u = cf.step(y_eq, np.full(cf.plan_length, 80.0), r)
        assert abs(u) < 1e-9


def test_stacked_steps_equal_single_steps(sedan):
    """One stacked controller over different gears, dead times and gains equals the single ones."""
    specs = [(1, Ecu(0.001, 0.004, 0.0025), 80.0), (5, Ecu(0.001, 0.0123, 0.0), 30.0),
             (8, Ecu(0.001, 0.0, 0.0071), 150.0)]
    singles = [CompensatedFeedback(gear_structure(sedan, g).three_mass, e, k, em_limit=40.0) for g, e, k in specs]
    bank = CompensatedFeedback.stack(singles)
    u0 = np.array([0.0, 50.0, 100.0])
    bank.reset(u0)
    for s, u in zip(singles, u0):
        s.reset(u)
    rng = np.random.default_rng(2)
    for _ in range(60):
        y, plan = rng.normal(size=3), 50 + 10 * rng.normal(size=(3, bank.plan_length))
        ub = bank.step(y, plan, 0.1)
        us = [s.step(y[i], plan[i, :s.plan_length], 0.1) for i, s in enumerate(singles)]
        assert_allclose(ub, us, rtol=1e-12, atol=1e-12)
