import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from ajcli.driveline import build_chain, linear_driveline
from ajcli.modal import modal_analysis
from ajcli.reduction import ThreeMassModel, identify
from ajcli.structure import gear_structure
from ajcli.vehicle import COUPLING_NAMES


def identified(vehicle, gear):
    dl = linear_driveline(vehicle, gear)
    ma = modal_analysis(dl)
    return dl, ma, identify(dl, ma)


def test_model_matches_a_three_inertia_chain():
    """Eq. (2) equals the three-inertia chain J1 -c1- J2 -(c2, ratio i_g)- J3, B[2,1] = -1/J2 included."""
    m = ThreeMassModel(J1=0.2, J2=0.18, J3=200.0, c1=2500.0, d1=3.5, c2=5000.0, d2=30.0, ig=9.0)
    chain = build_chain([m.J1, m.J2, m.J3], [m.c1, m.c2], [m.d1, m.d2], [1.0, m.ig], em_index=1)
    a, b, c = chain.relative_state_space()
    assert_allclose(m.A, a, rtol=1e-12)
    assert_allclose(m.B, b, rtol=1e-12)
    assert_allclose(m.C, c, atol=1e-12)
    assert m.B[2, 1] == pytest.approx(-1 / m.J2)


def test_undamped_closed_form_against_eigenvalues():
    m = ThreeMassModel(J1=0.2, J2=0.18, J3=200.0, c1=2500.0, d1=0.0, c2=5000.0, d2=0.0, ig=9.0)
    w = np.sort(np.abs(np.linalg.eigvals(m.A).imag))[::2]
    assert_allclose(m.undamped_frequencies_hz(), w / (2 * np.pi), rtol=1e-10)


def test_equilibrium_is_a_fixed_point():
    m = ThreeMassModel(J1=0.2, J2=0.18, J3=200.0, c1=2500.0, d1=3.5, c2=5000.0, d2=30.0, ig=9.0)
    x = m.equilibrium(150.0)
    assert_allclose(m.A @ x + m.B @ [150.0, 0.0], 0.0, atol=1e-9)
    assert x[2] == pytest.approx(0) and x[3] == pytest.approx(0)


@pytest.mark.parametrize("which", ["sedan", "suv"])
def test_identification_reproduces_first_two_modes(which, request):
    vehicle = request.getfixturevalue(which)
    for gear in vehicle.gears:
        dl, ma, idn = identified(vehicle, gear)
        m = idn.model
        assert_allclose(m.undamped_frequencies_hz(), ma.frequencies_hz[:2], rtol=1e-9)
        assert_allclose(m.damping_ratios(), ma.damping_ratios[:2], rtol=1e-6)
        assert idn.damping_error < 1e-6
        assert m.J1 == vehicle.inertias[0]
        assert m.J3 == pytest.approx(vehicle.mass * vehicle.wheel_radius ** 2 + vehicle.wheel_inertia)
        assert m.ig == pytest.approx(vehicle.total_ratio(gear))
        i_gear = vehicle.gear_ratios[gear - 1]
        j = vehicle.inertias
        assert m.J2 == pytest.approx(sum(j[1:5]) + j[5] / i_gear ** 2 + j[6] / (i_gear * vehicle.final_drive_ratio) ** 2)
        assert idn.frf_error < 0.1 and idn.frf_error < idn.shortcut_frf_error


def test_shortcut_converges_to_identification(sedan):
    """With every coupling but damper and drive shaft made rigid, c1 -> c_td and c2 -> c_ds."""
    stiff = tuple(dataclasses.replace(c, stiffness=c.stiffness * 1e5)
                  if c.name not in ("torsional_damper", "drive_shaft") else c for c in sedan.couplings)
    rigidish = dataclasses.replace(sedan, couplings=stiff)
    for gear in (1, 8):
        _, _, idn = identified(rigidish, gear)
        assert idn.model.c1 == pytest.approx(sedan.coupling("torsional_damper").stiffness, rel=1e-3)
        assert idn.model.c2 == pytest.approx(sedan.coupling("drive_shaft").stiffness, rel=1e-3)
        assert max(abs(e) for e in idn.lumped_shortcut_frequency_error) < 1e-3
        # and the errors shrink from the real vehicle's
        _, _, real = identified(sedan, gear)
        assert abs(real.lumped_shortcut_frequency_error[0]) > 10 * abs(idn.lumped_shortcut_frequency_error[0])


def test_the_papers_model_as_it_stands(sedan):
    """J1 = J_ICE, J2 = J_EM, J3 = m r_w^2, c1 = c_td, c2 = c_ds: its modes from an independent chain."""
    for gear in (1, 8):
        s = gear_structure(sedan, gear)
        m = s.identification.shortcut
        assert (m.J1, m.J2, m.J3) == (sedan.inertias[0], sedan.inertias[2], sedan.mass * sedan.wheel_radius ** 2)
        assert (m.c1, m.c2) == (sedan.coupling("torsional_damper").stiffness, sedan.coupling("drive_shaft").stiffness)
        chain = build_chain([m.J1, m.J2, m.J3], [m.c1, m.c2], [0.0, 0.0], [1.0, s.total_ratio], em_index=1)
        w2 = np.sort(np.linalg.eigvals(np.linalg.solve(chain.mass_matrix, chain.stiffness_matrix)).real)[1:]
        expected = np.sqrt(w2) / (2 * np.pi) / np.array(s.identification.target_frequencies_hz) - 1
        assert_allclose(s.identification.shortcut_frequency_error, expected, rtol=1e-9, atol=1e-12)
        assert abs(s.identification.shortcut_frequency_error[0]) > 0.1      # far off the detailed first mode
    assert COUPLING_NAMES[0] == "torsional_damper"


def _sedan_with(sedan, **damping):
    couplings = tuple(dataclasses.replace(c, damping=damping.get(c.name, c.damping)) for c in sedan.couplings)
    return dataclasses.replace(sedan, couplings=couplings)


def test_undamped_chain_gives_an_undamped_model(sedan):
    vehicle = _sedan_with(sedan, **{name: 0.0 for name in COUPLING_NAMES})
    for gear in (1, 8):
        dl = linear_driveline(vehicle, gear)
        idn = identify(dl, modal_analysis(dl))
        assert idn.model.d1 == pytest.approx(0.0, abs=1e-6) and idn.model.d2 == pytest.approx(0.0, abs=1e-6)
        assert_allclose(idn.model.undamped_frequencies_hz(), idn.target_frequencies_hz, rtol=1e-9)
        assert np.isfinite(idn.damping_error)


def test_one_undamped_coupling_is_identified(sedan):
    """Only the drive shaft undamped (the fuzz campaign's 'Residuals are not finite')."""
    dl = linear_driveline(_sedan_with(sedan, drive_shaft=0.0), 4)
    idn = identify(dl, modal_analysis(dl))
    assert np.isfinite(idn.damping_error) and idn.damping_error < 0.5
    assert_allclose(idn.model.undamped_frequencies_hz(), idn.target_frequencies_hz, rtol=1e-9)


def test_overdamped_mode_is_identified(sedan):
    """Drive shaft damping 242: the first mode is overdamped in the top gears; the model matches it."""
    dl = linear_driveline(_sedan_with(sedan, drive_shaft=242.0), 8)
    ma = modal_analysis(dl)
    assert ma.damping_ratios[0] > 1.0
    idn = identify(dl, ma)
    assert idn.damping_error < 1e-6
    assert_allclose(idn.model.damping_ratios(), ma.damping_ratios[:2], rtol=1e-6)
