"""Torque reversals through the lash: detection, the lash model and the phased plan.

A load change *reverses* when the steady torque of the lash's coupling has
opposite signs before and after it (from the scenario's ICE torques and the road
load at the start speed). Such a change is planned in three phases on the
three-mass model with a dead zone of the lash's width in c2 and the road load as a
constant torque on the vehicle (:class:`LashModel`):

1. *unload*: a flat transition of the ICE torque (method.md section 4) from the
   start equilibrium to the equilibrium whose lash torque is OPEN_TORQUE_SHARE of
   the start's: the chain stays in contact, lightly loaded;
2. *cross*: the EM (fast, on the gearbox side of the damper) opens the gap and
   moves the gap position ``g`` (the c2 twist) along a degree-7 polynomial to the
   other edge, at rest at the start and with the relative speed ``contact_speed``
   at contact, while the ICE steps smoothly (degree 9) to the torque that holds the
   chain without lash torque; the EM torque follows from the gap model exactly
   (its zero dynamics, the ICE swinging on the damper, are integrated);
3. *re-load*: a flat transition of the ICE torque from the contact state (not an
   equilibrium: it moves at the contact speed) to the target equilibrium, a
   degree-9 polynomial of the flat output that matches the state, the ICE torque
   and the target (no residual oscillation on the model).

Each phase is as short as the ICE rate limit (on every phase's ICE torque) and
EM_SHARE of the EM limit allow.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from math import factorial

import numpy as np

from .discretize import first_order_hold
from .feedforward import FlatOutput, model_flat_output, transition
from .driveline import coupling_ratios
from .plant import Plant
from .reduction import ThreeMassModel
from .vehicle import Controller, Scenario, Vehicle

__all__ = ["LashModel", "ReversalPlan", "steady_lash_torque", "reverses", "plan_reversal",
           "lash_model", "hermite", "CONTACT_SPEED", "EM_SHARE", "OPEN_TORQUE_SHARE"]

#: Planned relative speed across the lash at contact (rad/s at the lash's coupling).
CONTACT_SPEED = 0.1
#: The gap crossing may use at most this share of the EM torque limit (the rest is feedback's).
EM_SHARE = 0.5
#: The unload stops at this share of the start torque of the lash; the EM's crossing opens the gap.
OPEN_TORQUE_SHARE = 0.1
#: Shortest gap crossing and re-load (s).
MIN_CROSSING = 0.03
MIN_RELOAD = 0.06
#: Grid of the crossing's zero dynamics (s); the damper mode is far slower.
CROSSING_STEP = 1e-3


def steady_lash_torque(plant: Plant, u_ice: np.ndarray, speed: float) -> np.ndarray:
    """Torque of the lash coupling (N m) per case in the quasi-steady state under ``u_ice``."""
    k = plant.lash_coupling
    x = plant.quasi_steady_state(u_ice, speed)
    return plant.coupling_torques(x, np.zeros(x[:, :plant.ratios.shape[1]].shape))[:, 6 if k is None else k]


def reverses(plant: Plant, scenario: Scenario, speed: float) -> np.ndarray:
    """Per case of ``plant``: does ``scenario`` reverse the lash coupling's steady torque?

    False for every case when the vehicle has no lash.
    """
    if plant.lash_coupling is None:
        return np.zeros(plant.size, dtype=bool)
    before = steady_lash_torque(plant, scenario.ice_torque[0], speed)
    after = steady_lash_torque(plant, scenario.ice_torque[1], speed)
    return np.sign(before) * np.sign(after) < 0


@dataclass(frozen=True)
class LashModel:
    """The three-mass model with a dead zone ``|dphi2| <= half_gap`` in c2 and a road load.

    State ``x = [dphi1, dphi2, dw1, dw2]`` (method.md section 2); ``dphi2`` is the
    gap position plus the elastic twist. The spring and damper of c2 act in
    contact only. ``load`` (N m at the wheel) is constant.
    """

    model: ThreeMassModel
    half_gap: float
    load: float

    @cached_property
    def gap_a(self) -> np.ndarray:
        """A with c2 and d2 open (in the gap)."""
        a = self.model.A.copy()
        a[2:, 1] = 0.0          # c2
        a[2:, 3] = 0.0          # d2
        return a

    @cached_property
    def load_vector(self) -> np.ndarray:
        """How the road load enters x' (per N m): it decelerates the vehicle, J3."""
        return np.array([0.0, 0.0, 0.0, 1.0 / self.model.J3])

    @cached_property
    def coupling_vector(self) -> np.ndarray:
        """How a torque of c2 (N m) enters x': against J2 (at the wheel side of i_g), for J3."""
        m = self.model
        return np.array([0.0, 0.0, 1.0 / (m.J2 * m.ig), -m.a2])

    def spring_torque(self, gap: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """Torque of c2 through the dead zone (N m): spring and damper in contact only."""
        gap = np.asarray(gap, dtype=float)
        contact = np.abs(gap) > self.half_gap
        return np.where(contact, self.model.c2 * (gap - np.sign(gap) * self.half_gap) + self.model.d2 * rate, 0.0)

    @cached_property
    def flat(self) -> FlatOutput:
        return model_flat_output(self.model)

    def side(self, torque: float) -> float:
        """+1 or -1: the edge of the gap the chain rests on under a lash torque of this sign."""
        return 1.0 if torque >= 0 else -1.0

    def linear_equilibrium(self, u_ice: float) -> np.ndarray:
        """Equilibrium of the lash-free model under ``u_ice`` and the load."""
        m = self.model
        return -np.linalg.solve(m.A, m.B[:, 0] * u_ice + self.load_vector * self.load)

    def steady_torque(self, u_ice: float) -> float:
        """Lash torque (N m, c2) in the equilibrium under ``u_ice``."""
        return float(self.model.c2 * self.linear_equilibrium(u_ice)[1])

    def equilibrium(self, u_ice: float, side: float | None = None) -> np.ndarray:
        """Equilibrium under ``u_ice`` resting on ``side`` of the gap (default: the torque's)."""
        side = self.side(self.steady_torque(u_ice)) if side is None else side
        return self.linear_equilibrium(u_ice) + np.array([0.0, side * self.half_gap, 0.0, 0.0])

    def zero_torque_input(self) -> float:
        """The ICE torque whose equilibrium carries no lash torque (the edge of the gap)."""
        t0, t1 = self.steady_torque(0.0), self.steady_torque(1.0)
        return -t0 / (t1 - t0)

    def derivative(self, x: np.ndarray, u_ice: float, u_em: float) -> np.ndarray:
        """x' of the hybrid model (for checks and the replay)."""
        return (self.gap_a @ x + self.model.B @ np.array([u_ice, u_em]) + self.load_vector * self.load
                + self.coupling_vector * self.spring_torque(x[1], x[3]))


def lash_model(vehicle: Vehicle, gear: int, model: ThreeMassModel, speed: float) -> LashModel | None:
    """The lash model of one gear; None without lash behind the EM (the c2 of the three-mass model).

    The lash of coupling k is a twist at its output side, reflected to the wheel
    (the dphi2 of the three-mass model) through the ratios downstream of it; lashes
    of several couplings behind the EM are in series and add up. A lash ahead of
    the EM (damper, separation clutch) is not in c2: None then.
    """
    ratios = coupling_ratios(vehicle, gear)
    widths = [c.backlash / float(np.prod(ratios[k + 1:])) for k, c in enumerate(vehicle.couplings) if k >= 2]
    if not any(widths) or any(c.backlash > 0 for c in vehicle.couplings[:2]):
        return None
    plant = Plant.build(vehicle, [gear])
    load = float(plant.load_torque(np.array([speed / vehicle.wheel_radius]))[0])
    return LashModel(model, 0.5 * sum(widths), load)


# --------------------------------------------------------------------------- polynomials

def hermite(start: np.ndarray, end: np.ndarray, duration: float) -> np.polynomial.Polynomial:
    """The polynomial p(t) on [0, duration] with p^(j)(0) = start[j], p^(j)(duration) = end[j]."""
    m = len(start)
    n = 2 * m
    # solved in tau = t / duration on [0, 1] (conditioning): q^(j)(tau) = p^(j)(t) duration^j
    rows = [[factorial(i) / factorial(i - j) * (1.0 if i == j else 0.0) if i >= j else 0.0 for i in range(n)]
            for j in range(m)]
    rows += [[factorial(i) / factorial(i - j) if i >= j else 0.0 for i in range(n)] for j in range(m)]
    power = duration ** np.arange(m)
    rhs = np.concatenate([np.asarray(start) * power, np.asarray(end) * power])
    q = np.linalg.solve(np.array(rows), rhs)
    return np.polynomial.Polynomial(q / duration ** np.arange(n))


@dataclass(frozen=True)
class _FlatPhase:
    """ICE torque from the flat output z(t) = lam (x - x_target), EM at zero."""

    start: float
    duration: float
    z: np.polynomial.Polynomial
    target: np.ndarray
    u_target: float
    flat: FlatOutput

    @cached_property
    def derivatives(self) -> tuple[np.polynomial.Polynomial, ...]:
        """z and its derivatives 1..5."""
        return tuple(self.z.deriv(j) if j else self.z for j in range(6))

    def evaluate(self, t: np.ndarray, order: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """u_ICE (or its ``order``-th derivative, order <= 1) and the state x at ``t``."""
        tau = np.clip(t - self.start, 0.0, self.duration)
        zeta = np.array([p(tau) for p in self.derivatives])
        x = np.linalg.solve(self.flat.T, zeta[:4]).T + self.target
        u = (zeta[4 + order] + self.flat.kappa @ zeta[order:4 + order]) / self.flat.beta
        return (u + self.u_target if order == 0 else u), x


def _flat_phase(lm: LashModel, x_from: np.ndarray, u_from: float, x_to: np.ndarray, u_to: float,
                start: float, duration: float) -> _FlatPhase:
    """From state ``x_from`` under ``u_from`` (derivatives of u zero) to equilibrium ``x_to``, ``u_to``."""
    f = lm.flat
    a = lm.model.A
    e = x_from - x_to
    zeta = f.T @ e
    z4 = f.lam @ np.linalg.matrix_power(a, 4) @ e + f.beta * (u_from - u_to)
    start_d = np.concatenate([zeta, [z4]])
    return _FlatPhase(start, duration, hermite(start_d, np.zeros(5), duration), x_to, u_to, f)


def _shortest(make, shortest: float, longest: float, accept):
    """The phase of (nearly) the shortest duration in [shortest, longest] that ``accept`` takes.

    A geometric scan finds the first accepted duration (acceptance need not be
    monotonic), bisection refines it against the one before. None if none is.
    """
    durations = np.geomspace(shortest, longest, 16)
    previous = None
    for d in durations:
        trial = make(d)
        if accept(trial):
            if previous is None:
                return trial
            lo, hi, best = previous, d, trial
            while hi - lo > 0.01 * hi:
                mid = 0.5 * (lo + hi)
                attempt = make(mid)
                if accept(attempt):
                    hi, best = mid, attempt
                else:
                    lo = mid
            return best
        previous = d
    return None


@dataclass(frozen=True)
class _CrossPhase:
    """The gap crossing: g(t) polynomial, EM torque from the gap model, ICE held."""

    start: float
    duration: float
    g: np.polynomial.Polynomial
    t: np.ndarray            # fine grid (relative)
    zero: np.ndarray         # (len(t), 2): dphi1, dw1
    u_em: np.ndarray         # on the grid t
    u_ice: tuple[float, float]      # the ICE torque goes from the first to the second (flat step)
    lash: LashModel

    @cached_property
    def derivatives(self) -> tuple[np.polynomial.Polynomial, ...]:
        """g, g', g''."""
        return self.g, self.g.deriv(), self.g.deriv(2)

    def ice_torque(self, tau: np.ndarray) -> np.ndarray:
        """u_ICE at ``tau`` after the start: the degree-9 step between the two torques."""
        u_from, u_to = self.u_ice
        return u_from + (u_to - u_from) * transition(np.asarray(tau) / self.duration, 0)[0]

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """u_ICE, u_EM and the model state at ``t``: u_EM from the last row of the hybrid model."""
        tau = np.clip(t - self.start, 0.0, self.duration)
        g, g1, g2 = self.derivatives
        x = np.stack([np.interp(tau, self.t, self.zero[:, 0]), g(tau),
                      np.interp(tau, self.t, self.zero[:, 1]), g1(tau)], axis=-1)
        lm = self.lash
        a, bm = lm.gap_a, lm.model.B
        u_ice = self.ice_torque(tau)
        rest = (x @ a[3] + bm[3, 0] * u_ice + lm.load_vector[3] * lm.load
                + lm.coupling_vector[3] * lm.spring_torque(x[..., 1], x[..., 3]))
        u_em = (g2(tau) - rest) / bm[3, 1]
        return u_ice, u_em, x


def _cross_phase(lm: LashModel, x_from: np.ndarray, u_ice: tuple[float, float], side: float, speed: float,
                 start: float, duration: float) -> _CrossPhase:
    """Move g from its value in ``x_from`` to ``-side * b`` in ``duration``, arriving at ``speed``, with the EM.

    The start may still be in contact (a small residual torque): the EM then
    opens the gap itself, at a definite instant and rate. The EM torque that
    makes ``dw2' = g''`` follows from the model's last row, the c2 torque being
    known from g; what remains is the zero dynamics: the ICE swinging on the
    damper, driven by g''. Two extra polynomial terms that vanish with three
    derivatives at both ends are chosen so that the zero dynamics end at rest:
    the chain arrives at contact without damper ringing and the EM torque
    returns to zero (a few fixed-point passes: the c2 torque depends on them).
    Meanwhile the ICE torque steps smoothly from ``u_ice[0]`` to ``u_ice[1]``
    (the torque that holds the chain without lash torque).
    """
    m, b = lm.model, lm.half_gap
    base = hermite(np.array([x_from[1], 0.0, 0.0, 0.0]), np.array([-side * b, -side * speed, 0.0, 0.0]), duration)
    tau = np.polynomial.Polynomial([0.0, 1.0 / duration])
    extra = [tau ** 4 * (1 - tau) ** 4, tau ** 5 * (1 - tau) ** 4]
    a, bm = lm.gap_a, m.B
    row3, bem3 = a[3], bm[3, 1]
    idx = [0, 2]
    coupling = lm.coupling_vector
    az = a[np.ix_(idx, idx)] - np.outer(bm[idx, 1], row3[idx]) / bem3
    bz = np.column_stack([bm[idx, 1] / bem3,
                          bm[idx, 0] - bm[idx, 1] * bm[3, 0] / bem3,
                          lm.load_vector[idx] - bm[idx, 1] * lm.load_vector[3] / bem3,
                          coupling[idx] - bm[idx, 1] * coupling[3] / bem3])
    t = np.linspace(0.0, duration, max(int(np.ceil(duration / CROSSING_STEP)), 20) + 1)
    e, g0, g1 = first_order_hold(az, bz, t[1] - t[0])

    def run(gdd, held, x_start):
        """The zero dynamics on the grid t (exact for inputs linear between grid points)."""
        inputs = np.column_stack([gdd, held])
        drive = inputs[:-1] @ g0.T + (inputs[1:] - inputs[:-1]) @ g1.T
        out = np.empty((t.size, 2))
        out[0] = x_start
        for n in range(t.size - 1):
            out[n + 1] = e @ out[n] + drive[n]
        return out

    rest = x_from[idx]
    target = lm.equilibrium(u_ice[1], -side)[idx]       # the damper at rest under the final ICE torque
    ice = u_ice[0] + (u_ice[1] - u_ice[0]) * transition(t / duration, 0)[0]
    none = np.zeros((t.size, 3))
    responses = np.column_stack([run(p.deriv(2)(t), none, np.zeros(2))[-1] for p in extra])
    g = base
    for _ in range(3):
        held = np.column_stack([ice, np.full_like(t, lm.load), lm.spring_torque(g(t), g.deriv()(t))])
        free = run(base.deriv(2)(t), held, rest)
        coeffs = np.linalg.solve(responses, target - free[-1])
        g = base + coeffs[0] * extra[0] + coeffs[1] * extra[1]
    zero = run(g.deriv(2)(t), held, rest)
    phase = _CrossPhase(start, duration, g, t, zero, np.empty(0), u_ice, lm)
    return dataclasses.replace(phase, u_em=phase.evaluate(start + t)[1])


@dataclass(frozen=True)
class ReversalPlan:
    """The three phases of a planned torque reversal (times absolute, s).

    ``open_time``: the gap opens (end of the unload); ``contact_time``: planned
    contact at ``contact_speed`` (rad/s); ``end``: the target equilibrium is reached.
    """

    lash: LashModel
    unload: _FlatPhase
    cross: _CrossPhase
    reload: _FlatPhase
    contact_speed: float

    @property
    def start(self) -> float:
        return self.unload.start

    @property
    def open_time(self) -> float:
        return self.cross.start

    @property
    def contact_time(self) -> float:
        return self.cross.start + self.cross.duration

    @property
    def end(self) -> float:
        return self.reload.start + self.reload.duration

    @property
    def duration(self) -> float:
        return self.end - self.start

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """u_ICE(t), u_EM(t) and the model state x(t) (rows) at the times ``t``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        u_ice = np.empty(t.shape)
        u_em = np.zeros(t.shape)
        x = np.empty(t.shape + (4,))
        p1, p3 = t < self.open_time, t >= self.contact_time
        p2 = ~p1 & ~p3
        if p1.any():
            u_ice[p1], x[p1] = self.unload.evaluate(t[p1])
        if p2.any():
            u_ice[p2], u_em[p2], x[p2] = self.cross.evaluate(t[p2])
        if p3.any():
            u_ice[p3], x[p3] = self.reload.evaluate(t[p3])
        return u_ice, u_em, x

    def interval_means(self, t0: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
        """u_ICE and u_EM averaged over each ``[t0, t0 + length]`` (Simpson): the held values."""
        (a0, b0, _), (a1, b1, _), (a2, b2, _) = (self.evaluate(np.asarray(t0) + f * length)
                                                 for f in (0.0, 0.5, 1.0))
        return (a0 + 4.0 * a1 + a2) / 6.0, (b0 + 4.0 * b1 + b2) / 6.0


def plan_reversal(lm: LashModel, u0: float, u1: float, start: float, controller: Controller,
                  contact_speed: float = CONTACT_SPEED) -> ReversalPlan | None:
    """The phased plan of a load change from ``u0`` to ``u1`` that reverses the lash torque.

    Phase durations are the shortest that keep the ICE within its rate limit
    and the crossing's EM torque within EM_SHARE of its limit; the unload takes
    at least the controller's transition time scaled by its share of the torque
    change, the crossing MIN_CROSSING, the re-load MIN_RELOAD. None when no
    duration meets the limits (the caller falls back to the plain transition).
    """
    side = lm.side(lm.steady_torque(u0))
    # the unload stops short of the gap, at OPEN_TORQUE_SHARE of the start torque: the EM opens it
    u_zero = lm.zero_torque_input()
    slope = lm.steady_torque(u_zero + 1.0) - lm.steady_torque(u_zero)
    u_a = u_zero + OPEN_TORQUE_SHARE * lm.steady_torque(u0) / slope
    x0, x_a = lm.equilibrium(u0, side), lm.equilibrium(u_a, side)
    x1 = lm.equilibrium(u1, -side)
    rate = controller.ice_torque_rate_limit or np.inf
    em_cap = EM_SHARE * (controller.em_torque_limit or np.inf)
    grid = np.linspace(0.0, 1.0, 801)

    def rate_ok(phase: _FlatPhase) -> bool:
        du = phase.evaluate(phase.start + phase.duration * grid, order=1)[0]
        return float(np.max(np.abs(du))) <= rate

    share = abs(u0 - u_a) / max(abs(u0 - u1), 1e-12)
    t1_min = max(controller.transition_time * share, MIN_RELOAD)
    unload = _shortest(lambda d: _flat_phase(lm, x0, u0, x_a, u_a, start, d), t1_min, 10.0, rate_ok)
    if unload is None:
        return None
    t_open = unload.start + unload.duration

    def cross_ok(c: _CrossPhase) -> bool:
        # once open, the gap stays open until the planned contact; within the EM's share, and the
        # ICE's step from u_a to u_zero within its rate limit
        near = side * c.g(c.t[1:-1]) / lm.half_gap
        opened = np.nonzero(near < 1.0)[0]
        ice_rate = abs(c.u_ice[1] - c.u_ice[0]) * float(np.max(transition(grid, 1)[1])) / c.duration
        return bool(np.max(np.abs(c.u_em)) <= em_cap and ice_rate <= rate and opened.size
                    and np.all(near > -1.0 - 1e-9) and np.all(near[opened[0]:] <= 1.0 + 1e-9))

    cross = _shortest(lambda d: _cross_phase(lm, x_a, (u_a, u_zero), side, contact_speed, t_open, d), MIN_CROSSING,
                      1.5 * 2 * lm.half_gap / contact_speed, cross_ok)
    if cross is None:
        return None
    t_contact = cross.start + cross.duration
    x_c = cross.evaluate(np.array([t_contact]))[2][0]

    def reload_ok(phase: _FlatPhase) -> bool:
        if not rate_ok(phase):
            return False
        u, x = phase.evaluate(phase.start + phase.duration * grid)
        # stays in contact on the far side and the torque does not swing beyond the target
        torque = lm.model.c2 * (x[:, 1] + side * lm.half_gap)
        final = lm.model.c2 * (x1[1] + side * lm.half_gap)
        return bool(np.all(-side * torque >= -1e-9) and np.all(-side * (torque - final) <= 0.02 * abs(final)))

    reload = _shortest(lambda d: _flat_phase(lm, x_c, u_zero, x1, u1, t_contact, d), MIN_RELOAD, 2.0, reload_ok)
    if unload is None or cross is None or reload is None:
        return None
    return ReversalPlan(lm, unload, cross, reload, contact_speed)
