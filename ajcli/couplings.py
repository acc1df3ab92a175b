"""Coupling laws: torque, stored energy and steady-state twist of each coupling of the chain.

Every coupling k of the detailed plant has one law, built from its entry in the
vehicle file. With ``delta`` the coupling's twist and ``rate`` its twist rate:

- a spring ``S(e)``: the nominal ``stiffness * e`` or, when the file gives
  ``twist``/``torque``, that piecewise-linear characteristic (outer segments
  extended with their slopes);
- the viscous ``damping`` and, with ``hysteresis > 0``, a friction element in
  parallel (a play operator: it sticks with ``HYSTERESIS_STICK_FACTOR *
  stiffness`` and slips at ``+-hysteresis``);
- with ``backlash > 0``, a lash in series with all of that: a dead zone of total
  width ``backlash`` centred at zero twist, its corners rounded over
  ``LASH_ROUNDING`` of the lash (softplus) so that impacts integrate convergently.
  ``e = lash_twist(delta)`` is the twist of the elements behind the lash and
  ``g = de/d(delta)`` (``contact``) runs from 0 in the gap to 1 in contact.

The torque is ``T = S(e) + g (damping * rate + F)`` with ``F`` the friction torque,
updated with the increments of ``e``; without lash ``e = delta`` and ``g = 1``. The
stored energy is the potential of the spring part, ``V(delta) = integral of
S(e(s)) ds from 0 to delta``, so that ``dV/d(delta)`` is exactly the spring torque.

Every method takes and returns arrays over the batch of cases; a law holds
floats and small arrays only.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .vehicle import Coupling

__all__ = ["CouplingLaw", "coupling_law", "LASH_ROUNDING", "HYSTERESIS_STICK_FACTOR",
           "CONTACT_COAST", "IN_GAP", "CONTACT_DRIVE"]

#: The lash's contact is rounded over this fraction of the lash: a smooth (C-infinity)
#: impact instead of a kink, so that fixed-step integration converges through it.
LASH_ROUNDING = 0.02

#: The friction element sticks with this multiple of the coupling's stiffness before it
#: slips at the hysteresis torque (a play operator, i.e. a Jenkins element). A stiffer stick
#: locks the damper at small amplitudes and moves its mode: at 10 x, P feedback on the SUV
#: showed stick-slip limit cycles in 6 clear-cut cases where the nominal linear loop is
#: stable; at 1 x in none.
HYSTERESIS_STICK_FACTOR = 1.0

#: Contact states of a lash (:meth:`CouplingLaw.contact_state`): on the flank of negative
#: twist (coast), in the gap, on the flank of positive twist (drive).
CONTACT_COAST, IN_GAP, CONTACT_DRIVE = -1, 0, 1

#: Past this many rounding widths beyond a flank the rounded lash is exactly a shift of
#: half the lash in double precision (softplus(x) == x for x > 37).
_CORNER_REACH = 40.0
#: Nodes of the table of the lash-corner energy correction (uniform in |e| / rounding width).
_CORNER_POINTS = 4001


def _extended_interp(value: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Piecewise-linear y(x) through the table, the outer segments extended beyond it."""
    value = np.asarray(value, dtype=float)
    inside = np.interp(value, x, y)
    left = y[0] + (value - x[0]) * (y[1] - y[0]) / (x[1] - x[0])
    right = y[-1] + (value - x[-1]) * (y[-1] - y[-2]) / (x[-1] - x[-2])
    return np.where(value < x[0], left, np.where(value > x[-1], right, inside))


@dataclass(frozen=True)
class CouplingLaw:
    """The law of one coupling (see the module docstring).

    Attributes
    ----------
    name : str
    stiffness : float
        Nominal stiffness c (N m/rad), the slope of the linear models.
    damping : float
        Viscous damping d (N m s/rad).
    table_twist, table_torque : ndarray or None
        The piecewise-linear spring characteristic (rad, N m), or None for ``c e``.
    hysteresis : float
        Friction torque limit (N m); 0 for none.
    backlash : float
        Total lash (rad); 0 for none.
    """

    name: str
    stiffness: float
    damping: float
    table_twist: np.ndarray | None = None
    table_torque: np.ndarray | None = None
    hysteresis: float = 0.0
    backlash: float = 0.0
    _table_energy: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _corner: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.has_table:
            x = np.asarray(self.table_twist, dtype=float)
            y = np.asarray(self.table_torque, dtype=float)
            object.__setattr__(self, "table_twist", x)
            object.__setattr__(self, "table_torque", y)
            # potential at each knot, from the knot at zero twist (the table passes through (0, 0))
            steps = 0.5 * (y[1:] + y[:-1]) * np.diff(x)
            cumulative = np.concatenate([[0.0], np.cumsum(steps)])
            object.__setattr__(self, "_table_energy", cumulative - np.interp(0.0, x, cumulative))
        if self.has_lash:
            object.__setattr__(self, "_corner", self._corner_table())

    # ------------------------------------------------------------------ what it is
    @property
    def has_table(self) -> bool:
        return self.table_twist is not None

    @property
    def has_friction(self) -> bool:
        return self.hysteresis > 0

    @property
    def has_lash(self) -> bool:
        return self.backlash > 0

    @property
    def is_linear(self) -> bool:
        """True when the law is the plain spring-damper of the linear chain."""
        return not (self.has_table or self.has_friction or self.has_lash)

    @property
    def half_lash(self) -> float:
        """Twist (rad) at which a flank is reached from the centre of the gap."""
        return 0.5 * self.backlash

    @property
    def rounding_width(self) -> float:
        """Width (rad) over which the lash's corners are rounded."""
        return LASH_ROUNDING * self.backlash

    @property
    def stick_stiffness(self) -> float:
        """Stiffness (N m/rad) of the friction element while it sticks."""
        return HYSTERESIS_STICK_FACTOR * self.stiffness

    # ------------------------------------------------------------------ lash
    def lash_twist(self, twist: np.ndarray) -> np.ndarray:
        """Twist ``e`` of the elements behind the lash: zero in the gap, ``delta`` less half the lash beyond.

        The corners are rounded (softplus over :attr:`rounding_width`); without lash ``e = delta``.
        """
        twist = np.asarray(twist, dtype=float)
        if not self.has_lash:
            return twist
        width = self.rounding_width
        gap = (np.abs(twist) - self.half_lash) / width
        return np.sign(twist) * width * np.logaddexp(0.0, gap)

    def contact(self, twist: np.ndarray) -> np.ndarray:
        """``de/d(delta)``: 0 in the gap, 1 in contact, smooth over the rounded corners."""
        twist = np.asarray(twist, dtype=float)
        if not self.has_lash:
            return np.ones_like(twist)
        gap = (np.abs(twist) - self.half_lash) / self.rounding_width
        return 0.5 * (1.0 + np.tanh(0.5 * gap))

    def contact_state(self, twist: np.ndarray) -> np.ndarray:
        """CONTACT_DRIVE (+1), IN_GAP (0) or CONTACT_COAST (-1) per twist (int8 array).

        A flank is in contact past the middle of its rounded corner, ``|delta| > backlash / 2``
        (where ``contact`` is 0.5). Without lash the gap has no width: the state is the sign
        of the twist.
        """
        twist = np.asarray(twist, dtype=float)
        state = np.where(twist > self.half_lash, CONTACT_DRIVE,
                         np.where(twist < -self.half_lash, CONTACT_COAST, IN_GAP))
        return state.astype(np.int8)

    def gap_position(self, twist: np.ndarray) -> np.ndarray:
        """Position in the gap in units of half the lash: -1 coast flank, 0 centre, +1 drive flank.

        Beyond +-1 the flank is in contact (and the value says how far the spring is
        compressed, in the same unit).

        Raises
        ------
        ValueError
            If the coupling has no lash.
        """
        if not self.has_lash:
            raise ValueError(f"coupling {self.name} has no lash")
        return np.asarray(twist, dtype=float) / self.half_lash

    # ------------------------------------------------------------------ torque
    def _spring(self, e: np.ndarray) -> np.ndarray:
        """S(e): the characteristic or the nominal spring."""
        if self.has_table:
            return _extended_interp(e, self.table_twist, self.table_torque)
        return self.stiffness * e

    def spring_torque(self, twist: np.ndarray) -> np.ndarray:
        """The elastic part of the torque, ``S(lash_twist(delta))`` (N m)."""
        return self._spring(self.lash_twist(twist))

    def torque(self, twist: np.ndarray, rate: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """Torque through the coupling (N m) at twist, twist rate and friction torque.

        ``friction`` counts only when the coupling has hysteresis.
        """
        if not self.has_lash:
            torque = self._spring(twist) + self.damping * rate
            return torque + friction if self.has_friction else torque
        g = self.contact(twist)
        torque = self._spring(self.lash_twist(twist)) + self.damping * g * rate
        return torque + g * friction if self.has_friction else torque

    def damping_power(self, twist: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """Power dissipated by the viscous damping (W)."""
        power = self.damping * np.asarray(rate) ** 2
        return power * self.contact(twist) if self.has_lash else power

    # ------------------------------------------------------------------ friction
    def update_friction(self, friction: np.ndarray, twist_before: np.ndarray,
                        twist_after: np.ndarray) -> np.ndarray:
        """Friction torque after the twist moved from ``twist_before`` to ``twist_after`` (play operator).

        The element sticks with :attr:`stick_stiffness` and slips at ``+-hysteresis``:
        rate-independent hysteresis whose loop area is the energy dissipated by friction.
        Behind a lash it moves with ``e``, so it neither moves nor transmits torque in the gap.
        """
        if not self.has_friction:
            return friction
        increment = self.friction_travel(twist_before, twist_after)
        return np.clip(np.asarray(friction) + self.stick_stiffness * increment, -self.hysteresis, self.hysteresis)

    def friction_travel(self, twist_before: np.ndarray, twist_after: np.ndarray) -> np.ndarray:
        """How far the friction element moves (rad) when the twist goes from one value to the other."""
        if not self.has_lash:
            return np.asarray(twist_after) - np.asarray(twist_before)
        return self.lash_twist(twist_after) - self.lash_twist(twist_before)

    # ------------------------------------------------------------------ energy and statics
    def _spring_potential(self, e: np.ndarray) -> np.ndarray:
        """Integral of S from 0 to ``e`` (J), exact for the piecewise-linear characteristic."""
        e = np.asarray(e, dtype=float)
        if not self.has_table:
            return 0.5 * self.stiffness * e ** 2
        x, y, p = self.table_twist, self.table_torque, self._table_energy
        i = np.clip(np.searchsorted(x, e, side="right") - 1, 0, x.size - 2)
        slope = (y[i + 1] - y[i]) / (x[i + 1] - x[i])
        d = e - x[i]
        return p[i] + y[i] * d + 0.5 * slope * d ** 2

    def _corner_integrand(self, u: np.ndarray, sign: float) -> np.ndarray:
        """d(correction)/du at u = |e| / width on the flank of ``sign``: ``width^2 (S(e) / e) u / expm1(u)``."""
        width = self.rounding_width
        e = sign * width * u
        with np.errstate(invalid="ignore", divide="ignore"):
            secant = np.where(u > 0, self._spring(e) / np.where(u > 0, e, 1.0), self._slope_at_zero(sign))
            weight = np.where(u > 0, u / np.expm1(u), 1.0)          # u / (e^u - 1), 1 at 0
        return secant * width * width * weight

    def _corner_table(self) -> np.ndarray:
        """The lash-corner energy correction and its slope at u = |e| / width, per flank (2, 2, points).

        Substituting ``e`` for ``delta``, ``V(delta) = P(e) + integral_0^{|e|/width} of
        _corner_integrand``, P the spring's potential: the integrand is smooth and
        decays like u e^-u, so Simpson's rule on a fine grid of ``[0, _CORNER_REACH]``
        and cubic Hermite interpolation between its nodes are exact to far below the
        energies simulated.
        """
        u = np.linspace(0.0, _CORNER_REACH, _CORNER_POINTS)
        h = u[1] - u[0]
        out = np.empty((2, 2, u.size))
        for row, sign in enumerate((1.0, -1.0)):
            f = self._corner_integrand(u, sign)
            fm = self._corner_integrand(u[:-1] + 0.5 * h, sign)
            out[row, 0] = np.concatenate([[0.0], np.cumsum(h / 6.0 * (f[:-1] + 4.0 * fm + f[1:]))])
            out[row, 1] = f
        return out

    def _corner_correction(self, e: np.ndarray) -> np.ndarray:
        """The correction of :meth:`_corner_table` at spring twists ``e`` (cubic Hermite)."""
        h = _CORNER_REACH / (_CORNER_POINTS - 1)
        u = np.minimum(np.abs(e) / self.rounding_width, _CORNER_REACH)
        i = np.minimum((u / h).astype(int), _CORNER_POINTS - 2)
        t = u / h - i
        side = np.where(e >= 0, 0, 1)
        c0, c1 = self._corner[side, 0, i], self._corner[side, 0, i + 1]
        f0, f1 = self._corner[side, 1, i], self._corner[side, 1, i + 1]
        return ((2 * t ** 3 - 3 * t ** 2 + 1) * c0 + (t ** 3 - 2 * t ** 2 + t) * h * f0
                + (-2 * t ** 3 + 3 * t ** 2) * c1 + (t ** 3 - t ** 2) * h * f1)

    def _slope_at_zero(self, sign: float) -> float:
        """Slope of S on the side ``sign`` of zero twist."""
        if not self.has_table:
            return self.stiffness
        x, y = self.table_twist, self.table_torque
        i = int(np.clip(np.searchsorted(x, 0.0, side="right" if sign > 0 else "left") - 1, 0, x.size - 2))
        return float((y[i + 1] - y[i]) / (x[i + 1] - x[i]))

    def energy(self, twist: np.ndarray) -> np.ndarray:
        """Potential energy stored in the coupling at ``twist`` (J); ``dV/d(delta)`` is :meth:`spring_torque`."""
        twist = np.asarray(twist, dtype=float)
        if not self.has_lash:
            return self._spring_potential(twist)
        e = self.lash_twist(twist)
        return self._spring_potential(e) + self._corner_correction(e)

    def steady_twist(self, torque: np.ndarray) -> np.ndarray:
        """The twist (rad) at which the spring part carries ``torque`` (the static inverse of :meth:`spring_torque`).

        Through a lash: the spring's twist plus half the lash on the side of the torque,
        the centre of the gap at zero torque. This neglects the rounding's offset
        ``w log(1 - exp(-|e| / w))`` (w the rounding width, e the spring's twist), about
        ``w exp(-|e| / w)``: zero in double precision from ``|e| = 37 w``, 4.5e-5 w at
        ``|e| = 10 w`` (3e-8 rad on the SUV in 7th gear at 20 N m).
        """
        torque = np.asarray(torque, dtype=float)
        e = (_extended_interp(torque, self.table_torque, self.table_twist) if self.has_table
             else torque / self.stiffness)
        return e + np.sign(torque) * self.half_lash if self.has_lash else e


#: Coupling laws kept per process (:func:`coupling_law`): every plant of a vehicle (a sweep builds one per
#: work item and lash check) has the same seven; a lash's corner table alone is 64 KB and 0.5 ms.
LAW_CACHE = 256


def coupling_law(coupling: Coupling) -> CouplingLaw:
    """The law of a coupling read from a vehicle file.

    Built once per process for equal couplings (the couplings are frozen values), so
    plants of the same vehicle share their laws; the law's arrays are read-only.
    """
    return _coupling_law(coupling)


@functools.lru_cache(maxsize=LAW_CACHE)
def _coupling_law(coupling: Coupling) -> CouplingLaw:
    ch = coupling.characteristic
    law = CouplingLaw(coupling.name, coupling.stiffness, coupling.damping,
                      None if ch is None else np.array(ch.twist, dtype=float),
                      None if ch is None else np.array(ch.torque, dtype=float),
                      coupling.hysteresis, coupling.backlash)
    for arr in (law.table_twist, law.table_torque, law._table_energy, law._corner):
        if arr is not None:
            arr.flags.writeable = False
    return law
