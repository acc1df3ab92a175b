"""The detailed eight-inertia driveline of one gear.

Linear model ``M phi'' + D phi' + K phi = F`` (docs/method.md section 1) with the
twist convention of docs/vehicle-format.md: coupling k joins inertia k and k+1
through the ratio r_k, its twist is ``delta_k = phi_k / r_k - phi_{k+1}``.
Also the road load used by the simulation (the coupling laws are in couplings.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .vehicle import EM_INDEX, GRAVITY, Road, Vehicle

__all__ = ["LinearDriveline", "coupling_ratios", "linear_driveline", "build_chain", "road_load_force"]


@dataclass(frozen=True)
class LinearDriveline:
    """Matrices of the detailed linear chain in one gear.

    Attributes
    ----------
    gear : int
    total_ratio : float
        i_g between the EM and the last inertia.
    ratios : ndarray, shape (n-1,)
        r_k of each coupling (gear ratio at the gearbox, final drive ratio at
        the propeller shaft, 1 elsewhere).
    inertias : ndarray, shape (n,)
        Eight for a vehicle; tests build shorter chains.
    stiffness, damping : ndarray, shape (n-1,)
        c_k and d_k on the output side of each coupling.
    twist_matrix : ndarray, shape (n, n-1)
        G with columns g_k = e_k / r_k - e_{k+1}: twists are ``G.T @ phi``.
    b_ice, b_em : ndarray, shape (n,)
        Where u_ICE and u_EM act.
    y_weights : ndarray, shape (n,)
        ``y = y_weights @ omega = omega_em / i_g - omega_vehicle``.
    """

    gear: int
    total_ratio: float
    ratios: np.ndarray
    inertias: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    twist_matrix: np.ndarray
    b_ice: np.ndarray
    b_em: np.ndarray
    y_weights: np.ndarray

    @property
    def mass_matrix(self) -> np.ndarray:
        """M = diag(J)."""
        return np.diag(self.inertias)

    @property
    def stiffness_matrix(self) -> np.ndarray:
        """K = sum_k c_k g_k g_k^T."""
        g = self.twist_matrix
        return (g * self.stiffness) @ g.T

    @property
    def damping_matrix(self) -> np.ndarray:
        """D = sum_k d_k g_k g_k^T."""
        g = self.twist_matrix
        return (g * self.damping) @ g.T

    @property
    def em_index(self) -> int:
        """Index of the inertia the EM acts on."""
        return int(np.argmax(self.b_em))

    def reflection_factors(self, shaft: int = 0) -> np.ndarray:
        """Factors that reflect each inertia's angle to the speed of inertia ``shaft``.

        In a rigid motion phi_{k+1} = phi_k / r_k, so ``phi_i * factor_i`` is the
        same for every inertia.
        """
        down = np.concatenate(([1.0], np.cumprod(self.ratios)))  # phi_1 / phi_i in rigid motion
        return down / down[shaft]

    def relative_state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The chain in twists and twist rates, without its rigid-body mode (computed once; read-only).

        State ``x = [delta_1..7, delta_1'..7']`` (14 for a vehicle), inputs ``[u_ICE, u_EM]``,
        output y. Only twists carry torque, so with no road load this realisation
        is exact and minimal in the rigid-body direction.

        Returns
        -------
        A : ndarray (2(n-1), 2(n-1))
        B : ndarray (2(n-1), 2)
        C : ndarray (1, 2(n-1))
        """
        return self._relative_state_space

    @cached_property
    def _relative_state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = self.twist_matrix
        n = g.shape[1]
        minv_g = g / self.inertias[:, None]          # M^-1 G
        gt_minv_g = g.T @ minv_g                      # G^T M^-1 G
        a = np.zeros((2 * n, 2 * n))
        a[:n, n:] = np.eye(n)
        a[n:, :n] = -gt_minv_g * self.stiffness
        a[n:, n:] = -gt_minv_g * self.damping
        b = np.zeros((2 * n, 2))
        b[n:, 0] = minv_g.T @ self.b_ice
        b[n:, 1] = minv_g.T @ self.b_em
        # y_weights is orthogonal to the rigid mode, so it is a combination of the g_k.
        weights, *_ = np.linalg.lstsq(g, self.y_weights, rcond=None)
        c = np.zeros((1, 2 * n))
        c[0, n:] = weights
        for m in (a, b, c):
            m.setflags(write=False)     # shared by every caller
        return a, b, c


def coupling_ratios(vehicle: Vehicle, gear: int) -> np.ndarray:
    """r_k of the seven couplings in ``gear``.

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle file as read.
    gear : int
        The gear, numbered from 1.

    Returns
    -------
    numpy.ndarray
        Seven ratios: the gear's at the gearbox, the final drive's at the propeller shaft, 1 elsewhere.
    """
    r = np.ones(7)
    r[4] = vehicle.gear_ratios[gear - 1]
    r[5] = vehicle.final_drive_ratio
    return r


def linear_driveline(vehicle: Vehicle, gear: int) -> LinearDriveline:
    """Assemble the detailed linear chain of ``vehicle`` in ``gear`` (1-based).

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle file as read: its inertias (the vehicle's own m r_w^2 + wheels last), couplings'
        stiffness and damping (the nonlinear keys are the simulation's, not used here) and ratios.
    gear : int
        The gear, numbered from 1.

    Returns
    -------
    LinearDriveline
        The eight-inertia chain's matrices, ratios and the ICE, EM and y vectors.

    Raises
    ------
    ValueError
        If the vehicle has no such gear.
    """
    if not 1 <= gear <= len(vehicle.gear_ratios):
        raise ValueError(f"gear {gear} does not exist (the vehicle has {len(vehicle.gear_ratios)})")
    return build_chain(
        inertias=vehicle.inertias + (vehicle.vehicle_inertia,),
        stiffness=[c.stiffness for c in vehicle.couplings],
        damping=[c.damping for c in vehicle.couplings],
        ratios=coupling_ratios(vehicle, gear), gear=gear, em_index=EM_INDEX)


def build_chain(inertias, stiffness, damping, ratios, gear: int = 0,
                em_index: int = EM_INDEX) -> LinearDriveline:
    """A free chain of any length: inertia k and k+1 joined by coupling k.

    The ICE acts on the first inertia, the EM on ``em_index``, the load on the
    last; y is the EM speed over the total ratio behind it minus the last speed.

    Parameters
    ----------
    inertias : sequence of float
        The n inertias, each on its own shaft (kg m^2).
    stiffness, damping : sequence of float
        The n - 1 couplings' stiffness and damping, on the output side of their ratio.
    ratios : sequence of float
        The n - 1 couplings' ratios r_k (twist phi_k / r_k - phi_k+1).
    gear : int
        The gear number it is labelled with (0: none).
    em_index : int
        The inertia the EM acts on.

    Returns
    -------
    LinearDriveline
        The chain; its total ratio is the product of the ratios from ``em_index`` on.
    """
    inertias = np.asarray(inertias, dtype=float)
    r = np.asarray(ratios, dtype=float)
    n = inertias.size
    g = np.zeros((n, n - 1))
    for k in range(n - 1):
        g[k, k] = 1.0 / r[k]
        g[k + 1, k] = -1.0
    i_g = float(np.prod(r[em_index:]))
    unit = np.eye(n)
    return LinearDriveline(
        gear=gear, total_ratio=i_g, ratios=r, inertias=inertias,
        stiffness=np.asarray(stiffness, dtype=float), damping=np.asarray(damping, dtype=float),
        twist_matrix=g, b_ice=unit[0], b_em=unit[em_index],
        y_weights=unit[em_index] / i_g - unit[-1],
    )


# --------------------------------------------------------------------------- road load

#: Rolling resistance fades in over this speed (m/s) from standstill.
ROAD_STANDSTILL_SPEED = 0.1


def road_load_force(road: Road, mass: float, speed: np.ndarray,
                    standstill_speed: float = ROAD_STANDSTILL_SPEED) -> np.ndarray:
    """Driving resistance F (N) against the vehicle at ``speed`` (m/s).

    ``F = m g (f_r cos(grade) + sin(grade)) + rho/2 c_w A v |v|``; rolling
    resistance opposes the motion and is faded in over ``standstill_speed`` so
    that it has no discontinuity at standstill.

    Parameters
    ----------
    road : Road
        The file's ``[road]`` table.
    mass : float
        The vehicle mass (kg).
    speed : numpy.ndarray
        Vehicle speed (m/s).
    standstill_speed : float
        The speed (m/s) over which rolling resistance fades in (a tanh).

    Returns
    -------
    numpy.ndarray
        F (N), the shape of ``speed``.
    """

    speed = np.asarray(speed, dtype=float)
    rolling = mass * GRAVITY * road.rolling_resistance * np.cos(road.grade) * np.tanh(speed / standstill_speed)
    climbing = mass * GRAVITY * np.sin(road.grade)
    drag = 0.5 * road.air_density * road.drag_area * speed * np.abs(speed)
    return rolling + climbing + drag
