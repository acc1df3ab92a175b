"""The detailed nonlinear eight-inertia plant, batched over cases.

State per case ``x = [delta_1..7, omega_1..8]`` (twists and absolute speeds; the
absolute vehicle speed is needed for the road load) plus the friction torque of
every coupling (N, 7; zero where a coupling has no hysteresis). The dynamics are
split into the linear chain ``x' = A x + B u`` (nominal stiffness and damping,
exact in the integrator) and a nonlinear correction: what each coupling's law
(couplings.py: characteristic, friction, lash) adds to its nominal spring-damper,
and the road load. Cases may differ in gear (their matrices are stacked); the
coupling laws are the vehicle's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .couplings import CouplingLaw, coupling_law
from .driveline import LinearDriveline, linear_driveline, road_load_force
from .vehicle import EM_INDEX, Vehicle

__all__ = ["Plant", "N_TWIST", "N_INERTIA", "N_STATE"]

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
    laws : tuple of CouplingLaw
        The law of each of the seven couplings (the same for every case).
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
    laws: tuple[CouplingLaw, ...]

    @classmethod
    def build(cls, vehicle: Vehicle, gears) -> Plant:
        """The plant of ``vehicle`` in each of ``gears`` (one case per entry)."""
        per_gear = {g: linear_driveline(vehicle, g) for g in dict.fromkeys(int(g) for g in gears)}
        matrices = {g: _linear_matrices(dl) for g, dl in per_gear.items()}      # once per gear, not per case
        lines = [per_gear[int(g)] for g in gears]
        a = np.stack([matrices[int(g)][0] for g in gears])
        b = np.stack([matrices[int(g)][1] for g in gears])
        return cls(vehicle, np.asarray(gears, dtype=int), a, b,
                   np.stack([dl.inertias for dl in lines]), np.stack([dl.ratios for dl in lines]),
                   np.stack([dl.stiffness for dl in lines]), np.stack([dl.damping for dl in lines]),
                   np.array([dl.total_ratio for dl in lines]),
                   tuple(coupling_law(c) for c in vehicle.couplings))

    @property
    def nonlinear_couplings(self) -> tuple[int, ...]:
        """Indices of the couplings whose law is not the nominal spring-damper."""
        return tuple(k for k, law in enumerate(self.laws) if not law.is_linear)

    @property
    def friction_couplings(self) -> tuple[int, ...]:
        """Indices of the couplings with a friction element."""
        return tuple(k for k, law in enumerate(self.laws) if law.has_friction)

    @property
    def lash_couplings(self) -> tuple[int, ...]:
        """Indices of the couplings with lash, in chain order."""
        return tuple(k for k, law in enumerate(self.laws) if law.has_lash)

    @property
    def lash_coupling(self) -> int | None:
        """Index of the coupling with the largest lash (the first of equals); None without lash."""
        lashes = self.lash_couplings
        return max(lashes, key=lambda k: self.laws[k].backlash) if lashes else None

    @property
    def size(self) -> int:
        return self.a.shape[0]

    # ---------------------------------------------------------------- torques
    def twist_rates(self, omega: np.ndarray) -> np.ndarray:
        return omega[:, :-1] / self.ratios - omega[:, 1:]

    def coupling_torques(self, x: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """Torque of every coupling (N, 7) at state ``x`` with friction torques ``friction`` (N, 7).

        A coupling's friction torque only counts when it has hysteresis.
        """
        delta, omega = x[:, :N_TWIST], x[:, N_TWIST:]
        rate = self.twist_rates(omega)
        torque = self.stiffness * delta + self.damping * rate
        for k in self.nonlinear_couplings:
            torque[:, k] = self.laws[k].torque(delta[:, k], rate[:, k], friction[:, k])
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

        Only the couplings with a nonlinear law differ from the linear chain, so
        only their neighbours are touched.
        """
        out = np.zeros_like(x)
        j = self.inertias
        out[:, -1] = -self.load_torque(x[:, -1]) / j[:, -1]
        for k in self.nonlinear_couplings:
            delta, rate = x[:, k], x[:, N_TWIST + k] / self.ratios[:, k] - x[:, N_TWIST + k + 1]
            extra = self.laws[k].torque(delta, rate, friction[:, k]) - (self.stiffness[:, k] * delta
                                                                        + self.damping[:, k] * rate)
            out[:, N_TWIST + k] -= extra / (self.ratios[:, k] * j[:, k])
            out[:, N_TWIST + k + 1] += extra / j[:, k + 1]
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

    def update_friction(self, friction: np.ndarray, x_before: np.ndarray, x_after: np.ndarray) -> np.ndarray:
        """Friction torques (N, 7) after the state moved from ``x_before`` to ``x_after`` (play operators)."""
        couplings = self.friction_couplings
        if not couplings:
            return friction
        out = friction.copy()
        for k in couplings:
            out[:, k] = self.laws[k].update_friction(friction[:, k], x_before[:, k], x_after[:, k])
        return out

    def stick_frequencies(self) -> np.ndarray:
        """Per case, the highest angular frequency (rad/s) of a stuck friction element's spring on its two
        inertias (which depend on the case's gear where the element is behind the gearbox).

        The integrator treats friction explicitly (updated after each step), so its step
        must resolve this: 0 without friction.
        """
        highest = np.zeros(self.size)
        for k in self.friction_couplings:
            mobility = 1.0 / (self.inertias[:, k] * self.ratios[:, k] ** 2) + 1.0 / self.inertias[:, k + 1]
            highest = np.maximum(highest, np.sqrt(self.laws[k].stick_stiffness * mobility))
        return highest

    def friction_work(self, friction: np.ndarray, x_before: np.ndarray, x_after: np.ndarray) -> np.ndarray:
        """Work (J) done on the friction elements over a step with constant friction torques."""
        work = np.zeros(friction.shape[0])
        for k in self.friction_couplings:
            work += friction[:, k] * self.laws[k].friction_travel(x_before[:, k], x_after[:, k])
        return work

    def damping_power(self, x: np.ndarray) -> np.ndarray:
        """Power (W) dissipated by the viscous damping of all couplings, per case."""
        rate = self.twist_rates(x[:, N_TWIST:])
        power = self.damping * rate ** 2
        for k in self.lash_couplings:
            power[:, k] = self.laws[k].damping_power(x[:, k], rate[:, k])
        return power.sum(axis=1)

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
        for k in self.nonlinear_couplings:
            delta[:, k] = self.laws[k].steady_twist(torque[:, k])
        return np.concatenate([delta, omega], axis=1)

    # ---------------------------------------------------------------- energy
    def stored_energy(self, x: np.ndarray, friction: np.ndarray) -> np.ndarray:
        """Kinetic energy plus the potential energy of every coupling spring (J), per case.

        The friction elements are not included: the work done on them (``friction``
        in the simulation's energy balance) holds their elastic stick energy and what
        they dissipate by slipping.
        """
        delta, omega = x[:, :N_TWIST], x[:, N_TWIST:]
        kinetic = 0.5 * np.sum(self.inertias * omega ** 2, axis=1)
        springs = 0.5 * self.stiffness * delta ** 2
        for k in self.nonlinear_couplings:
            springs[:, k] = self.laws[k].energy(delta[:, k])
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
