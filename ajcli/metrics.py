"""Quality of a load change from a simulated response (docs/method.md section 7).

Definitions (shown in the report too), with a the vehicle acceleration, t0 the
start of the load change, a0 its value at t0, a_f the final value and
da = a_f - a0. a_f is the acceleration of the chain as a rigid body at the end of
the run (torques and road load over the total inertia), which an oscillation that
has not died out yet cannot bias; without it, the mean over the last FINAL_WINDOW.

- overshoot: largest excursion beyond a_f in the direction of da, over |da| (a fraction);
- settling_time: from t0 until |a - a_f| stays within 5 % of |da| (s); None, with
  settled False, when the response is not inside that band for at least the last
  SETTLED_HOLD of the run (it may settle later: the run was too short to tell);
- settled: whether it did;
- response_time: from t0 until a first reaches a0 + 0.9 da (s);
- peak_jerk: max |da/dt| after t0 (m/s^3);
- oscillation: peak-to-peak of y = omega_em / i_g - omega_wheel from the start of
  the window to the end of the run (rad/s). The window is one per gear and scenario,
  the same for every strategy: from t0 plus the longest transition any strategy
  plans in that gear (simulation.window_start);
- stable: the response settles. A response is unstable when it grew past
  DIVERGED before it overflowed, or when the half-wave swings of y in the window (a slow drift or a slow
  exponential tail does not change them) do not decay at least at MIN_DECAY_RATE and are
  not negligible against the transient (a growing or sustained oscillation, e.g.
  a limit cycle), or when the EM torque still hits its limit in the last third
  of the window (a limit cycle held by saturation). Metrics of an unstable
  response are None. A response that stops being finite without growing first
  is a numerical failure (DesignError), never a verdict.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from .errors import DesignError

__all__ = ["FINAL_WINDOW", "SETTLING_BAND", "RESPONSE_LEVEL", "NEGLIGIBLE", "MIN_DECAY_RATE", "HALF_DECAY",
           "METRIC_NAMES", "METRIC_DEFINITIONS", "LoadChangeMetrics", "TURN_FRACTION", "turning_points",
           "decay_rate", "is_settling", "DIVERGED", "load_change_metrics", "settling_time"]

FINAL_WINDOW = 0.1        # s
SETTLING_BAND = 0.05
#: A response is settled when it is inside the band for at least this long before the run ends (s).
SETTLED_HOLD = 0.1
RESPONSE_LEVEL = 0.9
#: Peaks below this fraction of the transient are ripple (numerics, friction stick-slip), not oscillation.
NEGLIGIBLE = 1e-3
#: Peaks must decay at least this fast (1/s) to count as decaying.
MIN_DECAY_RATE = 0.02
#: With too few half-waves for a fit, the second half must stay below this part of the first.
HALF_DECAY = 0.98

METRIC_NAMES = ("stable", "overshoot", "settling_time", "settled", "response_time", "peak_jerk", "oscillation")

#: What each metric means, for reports (a is the vehicle acceleration, t0 the load change).
METRIC_DEFINITIONS = {
    "stable": "The response settles: the half-wave swings of y after the transition decay (a slow "
              "drift does not count) and the EM is not held at its torque limit. Otherwise the other "
              "metrics are not given.",
    "overshoot": "Largest excursion of a beyond its final value, in the direction of the change, "
                 "over the size of the change |a_final - a(t0)|; a_final is the rigid-body "
                 "acceleration at the end of the run.",
    "settling_time": "Time from t0 until a stays within 5 % of the change around a_final; not given "
                     "(not settled) when a is not inside that band for at least the last 0.1 s of the run.",
    "settled": "Whether a entered the 5 % band and stayed in it before the run ended.",
    "response_time": "Time from t0 until a first covers 90 % of the change.",
    "peak_jerk": "Largest |da/dt| after t0 (m/s^3).",
    "oscillation": "Peak-to-peak of y = omega_em / i_g - omega_wheel from t0 plus the longest transition "
                   "any strategy plans in this gear to the end of the run (rad/s): one window per gear and "
                   "scenario, the same for every strategy.",
}


@dataclass(frozen=True)
class LoadChangeMetrics:
    """The metrics of one response; None where the response is unstable.

    ``settling_time`` is also None, with ``settled`` False, for a stable response
    that did not settle before the run ended.
    """

    stable: bool
    overshoot: float | None = None
    settling_time: float | None = None
    response_time: float | None = None
    peak_jerk: float | None = None
    oscillation: float | None = None
    settled: bool = False
    #: Through the lash (reversal.py); None when no lash is crossed, whatever the stability.
    impact_speed: float | None = None
    lash_crossings: int | None = None
    gap_time: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _detrended(y: np.ndarray) -> np.ndarray:
    """``y`` less its straight-line trend (a slow drift is not an oscillation).

    The least-squares line through (k, y_k), k = 0..n-1, in closed form about the means:
    slope = sum (k - k_mean) (y - y_mean) / sum (k - k_mean)^2, the latter n (n^2 - 1) / 12.
    """
    n = y.size
    centred_k = np.arange(n) - 0.5 * (n - 1)
    centred_y = y - np.mean(y)
    if n < 2:
        return centred_y
    slope = float(centred_k @ centred_y) / (n * (n * n - 1.0) / 12.0)
    return centred_y - slope * centred_k


#: Turning points closer than this fraction of the window's range are wiggles (a lash
#: crossing, friction), not half-waves of the oscillation.
TURN_FRACTION = 0.05


def turning_points(y: np.ndarray, threshold: float) -> np.ndarray:
    """Indices of the alternating extrema of ``y`` that retrace by more than ``threshold``."""
    return _turning_points(np.ascontiguousarray(y, dtype=float), float(threshold))


@njit(cache=True)
def _turning_points(y: np.ndarray, threshold: float) -> np.ndarray:
    """:func:`turning_points`, compiled: a sample-by-sample scan (the metrics' inner loop)."""
    points = np.empty(y.size, dtype=np.int64)
    count, extreme, rising = 0, 0, -1          # rising: -1 not yet known, 0 falling, 1 rising
    for i in range(1, y.size):
        if rising == -1:
            if abs(y[i] - y[0]) > threshold:
                rising = 1 if y[i] > y[0] else 0
                points[count] = 0
                count += 1
                extreme = i
            continue
        if (y[i] > y[extreme]) == (rising == 1) and y[i] != y[extreme]:
            extreme = i
        elif abs(y[i] - y[extreme]) > threshold:
            points[count] = extreme
            count += 1
            rising, extreme = 1 - rising, i
    return points[1:max(count, 1)].copy()      # the start and the unfinished last swing are no turns


def decay_rate(t: np.ndarray, y: np.ndarray, floor: float = 0.0) -> float | None:
    """Exponential rate (1/s) of the oscillation in ``y``; None with fewer than 4 whole half-waves.

    Negative: the oscillation decays. The amplitude of each half-wave is half the
    swing between consecutive turning points, which a slow drift or tail does not
    change; the rate is a least-squares line through their logarithms, so that
    even two periods of a slow mode are judged. Turning points must retrace by
    more than ``floor`` and TURN_FRACTION of the range of the window's later two thirds.
    """
    if y.size < 4:
        return None
    # the range of the later two thirds: the tail of the transient at the window's start must not
    # raise the bar above the oscillation that follows it
    threshold = max(floor, TURN_FRACTION * float(np.ptp(y[y.size // 3:])))
    turns = turning_points(y, threshold)
    if turns.size < 5:
        return None
    swing = 0.5 * np.abs(np.diff(y[turns]))
    times = 0.5 * (t[turns[1:]] + t[turns[:-1]])
    if swing.size >= 6:      # judge the later half: a limit cycle after a larger first swing is not decaying
        swing, times = swing[swing.size // 2:], times[times.size // 2:]
    slope, _ = np.polyfit(times, np.log(swing), 1)
    return float(slope)


def is_settling(t: np.ndarray, y: np.ndarray, scale: float | None = None) -> bool:
    """True unless ``y`` (the window after the transition) grows or keeps oscillating.

    ``scale`` is the size of the transient (default: of ``y`` itself); peaks
    below NEGLIGIBLE of it are ripple and do not count.
    """
    if not np.all(np.isfinite(y)):
        return False
    if y.size < 9:
        return True
    if scale is None:
        scale = float(np.max(np.abs(y - y[-1])))
    # the last quarter's swing about its own trend: a trend fitted to the whole window would
    # bend around the transient at its start and leave a residual in a tail that is flat
    tail = np.abs(_detrended(y[-max(y.size // 4, 2):])).max()
    if tail <= NEGLIGIBLE * max(scale, 1e-300):
        return True
    rate = decay_rate(t, y, NEGLIGIBLE * scale)
    if rate is None:                       # too few half-waves to fit: it must not grow from half to half
        half = y.size // 2
        return bool(np.ptp(y[half:]) < HALF_DECAY * np.ptp(y[:half]))
    return rate < -MIN_DECAY_RATE


#: |y| (rad/s) that no driveline reaches: a response that grew past it before overflowing diverged.
DIVERGED = 1e30


def _diverged(y: np.ndarray, acceleration: np.ndarray) -> bool:
    """The response grew without bound before it stopped being finite (an unstable loop overflowing)."""
    finite = np.isfinite(y) & np.isfinite(acceleration)
    first_bad = int(np.argmin(finite))
    seen = np.abs(y[:first_bad])
    return bool(seen.size and seen.max() > DIVERGED)


def _saturated_late(u: np.ndarray, limit: float) -> bool:
    """The actuator is at its limit somewhere in the last third of the window."""
    tail = u[-max(u.size // 3, 1):]
    return bool(np.any(np.abs(tail) >= (1.0 - 1e-9) * limit))


def load_change_metrics(t: np.ndarray, acceleration: np.ndarray, y: np.ndarray, start: float,
                        transition_time: float, final: float | None = None, u_em: np.ndarray | None = None,
                        em_limit: float | None = None) -> LoadChangeMetrics:
    """Metrics of one simulated load change (see the module docstring).

    Parameters
    ----------
    t, acceleration, y : ndarray
        Sample times (s), vehicle acceleration (m/s^2), y (rad/s).
    start, transition_time : float
        The load change starts at ``start``; the oscillation window begins
        ``transition_time`` later.
    final : float, optional
        The final acceleration a_f (see the module docstring).
    u_em, em_limit : ndarray and float, optional
        The EM torque and its limit: an EM still hitting its limit in the last
        third of the window is a limit cycle, not a settling response.
    """
    window = t >= start + transition_time
    if not np.all(np.isfinite(y)) or not np.all(np.isfinite(acceleration)):
        if _diverged(y, acceleration):
            return LoadChangeMetrics(stable=False)
        raise DesignError("the simulated response is not finite although it did not grow before: "
                          "a numerical failure, not a verdict on stability")
    if not np.any(window) or window.sum() < 2:
        raise DesignError(f"no samples after the transition ({start + transition_time:g} s) to judge the "
                          "response on")
    transient = y[t >= start]
    scale = float(np.max(np.abs(transient - transient[-1])))
    if not is_settling(t[window], y[window], scale):
        return LoadChangeMetrics(stable=False)
    if u_em is not None and em_limit is not None and _saturated_late(u_em[window], em_limit):
        return LoadChangeMetrics(stable=False)
    after = t >= start
    ta, a = t[after], acceleration[after]
    a0 = a[0]
    if final is None:
        final = float(np.mean(a[ta >= ta[-1] - FINAL_WINDOW]))
    change = final - a0
    size = abs(change)
    if size == 0:
        return LoadChangeMetrics(True, 0.0, 0.0, 0.0, _peak_rate(a, ta),
                                 float(np.ptp(y[window])), settled=True)
    direction = np.sign(change)
    overshoot = max(float(np.max(direction * (a - final))) / size, 0.0)
    settling = settling_time(ta, a, final, SETTLING_BAND * size)
    reached = np.nonzero(direction * (a - a0) >= RESPONSE_LEVEL * size)[0]
    response = float(ta[reached[0]] - start) if reached.size else None
    jerk = _peak_rate(a, ta)
    return LoadChangeMetrics(True, float(overshoot), None if settling is None else settling - start, response,
                             jerk, float(np.ptp(y[window])), settled=settling is not None)


def _peak_rate(a: np.ndarray, t: np.ndarray) -> float:
    """max |np.gradient(a, t)|: second-order differences on the (possibly uneven) grid, first order at the ends."""
    if a.size < 2:
        return float(np.max(np.abs(np.gradient(a, t))))    # numpy's own error for a single sample
    t = np.ascontiguousarray(t, dtype=float)
    dx = np.diff(t)
    uniform = bool(np.all(dx == dx[0]))          # numpy.gradient then uses its even-grid formula
    return float(_peak_gradient(np.ascontiguousarray(a, dtype=float), t, uniform))


@njit(cache=True)
def _peak_gradient(f: np.ndarray, t: np.ndarray, uniform: bool) -> float:
    """:func:`_peak_rate` compiled, with numpy.gradient's formulas term by term (the same rounding)."""
    n = f.size
    peak = abs((f[1] - f[0]) / (t[1] - t[0]))
    end = abs((f[n - 1] - f[n - 2]) / (t[n - 1] - t[n - 2]))
    peak = end if end > peak or np.isnan(end) else peak
    for i in range(1, n - 1):
        dx1 = t[i] - t[i - 1]
        dx2 = t[i + 1] - t[i]
        if uniform:
            g = abs((f[i + 1] - f[i - 1]) / (2.0 * dx1))
        else:
            w0 = -dx2 / (dx1 * (dx1 + dx2))
            w1 = (dx2 - dx1) / (dx1 * dx2)
            w2 = dx1 / (dx2 * (dx1 + dx2))
            g = abs(w0 * f[i - 1] + w1 * f[i] + w2 * f[i + 1])
        if g > peak or np.isnan(g):
            peak = g
    return peak


def settling_time(t: np.ndarray, a: np.ndarray, final: float, band: float) -> float | None:
    """When ``a`` enters ``final +- band`` for good (s, on the clock of ``t``); None if not before the end.

    "For good" means it stays inside to the end of the record, and the record ends at
    least SETTLED_HOLD after it entered: a response that only just reached the band at
    the end has not been seen to stay there.
    """
    outside = np.nonzero(np.abs(a - final) > band)[0]
    entered = t[0] if not outside.size else (t[outside[-1] + 1] if outside[-1] + 1 < t.size else None)
    if entered is None or t[-1] - entered < SETTLED_HOLD - 1e-12:
        return None
    return float(entered)
