"""Ride comfort of a load change in the units of the field (ISO 2631-1:1997).

The longitudinal vehicle acceleration is weighted with ISO 2631-1's Wd (the
weighting for x and y at a seated person, Annex A, Table A.2; parameters as in
ISO 8041): band-limiting 2nd-order Butterworth high-pass at f1 = 0.4 Hz and
low-pass at f2 = 100 Hz, acceleration-velocity transition
(1 + s/w3) / (1 + s/(Q4 w4) + s²/w4²) with f3 = f4 = 2 Hz, Q4 = 0.63, no upward
step (f5 = f6 = ∞). From the weighted acceleration a_w(t):

- ``a_w``: its r.m.s. over the load change, from t0 to the end of the run (m/s²);
- ``mtvv``: the maximum transient vibration value, the largest running r.m.s.
  over MTVV_WINDOW = 1 s (linear integration, ISO 2631-1 eq. 2) (m/s²);
- ``vdv``: the vibration dose value (∫ a_w⁴ dt)^(1/4) (m/s^1.75);
- ``residual_mtvv``: the MTVV of the Wd-weighted a - a_final from the end of the
  transition on (filter at rest there): the vibration left once the requested
  change is done. a_w, MTVV and VDV include the requested change itself, which
  no strategy can remove; this one is what the ratings judge.

Besides: ``peak_jerk_filtered``, the largest |da/dt| after a 2nd-order
Butterworth low-pass at JERK_LOWPASS_HZ (the unfiltered jerk is dominated by the
ECU's torque steps, which nobody feels); ``kick``, the first peak of the
acceleration change a - a0 in the direction of the load change (m/s²) and
``response_delay``, the time from t0 until a has covered DELAY_LEVEL of the change.

The filters act on a - a(t0), at rest before t0 (which is their steady state for a
constant acceleration), and are discretised with a first-order hold: exact for
the linearly interpolated samples.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from .discretize import first_order_hold

__all__ = ["WD_PARAMETERS", "MTVV_WINDOW", "JERK_LOWPASS_HZ", "DELAY_LEVEL", "COMFORT_DEFINITIONS",
           "ComfortMetrics", "residual_mtvv", "wd_transfer_function", "wd_weighting", "frequency_weighted",
           "running_rms", "vibration_dose_value", "low_passed", "kick", "response_delay", "comfort_metrics"]

#: ISO 2631-1:1997 Table A.2 / ISO 8041 Table 3.1, weighting Wd (Hz; Q dimensionless).
WD_PARAMETERS = {"f1": 0.4, "f2": 100.0, "f3": 2.0, "f4": 2.0, "Q4": 0.63}
#: Integration time of the running r.m.s. for the MTVV (s), ISO 2631-1 6.3.1.
MTVV_WINDOW = 1.0
#: Corner frequency of the low-pass before the jerk is taken (Hz).
JERK_LOWPASS_HZ = 20.0
#: Share of the acceleration change that ends the response delay.
DELAY_LEVEL = 0.1
#: A turn of a - a0 must retrace this share of the change to be the kick's peak.
KICK_RETRACE = 0.05

#: What each comfort metric means, for reports.
COMFORT_DEFINITIONS = {
    "a_w": "r.m.s. of the ISO 2631-1 Wd-weighted longitudinal acceleration from t0 to the end of the "
           "run (m/s²).",
    "mtvv": f"Maximum transient vibration value: the largest running r.m.s. of the Wd-weighted "
            f"acceleration over {MTVV_WINDOW:g} s (m/s²).",
    "vdv": "Vibration dose value (∫ a_w⁴ dt)^¼ of the Wd-weighted acceleration (m/s^1.75).",
    "residual_mtvv": "MTVV of the Wd-weighted deviation a − a_final from the end of the transition on: the "
                     "vibration left once the requested change is done (m/s²).",
    "peak_jerk_filtered": f"Largest |da/dt| after a 2nd-order Butterworth low-pass at "
                          f"{JERK_LOWPASS_HZ:g} Hz (m/s³).",
    "kick": "First peak of the acceleration change a − a(t0) in the direction of the load change (m/s²).",
    "response_delay": f"Time from t0 until a has covered {100 * DELAY_LEVEL:g} % of the change (s).",
}


@dataclass(frozen=True)
class ComfortMetrics:
    """The comfort figures of one load change (see the module docstring); None where unstable."""

    a_w: float | None = None
    mtvv: float | None = None
    vdv: float | None = None
    residual_mtvv: float | None = None
    peak_jerk_filtered: float | None = None
    kick: float | None = None
    response_delay: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _sections() -> list[tuple[list[float], list[float]]]:
    """The Wd weighting as (numerator, denominator) sections in s: high-pass, low-pass, transition."""
    p = WD_PARAMETERS
    w1, w2, w3, w4 = (2 * math.pi * p[k] for k in ("f1", "f2", "f3", "f4"))
    q = 1 / math.sqrt(2)                           # Butterworth band limits
    return [([1.0, 0.0, 0.0], [1.0, w1 / q, w1 ** 2]),
            ([w2 ** 2], [1.0, w2 / q, w2 ** 2]),
            ([w4 ** 2 / w3, w4 ** 2], [1.0, w4 / p["Q4"], w4 ** 2])]


def wd_transfer_function() -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (descending powers of s) of the Wd weighting H_h H_l H_t."""
    num, den = np.array([1.0]), np.array([1.0])
    for b, a in _sections():
        num, den = np.polymul(num, b), np.polymul(den, a)
    return num, den


def wd_weighting(frequency_hz: np.ndarray | float) -> np.ndarray:
    """|Wd| at ``frequency_hz`` (the factor by which a sine of that frequency is weighted)."""
    num, den = wd_transfer_function()
    s = 2j * math.pi * np.asarray(frequency_hz, dtype=float)
    return np.abs(np.polyval(num, s) / np.polyval(den, s))


def _canonical(num: list[float], den: list[float]) -> tuple[np.ndarray, ...]:
    """Controller canonical form (A, B, C, D) of ``num / den``, ``den`` monic of degree >= ``len(num) - 1``.

    The realisation scipy.signal.tf2ss gives, with the same arithmetic.
    """
    den_ = np.asarray(den, dtype=float)
    num_ = np.concatenate([np.zeros(den_.size - len(num)), np.asarray(num, dtype=float)])
    order = den_.size - 1
    a = np.vstack([-den_[None, 1:], np.eye(order - 1, order)])
    b = np.eye(order, 1)
    c = (num_[1:] - num_[0] * den_[1:])[None, :]
    return a, b, c, np.array([[num_[0]]])


def _series(sections: list[tuple[list[float], list[float]]]) -> tuple[np.ndarray, ...]:
    """A state space of the sections in series (each realised on its own: well conditioned)."""
    a, b, c, d = (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1)))
    for num, den in sections:
        a2, b2, c2, d2 = _canonical(num, den)
        n, m = a.shape[0], a2.shape[0]
        a = np.block([[a, np.zeros((n, m))], [b2 @ c, a2]])
        b = np.vstack([b, b2 @ d])
        c = np.hstack([d2 @ c, c2])
        d = d2 @ d
    return a, b, c, d


def _first_order_hold(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, dt: float
                      ) -> tuple[np.ndarray, ...]:
    """(Ad, Bd, Cd, Dd) of the first-order-hold discretisation, with the output's input term
    moved into the state (scipy.signal.cont2discrete's ``foh``): from E, G0, G1 of
    discretize.first_order_hold, Ad = E, Bd = G0 - G1 + E G1, Dd = D + C G1.
    """
    e, g0, g1 = first_order_hold(a, b, dt)
    return e, g0 - g1 + e @ g1, c, d + c @ g1


@functools.lru_cache(maxsize=16)
def _discretised(sections: tuple[tuple[tuple[float, ...], tuple[float, ...]], ...], dt: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(Ad, Bd, Cd, Dd) of the sections in series at the sample time ``dt``, computed once per process.

    Every load change of a design or a Monte Carlo has the same filters and sample time, so
    the hold's matrix exponential is computed once, not three times per load change.
    """
    ad, bd, cd, dd = _first_order_hold(*_series(list(sections)), dt)
    out = (np.ascontiguousarray(ad), np.ascontiguousarray(bd[:, 0]), np.ascontiguousarray(cd[0]))
    for arr in out:
        arr.flags.writeable = False
    return (*out, float(dd[0, 0]))


def _filtered(sections: list[tuple[list[float], list[float]]], t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The response of the sections in series (at rest) to ``u`` sampled uniformly at ``t``.

    First-order hold: exact for the linearly interpolated input.
    """
    key = tuple((tuple(map(float, num)), tuple(map(float, den))) for num, den in sections)
    ad, bd, cd, dd = _discretised(key, float(t[1] - t[0]))
    return _state_space_response(ad, bd, cd, dd, np.ascontiguousarray(u, dtype=float))


@njit(cache=True)
def _state_space_response(ad: np.ndarray, bd: np.ndarray, cd: np.ndarray, dd: float, u: np.ndarray) -> np.ndarray:
    """y[k] = cd x[k] + dd u[k], x[k+1] = ad x[k] + bd u[k] from rest (compiled: a loop over samples)."""
    n = ad.shape[0]
    x, new = np.zeros(n), np.empty(n)
    out = np.empty(u.size)
    for k in range(u.size):
        y = dd * u[k]
        for i in range(n):
            y += cd[i] * x[i]
        out[k] = y
        for i in range(n):
            v = bd[i] * u[k]
            for j in range(n):
                v += ad[i, j] * x[j]
            new[i] = v
        x[:] = new
    return out


def _uniform(t: np.ndarray) -> None:
    """ValueError unless ``t`` has two or more samples and every step within 1e-6 relative of the first (what
    ``np.allclose(steps, steps[0], rtol=1e-6, atol=0)`` decides for finite steps, in a fifth of its time)."""
    if t.size < 2:
        raise ValueError("comfort metrics need at least two uniformly spaced samples")
    steps = np.diff(t)
    first = steps[0]
    if not (math.isfinite(first) and bool(np.all(np.abs(steps - first) <= 1e-6 * abs(first)))):
        raise ValueError("comfort metrics need at least two uniformly spaced samples")


def frequency_weighted(t: np.ndarray, acceleration: np.ndarray, checked: bool = False) -> np.ndarray:
    """Wd-weighted acceleration of uniformly sampled ``acceleration`` (filter at rest at t[0]).

    ``checked``: the caller has already checked that ``t`` is uniform (here and below).
    """
    if not checked:
        _uniform(t)
    return _filtered(_sections(), t, acceleration)


def running_rms(t: np.ndarray, x: np.ndarray, window: float = MTVV_WINDOW, checked: bool = False) -> np.ndarray:
    """sqrt(1/window ∫_{t-window}^{t} x² dt) at each sample from t[0] + window on (trapezoids).

    A record shorter than ``window`` gives its r.m.s. over the whole record.
    """
    if not checked:
        _uniform(t)
    dt = float(t[1] - t[0])
    energy = np.concatenate(([0.0], np.cumsum(0.5 * (x[1:] ** 2 + x[:-1] ** 2) * dt)))
    n = int(round(window / dt))
    if n >= x.size:
        return np.array([math.sqrt(energy[-1] / (t[-1] - t[0]))])
    return np.sqrt(np.maximum(energy[n:] - energy[:-n], 0.0) / (n * dt))


def vibration_dose_value(t: np.ndarray, x: np.ndarray) -> float:
    """(∫ x⁴ dt)^(1/4) over the record (trapezoids), m/s^1.75 for x in m/s²."""
    return float(np.trapezoid(np.square(np.square(x)), t) ** 0.25)     # x**4 is numpy's pow: 60 x longer


def low_passed(t: np.ndarray, x: np.ndarray, corner_hz: float = JERK_LOWPASS_HZ, checked: bool = False
               ) -> np.ndarray:
    """``x`` through a 2nd-order Butterworth low-pass at ``corner_hz``, at rest at x[0]."""
    if not checked:
        _uniform(t)
    w = 2 * math.pi * corner_hz
    return x[0] + _filtered([([w ** 2], [1.0, math.sqrt(2) * w, w ** 2])], t, x - x[0])


def kick(change: np.ndarray, direction: float, retrace: float) -> float:
    """The first peak of ``direction * change`` that falls back by more than ``retrace``; else its maximum."""
    along = np.ascontiguousarray(direction * change, dtype=float)
    return float(along[_first_peak(along, float(retrace))])


@njit(cache=True)
def _first_peak(along: np.ndarray, retrace: float) -> int:
    """Index of :func:`kick`'s peak (compiled: a scan over the samples that stops at the first retrace)."""
    peak = 0
    for i in range(1, along.size):
        if along[i] > along[peak]:
            peak = i
        elif along[peak] - along[i] > retrace:
            break
    return peak


def response_delay(t: np.ndarray, change: np.ndarray, size: float, level: float = DELAY_LEVEL) -> float | None:
    """Time from t[0] until |change| first reaches ``level * size``; None if it never does."""
    reached = np.nonzero(np.abs(change) >= level * size)[0]
    return float(t[reached[0]] - t[0]) if reached.size else None


def residual_mtvv(t: np.ndarray, acceleration: np.ndarray, final: float, checked: bool = False) -> float:
    """MTVV of the Wd-weighted ``acceleration - final`` (the filter at rest at t[0])."""
    if not checked:
        _uniform(t)
    return float(np.max(running_rms(t, frequency_weighted(t, acceleration - final, True), checked=True)))


def comfort_metrics(t: np.ndarray, acceleration: np.ndarray, start: float, final: float,
                    transition_end: float | None = None, stable: bool = True) -> ComfortMetrics:
    """The comfort figures of one load change starting at ``start`` (see the module docstring).

    Parameters
    ----------
    t, acceleration : ndarray
        Uniform sample times (s) and the vehicle acceleration (m/s²).
    start : float
        Time of the load change t0 (s).
    final : float
        The final acceleration (m/s²), which sets the direction and size of the change.
    transition_end : float, optional
        Where the residual vibration is taken from (s); default: ``start``.
    stable : bool
        An unstable response has no comfort figures.

    Returns
    -------
    ComfortMetrics
        a_w, MTVV, VDV, residual MTVV, the filtered peak jerk, the kick and the response delay; every
        figure None for an unstable or non-finite response.
    """

    if not stable or not np.all(np.isfinite(acceleration)):
        return ComfortMetrics()
    after = t >= start
    ta, a = t[after], acceleration[after]
    _uniform(ta)                                   # once per record, not in every filter below
    change = a - a[0]
    weighted = frequency_weighted(ta, change, checked=True)
    duration = float(ta[-1] - ta[0])
    a_w = math.sqrt(float(np.trapezoid(weighted ** 2, ta)) / duration)
    late = t >= (start if transition_end is None else transition_end)
    residual = residual_mtvv(t[late], acceleration[late], final) if np.count_nonzero(late) >= 2 else 0.0
    jerk = np.gradient(low_passed(ta, a, checked=True), ta)
    size = abs(final - a[0])
    direction = 1.0 if final >= a[0] else -1.0
    return ComfortMetrics(a_w=a_w, mtvv=float(np.max(running_rms(ta, weighted, checked=True))),
                          vdv=vibration_dose_value(ta, weighted), residual_mtvv=residual,
                          peak_jerk_filtered=float(np.max(np.abs(jerk))),
                          kick=kick(change, direction, KICK_RETRACE * size) if size > 0 else 0.0,
                          response_delay=response_delay(ta, change, size) if size > 0 else 0.0)
