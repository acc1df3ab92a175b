"""Zero-order-hold discretisation with exact fractional dead times (modified z-transform).

An input delayed by ``tau = (n + mu) T`` switches inside each sample interval at
``mu T``: over ``[kT, (k+1)T]`` it is ``u[k-n-1]`` before the switching instant and
``u[k-n]`` after it. Two input matrices carry the two parts, so no dead time is
ever rounded to whole samples (docs/method.md section 5).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numba import njit

__all__ = ["PROPAGATE_CACHE", "propagate", "first_order_hold", "split_input", "DelayedInput", "whole_and_fraction", "delayed_input",
           "p_loop_closed", "spectral_radius", "ROOT_ITERATIONS", "MODAL_CONDITION", "SampledPLoop"]


#: Results of :func:`propagate` kept per process: the designs of a sweep share most of theirs
#: (the same gear and sample time, the fractions of their dead times).
PROPAGATE_CACHE = 4096


def propagate(a: np.ndarray, b: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``e^{A t}`` and ``int_0^t e^{A v} dv B`` from one matrix exponential.

    At ``t = T0`` this is the zero-order-hold discretisation ``(Ad, Bd)``. Computed once per
    process for the same values of ``a``, ``b`` and ``t``; the arrays returned are read-only.
    """
    a = np.ascontiguousarray(a, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    return _propagate(a.tobytes(), a.shape, b.tobytes(), b.shape, float(t))


@functools.lru_cache(maxsize=PROPAGATE_CACHE)
def _propagate(a_bytes: bytes, a_shape: tuple, b_bytes: bytes, b_shape: tuple, t: float
               ) -> tuple[np.ndarray, np.ndarray]:
    a = np.frombuffer(a_bytes).reshape(a_shape)
    b = np.frombuffer(b_bytes).reshape(b_shape)
    vector = b.ndim == 1
    b2 = b[:, None] if vector else b
    n, m = b2.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b2
    e = scipy.linalg.expm(aug * t)
    gamma = e[:n, n:]
    out = e[:n, :n], (gamma[:, 0] if vector else gamma)
    for arr in out:
        arr.flags.writeable = False
    return out


def first_order_hold(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x+ = E x + G0 u_n + G1 (u_n+1 - u_n)`` for inputs linear over a step ``h`` (exact).

    ``(E, G0, G1)`` from one matrix exponential of [[A h, B h, 0], [0, 0, I], [0, 0, 0]]
    (Franklin, Powell and Workman, Digital Control of Dynamic Systems, 3rd ed., pp. 204-206).
    """
    n, m = b.shape
    aug = np.zeros((n + 2 * m, n + 2 * m))
    aug[:n, :n], aug[:n, n:n + m], aug[n:n + m, n + m:] = a * h, b * h, np.eye(m)
    big = scipy.linalg.expm(aug)
    return big[:n, :n], big[:n, n:n + m], big[:n, n + m:]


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
    n = math.floor(ratio + 1e-9)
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


#: Iterations of the simultaneous root iteration before the eigenvalue routine takes over.
ROOT_ITERATIONS = 100
#: Largest condition number of Ad's eigenvectors for the modal form of :class:`SampledPLoop`
#: (the residues' relative error is about this times eps; the bundled chains have 3e3-6e3).
MODAL_CONDITION = 1e7


class SampledPLoop:
    """The sampled P loop ``u[k] = -K y[k]`` of one plant with any input delay, by its characteristic roots.

    The closed-loop matrix of :func:`p_loop_closed` (size nx + n + 1 for n whole samples of
    delay) has the characteristic polynomial
    ``p(z) = z^(n+1) det(zI - Ad) + K sum_j (r_j z + s_j) prod_(i != j) (z - lambda_i)``
    with ``lambda`` the eigenvalues of Ad and ``r_j, s_j`` the residues of ``c (zI - Ad)^-1``
    at them times the modal parts of the two input matrices (``after``, ``before``): the
    delay chain is a shift, so its block contributes ``z^(n+1)`` (Schur complement).
    Its roots are found together by the Ehrlich-Aberth iteration (compiled, O(N nx + N^2)
    per sweep of the N roots instead of the O(N^3) of a dense eigenvalue routine), each
    until p is zero to its rounding error. Where Ad has no well-conditioned modal form,
    the iteration does not converge, or the roots' sum is not the closed loop's trace,
    the eigenvalues of the full matrix are used instead. The modal form of Ad is
    computed once per plant and sample time.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, sample_time: float,
                 zoh: tuple[np.ndarray, np.ndarray] | None = None):
        self.a, self.b, self.c = np.asarray(a, float), np.ravel(np.asarray(b, float)), np.ravel(np.asarray(c, float))
        self.sample_time = float(sample_time)
        self.zoh = propagate(self.a, self.b, self.sample_time) if zoh is None else zoh
        ad = self.zoh[0]
        lam, v = np.linalg.eig(ad)
        self.modal = bool(np.all(np.isfinite(lam)) and np.linalg.cond(v) < MODAL_CONDITION)
        self.eigenvalues = lam.astype(complex)
        self.output = (self.c @ v).astype(complex)
        self.inverse = np.linalg.inv(v).astype(complex) if self.modal else np.zeros_like(v, dtype=complex)
        self.trace = float(np.trace(ad))

    def closed(self, dead_time: float, gain: float) -> np.ndarray:
        """:func:`p_loop_closed` of this plant."""
        return p_loop_closed(self.a, self.b, self.c, self.sample_time, dead_time, gain, self.zoh)

    def radius(self, dead_time: float, gain: float) -> float:
        """Spectral radius of :meth:`closed` (within ~1e-13 of the dense eigenvalues')."""
        if not self.modal:
            return spectral_radius(self.closed(dead_time, gain))
        d = delayed_input(self.a, self.b, self.sample_time, dead_time, self.zoh)
        r = self.output * (self.inverse @ d.after)
        s = self.output * (self.inverse @ d.before)
        chain = d.n + 1
        trace = self.trace - (gain * float(self.c @ d.after) if d.n == 0 else 0.0)
        if not np.any(d.before):            # a whole-sample delay: z = 0 is a root, the rest has degree N - 1
            r, s, chain = np.zeros_like(r), r, chain - 1
        lam = self.eigenvalues
        start = np.concatenate([lam * (1.0 + 1e-3) + 1e-3j,
                                np.exp(2j * np.pi * (np.arange(chain) + 0.25) / max(chain, 1))])
        z, converged = _aberth(lam, r, s, float(gain), chain, start, ROOT_ITERATIONS)
        if converged and np.all(np.isfinite(z)) and abs(z.sum().real - trace) <= 1e-9 * (z.size + abs(trace)):
            return float(np.max(np.abs(z)))
        return spectral_radius(self.closed(dead_time, gain))


@njit(cache=True)
def _polynomial(z, lam, r, s, gain, chain):
    """p(z), p'(z) of :class:`SampledPLoop` and a bound of |p|'s rounding error.

    Moduli are taken as |re| + |im| (within sqrt 2 of the modulus, no square root), and
    z^(chain - 1) by repeated squaring.
    """
    nx = lam.size
    pre = np.empty(nx + 1, np.complex128)
    dpre = np.empty(nx + 1, np.complex128)
    pre[0], dpre[0] = 1.0, 0.0
    for i in range(nx):
        f = z - lam[i]
        pre[i + 1] = pre[i] * f
        dpre[i + 1] = dpre[i] * f + pre[i]
    suf, dsuf = 1.0 + 0.0j, 0.0j
    acc, dacc, macc = 0.0j, 0.0j, 0.0
    for j in range(nx - 1, -1, -1):
        pj = pre[j] * suf
        dpj = dpre[j] * suf + pre[j] * dsuf
        w = r[j] * z + s[j]
        term = w * pj
        acc += term
        dacc += r[j] * pj + w * dpj
        macc += abs(term.real) + abs(term.imag)
        f = z - lam[j]
        dsuf = dsuf * f + suf
        suf = suf * f
    power, lower = 1.0 + 0.0j, 0.0j            # z^chain and chain z^(chain - 1)
    if chain > 0:
        below, base, e = 1.0 + 0.0j, z, chain - 1
        while e > 0:
            if e & 1:
                below = below * base
            base = base * base
            e >>= 1
        power, lower = below * z, chain * below
    head = power * pre[nx]
    p = head + gain * acc
    dp = lower * pre[nx] + power * dpre[nx] + gain * dacc
    return p, dp, abs(head.real) + abs(head.imag) + abs(gain) * macc


@njit(cache=True)
def _aberth(lam, r, s, gain, chain, z, iterations):
    """The roots of :class:`SampledPLoop`'s polynomial from the guesses ``z`` (Ehrlich-Aberth, Gauss-Seidel).

    The roots are kept as real and imaginary parts, so that the repulsion sum
    ``sum_j 1 / (z_i - z_j)`` costs one real division per pair.
    """
    n = z.size
    re, im = z.real.copy(), z.imag.copy()
    done = np.zeros(n, np.bool_)
    eps = 2.220446049250313e-16
    moving = n
    for _ in range(iterations):
        moving = 0
        for i in range(n):
            if done[i]:
                continue
            zi = complex(re[i], im[i])
            p, dp, bound = _polynomial(zi, lam, r, s, gain, chain)
            if abs(p.real) + abs(p.imag) <= 16.0 * (lam.size + 2) * eps * bound:
                done[i] = True                 # p(z) is zero to its rounding error
                continue
            ratio = p / dp
            x, y = re[i], im[i]
            sum_re, sum_im = 0.0, 0.0
            for j in range(n):
                if j != i:
                    dx, dy = x - re[j], y - im[j]
                    q = 1.0 / (dx * dx + dy * dy)
                    sum_re += dx * q
                    sum_im -= dy * q
            step = ratio / (1.0 - ratio * complex(sum_re, sum_im))
            new = zi - step
            re[i], im[i] = new.real, new.imag
            if abs(step) <= 16.0 * eps * abs(new):
                done[i] = True
            else:
                moving += 1
        if moving == 0:
            break
    out = np.empty(n, np.complex128)
    for i in range(n):
        out[i] = complex(re[i], im[i])
    return out, moving == 0
