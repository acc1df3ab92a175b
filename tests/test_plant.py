
import numpy as np
import pytest
from numpy.testing import assert_allclose

from ajcli.couplings import CONTACT_COAST, CONTACT_DRIVE
from ajcli.plant import Plant
from ajcli.simulation import Case, simulate
from ajcli.structure import gear_structure
from ajcli.vehicle import Scenario


#: The SUV as bundled, with its lash moved from the drive shaft to the damper, and with a gearbox lash too.
LASH_VARIANTS = {
    "bundled": {},
    "damper instead of drive shaft": {"torsional_damper": {"backlash": 0.03}, "drive_shaft": {"backlash": 0.0}},
    "damper, gearbox and drive shaft": {"torsional_damper": {"backlash": 0.03}, "gearbox": {"backlash": 0.004}},
}


@pytest.mark.parametrize("variant", sorted(LASH_VARIANTS))
def test_linear_part_plus_correction_is_the_full_model(suv, with_couplings, variant):
    p = Plant.build(with_couplings(suv, **LASH_VARIANTS[variant]), [1, 4, 7])
    rng = np.random.default_rng(0)
    x = p.quasi_steady_state(100.0, 10.0) + rng.normal(size=(3, 15)) * 0.05
    friction, u = rng.normal(size=(3, 7)) * 5, np.array([[100.0, 5.0]] * 3)
    assembled = np.einsum("nij,nj->ni", p.a, x) + np.einsum("nij,nj->ni", p.b, u) + p.nonlinear_force(x, friction)
    assert_allclose(assembled, p.derivative(x, friction, u), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("which", ["sedan", "suv"])
def test_quasi_steady_state_turns_rigidly(which, request):
    vehicle = request.getfixturevalue(which)
    p = Plant.build(vehicle, vehicle.gears)
    x = p.quasi_steady_state(120.0, 15.0)
    d = p.derivative(x, np.zeros((p.size, 7)), np.column_stack([np.full(p.size, 120.0), np.zeros(p.size)]))
    assert_allclose(d[:, :7], 0.0, atol=1e-9)                  # twists constant
    rigid = np.concatenate([np.ones((p.size, 1)), 1 / np.cumprod(p.ratios, axis=1)], axis=1)
    assert_allclose(d[:, 7:], rigid * d[:, 7:8], rtol=1e-9)   # every inertia accelerates alike
    assert_allclose(x[:, -1] * vehicle.wheel_radius, 15.0)
    assert_allclose(p.y(x), 0.0, atol=1e-12)


@pytest.mark.parametrize("variant", sorted(LASH_VARIANTS))
def test_energy_balance_with_lash_and_hysteresis(suv, with_couplings, variant):
    """Work of ICE and EM = change of kinetic and potential energy + damping + road + friction.

    Wherever the lash is: the tip-out crosses every gap (it starts in drive contact and ends in coast).
    """
    vehicle = with_couplings(suv, **LASH_VARIANTS[variant])
    scenario = Scenario("tip-out", (250.0, -40.0), 0.05, 0.6)
    plant = Plant.build(vehicle, [1])
    for torque, state in ((250.0, CONTACT_DRIVE), (-40.0, CONTACT_COAST)):
        x = plant.quasi_steady_state(torque, 10.0)
        assert [plant.laws[k].contact_state(x[:, k])[0] for k in plant.lash_couplings] == \
            [state] * len(plant.lash_couplings)
    models = {g: gear_structure(vehicle, g).three_mass for g in (1, 5)}
    cases = [Case(g, strategy, 0.012, 0.010, 60.0) for g in (1, 5) for strategy in ("none", "compensated")]
    errors = []
    for step in (0.5e-3, 0.25e-3):
        tr = simulate(vehicle, cases, scenario, models, max_step=step, track_energy=True)
        e = tr.energy
        work = e["work_ice"] + e["work_em"]
        balance = e["stored_change"] + e["damping"] + e["road"] + e["friction"]
        scale = np.abs(e["work_ice"]) + np.abs(e["stored_change"]) + e["damping"] + np.abs(e["road"])
        errors.append(np.abs(work - balance) / scale)
    assert np.all(errors[1] < 2e-4)
    assert np.all(errors[1] < errors[0])                               # converges with the step


def test_friction_dissipates(suv, with_couplings):
    scenario = Scenario("tip-in", (0.0, 250.0), 0.05, 0.5)
    models = {1: gear_structure(suv, 1).three_mass}
    tr = simulate(suv, [Case(1, "none", 0.0, 0.0, 60.0)], scenario, models, track_energy=True)
    no_friction = with_couplings(suv, torsional_damper={"hysteresis": 0.0})
    tr0 = simulate(no_friction, [Case(1, "none", 0.0, 0.0, 60.0)], scenario, models, track_energy=True)
    assert tr.energy["friction"][0] > 0.0
    assert tr0.energy["friction"][0] == 0.0
