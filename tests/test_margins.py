import contextlib
from pathlib import Path

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from ajcli.jsonout import plain
from ajcli.margins import GainFamily, delay_margin, state_space_delay_margin
from ajcli.ploop import em_loop
from ajcli.structure import gear_structure

from references import SEDAN, SUV


def pade_chain(tau, blocks=24, order=4):
    """e^{-s tau} as a cascade of low-order Pade blocks: accurate to high frequencies."""
    num, den = control.pade(tau / blocks, order)
    block = control.ss(control.tf(num, den))
    out = block
    for _ in range(blocks - 1):
        out = control.series(out, block)
    return out


def closed_loop_max_real(loop, tau):
    cl = control.ss(control.feedback(control.series(pade_chain(tau), control.ss(loop)), 1))
    return np.max(np.linalg.eigvals(cl.A).real)


@pytest.mark.parametrize("k", [1.5, 2.0, 5.0, 20.0])
def test_first_order_closed_form(k):
    w = np.sqrt(k * k - 1)
    dm = delay_margin(control.tf([k], [1, 1]))
    assert dm.frequency == pytest.approx(w, rel=1e-10)
    assert dm.delay_margin == pytest.approx((np.pi - np.arctan(w)) / w, rel=1e-10)
    assert dm.crossovers[0].phase_margin_deg == pytest.approx(180 - np.degrees(np.arctan(w)), rel=1e-10)


def test_textbook_integrator_loop():
    """L = 1/(s(s+1)): w^2 (w^2 + 1) = 1, PM = 90 deg - atan(w)."""
    w = np.sqrt((np.sqrt(5) - 1) / 2)
    dm = delay_margin(control.tf([1], [1, 1, 0]))
    assert dm.frequency == pytest.approx(w, rel=1e-10)
    assert dm.delay_margin == pytest.approx((np.pi / 2 - np.arctan(w)) / w, rel=1e-10)


def test_agrees_with_python_control_on_a_single_crossover():
    loop = control.tf([40], [1, 6, 11, 6])
    dm = delay_margin(loop)
    gm, pm, wcg, wcp = control.margin(loop)
    assert dm.frequency == pytest.approx(wcp, rel=1e-6)
    assert dm.crossovers[0].phase_margin_deg == pytest.approx(pm, rel=1e-6)
    assert dm.gain_margin == pytest.approx(gm, rel=1e-6)


def test_no_crossover_and_unstable_loop():
    assert delay_margin(control.tf([0.5], [1, 1])).delay_margin == np.inf
    assert plain(delay_margin(control.tf([0.5], [1, 1])).to_dict())["delay_margin"] is None
    unstable = delay_margin(control.tf([1], [1, -1, 0]))
    assert not unstable.closed_loop_stable and unstable.delay_margin == 0.0


def resonant_loop():
    """Two light resonances with a relative-speed output: four crossovers, two with
    negative phase margins, and yet a stable closed loop."""
    g1 = control.tf([30, 0], [1, 2 * 0.02 * 40, 40 ** 2])
    g2 = control.tf([400, 0], [1, 2 * 0.01 * 400, 400 ** 2])
    return control.parallel(g1, g2)


def brute_force_crossings(loop, w):
    mag = np.abs(control.frequency_response(loop, w).complex.ravel())  # w ascending: order kept
    i = np.nonzero(np.diff(np.sign(mag - 1)))[0]
    return w[i]


def test_every_crossover_of_a_resonant_loop():
    loop = resonant_loop()
    dm = delay_margin(loop)
    w = np.geomspace(1, 5000, 2_000_000)
    ref = brute_force_crossings(loop, w)
    assert len(ref) == 4
    assert min(c.phase_margin_deg for c in dm.crossovers) < 0 and dm.closed_loop_stable
    assert_allclose([c.frequency for c in dm.crossovers], ref, rtol=1e-5)
    taus = [c.delay for c in dm.crossovers]
    assert dm.delay_margin == pytest.approx(min(taus))


@pytest.mark.parametrize("case", ["resonant", "sedan-1-300", "sedan-8-300", "suv-5-60", "suv-3-600"])
def test_pade_confirms_the_margin(case, sedan, suv):
    if case == "resonant":
        loop = resonant_loop()
    else:
        name, gear, k = case.split("-")
        s = gear_structure(sedan if name == "sedan" else suv, int(gear))
        loop = em_loop(*s.driveline.relative_state_space(), float(k))
    dm = delay_margin(loop)
    assert dm.closed_loop_stable and np.isfinite(dm.delay_margin)
    assert closed_loop_max_real(loop, 0.98 * dm.delay_margin) < 0
    assert closed_loop_max_real(loop, 1.02 * dm.delay_margin) > 0


def test_driveline_loop_has_several_crossovers(sedan):
    """The pitfall of docs/method.md: control.margin's phase margin over its frequency is a negative delay."""
    s = gear_structure(sedan, 8)
    loop = em_loop(*s.driveline.relative_state_space(), 300.0)
    dm = delay_margin(loop)
    assert len(dm.crossovers) >= 4
    _, pm, _, wcp = control.margin(loop)
    assert np.radians(pm) / wcp < 0 < dm.delay_margin
    assert dm.frequency > 10 * wcp          # set by a high crossover, not the first one


def simulate_with_delay_line(sysd, n, steps=4000):
    """Closed loop u[k] = -y[k - n] by direct iteration; returns the final/initial amplitude ratio."""
    a, b, c = np.asarray(sysd.A), np.asarray(sysd.B).ravel(), np.asarray(sysd.C).ravel()
    x = np.ones(a.shape[0])
    buf = [0.0] * n
    peak0 = peak = 0.0
    for k in range(steps):
        y = c @ x
        buf.append(y)
        u = -buf.pop(0)
        x = a @ x + b * u
        if k < steps // 4:
            peak0 = max(peak0, abs(y))
        if k > 3 * steps // 4:
            peak = max(peak, abs(y))
    return peak / peak0


def test_discrete_margin_and_samples_by_simulation():
    sysd = control.c2d(control.ss(control.tf([2.0 * 25], [1, 2 * 0.3 * 5, 25])), 0.01)
    dm = delay_margin(sysd)
    assert dm.sample_time == 0.01 and dm.samples is not None
    assert (dm.samples - 1) * 0.01 < dm.delay_margin <= dm.samples * 0.01 + 1e-12
    assert simulate_with_delay_line(sysd, dm.samples - 1) < 1e-2      # decays
    assert simulate_with_delay_line(sysd, dm.samples) > 1.0           # grows


def test_discrete_crossovers_by_brute_force():
    sysd = control.c2d(resonant_loop(), 0.0005)
    dm = delay_margin(sysd)
    w = np.linspace(1, np.pi / 0.0005, 2_000_000)
    ref = brute_force_crossings(sysd, w)
    assert len(ref) == 4
    assert_allclose([c.frequency for c in dm.crossovers], ref, rtol=0, atol=2 * (w[1] - w[0]))


def test_state_space_entry_matches(sedan):
    s = gear_structure(sedan, 2)
    a, b, c = s.driveline.relative_state_space()
    assert state_space_delay_margin(a, b[:, 1], 50 * c[0]).delay_margin == pytest.approx(
        delay_margin(em_loop(a, b, c, 50.0)).delay_margin, rel=1e-12)


@pytest.mark.parametrize("dt", [0.0, 0.0005])
@pytest.mark.parametrize("shape", ["resonant", "third_order"])
def test_gain_family_equals_margins_of_the_scaled_loops(dt, shape):
    """Work done once for all gains gives what a full analysis of each K L0 gives (continuous and discrete).

    The resonant loop has no crossover at low gain; 1/(s+1)^3 closes unstably above K = 8.
    """
    loop = control.ss(resonant_loop() if shape == "resonant" else control.tf([1], [1, 3, 3, 1]))
    if dt:
        loop = control.c2d(loop, dt)
    a, b, c = (np.asarray(m, float) for m in (loop.A, loop.B, loop.C))
    family = GainFamily.of(a, b, c, dt=dt)
    margins = []
    for k in (0.01, 0.3, 1.0, 3.0, 30.0, 3000.0):
        full = state_space_delay_margin(a, b, k * c, dt=dt)
        assert family.closed_loop_stable(k) == full.closed_loop_stable
        assert_allclose([x.frequency for x in family.crossovers(k)], [x.frequency for x in full.crossovers],
                        rtol=1e-9)
        assert family.delay_margin(k) == pytest.approx(full.delay_margin, rel=1e-9, abs=0)
        margins.append(full.delay_margin)
    assert 0.0 in margins or shape == "resonant"
    assert np.inf in margins and any(0 < m < np.inf for m in margins)


def test_rejects_mimo():
    with pytest.raises(ValueError, match="SISO"):
        delay_margin(control.ss(np.eye(2) * -1, np.eye(2), np.eye(2), np.zeros((2, 2))))


# ------------------------------------------------------------------ the compiled crossover search

@pytest.fixture
def reference_search(monkeypatch):
    """Run the block with GainFamily's Python crossover search (the reference), restored after."""
    def use(compiled: bool) -> None:
        monkeypatch.setattr(GainFamily, "compiled", compiled)
    return use


@pytest.mark.parametrize("path", [SEDAN, SUV], ids=["sedan", "suv"])
def test_the_compiled_crossover_search_is_the_python_one(path, reference_search):
    """Continuous modal loops search their crossovers with a compiled log|L| and Brent's method (margins.py);
    on every gear of the bundled vehicles, both models, the margin curve's gains and the affordable gain's
    scan: the same crossovers and margins as the Python search (scipy's brentq on numpy's L) to 1e-12
    relative (measured: 7.3e-16), and the compiled root finder takes brentq's steps exactly."""
    from scipy.optimize import brentq

    from ajcli.margins import RTOL, XTOL, _CompiledLogGainError
    from ajcli.ploop import _detailed_loop, _three_mass_loop, default_gain_grid
    from ajcli.vehicle import load_vehicle

    vehicle = load_vehicle(path)
    k = vehicle.controller.feedback_gain
    gains = np.concatenate([default_gain_grid(k), np.geomspace(1e-2, 1e5, 71)[::5]])
    for gear in vehicle.gears:
        structure = gear_structure(vehicle, gear)
        for loop in (_three_mass_loop(structure), _detailed_loop(structure)):
            family = GainFamily.of(*loop)
            assert family.loop._transfer.modal is not None            # the compiled path is the one taken
            for gain in gains:
                reference_search(False)
                margin, found = family.delay_margin(gain), family.crossover_frequencies(gain)
                reference_search(True)
                assert_allclose(family.crossover_frequencies(gain), found, rtol=1e-12, atol=0)
                assert family.delay_margin(gain) == pytest.approx(margin, rel=1e-12, abs=0)
                f = _CompiledLogGainError(family.loop._transfer, float(np.log(gain)))
                values = np.log(gain) + family.log_magnitude
                for i in np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0][:4]:
                    lo, hi = family.grid[i], family.grid[i + 1]
                    assert f.root(lo, hi) == brentq(f, lo, hi, xtol=XTOL, rtol=RTOL)
                    assert abs(f(lo) - (np.log(gain) + np.log(abs(family.loop.value(lo))))) <= 1e-15 * (1 + abs(f(lo)))


def test_the_compiled_root_finder_raises_as_brentq():
    from ajcli.freqresp import TransferFunction
    from ajcli.margins import _CompiledLogGainError

    f = _CompiledLogGainError(TransferFunction(np.array([[-1.0]]), np.array([1.0]), np.array([2.0])), 0.0)
    assert f.root(0.5, 3.0) == pytest.approx(np.sqrt(3.0), rel=1e-14)    # |2 / (j w + 1)| = 1
    with pytest.raises(ValueError, match="different signs"):
        f.root(2.0, 3.0)
    with pytest.raises(ValueError, match="NaN"):
        f.root(float("nan"), 3.0)


# ------------------------------------------------------------------ the delay margin's shortcut

@pytest.mark.parametrize("path", [SEDAN, SUV], ids=["sedan", "suv"])
def test_gain_family_delay_margin_is_the_smallest_delay_of_its_crossovers(path):
    """GainFamily.delay_margin takes the delays without building the crossovers: the same number, exactly."""
    from ajcli.ploop import _detailed_loop, _three_mass_loop, default_gain_grid
    from ajcli.vehicle import load_vehicle

    vehicle = load_vehicle(path)
    gains = np.concatenate([default_gain_grid(vehicle.controller.feedback_gain), np.geomspace(1e-2, 1e5, 71)[::7]])
    for gear in vehicle.gears:
        structure = gear_structure(vehicle, gear)
        for loop in (_three_mass_loop(structure), _detailed_loop(structure)):
            family = GainFamily.of(*loop)
            for k in gains:
                expected = (min((c.delay for c in family.crossovers(k)), default=np.inf)
                            if family.closed_loop_stable(k) else 0.0)
                with _reference_delay_margin():
                    assert family.delay_margin(k) == expected
                assert family.delay_margin(k) == pytest.approx(expected, rel=1e-12, abs=0)


# ------------------------------------------------------------------ the delay margin from monotone pieces

@contextlib.contextmanager
def _reference_delay_margin():
    """GainFamily.delay_margin from the Hamiltonian crossover search at every gain (the reference)."""
    GainFamily.gain_independent = False
    try:
        yield
    finally:
        GainFamily.gain_independent = True


DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("path", [SEDAN, SUV, *sorted(DATA.glob("*.toml"))], ids=lambda p: Path(p).stem)
def test_the_delay_margin_from_monotone_pieces_is_the_hamiltonian_search(path):
    """Every gear of the bundled and test vehicles, both models, 300 gains from 1e-2 to 1e5 and the margin curve's:
    the crossovers from the monotone pieces of log|L0| (GainFamily._level_crossings, stationary points once per
    loop) are the Hamiltonian search's at each gain (the same number, to 1e-12 relative: they differ only in
    the root finder's bracket), and so the delay margins (measured: at most 1.2e-14 relative); the pieces are
    what the design takes on every one of these loops."""
    from ajcli.ploop import _detailed_loop, _three_mass_loop, default_gain_grid
    from ajcli.vehicle import load_vehicle

    vehicle = load_vehicle(path)
    gains = np.concatenate([np.geomspace(1e-2, 1e5, 300), default_gain_grid(vehicle.controller.feedback_gain)])
    for gear in vehicle.gears:
        structure = gear_structure(vehicle, gear)
        for loop in (_three_mass_loop(structure), _detailed_loop(structure)):
            family = GainFamily.of(*loop)
            assert family._pieces is not None
            for k in gains:
                found = family._level_crossings(float(np.log(k)))
                expected = family.crossover_frequencies(k)
                assert found is not None and found.size == expected.size
                assert_allclose(found, expected, rtol=1e-12, atol=0)
                with _reference_delay_margin():
                    reference = family.delay_margin(k)
                assert family.delay_margin(k) == pytest.approx(reference, rel=1e-12, abs=0)
                assert family._stable(k) == family.closed_loop_stable(k)
            assert family._critical_gains is not None


@pytest.mark.parametrize("num, den, critical", [
    ([1], [1, 6, 11, 6], [60.0]),                             # 1/((s+1)(s+2)(s+3)): unstable above K = 60 (w = sqrt 11)
    ([1, 1], [1, 0.2, 4.0, 0.1], None),                       # a resonance
    ([50.0], [1, 2.2, 14.4, 26.0, 25.0], None),               # two resonances
    ([1, -2], [1, 4, 6, 4], None),                            # a zero in the right half-plane
])
def test_closed_loop_stability_changes_only_at_the_critical_gains(num, den, critical):
    """GainFamily._stable (delay_margin's) is closed_loop_stable at 2,000 gains from 1e-3 to 1e4, evaluated once per
    interval between the gains at which K L0 reaches -1 (margins._critical_gains, from the pencil of Im L0 = 0)."""
    sys = control.ss(control.tf(num, den))
    family = GainFamily.of(np.asarray(sys.A, float), np.asarray(sys.B, float), np.asarray(sys.C, float))
    gains = family._critical_gains
    assert gains is not None
    if critical is not None:
        assert gains[gains < 1e10] == pytest.approx(critical, rel=1e-9)
    changes = 0
    previous = None
    for k in np.geomspace(1e-3, 1e4, 2000):
        stable = family.closed_loop_stable(k)
        assert family._stable(k) == stable
        changes += previous is not None and stable != previous
        previous = stable
    assert len(family._stable_between) <= gains.size + 1
    assert changes <= gains.size


@pytest.mark.parametrize("path", [SEDAN, SUV], ids=["sedan", "suv"])
def test_the_stationary_points_are_every_turn_of_the_gain_on_a_fine_grid(path):
    """Brute force, none of the pencil: d/dw log|L0(j w)| from the modal form on 400,000 log-spaced frequencies
    plus 20,001 around every pole changes sign only next to a stationary point of
    margins._stationary_frequencies, and every such sign change has one: within 1e-5 relative of the
    change's grid interval (measured: 7e-7 at worst, a flat turn of the SUV's detailed chain near 1,760 rad/s,
    where log|L0| is then within ~1e-13 of its turning value: a crossing pair hidden there would need
    a gain within that of the one at which it is born)."""
    from ajcli.margins import _stationary_frequencies
    from ajcli.ploop import _detailed_loop, _three_mass_loop
    from ajcli.vehicle import load_vehicle

    vehicle = load_vehicle(path)
    for gear in vehicle.gears:
        structure = gear_structure(vehicle, gear)
        for loop in (_three_mass_loop(structure), _detailed_loop(structure)):
            poles, residues = GainFamily.of(*loop).loop._transfer.modal
            found = _stationary_frequencies(poles, residues)
            w = np.unique(np.concatenate([np.geomspace(1e-3, 1e6, 400_000)] +
                                         [abs(p) * (1 + np.linspace(-0.5, 0.5, 20_001)) for p in poles]))
            s = 1j * w
            value = (residues / (s[:, None] - poles)).sum(axis=1)
            slope = np.real(1j * -(residues / (s[:, None] - poles) ** 2).sum(axis=1) / value)
            turns = np.nonzero(np.sign(slope[:-1]) * np.sign(slope[1:]) < 0)[0]
            assert turns.size == found.size
            for i in turns:
                assert np.any((found >= w[i] * (1 - 1e-5)) & (found <= w[i + 1] * (1 + 1e-5)))


def test_the_monotone_pieces_where_they_apply_and_where_not():
    """The pieces need a stable, continuous, strictly proper loop in modal form; elsewhere delay_margin takes the
    Hamiltonian search (None). A loop with L0(0) = 0, a crossover above its last turn and one below its first
    are found (a lower end by halving, an upper one by doubling)."""
    def family(num, den, dt=0.0):
        sys = control.ss(control.tf(num, den))
        if dt:
            sys = control.c2d(sys, dt)
        return GainFamily.of(np.asarray(sys.A, float), np.asarray(sys.B, float), np.asarray(sys.C, float),
                             float(np.asarray(sys.D).ravel()[0]), dt)

    assert family([1], [1, 3, 3, 1], dt=0.01)._pieces is None          # discrete
    assert family([1], [1, 1, -2])._pieces is None                      # an unstable pole
    assert family([1, 2], [1, 3])._pieces is None                       # not strictly proper
    assert family([1], [1, 1e-12, 1])._pieces is None                   # poles on the axis (to 1e-9)
    band = family([1, 0], [1, 0.2, 100])                                # s / (s^2 + 0.2 s + 100): L0(0) = 0
    ends, values, args = band._pieces
    assert ends[0] == 0.0 and values[0] < -30 and ends[1:] == pytest.approx([10.0], rel=1e-9)   # L0(0) = 0 to rounding
    exact_zero = GainFamily.of(band.loop.a, band.loop.b, band.loop.c)
    exact_zero.__dict__["_pieces"] = (ends, np.concatenate([[-np.inf], values[1:]]), args)     # as L0(0) = 0 exactly
    for k in (0.1, 1.0, 5.0, 19.0, 50.0, 3e4):          # |L0| peaks at 5 (w = 10): crossings from K = 0.2
        for f in (band, exact_zero):
            found = f._level_crossings(float(np.log(k)))
            assert found is not None and found.size == (2 if k > 0.2 else 0)
            assert_allclose(found, f.crossover_frequencies(k), rtol=1e-12)
            with _reference_delay_margin():
                reference = f.delay_margin(k)
            assert f.delay_margin(k) == pytest.approx(reference, rel=1e-12)
