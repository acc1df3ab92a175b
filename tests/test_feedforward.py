import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from ajcli.errors import DesignError
from ajcli.feedforward import Feedforward, flat_output, paper_flat_output, transition
from ajcli.structure import gear_structure


@pytest.fixture(scope="module", params=[("sedan", 1), ("sedan", 8), ("suv", 4)])
def model(request):
    name, gear = request.param
    return gear_structure(request.getfixturevalue(name), gear).three_mass


def test_general_flat_output_equals_paper_eq_8_9(model):
    flat = flat_output(model.A, model.B[:, 0])
    lam_p, beta_p = paper_flat_output(model)
    b = model.B[:, 0]
    # eq. (8) is the same flat output up to a factor, eq. (9) is its beta
    factor = lam_p[np.argmax(np.abs(lam_p))] / flat.lam[np.argmax(np.abs(lam_p))]
    assert_allclose(lam_p, factor * flat.lam, rtol=1e-9, atol=1e-12 * np.abs(lam_p).max())
    powers = [np.linalg.matrix_power(model.A, k) @ b for k in range(4)]
    assert_allclose([lam_p @ p for p in powers[:3]], 0.0, atol=1e-9 * abs(beta_p))
    assert lam_p @ powers[3] == pytest.approx(beta_p, rel=1e-9)
    assert flat.lam @ powers[3] == pytest.approx(1.0, rel=1e-9)


def test_transition_polynomial():
    tau = np.linspace(0, 1, 2001)
    s = transition(tau)
    assert s[0, 0] == 0 and s[0, -1] == pytest.approx(1.0)
    assert_allclose(s[1:, [0, -1]], 0.0, atol=1e-9)
    assert np.all(np.diff(s[0]) >= 0)
    # derivatives agree with finite differences of the polynomial itself
    h = tau[1] - tau[0]
    assert_allclose(np.gradient(s[0], h)[5:-5], s[1, 5:-5], rtol=1e-4, atol=1e-4)
    assert_allclose(np.gradient(s[1], h)[5:-5], s[2, 5:-5], rtol=1e-3, atol=1e-3)
    assert_allclose(transition(np.array([-1.0, 2.0]))[0], [0.0, 1.0])


def test_feedforward_is_followed_exactly_and_settles(model):
    """On the three-mass model, u_FW makes z follow z_ref and leaves no residual oscillation."""
    ff = Feedforward(model, u0=20.0, u1=180.0, start=0.05, duration=0.25)
    flat = ff.flat
    x0 = model.equilibrium(20.0)

    def rhs(t, x):
        return model.A @ x + model.B[:, 0] * ff.evaluate(t).u_ice[0]

    t_eval = np.linspace(0.0, 0.6, 601)
    sol = solve_ivp(rhs, (0.0, 0.6), x0, t_eval=t_eval, rtol=1e-12, atol=1e-14, method="DOP853",
                    max_step=0.002)
    z = flat.lam @ sol.y
    z_ref = ff.flat_trajectory(t_eval)[0]
    span = abs(z_ref[-1] - z_ref[0])
    assert np.max(np.abs(z - z_ref)) < 1e-9 * span
    x1 = model.equilibrium(180.0)
    late = t_eval > 0.3
    assert_allclose(sol.y[:, late], x1[:, None] * np.ones(late.sum()), rtol=1e-8, atol=1e-9 * np.abs(x1).max())


def test_signals_start_and_end_at_the_equilibria(model):
    ff = Feedforward(model, u0=150.0, u1=-30.0, start=0.1, duration=0.3)
    sig = ff.evaluate(np.array([0.0, 0.1, 0.4, 1.0]))
    assert_allclose(sig.u_ice[[0, 1]], 150.0, rtol=1e-9)
    assert_allclose(sig.u_ice[[2, 3]], -30.0, rtol=1e-9)
    assert_allclose(sig.x_ref[0], model.equilibrium(150.0), rtol=1e-9, atol=1e-15)
    assert_allclose(sig.x_ref[-1], model.equilibrium(-30.0), rtol=1e-9, atol=1e-15)
    assert_allclose(sig.r, sig.x_ref @ model.C[0])


def test_uncontrollable_pair_refused():
    a = np.diag([-1.0, -2.0])
    with pytest.raises(DesignError, match="flat output"):
        flat_output(a, np.array([1.0, 0.0]))


def test_feedforwards_of_a_model_share_one_read_only_flat_output(model):
    """The transition's fit tries several durations of one model: they share its flat output, equal to a
    fresh computation, and nobody can change it under the others."""
    from ajcli.feedforward import fit_transition

    first, second = Feedforward(model, 0.0, 100.0, 0.1, 0.3), fit_transition(model, 0.0, 100.0, 0.1, 0.3, 500.0)
    assert first.flat is second.flat and second.duration > 0.3              # the rate limit lengthened it
    fresh = flat_output(model.A, model.B[:, 0])
    for name in ("lam", "T", "kappa"):
        assert np.array_equal(getattr(first.flat, name), getattr(fresh, name))
        with pytest.raises(ValueError):
            getattr(first.flat, name)[0] = 1.0


def test_the_compiled_transition_is_numpy_polynomial_s_bit_for_bit():
    """feedforward.transition evaluates the step's polynomials compiled (Horner's scheme in numpy's polyval's order,
    no fused multiply-adds): bit for bit numpy.polynomial's values (_transition_numpy), for every order and first
    derivative, inside, outside and on the ends of [0, 1], NaN and signed zeros, any input shape."""
    from ajcli.feedforward import _transition_numpy, transition

    rng = np.random.default_rng(3)
    tau = np.concatenate([rng.uniform(-0.5, 1.5, 20000), np.linspace(0.0, 1.0, 4001), rng.uniform(0.0, 1e-3, 500),
                          1.0 - rng.uniform(0.0, 1e-3, 500), [0.0, -0.0, 1.0, np.nan, np.inf, -np.inf, 1e-300]])
    for order in range(7):
        for first in range(order + 1):
            np.testing.assert_array_equal(transition(tau, order, first), _transition_numpy(tau, order, first))
    grid = tau[:600].reshape(20, 30)
    np.testing.assert_array_equal(transition(grid, 5, 1), _transition_numpy(grid, 5, 1))
    assert transition(0.25, 0)[0] == _transition_numpy(np.asarray(0.25), 0, 0)[0]
    assert transition(tau, 9, 8).shape == _transition_numpy(tau, 9, 8).shape          # beyond the polynomials kept
