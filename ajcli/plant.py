"""The detailed nonlinear eight-inertia plant, batched over cases.

State per case ``x = [delta_1..7, omega_1..8]`` (twists and absolute speeds; the
absolute vehicle speed is needed for the road load) plus the damper's friction
torque. The dynamics are split into the linear chain ``x' = A x + B u`` (nominal
stiffness and damping, exact in the integrator) and a nonlinear correction: the
damper characteristic beyond its nominal slope, its friction hysteresis, the
drive-shaft lash and the road load. Cases may differ in gear (their matrices are
stacked); the nonlinear parameters are the vehicle's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .driveline import (HYSTERESIS_STICK_FACTOR, LinearDriveline, backlash_contact, backlash_twist,
                        damper_spring_torque, damper_spring_twist, spring_energy,
                        hysteresis_torque, linear_driveline, road_load_force)
from .vehicle import EM_INDEX, Vehicle

N_TWIST, N_INERTIA = 7, 8
N_STATE = N_TWIST + N_INERTIA


@dataclass(frozen=True)
class Plant:
    """Stacked plant parameters for a batch of cases (leading axis = case).

    Attributes
    ----------
    a : ndarray (N, 15, 15), b : ndarray (N, 15, 2)
        Linear chain with inputs [u_ICE, u_EM].
    inertias, ratios, stiffness, damping : ndarray (N, 8) / (N, 7)
    total_ratio : ndarray (N,)
    """

    vehicle: Vehicle
    gears: np.ndarray
    a: np.ndarray
    b: np.ndarray
    inertias: np.ndarray
    ratios: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    total_ratio: np.ndarray

    @classmethod
    def build(cls, vehicle: Vehicle, gears) -> Plant:
        """The plant of ``vehicle`` in each of ``gears`` (one case per entry)."""
        lines = [linear_driveline(vehicle, int(g)) for g in gears]
        a = np.stack([_linear_matrices(dl)[0] for dl in lines])
        b = np.stack([_linear_matrices(dl)[1] for dl in lines])
        return cls(vehicle, np.asarray(gears, dtype=int), a, b,
                   np.stack([dl.inertias for dl in lines]), np.stack([dl.ratios for dl in lines]),
                   np.stack([dl.stiffness for dl in lines]), np.stack([dl.damping for dl in lines]),
                   np.array([dl.total_ratio for dl in lines]))

    @property
    def size(self) -> int:
        return self.a.shape[0]

    # ---------------------------------------------------------------- torques
    def twist_rates(self, omega: np.ndarray) -> np.ndarray:
        return omega[:, :-1] / self.ratios - omega[:, 1:]

    def _damper_torque(self, delta: np.ndarray, rate: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """Torque of the torsional damper: characteristic (or nominal spring), damping, friction."""
        damper = self.vehicle.coupling("torsional_damper")
        spring = (damper_spring_torque(damper.characteristic, delta) if damper.characteristic is not None
                  else self.stiffness[:, 0] * delta)
        torque = spring + self.damping[:, 0] * rate
        return torque + friction if damper.hysteresis > 0 else torque

    def _shaft_torque(self, delta: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """Torque of the drive shaft through its lash (spring and damping act in contact only)."""
        lash = self.vehicle.coupling("drive_shaft").backlash
        return (self.stiffness[:, 6] * backlash_twist(delta, lash)
                + self.damping[:, 6] * backlash_contact(delta, lash) * rate)

    def coupling_torques(self, x: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """Torque of every coupling (N, 7) at state ``x`` with damper friction torque ``friction``.

        ``friction`` only counts when the damper has hysteresis.
        """
        delta, omega = x[:, :N_TWIST], x[:, N_TWIST:]
        rate = self.twist_rates(omega)
        torque = self.stiffness * delta + self.damping * rate
        torque[:, 0] = self._damper_torque(delta[:, 0], rate[:, 0], friction)
        torque[:, 6] = self._shaft_torque(delta[:, 6], rate[:, 6])
        return torque

    def load_torque(self, omega_vehicle: np.ndarray) -> np.ndarray:
        """Road load torque at the wheel against the vehicle."""
        v = self.vehicle
        speed = omega_vehicle * v.wheel_radius
        return road_load_force(v.road, v.mass, speed) * v.wheel_radius

    def accelerations(self, torque: np.ndarray, u: np.ndarray, load: np.ndarray) -> np.ndarray:
        """omega' of the eight inertias (N, 8) from coupling torques, inputs and road load."""
        net = np.zeros((torque.shape[0], N_INERTIA))
        net[:, :-1] -= torque / self.ratios
        net[:, 1:] += torque
        net[:, 0] += u[:, 0]
        net[:, EM_INDEX] += u[:, 1]
        net[:, -1] -= load
        return net / self.inertias

    def nonlinear_force(self, x: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """What the nonlinear parts add to ``A x`` (N, 15): torque corrections and road load.

        Only the damper (coupling 1) and the drive shaft (coupling 7) can differ
        from the linear chain, so only their neighbours are touched.
        """
        out = np.zeros_like(x)
        j = self.inertias
        out[:, -1] = -self.load_torque(x[:, -1]) / j[:, -1]
        v = self.vehicle
        damper = v.coupling("torsional_damper")
        if damper.characteristic is not None or damper.hysteresis > 0:
            delta, rate = x[:, 0], x[:, N_TWIST] / self.ratios[:, 0] - x[:, N_TWIST + 1]
            extra = self._damper_torque(delta, rate, friction) - (self.stiffness[:, 0] * delta
                                                                   + self.damping[:, 0] * rate)
            out[:, N_TWIST] -= extra / (self.ratios[:, 0] * j[:, 0])
            out[:, N_TWIST + 1] += extra / j[:, 1]
        if v.coupling("drive_shaft").backlash > 0:
            delta, rate = x[:, 6], x[:, N_TWIST + 6] / self.ratios[:, 6] - x[:, N_TWIST + 7]
            extra = self._shaft_torque(delta, rate) - (self.stiffness[:, 6] * delta + self.damping[:, 6] * rate)
            out[:, N_TWIST + 6] -= extra / (self.ratios[:, 6] * j[:, 6])
            out[:, N_TWIST + 7] += extra / j[:, 7]
        return out

    def input_force(self, u: np.ndarray) -> np.ndarray:
        """B u (N, 15): the ICE on the first inertia, the EM on its own."""
        out = np.zeros((u.shape[0], N_STATE))
        out[:, N_TWIST] = u[:, 0] / self.inertias[:, 0]
        out[:, N_TWIST + EM_INDEX] = u[:, 1] / self.inertias[:, EM_INDEX]
        return out

    def derivative(self, x: np.ndarray, friction: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Full x' (for tests and reference integrations)."""
        omega = x[:, N_TWIST:]
        out = np.empty_like(x)
        out[:, :N_TWIST] = self.twist_rates(omega)
        out[:, N_TWIST:] = self.accelerations(self.coupling_torques(x, friction), u,
                                              self.load_torque(omega[:, -1]))
        return out

    @property
    def stick_stiffness(self) -> float:
        return HYSTERESIS_STICK_FACTOR * self.vehicle.coupling("torsional_damper").stiffness

    def update_friction(self, friction: np.ndarray, twist_increment: np.ndarray) -> np.ndarray:
        """Damper friction torque after a twist increment (play operator)."""
        h = self.vehicle.coupling("torsional_damper").hysteresis
        if h == 0:
            return friction
        return hysteresis_torque(friction, twist_increment, h, self.stick_stiffness)

    # ---------------------------------------------------------------- outputs
    def y(self, x: np.ndarray) -> np.ndarray:
        """y = omega_em / i_g - omega_vehicle."""
        return x[:, N_TWIST + EM_INDEX] / self.total_ratio - x[:, -1]

    def vehicle_acceleration(self, x: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """a = r_w omega_vehicle' (m/s^2); inputs do not act on the vehicle directly."""
        torque = self.coupling_torques(x, friction)[:, 6]
        return (torque - self.load_torque(x[:, -1])) / self.inertias[:, -1] * self.vehicle.wheel_radius

    def rigid_acceleration(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Vehicle acceleration (m/s^2) if the chain were rigid: inputs and load over the total inertia."""
        rigid = self._rigid_vector()
        power = u[:, 0] * rigid[:, 0] + u[:, 1] * rigid[:, EM_INDEX] - self.load_torque(x[:, -1]) * rigid[:, -1]
        alpha = power / np.sum(self.inertias * rigid ** 2, axis=1)
        return alpha * rigid[:, -1] * self.vehicle.wheel_radius

    def _rigid_vector(self) -> np.ndarray:
        """Each inertia's speed in a rigid motion with the ICE at unit speed (N, 8)."""
        return np.concatenate([np.ones((self.size, 1)), 1.0 / np.cumprod(self.ratios, axis=1)], axis=1)

    # ---------------------------------------------------------------- start
    def quasi_steady_state(self, u_ice: np.ndarray, speed: float) -> np.ndarray:
        """The chain turning rigidly at vehicle ``speed`` (m/s) under constant ICE torque.

        Every inertia accelerates alike; the coupling torques follow from the
        torque flow and the twists from inverting each coupling's characteristic.
        """
        u_ice = np.broadcast_to(np.asarray(u_ice, dtype=float), (self.size,))
        v = self.vehicle
        rigid = self._rigid_vector()
        omega = rigid * (speed / v.wheel_radius / rigid[:, -1:])
        load = self.load_torque(omega[:, -1])
        # rigid acceleration alpha (at the ICE) from the power balance of the whole chain
        alpha = (u_ice * rigid[:, 0] - load * rigid[:, -1]) / np.sum(self.inertias * rigid ** 2, axis=1)
        acc = rigid * alpha[:, None]
        torque = np.zeros((self.size, N_TWIST))
        t_in = u_ice.copy()                               # torque into inertia 1 from upstream
        for k in range(N_TWIST):
            t_in = t_in - self.inertias[:, k] * acc[:, k]
            torque[:, k] = t_in * self.ratios[:, k]
            t_in = torque[:, k]
        delta = torque / self.stiffness
        damper = v.coupling("torsional_damper")
        if damper.characteristic is not None:
            delta[:, 0] = damper_spring_twist(damper.characteristic, torque[:, 0])
        lash = v.coupling("drive_shaft").backlash
        delta[:, 6] += np.sign(torque[:, 6]) * 0.5 * lash
        return np.concatenate([delta, omega], axis=1)

    # ---------------------------------------------------------------- energy
    def stored_energy(self, x: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """Kinetic energy plus the potential energy of every coupling spring (J), per case.

        The damper's friction element is not included: the work done on it
        (``friction`` in the simulation's energy balance) holds its elastic stick
        energy and what it dissipates by slipping.
        """
        delta, omega = x[:, :N_TWIST], x[:, N_TWIST:]
        kinetic = 0.5 * np.sum(self.inertias * omega ** 2, axis=1)
        springs = 0.5 * self.stiffness * delta ** 2
        v = self.vehicle
        damper = v.coupling("torsional_damper")
        if damper.characteristic is not None:
            ch = damper.characteristic
            springs[:, 0] = spring_energy(lambda d: damper_spring_torque(ch, d), delta[:, 0],
                                          max(abs(ch.twist[0]), ch.twist[-1]))
        lash = v.coupling("drive_shaft").backlash
        if lash > 0:
            for i in range(x.shape[0]):
                springs[i, 6] = spring_energy(lambda d: self.stiffness[i, 6] * backlash_twist(d, lash),
                                              delta[i:i + 1, 6], 2 * lash)[0]
        return kinetic + springs.sum(axis=1)


def _linear_matrices(dl: LinearDriveline) -> tuple[np.ndarray, np.ndarray]:
    """A (15, 15) and B (15, 2) of the linear chain in [twists, absolute speeds]."""
    g = dl.twist_matrix
    minv = 1.0 / dl.inertias
    a = np.zeros((N_STATE, N_STATE))
    a[:N_TWIST, N_TWIST:] = g.T
    a[N_TWIST:, :N_TWIST] = -(minv[:, None] * g) * dl.stiffness
    a[N_TWIST:, N_TWIST:] = -(minv[:, None] * g * dl.damping) @ g.T
    b = np.zeros((N_STATE, 2))
    b[N_TWIST:, 0] = minv * dl.b_ice
    b[N_TWIST:, 1] = minv * dl.b_em
    return a, b
