import numpy as np
import pytest
from numpy.testing import assert_allclose

from ajcli.driveline import build_chain, linear_driveline
from ajcli.modal import modal_analysis

from references import stiffness_by_hand


def independent_frequencies_hz(dl):
    """Natural frequencies by a general (non-symmetric) eigen-solver on M^-1 K built by hand."""
    k = stiffness_by_hand(dl.stiffness, dl.ratios)
    w2 = np.sort(np.linalg.eigvals(np.linalg.inv(np.diag(dl.inertias)) @ k).real)
    return np.sqrt(np.abs(w2)) / (2 * np.pi)


def test_two_inertia_closed_form():
    j1, j2, c, d, r = 0.2, 5.0, 1500.0, 6.0, 2.5
    ma = modal_analysis(build_chain([j1, j2], [c], [d], [r], em_index=0))
    lam = 1 / (j1 * r ** 2) + 1 / j2
    assert ma.rigid_frequency_hz == pytest.approx(0.0, abs=1e-6)
    (mode,) = ma.modes
    assert mode.frequency_hz == pytest.approx(np.sqrt(c * lam) / (2 * np.pi), rel=1e-12)
    assert mode.damping_ratio == pytest.approx(d * lam / (2 * np.sqrt(c * lam)), rel=1e-10)
    # shape reflected to shaft 1: momentum J1 x1 + (J2 / r^2) x2 = 0
    x1, x2 = mode.shape["inertia_1"], mode.shape["inertia_2"]
    assert x2 / x1 == pytest.approx(-j1 * r ** 2 / j2, rel=1e-10)


def test_three_inertia_closed_form():
    j, c = (0.2, 0.3, 150.0), (2000.0, 8000.0)
    ma = modal_analysis(build_chain(j, c, [0.0, 0.0], [1.0, 1.0], em_index=1))
    a1, a2 = 1 / j[0] + 1 / j[1], 1 / j[1] + 1 / j[2]
    s, p = c[0] * a1 + c[1] * a2, c[0] * c[1] * sum(j) / np.prod(j)
    w2 = np.array([(s - np.sqrt(s * s - 4 * p)) / 2, (s + np.sqrt(s * s - 4 * p)) / 2])
    assert_allclose(ma.frequencies_hz, np.sqrt(w2) / (2 * np.pi), rtol=1e-12)
    assert_allclose(ma.damping_ratios, 0.0, atol=1e-12)


@pytest.mark.parametrize("which", ["sedan", "suv"])
def test_frequencies_agree_with_independent_solver(which, request):
    vehicle = request.getfixturevalue(which)
    for gear in vehicle.gears:
        dl = linear_driveline(vehicle, gear)
        ma = modal_analysis(dl)
        ref = independent_frequencies_hz(dl)
        assert ref[0] < 1e-4
        assert_allclose(ma.frequencies_hz, ref[1:], rtol=1e-6)
        assert len(ma.modes) == 7
        assert np.all(np.diff(ma.frequencies_hz) > 0)


@pytest.mark.parametrize("which", ["sedan", "suv"])
def test_paper_mode_ranges(which, request):
    """First mode 1-8 Hz falling toward lower gears (drive shaft), second 20-50 Hz (damper)."""
    vehicle = request.getfixturevalue(which)
    first, second = [], []
    for gear in vehicle.gears:
        ma = modal_analysis(linear_driveline(vehicle, gear))
        first.append(ma.modes[0].frequency_hz)
        second.append(ma.modes[1].frequency_hz)
        assert ma.modes[0].dominant_coupling == "drive_shaft"
        assert ma.modes[1].dominant_coupling == "torsional_damper"
    assert all(1.0 <= f <= 8.0 for f in first)
    assert np.all(np.diff(first) > 0)
    assert all(20.0 <= f <= 50.0 for f in second)


def test_damping_ratios_match_damped_eigenvalues(sedan):
    """Each reported (f, zeta) pair is one of the damped system's eigenvalues (within its f shift)."""
    dl = linear_driveline(sedan, 3)
    ma = modal_analysis(dl)
    s = np.linalg.eigvals(dl.relative_state_space()[0])
    s = s[s.imag > 0]
    zeta_all = -s.real / np.abs(s)
    for mode in ma.modes:
        # the damped eigenvalue's |s| is close to (not equal to) the undamped frequency
        near = np.argmin(np.abs(np.abs(s) / (2 * np.pi) - mode.frequency_hz))
        assert mode.damping_ratio == pytest.approx(zeta_all[near], rel=1e-9)


def test_shape_normalised(sedan):
    ma = modal_analysis(linear_driveline(sedan, 1))
    for mode in ma.modes:
        values = np.array(list(mode.shape.values()))
        assert np.max(np.abs(values)) == pytest.approx(1.0)
        assert np.max(values) == pytest.approx(1.0)
        assert sum(mode.strain_energy.values()) == pytest.approx(1.0)
    # shuffle mode: the powertrain swings against the vehicle
    shape = ma.modes[0].shape
    assert shape["ice"] == pytest.approx(1.0, abs=0.05) and shape["vehicle"] < 0


@pytest.mark.parametrize("d", [100.0, 300.0])
def test_overdamped_two_inertia_closed_form(d):
    """An overdamped mode is physics: its ratio -(p + q) / (2 wn) > 1 from the two real roots."""
    j1, j2, c, r = 0.2, 5.0, 1500.0, 2.5
    (mode,) = modal_analysis(build_chain([j1, j2], [c], [d], [r], em_index=0)).modes
    lam = 1 / (j1 * r ** 2) + 1 / j2
    expected = d * lam / (2 * np.sqrt(c * lam))
    assert expected > 1.0
    assert mode.frequency_hz == pytest.approx(np.sqrt(c * lam) / (2 * np.pi), rel=1e-12)
    assert mode.damping_ratio == pytest.approx(expected, rel=1e-9)
