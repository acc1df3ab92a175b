import numpy as np
import pytest
from numpy.testing import assert_allclose

from ajcli.driveline import build_chain, linear_driveline, road_load_force
from ajcli.vehicle import GRAVITY, Road

from references import stiffness_by_hand


@pytest.mark.parametrize("gear", [1, 4, 8])
def test_matrices_symmetric_and_definite(sedan, gear):
    dl = linear_driveline(sedan, gear)
    m, k, d = dl.mass_matrix, dl.stiffness_matrix, dl.damping_matrix
    for mat in (m, k, d):
        assert_allclose(mat, mat.T, atol=0)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    ek = np.linalg.eigvalsh(k)
    assert ek[0] > -1e-9 * ek[-1] and ek[1] > 1e-6 * ek[-1]    # one zero eigenvalue, rest positive
    assert np.linalg.eigvalsh(d)[0] > -1e-9 * np.abs(np.linalg.eigvalsh(d)).max()


def test_stiffness_matches_energy_form(sedan):
    dl = linear_driveline(sedan, 2)
    assert_allclose(dl.stiffness_matrix, stiffness_by_hand(dl.stiffness, dl.ratios), rtol=1e-12)


def test_rigid_motion_is_free(sedan):
    dl = linear_driveline(sedan, 3)
    rigid = 1.0 / dl.reflection_factors(0)  # phi_i of a rigid rotation with phi_1 = 1
    assert_allclose(rigid[1:] , rigid[:-1] / dl.ratios)
    assert_allclose(dl.stiffness_matrix @ rigid, 0.0, atol=1e-9)
    assert dl.y_weights @ rigid == pytest.approx(0.0, abs=1e-15)


def test_input_output_placement(sedan):
    dl = linear_driveline(sedan, 5)
    assert dl.b_ice[0] == 1 and dl.b_em[2] == 1
    assert dl.total_ratio == pytest.approx(1.313 * 3.15)
    assert dl.inertias[7] == pytest.approx(sedan.vehicle_inertia)
    assert list(dl.ratios) == [1, 1, 1, 1, 1.313, 3.15, 1]


def test_relative_state_space_matches_second_order_model(sedan):
    """Twist accelerations from M phi'' = F - K phi - D phi' equal A x + B u."""
    dl = linear_driveline(sedan, 2)
    a, b, c = dl.relative_state_space()
    rng = np.random.default_rng(1)
    phi, omega, u = rng.normal(size=8), rng.normal(size=8), rng.normal(size=2)
    force = dl.b_ice * u[0] + dl.b_em * u[1]
    acc = np.linalg.solve(dl.mass_matrix, force - dl.stiffness_matrix @ phi - dl.damping_matrix @ omega)
    g = dl.twist_matrix
    x = np.concatenate([g.T @ phi, g.T @ omega])
    assert_allclose((a @ x + b @ u)[7:], g.T @ acc, rtol=1e-9)
    assert_allclose(c @ x, [dl.y_weights @ omega], rtol=1e-12)


def test_ratio_coupling_equals_reflected_chain():
    """Two inertias through a ratio r behave like J1 r^2 and J2 on one shaft."""
    j1, j2, c, d, r = 0.3, 2.0, 900.0, 4.0, 3.5
    geared = build_chain([j1, j2], [c], [d], [r], em_index=0)
    reflected = build_chain([j1 * r ** 2, j2], [c], [d], [1.0], em_index=0)
    eg = np.sort(np.linalg.eigvals(geared.relative_state_space()[0]))
    er = np.sort(np.linalg.eigvals(reflected.relative_state_space()[0]))
    assert_allclose(eg, er, rtol=1e-12)


def test_road_load_force():
    road = Road(rolling_resistance=0.01, drag_area=0.6, air_density=1.2, grade=0.05)
    v = 30.0
    expected = 1500 * GRAVITY * (0.01 * np.cos(0.05) * np.tanh(v / 0.1) + np.sin(0.05)) + 0.5 * 1.2 * 0.6 * v * v
    assert road_load_force(road, 1500.0, v) == pytest.approx(expected)
    assert road_load_force(Road(), 1500.0, v) == 0.0
