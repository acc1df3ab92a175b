"""Delay, phase and gain margins over every crossover of a SISO loop.

``control.margin()`` reports a single crossover and a phase margin that can be
negative after wrapping; on driveline loops, whose resonances give several gain
crossovers, dividing it by its frequency gives wrong (even negative) delays. Here
every crossover is found (docs/method.md section 3) and

    tau_i = wrap_[0, 2 pi)(pi + arg L(j w_i)) / w_i,   delay margin = min_i tau_i

as MATLAB's ``allmargin`` DelayMargin. Crossovers come from the imaginary-axis
eigenvalues of the Hamiltonian of ``1 - L~ L`` (exact, no grid to miss a narrow
resonance), merged with sign changes on a frequency grid refined around lightly
damped poles, each polished by root finding on ``log |L|``. Discrete loops are
mapped to the imaginary axis by the bilinear transform z = (1 + s) / (1 - s).
:meth:`GainFamily.delay_margin` of a stable continuous loop finds the crossovers
of every gain from the monotone pieces of ``log |L|`` between its stationary
points instead (docs/method.md section 3).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numba import njit
from scipy.optimize import brentq

from .freqresp import TransferFunction

__all__ = ["Crossover", "PhaseCrossover", "DelayMargin", "GainFamily", "gain_crossover_frequencies",
           "phase_crossover_frequencies", "state_space_delay_margin", "delay_margin"]

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class Crossover:
    """A gain crossover |L| = 1.

    Attributes
    ----------
    frequency : float
        rad/s.
    phase_margin_deg : float
        Phase margin in degrees, in (-180, 180].
    delay : float
        The smallest extra delay (s) that puts this crossover on -1.
    """

    frequency: float
    phase_margin_deg: float
    delay: float

    def to_dict(self) -> dict:
        return {"frequency": self.frequency, "phase_margin_deg": self.phase_margin_deg, "delay": self.delay}


@dataclass(frozen=True)
class PhaseCrossover:
    """A phase crossover (L real and negative) and its gain margin 1/|L|."""

    frequency: float
    gain_margin: float

    def to_dict(self) -> dict:
        return {"frequency": self.frequency, "gain_margin": self.gain_margin}


@dataclass(frozen=True)
class DelayMargin:
    """Margins of a loop closed with negative unit feedback.

    Attributes
    ----------
    delay_margin : float
        s; ``inf`` when there is no crossover, ``0`` when the nominal closed
        loop is already unstable.
    frequency : float
        rad/s of the crossover that sets the margin (``nan`` when none).
    samples : int or None
        Discrete loops: the smallest whole number of extra sample delays that
        makes the closed loop unstable (checked by its eigenvalues); None for
        continuous loops or when no delay destabilises.
    closed_loop_stable : bool
        Stability of the nominal closed loop.
    crossovers, phase_crossovers : tuple
        Every gain crossover and every phase crossover, ascending in frequency.
    sample_time : float
        0 for a continuous loop.
    """

    delay_margin: float
    frequency: float
    samples: int | None
    closed_loop_stable: bool
    crossovers: tuple[Crossover, ...] = field(default_factory=tuple)
    phase_crossovers: tuple[PhaseCrossover, ...] = field(default_factory=tuple)
    sample_time: float = 0.0

    @property
    def gain_margin(self) -> float:
        """Smallest gain margin over the phase crossovers (``inf`` when none)."""
        return min((p.gain_margin for p in self.phase_crossovers), default=np.inf)

    def to_dict(self) -> dict:
        return {"delay_margin": self.delay_margin, "frequency": self.frequency, "samples": self.samples,
                "closed_loop_stable": self.closed_loop_stable,
                "crossovers": [c.to_dict() for c in self.crossovers],
                "phase_crossovers": [p.to_dict() for p in self.phase_crossovers]}


@dataclass(frozen=True, eq=False)
class _Loop:
    """A SISO loop in state space with its frequency variable."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: float
    dt: float            # 0 continuous; sample time otherwise (1 for an unspecified one)

    def response(self, w: np.ndarray) -> np.ndarray:
        """L at the frequencies ``w`` (rad/s)."""
        w = np.atleast_1d(np.asarray(w, dtype=float))
        return self._transfer(self._variable(w))

    def value(self, w: float) -> complex:
        """L at one frequency ``w`` (rad/s): the root finders' inner loop."""
        return self._transfer.at(complex(self._variable(w)))

    def _variable(self, w):
        return np.exp(1j * w * self.dt) if self.dt else 1j * w

    @cached_property
    def _transfer(self) -> TransferFunction:
        return TransferFunction(self.a, self.b, self.c, self.d)

    @property
    def nyquist(self) -> float:
        return np.pi / self.dt if self.dt else np.inf


def _as_loop(system) -> _Loop:
    import control  # imported here: python-control costs a second at start-up

    sys = control.ss(system)
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ValueError(f"delay_margin needs a SISO loop, got {sys.noutputs} x {sys.ninputs}")
    dt = sys.dt
    if dt is None or dt == 0 or dt is False:
        dt = 0.0
    elif dt is True:
        dt = 1.0
    return _Loop(np.asarray(sys.A, float), np.asarray(sys.B, float).ravel(),
                 np.asarray(sys.C, float).ravel(), float(np.asarray(sys.D).ravel()[0]), float(dt))


def _closed_loop_stable(loop: _Loop, gain: float = 1.0) -> bool:
    """Stability of ``gain * L`` closed with negative unit feedback."""
    if loop.a.size == 0:
        return True
    if abs(1.0 + gain * loop.d) < 1e-14:
        return False
    acl = loop.a - gain * np.outer(loop.b, loop.c) / (1.0 + gain * loop.d)
    eig = np.linalg.eigvals(acl)
    return bool(np.max(np.abs(eig)) < 1.0) if loop.dt else bool(np.max(eig.real) < 0.0)


def _hamiltonian_candidates(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> np.ndarray:
    """Imaginary-axis zeros of 1 - L(-s) L(s): candidates for |L(j w)| = 1 (w >= 0)."""
    dphi = 1.0 - d * d
    if abs(dphi) < 1e-12 or a.size == 0:
        return np.empty(0)
    n = a.shape[0]
    a_phi = np.zeros((2 * n, 2 * n))              # [[a, 0], [-c c^T, -a^T]], assembled directly
    a_phi[:n, :n] = a
    a_phi[n:, :n] = -np.outer(c, c)
    a_phi[n:, n:] = -a.T
    b_phi = np.concatenate([b, -c * d])
    c_phi = np.concatenate([-d * c, -b])
    h = a_phi - np.outer(b_phi, c_phi) / dphi
    lam = np.linalg.eigvals(h)
    near_axis = np.abs(lam.real) <= 1e-5 * np.maximum(np.abs(lam), 1.0)
    return np.unique(np.abs(lam[near_axis].imag))


def _bilinear_to_continuous(loop: _Loop) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """State space of L(z) with z = (1 + s)/(1 - s), or None when z = -1 is a pole."""
    n = loop.a.shape[0]
    m = np.eye(n) + loop.a
    if np.linalg.cond(m) > 1e10:
        return None
    mi = np.linalg.inv(m)
    ac = mi @ (loop.a - np.eye(n))
    bc = mi @ loop.b
    cc = loop.c @ (np.eye(n) - ac)
    dc = loop.d - loop.c @ bc
    return ac, bc, cc, dc


def _frequency_grid(loop: _Loop) -> np.ndarray:
    """A log grid over the loop's dynamics, refined around every lightly damped pole."""
    if loop.a.size == 0:
        return np.array([1.0])
    poles = np.linalg.eigvals(loop.a)
    if loop.dt:
        nonzero = poles[np.abs(poles) > 1e-12]
        s = np.log(nonzero.astype(complex)) / loop.dt
    else:
        s = poles
    mags = np.abs(s[np.abs(s) > 1e-9])
    lo = (mags.min() if mags.size else 1.0) * 1e-3
    hi = min((mags.max() if mags.size else 1.0) * 1e3, loop.nyquist)
    grid = [np.geomspace(lo, hi, 1000)]
    for p in s:
        wn = abs(p)
        if wn < 1e-9:
            continue
        zeta = max(-p.real / wn, 1e-7)
        if zeta < 0.3:
            grid.append(wn * (1.0 + zeta * np.linspace(-8, 8, 81)))
    if loop.dt:
        grid.append(np.linspace(0.5 * loop.nyquist, loop.nyquist, 500))
    w = np.concatenate(grid)
    w = w[(w > 0) & (w <= loop.nyquist)]
    return np.unique(w)


#: Root finding tolerances of every crossover (scipy.optimize.brentq's xtol and rtol).
XTOL, RTOL = 1e-14, 4 * np.finfo(float).eps
#: brentq's default iteration limit.
MAXITER = 100


def _brentq_of(f: Callable[[float], float]) -> Callable[[float, float], float]:
    """The root of ``f`` in a bracket, by scipy.optimize.brentq."""
    return lambda lo, hi: brentq(f, lo, hi, xtol=XTOL, rtol=RTOL)


def _polish(f, w: np.ndarray, values: np.ndarray, root: Callable[[float, float], float] | None = None
            ) -> list[float]:
    """Roots of ``f`` at every sign change of ``values`` on the grid ``w`` (``root``: f's root finder,
    default brentq)."""
    root = root or _brentq_of(f)
    roots = []
    idx = np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0]
    for i in idx:
        try:
            roots.append(root(w[i], w[i + 1]))
        except ValueError:
            continue
    return roots


def _refine_candidate(f, w0: float, nyquist: float, root: Callable[[float, float], float] | None = None
                      ) -> float | None:
    """A root of ``f`` in a small bracket around a Hamiltonian candidate ``w0``."""
    for rel in (1e-9, 1e-7, 1e-5, 1e-3):
        lo, hi = w0 * (1 - rel), min(w0 * (1 + rel), nyquist)
        flo, fhi = f(lo), f(hi)
        if flo == 0:
            return lo
        if flo * fhi < 0:
            return (root or _brentq_of(f))(lo, hi)
    return None


@njit(cache=True, error_model="numpy")
def _log_gain_error(w, log_gain, pole_re, pole_im, residue_re, residue_im, d):
    """``log_gain + log|L(j w)|`` of a continuous loop in modal form, ``L(s) = sum r_k / (s - p_k) + d``.

    The same arithmetic as ``TransferFunction.at(1j * w)`` (numpy's complex division, the
    pairwise sum of ``ndarray.sum``, tested bit for bit); the logarithm and |.| are the C
    library's, which can differ from numpy's ``log`` in the last bit.
    """
    n = pole_re.size
    q_re = np.empty(n)
    q_im = np.empty(n)
    for k in range(n):                  # r_k / (j w - p_k), numpy's complex division
        b_re = 0.0 - pole_re[k]
        b_im = w - pole_im[k]
        if abs(b_re) >= abs(b_im):
            if b_re == 0.0 and b_im == 0.0:
                q_re[k] = residue_re[k] / abs(b_re)
                q_im[k] = residue_im[k] / abs(b_re)
            else:
                rat = b_im / b_re
                scl = 1.0 / (b_re + b_im * rat)
                q_re[k] = (residue_re[k] + residue_im[k] * rat) * scl
                q_im[k] = (residue_im[k] - residue_re[k] * rat) * scl
        else:
            rat = b_re / b_im
            scl = 1.0 / (b_im + b_re * rat)
            q_re[k] = (residue_re[k] * rat + residue_im[k]) * scl
            q_im[k] = (residue_im[k] * rat - residue_re[k]) * scl
    scalars = 2 * n                     # numpy's pairwise sum of n complex numbers (n <= 64)
    if scalars < 8:
        s_re, s_im = -0.0, -0.0
        for k in range(n):
            s_re += q_re[k]
            s_im += q_im[k]
    else:
        r0, r1, r2, r3 = q_re[0], q_im[0], q_re[1], q_im[1]
        r4, r5, r6, r7 = q_re[2], q_im[2], q_re[3], q_im[3]
        k = 4
        while 2 * k < scalars - scalars % 8:
            r0 += q_re[k]
            r1 += q_im[k]
            r2 += q_re[k + 1]
            r3 += q_im[k + 1]
            r4 += q_re[k + 2]
            r5 += q_im[k + 2]
            r6 += q_re[k + 3]
            r7 += q_im[k + 3]
            k += 4
        s_re = (r0 + r2) + (r4 + r6)
        s_im = (r1 + r3) + (r5 + r7)
        while k < n:
            s_re += q_re[k]
            s_im += q_im[k]
            k += 1
    return log_gain + math.log(math.hypot(s_re + d, s_im))


@njit(cache=True, error_model="numpy")
def _brentq_log_gain_error(xa, xb, xtol, rtol, maxiter, log_gain, pole_re, pole_im, residue_re, residue_im, d):
    """scipy.optimize.brentq (Brent's method as scipy's C brentq runs it, step for step) on
    :func:`_log_gain_error`: ``(root, status)``, status 0 converged, 1 f(xa) and f(xb) of one sign,
    2 not converged in ``maxiter`` iterations, 3 f is NaN."""
    xpre, xcur = xa, xb
    xblk, fblk, spre, scur = 0.0, 0.0, 0.0, 0.0
    fpre = _log_gain_error(xpre, log_gain, pole_re, pole_im, residue_re, residue_im, d)
    if math.isnan(fpre):
        return xpre, 3
    fcur = _log_gain_error(xcur, log_gain, pole_re, pole_im, residue_re, residue_im, d)
    if math.isnan(fcur):
        return xcur, 3
    if fpre == 0.0:
        return xpre, 0
    if fcur == 0.0:
        return xcur, 0
    if (math.copysign(1.0, fpre) < 0.0) == (math.copysign(1.0, fcur) < 0.0):
        return 0.0, 1
    for _ in range(maxiter):
        if fpre != 0.0 and fcur != 0.0 and (math.copysign(1.0, fpre) < 0.0) != (math.copysign(1.0, fcur) < 0.0):
            xblk = xpre
            fblk = fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0.0 or abs(sbis) < delta:
            return xcur, 0
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:            # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:                       # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre = scur             # good short step
                scur = stry
            else:
                spre = sbis             # bisect
                scur = sbis
        else:
            spre = sbis                 # bisect
            scur = sbis
        xpre = xcur
        fpre = fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = _log_gain_error(xcur, log_gain, pole_re, pole_im, residue_re, residue_im, d)
        if math.isnan(fcur):
            return xcur, 3
    return xcur, 2


class _CompiledLogGainError:
    """``w -> log(gain) + log|L0(j w)|`` of a continuous loop L0 in modal form and its root finder, compiled
    (:func:`_log_gain_error`, :func:`_brentq_log_gain_error`): the crossover search's inner loop."""

    def __init__(self, transfer: TransferFunction, log_gain: float):
        poles, residues = transfer.modal
        self.args = (log_gain, np.ascontiguousarray(poles.real), np.ascontiguousarray(poles.imag),
                     np.ascontiguousarray(residues.real), np.ascontiguousarray(residues.imag), transfer.d)

    def __call__(self, w: float) -> float:
        return _log_gain_error(w, *self.args)

    def root(self, lo: float, hi: float) -> float:
        """As brentq(self, lo, hi, xtol=XTOL, rtol=RTOL) would return or raise."""
        x, status = _brentq_log_gain_error(lo, hi, XTOL, RTOL, MAXITER, *self.args)
        if status == 1:
            raise ValueError("f(a) and f(b) must have different signs")
        if status == 3:
            raise ValueError(f"The function value at x={x:.6g} is NaN; solver cannot continue.")
        if status == 2:
            raise RuntimeError(f"Failed to converge after {MAXITER} iterations, value is {x}.")
        return x


#: A root of the stationary-point pencil counts as on the imaginary axis (x = -w^2 real and negative) within this
#: relative imaginary part: generous, since an extra end only splits a monotone piece in two (measured on the
#: bundled gears: at most 2.2e-6 for a stationary point, above 1e-3 for none that is not one).
STATIONARY_TOLERANCE = 1e-3


def _stationary_frequencies(poles: np.ndarray, residues: np.ndarray) -> np.ndarray | None:
    """The w > 0 where ``|L0(j w)|`` is stationary, ascending, for ``L0(s) = sum r_k / (s - p_k)`` with every
    pole in the open left half-plane; None if the eigenproblem gives nothing finite to use.

    ``Phi(s) = L0(s) L0(-s) = sum_k c_k / (s^2 - p_k^2)`` with ``c_k = 2 p_k r_k L0(-p_k)`` (the residues of
    Phi at p_k and -p_k are ``r_k L0(-p_k)`` and its negative), and ``|L0(j w)|^2 = Phi(j w)``. With
    ``x = s^2``: ``dPhi/ds = 2 s dPhi/dx``, so besides w = 0 the stationary points are the roots x = -w^2 of
    ``dPhi/dx = -sum_k c_k / (x - p_k^2)^2``: the zeros of a state space of 2 states per pole (a Jordan
    block at p_k^2), the finite generalized eigenvalues of its (2n + 1) Rosenbrock pencil. Gain-independent:
    computed once per loop instead of a Hamiltonian eigenproblem per gain.
    """
    n = poles.size
    at_mirror = (residues[None, :] / (-poles[:, None] - poles[None, :])).sum(axis=1)     # L0(-p_k)
    weights = 2.0 * poles * residues * at_mirror
    squares = poles * poles
    scale = np.maximum(np.abs(squares), 1e-300)
    pencil = np.zeros((2 * n + 1, 2 * n + 1), dtype=complex)
    k = np.arange(n)
    pencil[2 * k, 2 * k] = squares
    pencil[2 * k + 1, 2 * k + 1] = squares
    pencil[2 * k + 1, 2 * k] = scale
    pencil[2 * k, 2 * n] = 1.0
    pencil[2 * n, 2 * k + 1] = weights / scale
    x = _finite_eigenvalues(pencil)
    return None if x is None or x.size == 0 else _on_negative_axis(x)


def _finite_eigenvalues(pencil: np.ndarray) -> np.ndarray | None:
    """The finite eigenvalues of the pencil (``pencil``, diag(1, ..., 1, 0)): a rational function's roots as
    a (bordered) Rosenbrock pencil; None where the eigenproblem fails or gives a non-finite value."""
    import scipy.linalg

    mass = np.eye(pencil.shape[0])
    mass[-1, -1] = 0.0
    try:
        alpha, beta = scipy.linalg.eig(pencil, mass, right=False, homogeneous_eigvals=True)
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not np.isfinite(alpha).all():
        return None
    finite = np.abs(beta) > 1e-14 * np.abs(alpha)
    return alpha[finite] / beta[finite]


def _on_negative_axis(x: np.ndarray) -> np.ndarray:
    """The frequencies w > 0 (rad/s, ascending, distinct) of the roots x = -w^2 among ``x`` that lie on the
    negative real axis (to STATIONARY_TOLERANCE)."""
    on_axis = (x.real < 0) & (np.abs(x.imag) <= STATIONARY_TOLERANCE * np.abs(x))
    w = np.unique(np.sqrt(-x.real[on_axis]))
    return w[w > 0]


def _merge(values: list[float], rel: float = 1e-7) -> np.ndarray:
    out: list[float] = []
    for v in sorted(values):
        if not out or v > out[-1] * (1 + rel) + 1e-300:
            out.append(v)
    return np.array(out)


class GainFamily:
    """The open loops ``K L0`` (gains K > 0) of one loop ``L0``: delay margins over the gain.

    What does not depend on K is done once: the modal form of L0, the frequency
    grid (set by L0's poles), L0 on that grid and, for a discrete L0, its
    bilinear continuous realisation. Per gain remain the closed loop's
    eigenvalues, the Hamiltonian's (the exact crossover candidates) and the root
    polishing of ``log K + log|L0| = 0``.

    :meth:`delay_margin` of a stable continuous strictly proper L0 in modal form does not need
    the Hamiltonian per gain: the stationary points of ``|L0(j w)|`` (:func:`_stationary_frequencies`,
    once) cut w > 0 into pieces on which ``log|L0|`` is monotone, so each gain's crossovers are one
    root per piece whose ends straddle ``-log K`` (:meth:`_level_crossings`); the same crossovers as
    :meth:`crossover_frequencies` to their root finder's tolerance (tested on every bundled gear).
    """

    #: Continuous loops in modal form search their crossovers with the compiled log|L| and root
    #: finder (:func:`_brentq_log_gain_error`); False: the Python ones (the reference the tests hold it to).
    compiled: bool = True
    #: :meth:`delay_margin` from the monotone pieces of log|L0| where they apply (:meth:`_level_crossings`);
    #: False: from :meth:`crossover_frequencies` at every gain (the reference the tests hold it to).
    gain_independent: bool = True

    def __init__(self, loop: _Loop):
        self.loop = loop
        self.grid = _frequency_grid(loop)
        self.grid_response = loop.response(self.grid)
        self.log_magnitude = np.log(np.abs(self.grid_response))
        self.realisation = (loop.a, loop.b, loop.c, loop.d) if not loop.dt else _bilinear_to_continuous(loop)

    @classmethod
    def of(cls, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float = 0.0, dt: float = 0.0) -> GainFamily:
        """The family of the SISO loop ``(a, b, c, d)`` (``dt`` = 0: continuous)."""
        return cls(_Loop(np.asarray(a, float), np.ravel(b).astype(float), np.ravel(c).astype(float),
                         float(d), float(dt)))

    def closed_loop_stable(self, gain: float) -> bool:
        """Stability of ``gain * L0`` closed with negative unit feedback."""
        return _closed_loop_stable(self.loop, gain)

    def crossover_frequencies(self, gain: float) -> np.ndarray:
        """Every w > 0 (up to Nyquist for discrete loops) with |gain * L0(j w)| = 1."""
        loop, log_gain = self.loop, float(np.log(gain))
        if not loop.dt and loop._transfer.modal is not None and self.compiled:
            f = _CompiledLogGainError(loop._transfer, log_gain)
            root = f.root
        else:
            def f(w: float) -> float:
                return log_gain + float(np.log(abs(loop.value(w))))
            root = None

        candidates: list[float] = []
        if self.realisation is not None:
            a, b, c, d = self.realisation
            nu = _hamiltonian_candidates(a, b, gain * c, gain * d)
            w_h = nu if not loop.dt else 2.0 * np.arctan(nu) / loop.dt
            for w0 in w_h[(w_h > 0) & (w_h < loop.nyquist)]:
                found = _refine_candidate(f, float(w0), loop.nyquist, root)
                if found is not None:
                    candidates.append(found)
        candidates += _polish(f, self.grid, log_gain + self.log_magnitude, root)
        return _merge(candidates)

    def crossovers(self, gain: float) -> tuple[Crossover, ...]:
        """Every gain crossover of ``gain * L0`` with its phase margin and delay."""
        out = []
        for w in self.crossover_frequencies(gain):
            value = gain * self.loop.value(w)
            pm = float(np.degrees(np.angle(-value)))  # arg L + 180 deg, wrapped to (-180, 180]
            out.append(Crossover(float(w), pm, _delay_of(value, w)))
        return tuple(out)

    def delay_margin(self, gain: float) -> float:
        """Delay margin (s) of ``gain * L0``: 0 when its closed loop is unstable, inf without a crossover.

        The same number as ``delay_margin(gain * L0).delay_margin``.
        """
        if not (self._stable(gain) if self.gain_independent else self.closed_loop_stable(gain)):
            return 0.0
        loop = self.loop                        # the delays of crossovers(gain), without the rest of them
        found = self._level_crossings(float(np.log(gain))) if self.gain_independent else None
        if found is None:
            found = self.crossover_frequencies(gain)
        return min((_delay_of(gain * loop.value(w), w) for w in found), default=np.inf)

    @cached_property
    def _pieces(self) -> tuple[np.ndarray, np.ndarray, tuple] | None:
        """``(ends, log|L0(j ends)|, the compiled search's loop arguments)``: 0 and every stationary point of
        ``|L0(j w)|``, between which ``log|L0|`` is monotone (ascending ends), or None where that is not
        established: a discrete, non-modal or not strictly proper loop, a pole not strictly in the left
        half-plane, or the frequency grid showing a turn that no end accounts for."""
        loop = self.loop
        modal = loop._transfer.modal if not loop.dt else None
        if modal is None or not self.compiled or loop.d != 0.0:
            return None
        poles, residues = modal
        if not np.all(poles.real < -1e-9 * np.maximum(np.abs(poles), 1.0)):
            return None
        stationary = _stationary_frequencies(poles, residues)
        if stationary is None:
            return None
        ends = np.concatenate([[0.0], stationary])
        args = _CompiledLogGainError(loop._transfer, 0.0).args[1:]
        values = np.array([_log_gain_error(w, 0.0, *args) for w in ends])
        if not np.isfinite(values[1:]).all() or np.isnan(values[0]) or values[0] == np.inf:
            return None
        # a check on the grid of the crossover search: within a piece no turn of log|L0| beyond rounding
        piece = np.searchsorted(ends, self.grid)          # grid point i lies in (ends[piece[i] - 1], ends[piece[i]]]
        step = np.diff(self.log_magnitude)
        inside = (piece[1:] == piece[:-1]) & (np.abs(step) > 1e-9 * (1.0 + np.abs(self.log_magnitude[1:])))
        rises = np.zeros(ends.size + 1, dtype=bool)
        falls = np.zeros(ends.size + 1, dtype=bool)
        rises[piece[1:][inside & (step > 0)]] = True
        falls[piece[1:][inside & (step < 0)]] = True
        if np.any(rises & falls):
            return None
        return ends, values, args

    @cached_property
    def _critical_gains(self) -> np.ndarray | None:
        """The gains K > 0 at which the closed loop of ``K L0`` can change stability, ascending, or None where
        :attr:`_pieces` does not apply (the same loops) or the search grid shows a phase crossing unaccounted for.

        A closed-loop pole crosses the imaginary axis at s = j w only where ``1 + K L0(j w) = 0``: L0(j w) real
        and negative, K = 1 / |L0(j w)|. ``Im L0(j w) = 0`` (w > 0) where ``L0(s) - L0(-s) = 2 s sum_k r_k /
        (s^2 - p_k^2)`` vanishes: the roots x = -w^2 of ``sum_k r_k / (x - p_k^2)``, the finite eigenvalues of
        an (n + 1) pencil; w = 0 where L0(0) < 0. The poles no gain moves (not controllable or observable) are
        among L0's modal poles, all stable where the pieces apply."""
        if self._pieces is None:
            return None
        poles, residues = self.loop._transfer.modal
        n = poles.size
        pencil = np.zeros((n + 1, n + 1), dtype=complex)
        pencil[np.arange(n), np.arange(n)] = poles * poles
        pencil[:n, n] = 1.0
        pencil[n, :n] = residues
        x = _finite_eigenvalues(pencil)
        if x is None:
            return None
        crossings = _on_negative_axis(x)
        # a check on the crossover search's grid: every sign change of Im L0 next to one of them
        imag = self.grid_response.imag
        for i in np.nonzero(np.sign(imag[:-1]) * np.sign(imag[1:]) < 0)[0]:
            lo, hi = self.grid[i], self.grid[i + 1]
            if not np.any((crossings >= lo * (1 - 1e-6)) & (crossings <= hi * (1 + 1e-6))):
                return None
        values = np.array([self.loop.value(w) for w in crossings] + [self.loop.value(0.0)])
        negative = values[(values.real < 0) & np.isfinite(values.real)]
        return np.unique(1.0 / np.abs(negative))

    def _stable(self, gain: float) -> bool:
        """:meth:`closed_loop_stable`, evaluated once per interval between :attr:`_critical_gains` (within which
        it cannot change) and at the gain itself within 1e-9 relative of one of them."""
        critical = self._critical_gains
        if critical is None:
            return self.closed_loop_stable(gain)
        i = int(np.searchsorted(critical, gain))
        if (i < critical.size and gain >= critical[i] * (1 - 1e-9)) or (i > 0 and gain <= critical[i - 1] * (1 + 1e-9)):
            return self.closed_loop_stable(gain)
        known = self._stable_between
        if i not in known:
            known[i] = self.closed_loop_stable(gain)
        return known[i]

    @cached_property
    def _stable_between(self) -> dict[int, bool]:
        return {}

    def _level_crossings(self, log_gain: float) -> np.ndarray | None:
        """Every w > 0 with ``log_gain + log|L0(j w)| = 0`` from :attr:`_pieces`: one root (Brent's method,
        compiled) in each piece whose ends straddle the level, the last piece bounded by doubling; None
        where the pieces do not apply or a search fails (then :meth:`crossover_frequencies` is used)."""
        pieces = self._pieces
        if pieces is None:
            return None
        ends, values, args = pieces
        level = log_gain + values
        if level[0] == -np.inf and level[1] > 0:        # L0(0) = 0: a finite lower end below the first turn
            lo = ends[1]
            for _ in range(2000):
                lo *= 0.5
                if lo == 0.0:
                    return None
                if log_gain + _log_gain_error(lo, 0.0, *args) < 0:
                    break
            else:
                return None
            ends, level = ends.copy(), level.copy()
            ends[0], level[0] = lo, log_gain + _log_gain_error(lo, 0.0, *args)
        found = [float(w) for w in ends[1:][level[1:] == 0.0]]
        brackets = [(ends[i], ends[i + 1]) for i in np.nonzero(np.sign(level[:-1]) * np.sign(level[1:]) < 0)[0]]
        if level[-1] > 0:                                # above the level after the last turn: |L0| -> 0
            lo = hi = ends[-1]
            for _ in range(2000):
                lo, hi = hi, 2.0 * hi
                if not np.isfinite(hi):
                    return None
                if log_gain + _log_gain_error(hi, 0.0, *args) < 0:
                    break
            else:
                return None
            brackets.append((lo, hi))
        for lo, hi in brackets:
            w, status = _brentq_log_gain_error(lo, hi, XTOL, RTOL, MAXITER, log_gain, *args)
            if status != 0:
                return None
            found.append(w)
        return _merge(found)

    def phase_crossover_frequencies(self) -> np.ndarray:
        """Every w > 0 where L0 is real and negative (the same for every gain K > 0)."""
        loop = self.loop

        def f(w: float) -> float:
            return loop.value(w).imag

        roots = _polish(f, self.grid, self.grid_response.imag)
        return _merge([w for w in roots if loop.value(w).real < 0])


def gain_crossover_frequencies(loop: _Loop) -> np.ndarray:
    """Every w > 0 (up to Nyquist for discrete loops) with |L(j w)| = 1."""
    return GainFamily(loop).crossover_frequencies(1.0)


def phase_crossover_frequencies(loop: _Loop) -> np.ndarray:
    """Every w > 0 where L is real and negative."""
    return GainFamily(loop).phase_crossover_frequencies()


def _delay_of(value: complex, w: float) -> float:
    return float(np.mod(np.pi + np.angle(value), TWO_PI) / w)


def _smallest_unstable_samples(loop: _Loop, tau: float, limit: int = 100000) -> int | None:
    """The smallest n >= 1 with the loop closed through z^-n unstable."""
    n0 = max(1, int(np.ceil(tau / loop.dt - 1e-9)))
    cap = min(limit, n0 + 2000)
    for n in range(n0, cap + 1):
        if not _closed_loop_stable(_with_sample_delay(loop, n)):
            return n
    return None


def _with_sample_delay(loop: _Loop, n: int) -> _Loop:
    """The loop followed by z^-n (n delay states on its output)."""
    nx = loop.a.shape[0]
    a = np.zeros((nx + n, nx + n))
    a[:nx, :nx] = loop.a
    a[nx, :nx] = loop.c
    for i in range(1, n):
        a[nx + i, nx + i - 1] = 1.0
    b = np.concatenate([loop.b, [loop.d], np.zeros(n - 1)])
    c = np.zeros(nx + n)
    c[-1] = 1.0
    return _Loop(a, b, c, 0.0, loop.dt)


def state_space_delay_margin(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float = 0.0,
                             dt: float = 0.0) -> DelayMargin:
    """:func:`delay_margin` of the SISO loop ``(a, b, c, d)`` (``dt`` = 0: continuous).

    Parameters
    ----------
    a, b, c : numpy.ndarray
        The open loop's state matrix (n x n), input column and output row (n values each).
    d : float
        Its feed-through.
    dt : float
        0: continuous; else the sample time (s) of a discrete loop.

    Returns
    -------
    DelayMargin
        As :func:`delay_margin`, without python-control.
    """

    return _margins(_Loop(np.asarray(a, float), np.ravel(b).astype(float), np.ravel(c).astype(float),
                          float(d), float(dt)))


def delay_margin(system) -> DelayMargin:
    """Delay margin of a SISO loop over every gain crossover.

    Parameters
    ----------
    system : control.StateSpace or control.TransferFunction
        The open loop L (negative feedback is implied), continuous or discrete.

    Returns
    -------
    DelayMargin
        ``delay_margin`` (s) is the smallest delay that destabilises the closed
        loop: ``inf`` when |L| never crosses 1, ``0`` when the nominal closed loop
        is unstable. For discrete loops ``samples`` is the whole number of sample
        delays that first destabilises it.

    Examples
    --------
    >>> import control
    >>> from ajcli.margins import delay_margin
    >>> round(delay_margin(control.tf([2], [1, 1])).delay_margin, 4)
    1.2092
    """
    return _margins(_as_loop(system))


def _margins(loop: _Loop) -> DelayMargin:
    family = GainFamily(loop)
    stable = family.closed_loop_stable(1.0)
    crossovers = family.crossovers(1.0)
    phase = tuple(PhaseCrossover(float(w), float(1.0 / abs(loop.value(w))))
                  for w in family.phase_crossover_frequencies())
    if not stable:
        margin, freq = 0.0, np.nan
    elif crossovers:
        best = min(crossovers, key=lambda c: c.delay)
        margin, freq = best.delay, best.frequency
    else:
        margin, freq = np.inf, np.nan
    samples = None
    if loop.dt and stable and np.isfinite(margin):
        samples = _smallest_unstable_samples(loop, margin)
    return DelayMargin(margin, freq, samples, stable, crossovers, phase, loop.dt)
