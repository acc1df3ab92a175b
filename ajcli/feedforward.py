"""Flatness-based feedforward on the ICE (docs/method.md section 4, paper eq. 8/9).

For a controllable single-input pair (A, b) of order n, the flat output is
``z = lambda^T x`` with ``lambda^T = e_n^T P^-1`` (P the controllability matrix),
so that ``lambda^T A^k b = 0`` for k < n-1 and ``beta = lambda^T A^(n-1) b``.
A trajectory of z with n-1 vanishing derivatives at both ends gives the input
``u = (z^(n) - lambda^T A^n x_ref) / beta`` and the reference state
``x_ref = T^-1 [z, z', ..., z^(n-1)]``. P spans many decades on a driveline, so
everything is computed on a balanced, time-scaled copy of (A, b).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from functools import cached_property
from math import comb

import numpy as np
import scipy.linalg
from numba import njit

from .errors import DesignError
from .reduction import ThreeMassModel

__all__ = ["FlatOutput", "flat_output", "model_flat_output", "paper_flat_output", "transition", "Feedforward", "fit_transition",
           "FeedforwardSignals"]


@dataclass(frozen=True)
class FlatOutput:
    """``z = lam @ x``; ``T`` maps x to [z, z', ...]; ``kappa``, ``beta`` as in docs/method.md section 4."""

    lam: np.ndarray
    beta: float
    T: np.ndarray
    kappa: np.ndarray


def flat_output(a: np.ndarray, b: np.ndarray) -> FlatOutput:
    """The flat output of ``x' = A x + b u``, normalised to ``beta = lambda^T A^(n-1) b = 1``.

    Parameters
    ----------
    a : numpy.ndarray
        The state matrix A (n x n).
    b : numpy.ndarray
        The input column b (n values).

    Returns
    -------
    FlatOutput
        ``lam`` (z = lam @ x), ``beta``, ``T`` (x to z and its derivatives) and ``kappa``
        (docs/method.md section 4).

    Raises
    ------
    DesignError
        If (A, b) is not controllable (numerically).
    """
    a = np.asarray(a, dtype=float)
    b = np.ravel(np.asarray(b, dtype=float))
    n = a.shape[0]
    # balance (diagonal similarity) and scale time so that the powers of A stay O(1)
    a_bal, (scale, _) = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    omega = max(np.max(np.abs(np.linalg.eigvals(a))), 1e-12)
    a_s = a_bal / omega
    b_s = b / scale
    b_s = b_s / np.linalg.norm(b_s)
    p = np.column_stack([np.linalg.matrix_power(a_s, k) @ b_s for k in range(n)])
    if np.linalg.cond(p) > 1e12:
        raise DesignError("the ICE input does not control the three-mass model: no flat output")
    lam_s = np.linalg.solve(p.T, np.eye(n)[-1])
    lam = lam_s / scale                                    # z = lam_s @ (x / scale)
    t = np.vstack([lam @ np.linalg.matrix_power(a, k) for k in range(n)])
    beta = float(lam @ np.linalg.matrix_power(a, n - 1) @ b)
    lam, t = lam / beta, t / beta
    kappa = -np.linalg.solve(t.T, lam @ np.linalg.matrix_power(a, n))
    return FlatOutput(lam, 1.0, t, kappa)


def paper_flat_output(m: ThreeMassModel) -> tuple[np.ndarray, float]:
    """The paper's closed forms (eq. 8/9): ``lambda^T`` and ``beta`` of the three-mass model.

    Parameters
    ----------
    m : ThreeMassModel
        The model whose J, c, d and i_g enter the formulas.

    Returns
    -------
    tuple of (numpy.ndarray, float)
        ``lambda^T`` (4 values) and ``beta``, unnormalised as in the paper.
    """
    lam = np.array([m.J1 * m.d1 ** 2, m.J1 * m.J2 * m.ig * (m.c1 - m.d1 * m.d2 * m.a2), 0.0,
                    -m.J1 * m.J2 * m.d1 * m.ig])
    beta = -m.c1 * m.d1 * m.d2 * m.a2 + m.c2 * m.d1 ** 2 * m.a2 + m.c1 ** 2
    return lam, beta


def transition(tau: np.ndarray, order: int = 4, first: int = 0) -> np.ndarray:
    """The degree-9 step s(tau) and its derivatives first..order, s^(1..4) = 0 at tau = 0 and 1.

    Derivatives are zero outside [0, 1] (the step is flat there).

    ``s = sum_k 630 C(4,k) (-1)^k tau^(5+k) / (5+k)``, i.e. s' = 630 tau^4 (1 - tau)^4,
    clipped outside [0, 1].

    Parameters
    ----------
    tau : numpy.ndarray
        Normalised time (t - start) / duration.
    order : int
        The highest derivative returned.
    first : int
        The lowest derivative returned (0: s itself).

    Returns
    -------
    numpy.ndarray
        Shape (order + 1 - first, len(tau)): s^(first) ... s^(order) with respect to tau.

    Notes
    -----
    Evaluated compiled (``_transition_rows``, about 4 x faster than numpy.polynomial on the
    transition fit's 4,001 points): Horner's scheme in numpy's polyval's order of operations,
    so the values are :func:`_transition_numpy`'s bit for bit (tested).
    """
    raw = np.asarray(tau, dtype=float)
    if not first <= order < len(_TRANSITION_DERIVATIVES):
        return _transition_numpy(raw, order, first)
    flat = np.ascontiguousarray(raw.reshape(-1))
    out = np.empty((order + 1 - first, flat.size))
    _transition_rows(flat, _TRANSITION_COEFFICIENTS, _TRANSITION_SIZES, order, first, out)
    return out.reshape((order + 1 - first,) + raw.shape)


def _transition_numpy(raw: np.ndarray, order: int, first: int) -> np.ndarray:
    """:func:`transition` with numpy.polynomial (the reference of the compiled evaluation)."""
    tau = np.clip(raw, 0.0, 1.0)
    inside = (raw > 0.0) & (raw < 1.0)
    return np.array([np.where(inside, p(tau), 0.0) if m else p(tau)
                     for m, p in enumerate(_TRANSITION_DERIVATIVES[:order + 1]) if m >= first])


@njit(cache=True, error_model="numpy")
def _transition_rows(raw, coefficients, sizes, order, first, out):
    """out[m - first] = polynomial m at raw clipped to [0, 1], 0 outside (0, 1) for m > 0: numpy's polyval
    (c0 = c[-1] + x * 0, then c0 = c[-i] + c0 * x) point by point, without fused multiply-adds."""
    n = raw.size
    x = np.empty(n)
    for j in range(n):
        r = raw[j]
        x[j] = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)      # np.clip (NaN stays NaN)
    for m in range(first, order + 1):
        row = out[m - first]
        size = sizes[m]
        top = coefficients[m, size - 1]
        for j in range(n):
            row[j] = top + x[j] * 0.0
        for i in range(2, size + 1):
            c = coefficients[m, size - i]
            for j in range(n):
                row[j] = c + row[j] * x[j]
        if m:
            for j in range(n):
                if not (raw[j] > 0.0 and raw[j] < 1.0):
                    row[j] = 0.0


def _transition_polynomials(order: int = 6) -> tuple[np.polynomial.Polynomial, ...]:
    """s(tau) = 630 int_0^tau v^4 (1 - v)^4 dv and its derivatives."""
    coeffs = np.zeros(10)
    for k in range(5):
        coeffs[5 + k] = 630.0 * comb(4, k) * (-1) ** k / (5 + k)
    poly = np.polynomial.Polynomial(coeffs)
    return tuple(poly.deriv(m) if m else poly for m in range(order + 1))


_TRANSITION_DERIVATIVES = _transition_polynomials()
# their coefficients for the compiled evaluation (the default domain and window: numpy maps tau to itself)
_TRANSITION_SIZES = np.array([p.coef.size for p in _TRANSITION_DERIVATIVES], dtype=np.int64)
_TRANSITION_COEFFICIENTS = np.zeros((len(_TRANSITION_DERIVATIVES), int(_TRANSITION_SIZES.max())))
for _m, _p in enumerate(_TRANSITION_DERIVATIVES):
    _TRANSITION_COEFFICIENTS[_m, :_p.coef.size] = _p.coef
del _m, _p


@dataclass(frozen=True)
class Feedforward:
    """Flat transition of the ICE torque from ``u0`` to ``u1``.

    Parameters
    ----------
    model : ThreeMassModel
    u0, u1 : float
        ICE torque before and after the load change (N m).
    start, duration : float
        When the transition starts and how long it takes (s).
    """

    model: ThreeMassModel
    u0: float
    u1: float
    start: float
    duration: float

    @cached_property
    def flat(self) -> FlatOutput:
        """The flat output of the model's ICE input (computed once per model and process)."""
        return model_flat_output(self.model)

    def flat_trajectory(self, t: np.ndarray, order: int = 4, first: int = 0) -> np.ndarray:
        """z_ref and its derivatives first..order at the times ``t``, shape (order + 1 - first, len(t))."""
        z0, z1 = _flat_level(self.model, self.u0), _flat_level(self.model, self.u1)
        s = transition((np.asarray(t, dtype=float) - self.start) / self.duration, order, first)
        scale = (z1 - z0) / self.duration ** np.arange(order + 1)
        out = s * scale[first:, None]
        if first == 0:
            out[0] += z0
        return out

    def evaluate(self, t: np.ndarray) -> FeedforwardSignals:
        """u_FW(t), the reference state x_ref(t) and the feedback reference r(t) = C x_ref(t)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        flat = self.flat
        zeta = self.flat_trajectory(t)
        x_ref = np.linalg.solve(flat.T, zeta[:4]).T          # (len(t), 4)
        u = (zeta[4] + flat.kappa @ zeta[:4]) / flat.beta
        r = x_ref @ self.model.C[0]
        return FeedforwardSignals(t, u, x_ref, r)


    def max_rate(self, points: int = 4001) -> float:
        """Largest |du_FW/dt| over the transition (N m/s)."""
        t = self.start + self.duration * np.linspace(0.0, 1.0, points)
        zeta = self.flat_trajectory(t, order=5, first=1)               # z' .. z^(5): z itself is not needed
        rate = (zeta[4] + self.flat.kappa @ zeta[:4]) / self.flat.beta
        return float(np.max(np.abs(rate)))

    def interval_means(self, t0: np.ndarray, length: float) -> np.ndarray:
        """u_FW averaged over each ``[t0, t0 + length]`` (Simpson): the best held value for a ZOH."""
        t0 = np.asarray(t0, dtype=float)
        u = [self.evaluate(t0 + f * length).u_ice for f in (0.0, 0.5, 1.0)]
        return (u[0] + 4.0 * u[1] + u[2]) / 6.0


def fit_transition(model: ThreeMassModel, u0: float, u1: float, start: float, duration: float,
                   rate_limit: float | None) -> Feedforward:
    """The feedforward with the shortest transition, at least ``duration``, within ``rate_limit``.

    A flat trajectory that the ICE cannot follow would be distorted by its rate
    limit and leave oscillation behind, so the transition is lengthened instead.

    Parameters
    ----------
    model : ThreeMassModel
        The gear's identified three-mass model.
    u0, u1 : float
        ICE torque before and after the load change (N m).
    start : float
        When the transition starts (s).
    duration : float
        The shortest transition (s, the file's ``transition_time``).
    rate_limit : float or None
        The ICE torque's largest rate (N m/s); None: unlimited.

    Returns
    -------
    Feedforward
        The transition of ``duration``, or lengthened (bisected to 1e-4 relative) until its largest ICE
        torque rate is within ``rate_limit``.
    """

    ff = Feedforward(model, u0, u1, start, duration)
    if rate_limit is None or ff.max_rate() <= rate_limit:
        return ff
    lo, hi = duration, duration
    while Feedforward(model, u0, u1, start, hi).max_rate() > rate_limit:
        lo, hi = hi, hi * 1.5
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if Feedforward(model, u0, u1, start, mid).max_rate() > rate_limit:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-4 * hi:
            break
    return Feedforward(model, u0, u1, start, hi)


@functools.lru_cache(maxsize=1024)
def _flat_level(model: ThreeMassModel, u: float) -> float:
    """z of ``model``'s equilibrium at ICE torque ``u`` (every duration the transition's fit tries shares it)."""
    return model_flat_output(model).lam @ model.equilibrium(u)


@functools.lru_cache(maxsize=256)
def model_flat_output(model: ThreeMassModel) -> FlatOutput:
    """:func:`flat_output` of ``model``'s ICE input, shared by its feedforwards (the transition's fit
    tries several durations); keyed by value, read-only."""
    flat = flat_output(model.A, model.B[:, 0])
    for array in (flat.lam, flat.T, flat.kappa):
        array.flags.writeable = False
    return flat


@dataclass(frozen=True)
class FeedforwardSignals:
    """Sampled feedforward: times, u_FW, x_ref (rows), r."""

    t: np.ndarray
    u_ice: np.ndarray
    x_ref: np.ndarray
    r: np.ndarray
