"""Zero-order-hold discretisation with exact fractional dead times (modified z-transform).

An input delayed by ``tau = (n + mu) T`` switches inside each sample interval at
``mu T``: over ``[kT, (k+1)T]`` it is ``u[k-n-1]`` before the switching instant and
``u[k-n]`` after it. Two input matrices carry the two parts, so no dead time is
ever rounded to whole samples (docs/method.md section 5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

__all__ = ["propagate", "split_input", "DelayedInput", "whole_and_fraction", "delayed_input",
           "p_loop_closed", "spectral_radius"]


def propagate(a: np.ndarray, b: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``e^{A t}`` and ``int_0^t e^{A v} dv B`` from one matrix exponential.

    At ``t = T0`` this is the zero-order-hold discretisation ``(Ad, Bd)``.
    """
    b = np.asarray(b, dtype=float)
    vector = b.ndim == 1
    b2 = b[:, None] if vector else b
    n, m = b2.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b2
    e = scipy.linalg.expm(aug * t)
    gamma = e[:n, n:]
    return e[:n, :n], (gamma[:, 0] if vector else gamma)


def split_input(a: np.ndarray, b: np.ndarray, t: float, switch: float) -> tuple[np.ndarray, np.ndarray]:
    """Input matrices of one interval of length ``t`` whose input switches at ``switch``.

    Returns ``(before, after)``: ``x(t) = e^{A t} x(0) + before u_old + after u_new``
    with ``u_old`` on ``[0, switch)`` and ``u_new`` on ``[switch, t)``.
    """
    e_rest, g_rest = propagate(a, b, t - switch)
    _, g_switch = propagate(a, b, switch)
    return e_rest @ g_switch, g_rest


@dataclass(frozen=True)
class DelayedInput:
    """``x[k+1] = Ad x[k] + before u[k-n-1] + after u[k-n]`` for ``tau = (n + mu) T``."""

    n: int
    mu: float
    ad: np.ndarray
    before: np.ndarray
    after: np.ndarray


def whole_and_fraction(tau: float, t: float) -> tuple[int, float]:
    """``tau = (n + mu) t`` with ``0 <= mu < 1``, robust to rounding (9.999999 -> 10)."""
    ratio = tau / t
    n = int(np.floor(ratio + 1e-9))
    mu = ratio - n
    return n, (0.0 if abs(mu) < 1e-9 else float(mu))


def delayed_input(a: np.ndarray, b: np.ndarray, t: float, tau: float,
                  zoh: tuple[np.ndarray, np.ndarray] | None = None) -> DelayedInput:
    """The modified z-transform of the plant ``(a, b)`` with the input delayed by ``tau``.

    ``zoh``: ``propagate(a, b, t)`` if already known (it does not depend on ``tau``).
    """
    n, mu = whole_and_fraction(tau, t)
    ad, bd = propagate(a, b, t) if zoh is None else zoh
    if mu == 0.0:
        return DelayedInput(n, 0.0, ad, np.zeros_like(bd), bd)
    before, after = split_input(a, b, t, mu * t)
    return DelayedInput(n, mu, ad, before, after)


def p_loop_closed(a: np.ndarray, b: np.ndarray, c: np.ndarray, t: float, tau: float,
                  gain: float, zoh: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Closed-loop matrix of sampled P feedback ``u[k] = -gain * y[k]`` with the input delayed by ``tau``.

    State ``[x; u[k-1]; ...; u[k-n-1]]``. Measurement and actuator dead times of
    a SISO loop add up, so ``tau`` is their sum. ``zoh`` as in :func:`delayed_input`.
    """
    d = delayed_input(a, np.ravel(b), t, tau, zoh)
    nx = a.shape[0]
    c = np.ravel(c)
    size = nx + d.n + 1
    phi = np.zeros((size, size))
    feedback = -gain * c                     # u[k] as a row acting on x[k]
    phi[:nx, :nx] = d.ad
    if d.n == 0:
        phi[:nx, :nx] += np.outer(d.after, feedback)
    else:
        phi[:nx, nx + d.n - 1] += d.after
    phi[:nx, nx + d.n] += d.before
    phi[nx, :nx] = feedback
    for i in range(1, d.n + 1):
        phi[nx + i, nx + i - 1] = 1.0
    return phi


def spectral_radius(m: np.ndarray) -> float:
    """Largest eigenvalue magnitude."""
    return float(np.max(np.abs(np.linalg.eigvals(m))))
