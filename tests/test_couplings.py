"""Coupling laws (couplings.py) and the plant that loops over them."""

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import quad

from ajcli.couplings import CONTACT_COAST, CONTACT_DRIVE, IN_GAP, CouplingLaw
from ajcli.plant import Plant
from ajcli.simulation import Case, simulate, trace_metrics
from ajcli.structure import gear_structure
from ajcli.vehicle import Scenario, load_vehicle

DATA = Path(__file__).resolve().parent / "data"
VEHICLES = Path(__file__).resolve().parents[1] / "vehicles"

TABLE = (np.array([-0.3, -0.1, 0.0, 0.1, 0.3]), np.array([-700.0, -180.0, 0.0, 180.0, 700.0]))
LAWS = {
    "linear": CouplingLaw("c", 5600.0, 38.0),
    "table": CouplingLaw("c", 1800.0, 4.0, *TABLE),
    "lash": CouplingLaw("c", 7500.0, 50.0, backlash=0.03),
    "table+lash+friction": CouplingLaw("c", 1800.0, 4.0, *TABLE, hysteresis=8.0, backlash=0.02),
}


# ----------------------------------------------------------------------------- laws

def test_characteristic_interpolates_and_extends():
    law = LAWS["table"]
    assert_allclose(law.spring_torque([0.05, -0.2, 0.0]), [90.0, -440.0, 0.0])
    assert_allclose(law.spring_torque([0.4, -0.5]), [700.0 + 0.1 * 2600.0, -700.0 - 0.2 * 2600.0])


def test_lash_is_a_rounded_dead_zone():
    law = CouplingLaw("c", 1000.0, 1.0, backlash=0.04)
    assert_allclose(law.lash_twist([0.0, 0.01, -0.01, 0.03, -0.05]), [0.0, 0.0, 0.0, 0.01, -0.03], atol=1e-7)
    assert_allclose(law.contact([0.0, 0.05, -0.05, 0.02]), [0.0, 1.0, 1.0, 0.5], atol=1e-10)
    assert_allclose(LAWS["linear"].lash_twist([0.02, -0.02]), [0.02, -0.02])


def test_contact_state_and_gap_position():
    law = CouplingLaw("c", 1000.0, 1.0, backlash=0.04)
    twist = np.array([-0.03, -0.02 - 1e-9, -0.01, 0.0, 0.01, 0.02 + 1e-9, 0.03])
    assert law.contact_state(twist).tolist() == [CONTACT_COAST, CONTACT_COAST, IN_GAP, IN_GAP, IN_GAP,
                                                 CONTACT_DRIVE, CONTACT_DRIVE]
    assert_allclose(law.gap_position(twist), twist / 0.02)
    assert LAWS["linear"].contact_state([-1e-3, 1e-3]).tolist() == [CONTACT_COAST, CONTACT_DRIVE]
    with pytest.raises(ValueError, match="no lash"):
        LAWS["linear"].gap_position([0.0])


def test_friction_loop_dissipates_its_area():
    """A slow twist cycle of amplitude a: the friction torque traces a loop of area ~4 h a."""
    h, amp = 8.0, 0.05
    law = CouplingLaw("c", 1e5, 0.0, hysteresis=h)
    twist = amp * np.sin(np.linspace(0, 2 * np.pi, 20001))
    torque, work = np.zeros(1), 0.0
    for before, after in zip(twist[:-1], twist[1:]):
        new = law.update_friction(torque, np.array([before]), np.array([after]))
        work += 0.5 * (torque[0] + new[0]) * (after - before)
        torque = new
    # rigid-plastic limit 4 h a, less the elastic stick zone of width 2h/k on each reversal
    assert work == pytest.approx(4 * h * (amp - h / law.stick_stiffness), rel=1e-3)


def test_nothing_crosses_the_gap():
    """In the gap neither spring, damping nor a stuck friction element transmits torque."""
    law = LAWS["table+lash+friction"]
    assert abs(law.torque(np.array([0.0]), np.array([3.0]), np.array([8.0]))[0]) < 1e-9
    moved = law.update_friction(np.array([2.0]), np.array([-0.002]), np.array([0.002]))
    assert moved[0] == pytest.approx(2.0, abs=1e-8)       # the element does not move in the gap either


@pytest.mark.parametrize("kind", sorted(LAWS))
def test_energy_is_the_integral_of_the_spring_torque(kind):
    """V(delta) against an adaptive quadrature of S(e(s)) from 0 to delta."""
    law = LAWS[kind]
    twist = np.array([-0.45, -0.2, -0.0101, -0.006, 0.0, 0.004, 0.0102, 0.011, 0.05, 0.12, 0.5])
    corners = [s * (law.half_lash + d) for s in (-1, 1) for d in (0.0, 0.1, 0.3)] if law.has_lash else []
    knots = [] if not law.has_table else [s * law.half_lash + x for s in (-1, 1) for x in TABLE[0]]
    for d in twist:
        points = sorted(p for p in corners + knots if min(0, d) < p < max(0, d))
        ref = quad(lambda s: float(law.spring_torque(np.array([s]))[0]), 0.0, d, points=points or None,
                   epsabs=1e-13, epsrel=1e-12, limit=200)[0]
        assert float(law.energy(np.array([d]))[0]) == pytest.approx(ref, rel=1e-8, abs=1e-9)


@pytest.mark.parametrize("kind", sorted(LAWS))
def test_steady_twist_inverts_the_spring(kind):
    law = LAWS[kind]
    torque = np.array([-900.0, -300.0, 300.0, 900.0])
    assert_allclose(law.spring_torque(law.steady_twist(torque)), torque, rtol=1e-12)
    assert law.steady_twist(np.array([0.0]))[0] == 0.0              # the centre of a gap
    if law.has_lash:        # close to a flank the rounding's documented offset, c w exp(-|e| / w), remains
        small = np.array([-40.0, 40.0])
        e = np.abs(small) / law.stiffness
        bound = law.stiffness * law.rounding_width * np.exp(-e / law.rounding_width) * 1.01
        assert np.all(np.abs(law.spring_torque(law.steady_twist(small)) - small) <= bound + 1e-12 * 40.0)


# ----------------------------------------------------------------------------- plant

def test_plant_reproduces_main_before_the_laws():
    """Traces of both bundled vehicles equal those of the plant before couplings.py, to 1e-12.

    On the Python time loop, which was pinned; the compiled kernel differs from it in the
    order of floating-point operations and is held to it in test_kernel.py.
    """
    ref = json.loads((DATA / "plant_reference.json").read_text())
    every = ref["every"]
    groups: dict[tuple, list] = {}
    for c in ref["cases"]:
        groups.setdefault((c["vehicle"], c["scenario"], tuple(c["ice_torque"]), c["start"], c["duration"]),
                          []).append(c)
    for (name, scenario, torque, start, duration), rows in groups.items():
        v = load_vehicle(VEHICLES / name)
        gears = sorted({r["gear"] for r in rows})
        cases = [Case(r["gear"], r["strategy"], v.ecu.measurement_dead_time, v.ecu.actuator_dead_time,
                      v.controller.feedback_gain) for r in rows]
        tr = simulate(v, cases, Scenario(scenario, torque, start, duration),
                      {g: gear_structure(v, g).three_mass for g in gears}, track_energy=True, compiled=False)
        for i, r in enumerate(rows):
            for signal in ("acceleration", "y", "u_em"):
                expected = np.array(r[signal])
                got = getattr(tr, signal)[i, ::every]
                assert_allclose(got, expected, rtol=0, atol=1e-12 * max(np.max(np.abs(expected)), 1e-9),
                                err_msg=f"{name} {scenario} gear {r['gear']} {r['strategy']} {signal}")
            for term, value in r["energy"].items():      # main integrated the lash's energy on a coarser table
                assert tr.energy[term][i] == pytest.approx(value, rel=1e-10 if term != "stored_change" else 1e-7,
                                                           abs=1e-9), term


def test_plant_reports_its_lash_couplings(sedan, suv, with_couplings):
    assert Plant.build(sedan, [1]).lash_coupling is None
    assert Plant.build(suv, [1]).lash_coupling == 6
    both = with_couplings(suv, torsional_damper={"backlash": 0.05})
    p = Plant.build(both, [1])
    assert p.lash_couplings == (0, 6) and p.lash_coupling == 0
    assert p.laws[p.lash_coupling].backlash == 0.05


@pytest.mark.parametrize("coupling", ["drive_shaft", "torsional_damper"])
def test_a_vanishing_lash_gives_the_lash_free_results(sedan, with_couplings, coupling):
    cases = [Case(2, "none", 0.010, 0.008, 30.0), Case(6, "compensated", 0.010, 0.008, 30.0)]
    scenario = Scenario("tip-out", (150.0, -30.0), 0.05, 0.5)
    models = {g: gear_structure(sedan, g).three_mass for g in (2, 6)}
    free = simulate(sedan, cases, scenario, models)
    tiny = simulate(with_couplings(sedan, **{coupling: {"backlash": 1e-9}}), cases, scenario, models)
    for signal in ("acceleration", "y"):        # measured: 6e-9 and 9e-9 of the range, proportional to the lash
        a, b = getattr(free, signal), getattr(tiny, signal)
        assert_allclose(b, a, rtol=0, atol=1e-7 * np.max(np.abs(a)), err_msg=signal)
    assert_allclose(tiny.u_em, free.u_em, rtol=0, atol=1e-5)          # N m; measured 3e-7


def test_friction_on_a_stiff_coupling_does_not_ring(suv, with_couplings):
    """Friction behind the gearbox's lash: its stick spring (3070 rad/s in 7th) is resolved by the step.

    At the plain 0.5 ms step the explicitly treated stick spring rang in a numerical limit
    cycle (late swings of y 0.6 % of the transient; none at 0.25 ms); the step follows it now.
    """
    v = with_couplings(suv, gearbox={"backlash": 0.003, "hysteresis": 2.0})
    assert Plant.build(v, [7]).stick_frequencies()[0] == pytest.approx(3067, rel=1e-3)
    scenario = Scenario("tip-in", (20.0, 250.0), 0.1, 2.2)
    models = {7: gear_structure(v, 7).three_mass}
    cases = [Case(7, "none", 0.012, 0.010, 60.0)]
    default, fine = (simulate(v, cases, scenario, models, max_step=h) for h in (0.5e-3, 0.04e-3))
    assert trace_metrics(v, scenario, default, 0).stable                  # no limit cycle
    y = default.y[0]
    assert np.max(np.abs(y - fine.y[0])) < 1e-3 * np.ptp(y)              # and converged
