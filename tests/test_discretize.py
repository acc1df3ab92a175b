import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from ajcli.discretize import delayed_input, p_loop_closed, spectral_radius, whole_and_fraction, propagate
from ajcli.reduction import ThreeMassModel

MODEL = ThreeMassModel(J1=0.2, J2=0.18, J3=200.0, c1=2500.0, d1=3.5, c2=5000.0, d2=30.0, ig=9.0)


def continuous_response(a, b, u, t0, tau, steps):
    """x at every sample of x' = A x + b u(t - tau), u held over each sample, by ODE integration."""
    events = sorted({k * t0 for k in range(steps + 1)} | {k * t0 + tau for k in range(steps + 1)})
    events = [e for e in events if e <= steps * t0]

    def u_at(t):
        k = int(np.floor((t - tau) / t0 + 1e-12))
        return u[k] if 0 <= k < len(u) else 0.0

    x = np.zeros(a.shape[0])
    samples = {0: x.copy()}
    for lo, hi in zip(events[:-1], events[1:]):
        value = u_at(0.5 * (lo + hi))
        sol = solve_ivp(lambda t, y: a @ y + b * value, (lo, hi), x, rtol=1e-12, atol=1e-16, method="DOP853")
        x = sol.y[:, -1]
        k = round(hi / t0)
        if abs(hi - k * t0) < 1e-12:
            samples[k] = x.copy()
    return np.array([samples[k] for k in range(steps + 1)])


@pytest.mark.parametrize("tau_samples", [0.0, 1.0, 0.37, 3.37, 5.999])
def test_fractional_delay_matches_continuous_simulation(tau_samples):
    t0, steps = 0.002, 40
    tau = tau_samples * t0
    a, b = MODEL.A, MODEL.B[:, 1]
    u = np.random.default_rng(3).normal(size=steps) * 20.0
    d = delayed_input(a, b, t0, tau)
    x = np.zeros(4)
    out = [x]
    padded = np.concatenate([np.zeros(d.n + 2), u])
    for k in range(steps):
        j = k + d.n + 2                    # padded index of u[k]
        x = d.ad @ x + d.before * padded[j - d.n - 1] + d.after * padded[j - d.n]
        out.append(x)
    ref = continuous_response(a, b, u, t0, tau, steps)
    assert_allclose(np.array(out), ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


def test_whole_and_fraction_is_robust_to_rounding():
    assert whole_and_fraction(0.010, 0.001) == (10, 0.0)
    n, mu = whole_and_fraction(0.0123, 0.001)
    assert n == 12 and mu == pytest.approx(0.3)


def test_zoh_of_an_integrator():
    ad, bd = propagate(np.zeros((1, 1)), np.ones(1), 0.5)
    assert ad[0, 0] == 1.0 and bd[0] == pytest.approx(0.5)


def test_sampled_p_loop_against_direct_iteration():
    """The closed-loop matrix decays or grows as the loop iterated step by step does."""
    a, b, c = MODEL.A, MODEL.B[:, 1], MODEL.C[0]
    t0, gain = 0.001, 200.0
    for tau in (0.0, 0.0042, 0.02):
        phi = p_loop_closed(a, b, c, t0, tau, gain)
        d = delayed_input(a, b, t0, tau)
        x, hist = np.array([0.0, 0.0, 0.0, 1.0]), [0.0] * (d.n + 2)
        states = []
        for _ in range(3000):
            u = -gain * c @ x
            hist = [u] + hist[:-1]
            x = d.ad @ x + d.after * hist[d.n] + d.before * hist[d.n + 1]
            states.append(np.abs(x).max())
        grows = states[-1] > states[0]
        assert grows == (spectral_radius(phi) > 1.0)


@pytest.mark.parametrize("vehicle", ["sedan", "suv"])
def test_sampled_p_loop_radius_equals_the_eigenvalues_of_the_full_matrix(vehicle, request):
    """The characteristic-root radius against numpy's eigenvalues of p_loop_closed, to 1e-12 relative.

    Every gear, gains from far below to far above the file's, whole and fractional dead times
    up to 110 samples of delay; the dense eigenvalues are the reference the code did not produce.
    """
    from ajcli.discretize import SampledPLoop
    from ajcli.structure import gear_structure

    v = request.getfixturevalue(vehicle)
    t0 = v.ecu.sample_time
    dead_times = [0.0, t0, 0.0071, 0.0123, 0.018, 0.0305, 0.05, 0.11]
    worst = 0.0
    for gear in v.gears:
        a, b, c = gear_structure(v, gear).driveline.relative_state_space()
        loop = SampledPLoop(a, b[:, 1], c[0], t0)
        assert loop.modal
        for gain in (1.0, 30.0, 300.0, 3000.0):
            for tau in dead_times[gear % 2::2]:
                rho = spectral_radius(p_loop_closed(a, b[:, 1], c, t0, tau, gain))
                worst = max(worst, abs(loop.radius(tau, gain) - rho) / rho)
    assert worst < 1e-12


def test_sampled_p_loop_radius_falls_back_to_the_eigenvalues():
    """Without a usable modal form (a double integrator: Ad is a Jordan block), and at gain 0 (a multiple
    root at 0 the iteration does not resolve), the radius is the dense eigenvalues' exactly."""
    from ajcli.discretize import SampledPLoop

    a, b, c = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0]), np.array([1.0, 0.3])
    loop = SampledPLoop(a, b, c, 0.01)
    assert not loop.modal
    for tau in (0.0, 0.013, 0.05):
        assert loop.radius(tau, 2.0) == spectral_radius(p_loop_closed(a, b, c, 0.01, tau, 2.0))
    a = MODEL.A
    loop = SampledPLoop(a, MODEL.B[:, 1], MODEL.C[0], 0.001)
    assert loop.modal
    assert loop.radius(0.02, 0.0) == spectral_radius(p_loop_closed(a, MODEL.B[:, 1], MODEL.C[0], 0.001, 0.02, 0.0))
    assert abs(loop.radius(0.02, 30.0) / spectral_radius(p_loop_closed(a, MODEL.B[:, 1], MODEL.C[0], 0.001, 0.02,
                                                                           30.0)) - 1.0) < 1e-12
