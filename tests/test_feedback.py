import dataclasses

import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose

from ajcli.discretize import p_loop_closed, spectral_radius
from ajcli.discretize import propagate
from ajcli.feedback import CompensatedFeedback, CompensatedFeedbackBatch, MeasuredTimeModel, observer_gain, observer_poles
from ajcli.structure import gear_structure
from ajcli.vehicle import Ecu

DEAD_TIMES = [(0.0, 0.0), (0.010, 0.008), (0.0123, 0.0071), (0.0005, 0.0), (0.1, 0.05)]


@pytest.fixture(scope="module")
def sedan3(sedan):
    return gear_structure(sedan, 3)


@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_observer_gain_places_the_poles(vehicle, request):
    """Ackermann on ad - I against scipy's place_poles (an independent algorithm) and the eigenvalues.

    The single-output gain is unique; both errors are bounded by cond(O) * eps with the
    observability matrix's condition about 5e3 here, so 1e-11 leaves a margin of ~10x.
    """
    from scipy.signal import place_poles

    v = request.getfixturevalue(vehicle)
    for gear in (1, len(v.gears)):
        model = gear_structure(v, gear).three_mass
        for t0 in (0.001, v.ecu.sample_time):
            ad = propagate(model.A, model.B, t0)[0]
            c = np.ravel(model.C)
            poles = observer_poles(model, v.controller.observer_bandwidth, t0)
            gain = observer_gain(ad, c, poles)
            reference = place_poles(ad.T, c[:, None], poles).gain_matrix.ravel()
            assert_allclose(gain, reference, rtol=0, atol=1e-11 * np.max(np.abs(reference)))
            placed = np.linalg.eigvals(ad - np.outer(gain, c))
            assert_allclose(np.sort_complex(placed), np.sort_complex(poles), rtol=0, atol=1e-11)


def assert_eigenvalues_of(m: np.ndarray, expected: np.ndarray) -> None:
    """Each of ``expected`` is an eigenvalue of ``m``, to the accuracy its conditioning allows.

    Backward (strict, conditioning-free): z is an exact eigenvalue of a matrix within
    1e-14 ||m|| of m (smallest singular value of z I - m). Forward: the computed
    eigenvalue nearest to z within 10 kappa eps ||m||, the first-order bound of an
    eigen-solver with backward error eps ||m||, kappa = 1 / |l^H r| from the unit left
    and right eigenvectors. kappa is 6e3-7e4 for short dead times (bounds of 1e-9 to 1e-7)
    and 2e10 with 150 samples of delay history (the chain's powers z^-150), where the
    forward check is loose and the backward one does the work.
    """
    norm = np.linalg.norm(m, 2)
    eig, left, right = scipy.linalg.eig(m, left=True, right=True)
    for z in expected:
        assert np.linalg.svd(z * np.eye(m.shape[0]) - m, compute_uv=False)[-1] <= 1e-14 * norm
        i = np.argmin(np.abs(eig - z))
        kappa = 1.0 / abs(np.vdot(left[:, i], right[:, i]))
        assert abs(eig[i] - z) <= 10 * kappa * np.finfo(float).eps * norm


@pytest.mark.parametrize("tau_ms, tau_act", DEAD_TIMES)
def test_closed_loop_eigenvalues_independent_of_dead_time(sedan3, tau_ms, tau_act):
    """Perfect model: eig = eig(Ad - Bd K C) and the observer's, plus zeros of the delay chains."""
    cf = CompensatedFeedback(sedan3.three_mass, Ecu(0.001, tau_ms, tau_act), gain=100.0)
    expected = cf.expected_eigenvalues()
    assert_eigenvalues_of(cf.closed_loop_matrix(), expected)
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
    bank = CompensatedFeedbackBatch.of(singles)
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


def _observer_error_eigenvalues(cf):
    d = cf.design
    return np.linalg.eigvals(d.ad - np.outer(d.observer_gain, d.c))


@pytest.mark.parametrize("d1, d2", [(0.0, 0.0), (400.0, 0.0), (3.6, 900.0), (400.0, 900.0)])
def test_observer_for_undamped_and_overdamped_models(sedan3, d1, d2):
    """Zero damping and overdamped modes are physics: the observer is placed for them too."""
    model = dataclasses.replace(sedan3.three_mass, d1=d1, d2=d2)
    cf = CompensatedFeedback(model, Ecu(0.001, 0.010, 0.008), gain=30.0)
    s = np.linalg.eigvals(model.A)
    assert (np.sum(s.imag == 0) > 0) == (d1 > 100 or d2 > 100)
    poles = cf.poles
    assert np.all(np.abs(poles) < 1) and np.min(np.abs(poles[:, None] - poles[None, :]) + np.eye(4)) > 1e-4
    assert_allclose(np.sort_complex(_observer_error_eigenvalues(cf)), np.sort_complex(poles), atol=1e-8)
    slowest = np.min(np.abs(np.log(poles))) / 0.001                    # continuous |s| of the slowest
    assert slowest >= 60.0 * (1 - 1e-9)


def test_observer_of_a_mode_far_above_nyquist(sedan3):
    """A stiff model whose second mode lies far above pi / T0: no pole underflows to a repeated zero."""
    model = dataclasses.replace(sedan3.three_mass, c1=1e8)
    assert np.max(np.abs(np.linalg.eigvals(model.A))) * 0.001 > 10 * np.pi
    cf = CompensatedFeedback(model, Ecu(0.001, 0.010, 0.008), gain=30.0)
    assert np.min(np.abs(cf.poles)) > 1e-6
    assert_allclose(np.sort_complex(_observer_error_eigenvalues(cf)), np.sort_complex(cf.poles), atol=1e-6)


def test_designs_are_shared_across_gains_and_equal_an_uncached_design(sedan3):
    """The per-process caches: one gain-independent design per model and dead times, built from
    exponentials and powers of Ad shared with the model's other designs.

    A design made after others warmed the caches (shorter and longer windows, other
    fractions) equals, bit for bit, the design computed with every cache empty; the gain
    and the EM limit are each instance's own, and the shared arrays are read-only.
    """
    from ajcli import discretize, feedback

    def clear():
        for cached in (feedback._shared_design, feedback._seen_powers, feedback._observer, feedback._observer_poles,
                       feedback._model_parts, feedback._actuator_parts, feedback._delayed, discretize._propagate):
            cached.cache_clear()

    model, ecu = sedan3.three_mass, Ecu(0.001, 0.0123, 0.0071)
    clear()
    for tau_ms in (0.0, 0.005, 0.1, 0.0122):
        CompensatedFeedback(model, Ecu(0.001, tau_ms, 0.0071), gain=30.0)
    a = CompensatedFeedback(model, ecu, gain=30.0, em_limit=40.0)
    b = CompensatedFeedback(dataclasses.replace(model), Ecu(0.001, 0.0123, 0.0071), gain=100.0)
    clear()
    fresh = feedback._design(model, ecu, 100.0, observer_poles(model, 60.0, 0.001), None)
    for name in fresh.__dataclass_fields__:
        assert np.array_equal(getattr(b.design, name), getattr(fresh, name)), name
    assert a.design.ad is b.design.ad and not a.design.ad.flags.writeable
    assert (float(a.gain), float(a.design.em_limit), float(b.gain), float(b.design.em_limit)) == (30.0, 40.0, 100.0, np.inf)
    other = CompensatedFeedback(model, Ecu(0.001, 0.0124, 0.0071), gain=30.0)
    assert other.design.e_horizon is not a.design.e_horizon
