"""Modal analysis of the detailed driveline (docs/method.md section 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import linear_sum_assignment

from .driveline import LinearDriveline
from .errors import DesignError
from .vehicle import COUPLING_NAMES, INERTIA_NAMES

__all__ = ["Mode", "ModalAnalysis", "undamped_modes", "damped_eigenvalues", "modal_analysis"]

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class Mode:
    """One flexible mode of the chain.

    Attributes
    ----------
    frequency_hz : float
        Undamped natural frequency.
    damping_ratio : float
        ``-Re s / |s|`` of the damped eigenvalue belonging to this mode; for an
        overdamped mode (a real root p) ``(p / wn + wn / p) / 2`` > 1, the ratio
        of a pair of real roots whose product is wn^2.
    shape : dict
        Each inertia's angle reflected to the ICE shaft, largest magnitude 1.
    strain_energy : dict
        Share of the mode's potential energy stored in each coupling.
    """

    frequency_hz: float
    damping_ratio: float
    shape: dict[str, float]
    strain_energy: dict[str, float]

    @property
    def dominant_coupling(self) -> str:
        """The coupling that stores most of the mode's potential energy."""
        return max(self.strain_energy, key=self.strain_energy.get)

    def to_dict(self) -> dict:
        """Plain-JSON form (results.json ``modes`` entry)."""
        return {"frequency_hz": self.frequency_hz, "damping_ratio": self.damping_ratio,
                "shape": dict(self.shape), "dominant_coupling": self.dominant_coupling,
                "strain_energy": dict(self.strain_energy)}


@dataclass(frozen=True)
class ModalAnalysis:
    """The seven flexible modes of one gear, ascending by frequency.

    ``rigid_frequency_hz`` is the computed frequency of the rigid-body mode,
    zero up to rounding; it is checked and left out of ``modes``.
    """

    gear: int
    rigid_frequency_hz: float
    modes: tuple[Mode, ...]

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies of the flexible modes (Hz)."""
        return np.array([m.frequency_hz for m in self.modes])

    @property
    def damping_ratios(self) -> np.ndarray:
        """Damping ratios of the flexible modes."""
        return np.array([m.damping_ratio for m in self.modes])

    def to_dict(self) -> list[dict]:
        """The ``modes`` list of results.json."""
        return [m.to_dict() for m in self.modes]


def undamped_modes(driveline: LinearDriveline) -> tuple[np.ndarray, np.ndarray]:
    """Squared natural frequencies and M-orthonormal mode shapes of ``K v = w^2 M v``.

    Parameters
    ----------
    driveline : LinearDriveline
        The gear's linear detailed chain.

    Returns
    -------
    tuple of numpy.ndarray
        All eight squared frequencies ((rad/s)^2, ascending; the first is the rigid-body mode's, zero up to
        rounding) and the shapes as the columns of an 8 x 8 array.
    """
    w2, v = scipy.linalg.eigh(driveline.stiffness_matrix, driveline.mass_matrix)
    return w2, v


def damped_eigenvalues(driveline: LinearDriveline) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and twist parts of the eigenvectors of the damped chain (no rigid mode).

    Parameters
    ----------
    driveline : LinearDriveline
        The gear's linear detailed chain.

    Returns
    -------
    tuple of numpy.ndarray
        The 14 eigenvalues of the chain in twists and twist rates (rad/s, complex, unsorted) and the
        eigenvectors' 7 twist components as columns.
    """

    a, _, _ = driveline.relative_state_space()
    s, vec = np.linalg.eig(a)
    return s, vec[: a.shape[0] // 2]


def modal_analysis(driveline: LinearDriveline) -> ModalAnalysis:
    """Natural frequencies, damping ratios and mode shapes of one gear.

    Damped eigenvalues are matched to undamped modes by the correlation of
    their twist shapes (modal assurance criterion), not by sorting, so a
    strongly damped mode cannot swap places with its neighbour.

    Parameters
    ----------
    driveline : LinearDriveline
        The gear's linear detailed chain (:func:`ajcli.driveline.linear_driveline`).

    Returns
    -------
    ModalAnalysis
        The seven flexible modes, ascending by frequency: undamped frequency, damping ratio of the matching
        damped eigenvalue, shape reflected to the ICE shaft, dominant coupling.

    Raises

    ------
    DesignError
        If the rigid-body mode is not at zero frequency (a chain that is not free).
    """
    w2, v = undamped_modes(driveline)
    scale = max(abs(w2[-1]), 1.0)
    if abs(w2[0]) > 1e-10 * scale or w2[1] <= max(1e3 * abs(w2[0]), 1e-14 * scale):
        raise DesignError(f"gear {driveline.gear}: expected exactly one rigid-body mode, "
                          f"got squared frequencies {w2[:2]}")
    flexible = v[:, 1:]
    twists = driveline.twist_matrix.T @ flexible               # (7 couplings, 7 modes)
    s, vec = damped_eigenvalues(driveline)
    keep = s.imag >= 0
    s, vec = s[keep], vec[:, keep]
    mac = np.abs(twists.T @ vec) ** 2 / (
        np.sum(twists ** 2, axis=0)[:, None] * np.sum(np.abs(vec) ** 2, axis=0)[None, :])
    rows, cols = linear_sum_assignment(-mac)
    zeta = np.empty(flexible.shape[1])
    zeta[rows] = -s[cols].real / np.abs(s[cols])
    # an overdamped mode has two real roots p, q with p q = wn^2; its ratio is -(p + q) / (2 wn) > 1
    wn = np.sqrt(np.maximum(w2[1:], 0.0))
    real = np.abs(s[cols].imag) == 0
    p = np.abs(s[cols].real[real])
    zeta[rows[real]] = 0.5 * (p / wn[rows[real]] + wn[rows[real]] / p)

    factors = driveline.reflection_factors(0)
    n = driveline.inertias.size
    inertia_names = INERTIA_NAMES if n == len(INERTIA_NAMES) else tuple(f"inertia_{i + 1}" for i in range(n))
    coupling_names = COUPLING_NAMES if n == len(INERTIA_NAMES) else tuple(f"coupling_{k + 1}" for k in range(n - 1))
    modes = []
    for i in range(flexible.shape[1]):
        reflected = flexible[:, i] * factors
        reflected = reflected / reflected[np.argmax(np.abs(reflected))]
        energy = driveline.stiffness * twists[:, i] ** 2
        energy = energy / energy.sum()
        modes.append(Mode(
            frequency_hz=float(np.sqrt(w2[i + 1]) / TWO_PI),
            damping_ratio=float(zeta[i]),
            shape={name: float(x) for name, x in zip(inertia_names, reflected)},
            strain_energy={name: float(e) for name, e in zip(coupling_names, energy)},
        ))
    return ModalAnalysis(driveline.gear, float(np.sqrt(max(w2[0], 0.0)) / TWO_PI), tuple(modes))
