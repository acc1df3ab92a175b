"""The three-mass control model (paper eq. 2) and its identification by modal analysis.

docs/method.md section 2: J1 is the ICE, J2 everything between damper and drive shaft
reflected to EM speed, J3 the vehicle at the wheel. c1, c2 (and d1, d2) are chosen
so that the model's two flexible modes have the frequencies (and damping ratios)
of the detailed chain's first two modes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np
from scipy.optimize import least_squares

from .driveline import LinearDriveline
from .freqresp import siso_response
from .errors import DesignError
from .modal import TWO_PI, ModalAnalysis

__all__ = ["FRF_BAND_HZ", "ThreeMassModel", "Identification", "lumped_inertias", "behind_em_stiffness",
           "frequency_response_error", "identify"]

#: Frequency band of the reported frequency-response comparison (Hz).
FRF_BAND_HZ = (0.1, 50.0)
#: Below this damping ratio a mode counts as undamped: its match is absolute, not relative.
ZETA_FLOOR = 1e-4


@dataclass(frozen=True)
class ThreeMassModel:
    """Parameters of the three-mass model; ``A``, ``B``, ``C`` as in docs/method.md section 2.

    State ``x = [dphi1, dphi2, dw1, dw2]``, inputs ``[u_ICE, u_EM]``,
    output ``y = w2 / i_g - w3``.
    """

    J1: float
    J2: float
    J3: float
    c1: float
    d1: float
    c2: float
    d2: float
    ig: float

    @property
    def a1(self) -> float:
        return (self.J1 + self.J2) / (self.J1 * self.J2)

    @property
    def a2(self) -> float:
        return (self.J2 * self.ig ** 2 + self.J3) / (self.J2 * self.J3 * self.ig ** 2)

    @property
    def A(self) -> np.ndarray:
        a1, a2, k = self.a1, self.a2, 1.0 / (self.J2 * self.ig)
        return np.array([
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [-self.c1 * a1, self.c2 * k, -self.d1 * a1, self.d2 * k],
            [self.c1 * k, -self.c2 * a2, self.d1 * k, -self.d2 * a2],
        ])

    @property
    def B(self) -> np.ndarray:
        return np.array([[0.0, 0.0], [0.0, 0.0],
                         [1.0 / self.J1, -1.0 / self.J2], [0.0, 1.0 / (self.J2 * self.ig)]])

    @property
    def C(self) -> np.ndarray:
        return np.array([[0.0, 0.0, 0.0, 1.0]])

    def equilibrium(self, u_ice: float, u_em: float = 0.0) -> np.ndarray:
        """x_eq = -A^-1 B u: the twists and speed differences under constant torques."""
        return -np.linalg.solve(self.A, self.B @ np.array([u_ice, u_em]))

    def undamped_frequencies_hz(self) -> np.ndarray:
        """Closed form: roots of w^4 - w^2 (c1 a1 + c2 a2) + c1 c2 g = 0."""
        s = self.c1 * self.a1 + self.c2 * self.a2
        p = self.c1 * self.c2 * _g(self.J1, self.J2, self.J3, self.ig)
        root = np.sqrt(max(s * s - 4 * p, 0.0))
        return np.sqrt(np.array([(s - root) / 2, (s + root) / 2])) / TWO_PI

    def damping_ratios(self) -> np.ndarray:
        """Damping ratios of the two modes, slower mode first."""
        return _pair_damping(np.linalg.eigvals(self.A))

    def to_dict(self) -> dict:
        """results.json ``three_mass``."""
        return asdict(self)


def _g(j1: float, j2: float, j3: float, ig: float) -> float:
    return (j1 + j2 + j3 / ig ** 2) / (j1 * j2 * j3)


def _pair_damping(eigenvalues: np.ndarray) -> np.ndarray:
    """Damping ratios of the two modes of a 4x4 system, sorted by |s|."""
    s = sorted(eigenvalues, key=abs)
    if all(abs(x.imag) > 0 for x in s):
        upper = sorted([x for x in s if x.imag > 0], key=abs)
        return np.array([-x.real / abs(x) for x in upper])
    # an overdamped mode: report the equivalent ratio of each pair of the sorted roots
    out = []
    for p, q in ((s[0], s[1]), (s[2], s[3])):
        prod = (p * q).real
        out.append(float(-(p + q).real / (2 * np.sqrt(abs(prod)))))
    return np.array(out)


@dataclass(frozen=True)
class Identification:
    """The identified three-mass model of one gear and how well it fits.

    Attributes
    ----------
    model : ThreeMassModel
        c1, c2, d1, d2 matched to the detailed first two modes.
    shortcut : ThreeMassModel
        The paper's model as it stands (section 2.3): J1 = J_ICE, J2 = J_EM,
        J3 = m r_w^2, c1 = c_td, c2 = c_ds, d1 = d_td, d2 = d_ds.
    lumped_shortcut : ThreeMassModel
        The paper's stiffnesses and dampings on this model's lumped inertias
        (J2 everything between damper and drive shaft, J3 with the wheels).
    target_frequencies_hz, target_damping_ratios : tuple of float
        The detailed model's first two modes.
    shortcut_frequency_error, lumped_shortcut_frequency_error : tuple of float
        Relative error of the two frequencies of each (0.05 = 5 %).
    frf_error, shortcut_frf_error : float
        max |G_reduced - G_detailed| / max |G_detailed| of u_EM -> y over
        FRF_BAND_HZ (computed when first read: a sweep never reads them).
    damping_error : float
        Largest relative error of the model's damping ratios against the
        targets (zero up to rounding unless the two cannot both be met); for
        a target below ZETA_FLOOR the error is relative to ZETA_FLOOR.
    """

    model: ThreeMassModel
    shortcut: ThreeMassModel
    target_frequencies_hz: tuple[float, float]
    target_damping_ratios: tuple[float, float]
    shortcut_frequency_error: tuple[float, float]
    damping_error: float
    lumped_shortcut: ThreeMassModel
    lumped_shortcut_frequency_error: tuple[float, float]
    #: The detailed chain the models are compared with (frf_error).
    driveline: LinearDriveline = field(repr=False, compare=False, default=None)

    @cached_property
    def _detailed_response(self) -> tuple[np.ndarray, np.ndarray]:
        """The frequencies s of the comparison and the detailed chain's u_EM -> y there."""
        return _detailed_response(self.driveline)

    @cached_property
    def frf_error(self) -> float:
        return frequency_response_error(self.driveline, self.model, detailed=self._detailed_response)

    @cached_property
    def shortcut_frf_error(self) -> float:
        return frequency_response_error(self.driveline, self.shortcut, detailed=self._detailed_response)

    def to_dict(self) -> dict:
        """The identification's fit figures (results.json ``identification``)."""
        return {
            "target_frequencies_hz": list(self.target_frequencies_hz),
            "target_damping_ratios": list(self.target_damping_ratios),
            "frequencies_hz": self.model.undamped_frequencies_hz().tolist(),
            "damping_ratios": self.model.damping_ratios().tolist(),
            "frf_error": self.frf_error,
            "damping_error": self.damping_error,
            "shortcut": self.shortcut.to_dict(),
            "shortcut_frequencies_hz": self.shortcut.undamped_frequencies_hz().tolist(),
            "shortcut_frequency_error": list(self.shortcut_frequency_error),
            "shortcut_frf_error": self.shortcut_frf_error,
            "lumped_shortcut": self.lumped_shortcut.to_dict(),
            "lumped_shortcut_frequency_error": list(self.lumped_shortcut_frequency_error),
        }


def lumped_inertias(driveline: LinearDriveline) -> tuple[float, float, float]:
    """J1 (ICE), J2 (damper to drive shaft, at EM speed), J3 (vehicle at the wheel).

    Parameters
    ----------
    driveline : LinearDriveline
        The gear's linear detailed chain.

    Returns
    -------
    tuple of float
        J1, J2, J3 (kg m^2): the first inertia, the inner ones reflected to the EM shaft, the last.
    """
    factors = driveline.reflection_factors(shaft=driveline.em_index)  # phi_i * factor_i = EM angle
    j = driveline.inertias
    j2 = float(np.sum(j[1:-1] / factors[1:-1] ** 2))
    return float(j[0]), j2, float(j[-1])


def behind_em_stiffness(driveline: LinearDriveline) -> float:
    """Series stiffness of the couplings from the EM to the wheel, at the wheel.

    Parameters
    ----------
    driveline : LinearDriveline
        The gear's linear detailed chain.

    Returns
    -------
    float
        N m/rad at the wheel: the inverse of the summed compliances, each reflected through the ratios
        behind it.
    """
    r = driveline.ratios
    ratios_after = np.array([np.prod(r[k + 1:]) for k in range(r.size)])
    compliance = 1.0 / (driveline.stiffness * ratios_after ** 2)
    return float(1.0 / np.sum(compliance[driveline.em_index:]))


def _stiffness_pairs(w2: tuple[float, float], j: tuple[float, float, float], ig: float
                     ) -> list[tuple[float, float]]:
    """All positive (c1, c2) that give the squared frequencies ``w2``."""
    j1, j2, j3 = j
    a1 = (j1 + j2) / (j1 * j2)
    a2 = (j2 * ig ** 2 + j3) / (j2 * j3 * ig ** 2)
    g = _g(j1, j2, j3, ig)
    s, p = w2[0] + w2[1], w2[0] * w2[1]
    disc = (s * g) ** 2 - 4 * a2 * g * p * a1
    if disc < 0:
        return []
    roots = [(s * g + sign * np.sqrt(disc)) / (2 * a2 * g) for sign in (1.0, -1.0)]
    pairs = [((s - c2 * a2) / a1, c2) for c2 in roots]
    return [(c1, c2) for c1, c2 in pairs if c1 > 0 and c2 > 0]


def _detailed_response(driveline: LinearDriveline, band_hz: tuple[float, float] = FRF_BAND_HZ,
                       points: int = 600) -> tuple[np.ndarray, np.ndarray]:
    s = 1j * TWO_PI * np.geomspace(*band_hz, points)
    a, b, c = driveline.relative_state_space()
    return s, siso_response(a, b[:, 1], c[0], s)


def frequency_response_error(driveline: LinearDriveline, model: ThreeMassModel,
                             band_hz: tuple[float, float] = FRF_BAND_HZ, points: int = 600,
                             detailed: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """max |G_model - G_detailed| / max |G_detailed| of u_EM -> y over ``band_hz``.

    Parameters
    ----------
    driveline : LinearDriveline
        The gear's linear detailed chain.
    model : ThreeMassModel
        Its three-mass model.
    band_hz : tuple of float
        The frequency band (Hz).
    points : int
        Frequencies in the band (log-spaced).
    detailed : tuple of numpy.ndarray, optional
        The driveline's ``(s, G_detailed)`` for this band, if already known.

    Returns
    -------
    float
        The largest deviation relative to the detailed response's peak.
    """

    s, detailed = _detailed_response(driveline, band_hz, points) if detailed is None else detailed
    reduced = siso_response(model.A, model.B[:, 1], model.C[0], s)
    return float(np.max(np.abs(reduced - detailed)) / np.max(np.abs(detailed)))


def identify(driveline: LinearDriveline, modal: ModalAnalysis, vehicle_inertia: float | None = None
             ) -> Identification:
    """Identify the three-mass model of one gear from its detailed modes.

    Parameters
    ----------
    driveline : LinearDriveline
        The gear's linear detailed chain.
    modal : ModalAnalysis
        Its modes (:func:`ajcli.modal.modal_analysis`): the first two are matched.
    vehicle_inertia : float, optional
        m r_w^2 (kg m^2), the paper's J3 for its shortcut model; default the chain's last inertia.

    Returns
    -------
    Identification
        The three-mass model whose two modes have the detailed first two frequencies and damping ratios,
        the paper's shortcut models and the fit's errors.

    Raises

    ------
    DesignError
        If no three-mass model with these inertias has the two frequencies
        (the mass ratios forbid that frequency ratio).
    """
    j = lumped_inertias(driveline)
    ig = driveline.total_ratio
    targets = modal.frequencies_hz[:2]
    zeta = modal.damping_ratios[:2]
    w2 = tuple((TWO_PI * targets) ** 2)
    pairs = _stiffness_pairs(w2, j, ig)
    if not pairs:
        raise DesignError(
            f"gear {driveline.gear}: no three-mass model with J1={j[0]:.4g}, J2={j[1]:.4g}, "
            f"J3={j[2]:.4g} kg m^2 has modes at {targets[0]:.3f} and {targets[1]:.3f} Hz")
    c_td, d_td = driveline.stiffness[0], driveline.damping[0]
    c_ds, d_ds = driveline.stiffness[-1], driveline.damping[-1]
    c2_ref = behind_em_stiffness(driveline)
    c1, c2 = min(pairs, key=lambda p: abs(np.log(p[0] / c_td)) + abs(np.log(p[1] / c2_ref)))
    d1, d2 = _match_damping(j, ig, c1, c2, zeta, (d_td, d_ds))
    model = ThreeMassModel(*j, c1=c1, d1=d1, c2=c2, d2=d2, ig=ig)
    lumped = ThreeMassModel(*j, c1=c_td, d1=d_td, c2=c_ds, d2=d_ds, ig=ig)
    j3 = float(driveline.inertias[-1]) if vehicle_inertia is None else vehicle_inertia
    shortcut = ThreeMassModel(float(driveline.inertias[0]), float(driveline.inertias[driveline.em_index]), j3,
                              c1=c_td, d1=d_td, c2=c_ds, d2=d_ds, ig=ig)

    def errors(m: ThreeMassModel) -> tuple[float, float]:
        return tuple(map(float, m.undamped_frequencies_hz() / targets - 1.0))
    return Identification(
        model=model, shortcut=shortcut, lumped_shortcut=lumped,
        lumped_shortcut_frequency_error=errors(lumped),
        target_frequencies_hz=tuple(map(float, targets)), target_damping_ratios=tuple(map(float, zeta)),
        shortcut_frequency_error=errors(shortcut), driveline=driveline,
        damping_error=float(np.max(np.abs(model.damping_ratios() - zeta) / np.maximum(zeta, ZETA_FLOOR))),
    )


def _match_damping(j: tuple[float, float, float], ig: float, c1: float, c2: float,
                   zeta: np.ndarray, start: tuple[float, float]) -> tuple[float, float]:
    """d1, d2 that give the two modes the damping ratios ``zeta`` (stiffnesses fixed)."""
    if np.all(zeta <= ZETA_FLOOR * 1e-3):
        return 0.0, 0.0

    damped = zeta > ZETA_FLOOR                    # relative errors, absolute for (nearly) undamped modes
    safe = np.where(damped, zeta, 1.0)

    def residual(log_d: np.ndarray) -> np.ndarray:
        d1, d2 = np.exp(log_d)
        ratios = ThreeMassModel(*j, c1=c1, d1=d1, c2=c2, d2=d2, ig=ig).damping_ratios()
        return np.where(damped, ratios / safe - 1.0, (ratios - zeta) / ZETA_FLOOR)

    x0 = np.log(np.maximum(np.asarray(start, dtype=float), 1e-6))
    sol = least_squares(residual, x0, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    d1, d2 = np.exp(sol.x)
    return float(d1), float(d2)
