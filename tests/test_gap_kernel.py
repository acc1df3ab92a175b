"""The compiled switched terms of lash_aware's gap-aware feedback (gap_kernel.py) against references.

- The dead-zone torque against lash.LashModel's c2 torque through the dead zone
  (the planner's law) minus the linear spring-damper.
- The firm-contact offsets against the closed form of their geometric series,
  ``(I - Ad)^-1 (I - Ad^h) d`` for a constant switched term d per sample.
- The controller's commands on a recorded closed-loop measurement sequence
  (the numpy loop's, SUV tip-out and the untuned pickup's) against a plain numpy
  step written here from the definition (module docstring of gap_kernel.py):
  the switched and the linear prediction stepped side by side over each case's
  horizon, the dead zone from lash.py, the firm-contact shortcut per case.
"""

from pathlib import Path

import numpy as np
import pytest

from ajcli import gap_kernel
from ajcli.lash import LashModel
from ajcli.lash_control import LashAwareBatch
from ajcli.simulation import Case, _Commands, run_length, simulate
from ajcli.structure import gear_structure
from ajcli.vehicle import load_vehicle

PICKUP = Path(__file__).parent / "data" / "p2-pickup-6at-gearbox-lash.toml"


def _models(vehicle, gears):
    return {g: gear_structure(vehicle, g).three_mass for g in gears}


def test_dead_zone_torque_is_the_lash_models_c2_torque_less_the_linear_one(suv):
    model = _models(suv, [3])[3]
    lm = LashModel(model, 0.015, 0.0)
    rng = np.random.default_rng(3)
    gaps = np.concatenate([rng.uniform(-0.05, 0.05, 400), [0.0, 0.015, -0.015, 0.0151, -0.0149]])
    rates = rng.uniform(-3.0, 3.0, gaps.size)
    expected = lm.spring_torque(gaps, rates) - (model.c2 * gaps + model.d2 * rates)
    got = np.array([gap_kernel.dead_zone_torque(g, r, 0.015, model.c2, model.d2) for g, r in zip(gaps, rates)])
    scale = model.c2 * 0.05 + model.d2 * 3.0
    assert np.max(np.abs(got - expected)) <= 1e-13 * scale
    assert np.count_nonzero(np.abs(gaps) <= 0.015) > 50 and np.count_nonzero(np.abs(gaps) > 0.015) > 50


def test_contact_offsets_are_the_geometric_series_of_the_switched_term():
    rng = np.random.default_rng(5)
    n = 4
    ad = np.stack([np.eye(4) * 0.9 + 0.02 * rng.standard_normal((4, 4)) for _ in range(n)])
    gamma_w, gamma_l = rng.standard_normal((n, 4)), rng.standard_normal((n, 4))
    half, c2, d2 = np.array([0.01, 0.02, 0.015, 0.03]), rng.uniform(1e3, 2e4, n), rng.uniform(1.0, 50.0, n)
    horizon = np.array([0, 1, 7, 13], dtype=np.int64)
    got = gap_kernel.contact_offsets(ad, gamma_w, gamma_l, half, c2, d2, horizon)
    for i in range(n):
        for s, side in enumerate((1.0, -1.0)):
            w = -c2[i] * side * half[i]             # beyond the gap the dead zone shifts the spring by the half gap
            d = w * gamma_w[i] + gamma_l[i]
            closed = np.linalg.solve(np.eye(4) - ad[i], (np.eye(4) - np.linalg.matrix_power(ad[i], horizon[i])) @ d)
            np.testing.assert_allclose(got[i, s], closed, rtol=0, atol=1e-11 * np.max(np.abs(d)) * (horizon[i] + 1))


def _reference_terms(bank, k, xi, ice, em, lashes):
    """Prediction offsets and observer terms (n, 4), stepped in plain numpy from the definition."""
    f = bank.form
    n, samples = ice.shape
    offsets, observers = np.empty((n, 4)), np.empty((n, 4))

    def switched(i, x):
        linear = f.c2[i] * x[1] + f.d2[i] * x[3]
        return (lashes[i].spring_torque(x[1], x[3]) - linear) * f.gamma_w[i] + f.gamma_l[i]

    def ice_at(i, s):                  # the ICE torque of sample s: applied (s < k) or planned
        if s < k:
            return ice[i, max(s, 0)]
        p = min(s - k, f.plan_matrix.shape[-1] - 1)
        return ice[i, min(k + p, samples - 1)] if f.known[i, k] else ice[i, k]

    for i in range(n):
        observers[i] = switched(i, xi[i])
        side = 0 if xi[i, 1] >= 0 else 1
        sign = 1.0 - 2.0 * side
        plan = np.array([ice_at(i, k + p) for p in range(f.plan_matrix.shape[-1])])
        quick = f.e_horizon[i] @ xi[i] + bank.hybrid.window[i] + f.plan_matrix[i] @ plan + f.contact[i, side]
        margin = (1.0 + gap_kernel.CONTACT_MARGIN) * f.half_gap[i]
        if sign * xi[i, 1] > margin and sign * quick[1] > margin:
            offsets[i] = f.contact[i, side]
            continue
        x_s, x_l = xi[i].copy(), xi[i].copy()
        for j in range(f.horizon[i]):
            e = k - f.horizon[i] + j
            inputs = f.bd[i] @ np.array([ice_at(i, k - f.n_ms[i] + j), em[i, e] if e >= 0 else 0.0])
            x_s = f.ad[i] @ x_s + inputs + switched(i, x_s)
            x_l = f.ad[i] @ x_l + inputs
        offsets[i] = x_s - x_l
    return offsets, observers


def _lash_batch(vehicle, cases, scenario, models, t):
    controllers = _Commands(vehicle, cases, scenario, models, t).controllers
    batch = next(c for _, c in controllers if isinstance(c, LashAwareBatch))
    assert batch.lash is not None, "no case of this test reverses the lash"
    return batch.lash, batch.rows_lash


@pytest.mark.parametrize("which", ["suv", "pickup"])
def test_gap_aware_commands_equal_a_plain_numpy_step_on_recorded_measurements(which, suv):
    vehicle = suv if which == "suv" else load_vehicle(PICKUP)
    scenario = next(s for s in vehicle.scenarios if s.name == "tip-out")
    e, t0 = vehicle.ecu, vehicle.ecu.sample_time
    gears = (1, 4, vehicle.gears[-1])
    cases = [Case(g, "lash_aware", m, a, vehicle.controller.feedback_gain)
             for g in gears for m, a in ((e.measurement_dead_time, e.actuator_dead_time), (3.37 * t0, 2.61 * t0))]
    models = _models(vehicle, gears)
    recorded = simulate(vehicle, cases, scenario, models, compiled=False).y_measured
    t = np.arange(int(round(run_length(vehicle, scenario) / t0)) + 1) * t0
    (compiled, rows), (plain, _) = (_lash_batch(vehicle, cases, scenario, models, t) for _ in range(2))
    assert rows.size >= 4
    recorded, cases = recorded[rows], [cases[i] for i in rows]
    lashes = [LashModel(models[c.gear], h, 0.0) for c, h in zip(cases, plain.form.half_gap)]
    u_compiled, u_plain = np.empty(recorded.shape), np.empty(recorded.shape)
    shortcut = looped = 0
    for k in range(t.size):
        u_compiled[:, k] = compiled.step(recorded[:, k])
        # the plain step: the same compensator (feedback.py) with the offsets computed above
        offset, observer = _reference_terms(plain, k, plain.bank.xi, plain.ice, plain.commands, lashes)
        side = (plain.bank.xi[:, 1] < 0).astype(int)
        constant = np.all(offset == plain.form.contact[np.arange(len(cases)), side], axis=1)
        shortcut, looped = shortcut + int(constant.sum()), looped + int((~constant).sum())
        known = plain.known[k]
        plan = plain.ice_plan[:, k] if known else np.repeat(plain.ice[:, k:k + 1], plain.bank.plan_length, 1)
        r = plain.reference_ahead[:, k] if known else plain.reference[:, k]
        u_plain[:, k] = plain.bank.step(recorded[:, k], plan, r, plain.feedforward[:, k] if known else 0.0, 1.0,
                                        offset, observer)
        plain.commands[:, k] = u_plain[:, k]
        plain.k += 1
    assert shortcut > 0 and looped > 0            # both paths of the switched prediction were exercised
    scale = np.max(np.abs(u_plain), axis=1)
    assert np.all(np.max(np.abs(u_compiled - u_plain), axis=1) <= 1e-12 * scale)


def test_gap_forms_concatenate_and_take_by_case_with_inactive_cases_between():
    rng = np.random.default_rng(11)
    samples = 9

    def form(n, plan_length):
        shapes = {"feedforward": (n, samples), "ad": (n, 4, 4), "bd": (n, 4, 2), "gamma_w": (n, 4),
                  "gamma_l": (n, 4), "half_gap": (n,), "c2": (n,), "d2": (n,), "contact": (n, 2, 4), "c": (n, 4),
                  "e_horizon": (n, 4, 4), "plan_matrix": (n, 4, plan_length)}
        fields = {k: rng.normal(size=v) for k, v in shapes.items()}
        return gap_kernel.GapForm(np.ones(n, bool), n_ms=rng.integers(0, 5, n), horizon=rng.integers(0, 9, n),
                                  known=rng.random((n, samples)) > 0.5, **fields)

    first, second = form(2, 3), form(3, 5)
    both = gap_kernel.GapForm.concatenate([first, gap_kernel.GapForm.absent(4, samples), second])
    assert both.size == 9 and both.active.tolist() == [True] * 2 + [False] * 4 + [True] * 3
    assert both.plan_matrix.shape == (9, 4, 5) and not both.plan_matrix[:2, :, 3:].any()
    picked = both.take(np.array([7, 0]))
    np.testing.assert_array_equal(picked.ad, np.stack([second.ad[1], first.ad[0]]))
    np.testing.assert_array_equal(picked.plan_matrix[1, :, :3], first.plan_matrix[0])
    np.testing.assert_array_equal(picked.known, np.stack([second.known[1], first.known[0]]))
    arrays = picked.arrays()
    assert [a.dtype for a in arrays[:2]] == [np.bool_, float] and arrays[9].dtype == np.int64
    assert all(a.flags.c_contiguous for a in arrays)
