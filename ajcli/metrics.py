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
           "decay_rate", "is_settling", "DIVERGED", "load_change_metrics", "load_change_metrics_rows",
           "settling_time"]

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


@njit(cache=True)
def _ptp(y: np.ndarray) -> float:
    """max - min (as numpy.ptp) of a non-empty finite ``y``."""
    low, high = y[0], y[0]
    for v in y:
        if v < low:
            low = v
        elif v > high:
            high = v
    return high - low


@njit(cache=True)
def _line_slope(x: np.ndarray, y: np.ndarray) -> float:
    """Slope of the least-squares line through (x, y), in closed form about the means."""
    x_mean, y_mean = np.sum(x) / x.size, np.sum(y) / y.size
    sxy, sxx = 0.0, 0.0
    for i in range(x.size):
        dx = x[i] - x_mean
        sxy += dx * (y[i] - y_mean)
        sxx += dx * dx
    return sxy / sxx


@njit(cache=True)
def _detrended_peak(y: np.ndarray) -> float:
    """max |y less its straight-line trend| (a slow drift is not an oscillation).

    The least-squares line through (k, y_k), k = 0..n-1, in closed form about the means:
    slope = sum (k - k_mean) (y - y_mean) / sum (k - k_mean)^2, the latter n (n^2 - 1) / 12.
    """
    n = y.size
    mean = np.sum(y) / n
    middle = 0.5 * (n - 1)
    slope = 0.0
    if n >= 2:
        for k in range(n):
            slope += (k - middle) * (y[k] - mean)
        slope /= n * (n * n - 1.0) / 12.0
    peak = 0.0
    for k in range(n):
        peak = max(peak, abs((y[k] - mean) - slope * (k - middle)))
    return peak


@njit(cache=True)
def _decay(t: np.ndarray, y: np.ndarray, floor: float) -> tuple[bool, float]:
    """:func:`decay_rate` compiled: (whether there are enough half-waves, the rate)."""
    if y.size < 4:
        return False, 0.0
    # the range of the later two thirds: the tail of the transient at the window's start must not
    # raise the bar above the oscillation that follows it
    threshold = max(floor, TURN_FRACTION * _ptp(y[y.size // 3:]))
    turns = _turning_points(y, threshold)
    if turns.size < 5:
        return False, 0.0
    count = turns.size - 1
    log_swing, times = np.empty(count), np.empty(count)
    for j in range(count):
        log_swing[j] = np.log(0.5 * abs(y[turns[j + 1]] - y[turns[j]]))
        times[j] = 0.5 * (t[turns[j + 1]] + t[turns[j]])
    first = count // 2 if count >= 6 else 0    # judge the later half: a limit cycle after a larger first swing
    return True, _line_slope(times[first:], log_swing[first:])


def decay_rate(t: np.ndarray, y: np.ndarray, floor: float = 0.0) -> float | None:
    """Exponential rate (1/s) of the oscillation in ``y``; None with fewer than 4 whole half-waves.

    Negative: the oscillation decays. The amplitude of each half-wave is half the
    swing between consecutive turning points, which a slow drift or tail does not
    change; the rate is a least-squares line through their logarithms, so that
    even two periods of a slow mode are judged. Turning points must retrace by
    more than ``floor`` and TURN_FRACTION of the range of the window's later two thirds.
    """
    known, rate = _decay(np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(y, dtype=float), float(floor))
    return float(rate) if known else None


@njit(cache=True)
def _settles(t: np.ndarray, y: np.ndarray, scale: float) -> bool:
    """:func:`is_settling` of a finite ``y`` with its transient's size ``scale``, compiled."""
    if y.size < 9:
        return True
    # the last quarter's swing about its own trend: a trend fitted to the whole window would
    # bend around the transient at its start and leave a residual in a tail that is flat
    if _detrended_peak(y[y.size - max(y.size // 4, 2):]) <= NEGLIGIBLE * max(scale, 1e-300):
        return True
    known, rate = _decay(t, y, NEGLIGIBLE * scale)
    if not known:                          # too few half-waves to fit: it must not grow from half to half
        half = y.size // 2
        return _ptp(y[half:]) < HALF_DECAY * _ptp(y[:half])
    return rate < -MIN_DECAY_RATE


def is_settling(t: np.ndarray, y: np.ndarray, scale: float | None = None) -> bool:
    """True unless ``y`` (the window after the transition) grows or keeps oscillating.

    ``scale`` is the size of the transient (default: of ``y`` itself); peaks
    below NEGLIGIBLE of it are ripple and do not count.
    """
    if not np.all(np.isfinite(y)):
        return False
    y = np.ascontiguousarray(y, dtype=float)
    if scale is None:
        scale = float(np.max(np.abs(y - y[-1]))) if y.size else 0.0
    return bool(_settles(np.ascontiguousarray(t, dtype=float), y, float(scale)))


#: |y| (rad/s) that no driveline reaches: a response that grew past it before overflowing diverged.
DIVERGED = 1e30


def _diverged(y: np.ndarray, acceleration: np.ndarray) -> bool:
    """The response grew without bound before it stopped being finite (an unstable loop overflowing)."""
    finite = np.isfinite(y) & np.isfinite(acceleration)
    first_bad = int(np.argmin(finite))
    seen = np.abs(y[:first_bad])
    return bool(seen.size and seen.max() > DIVERGED)


def load_change_metrics(t: np.ndarray, acceleration: np.ndarray, y: np.ndarray, start: float,
                        transition_time: float, final: float | None = None, u_em: np.ndarray | None = None,
                        em_limit: float | None = None) -> LoadChangeMetrics:
    """Metrics of one simulated load change (see the module docstring).

    Parameters
    ----------
    t, acceleration, y : ndarray
        Sample times (s, increasing), vehicle acceleration (m/s^2), y (rad/s).
    start, transition_time : float
        The load change starts at ``start``; the oscillation window begins
        ``transition_time`` later.
    final : float, optional
        The final acceleration a_f (see the module docstring).
    u_em, em_limit : ndarray and float, optional
        The EM torque and its limit: an EM still hitting its limit in the last
        third of the window is a limit cycle, not a settling response.

    Returns
    -------
    LoadChangeMetrics
        stable, overshoot, settling time (None with ``settled`` False where the run ends first), response
        time, peak jerk and oscillation; every metric but ``stable`` None for an unstable response.
    """
    return load_change_metrics_rows(
t, np.asarray(acceleration)[None], np.asarray(y)[None], start, [transition_time],
                                    None if final is None else [final],
                                    None if u_em is None else np.asarray(u_em)[None], em_limit)[0]


_UNSTABLE, _STABLE, _NO_CHANGE, _NOT_FINITE, _NO_WINDOW = range(5)


def load_change_metrics_rows(t: np.ndarray, acceleration: np.ndarray, y: np.ndarray, start: float,
                             transition_time: np.ndarray, final: np.ndarray | None = None,
                             u_em: np.ndarray | None = None, em_limit: float | None = None
                             ) -> list[LoadChangeMetrics]:
    """:func:`load_change_metrics` of every row of ``acceleration``, ``y`` (and ``u_em``), in one compiled pass.

    ``transition_time`` and ``final`` have one value per row; ``t`` is shared.
    """
    t = np.ascontiguousarray(t, dtype=float)
    acceleration = np.ascontiguousarray(acceleration, dtype=float)
    y = np.ascontiguousarray(y, dtype=float)
    rows = acceleration.shape[0]
    transition_time = np.broadcast_to(np.asarray(transition_time, dtype=float), (rows,))
    after = int(np.searchsorted(t, start, "left"))                  # t >= start, t increasing
    window = np.searchsorted(t, start + transition_time, "left")    # t >= start + transition_time
    if final is None:
        ta = t[after:]
        late = ta >= ta[-1] - FINAL_WINDOW if ta.size else ta > 0.0
        final = np.array([np.mean(a[after:][late]) if late.any() and np.all(np.isfinite(a)) else np.nan
                          for a in acceleration])
    final = np.broadcast_to(np.asarray(final, dtype=float), (rows,))
    check = u_em is not None and em_limit is not None
    u = np.ascontiguousarray(u_em, dtype=float) if check else np.zeros((rows, 1))
    values = np.empty((rows, 5))
    status = _metric_rows(t, acceleration, y, u, after, window, np.ascontiguousarray(final),
                          float(em_limit) if check else np.inf, check, values)
    out = []
    for i in range(rows):
        overshoot, entered, reached, jerk, oscillation = (float(v) for v in values[i])
        if status[i] == _NOT_FINITE:
            if not _diverged(y[i], acceleration[i]):
                raise DesignError("the simulated response is not finite although it did not grow before: "
                                  "a numerical failure, not a verdict on stability")
            out.append(LoadChangeMetrics(stable=False))
        elif status[i] == _NO_WINDOW:
            raise DesignError(f"no samples after the transition ({start + transition_time[i]:g} s) to judge the "
                              "response on")
        elif status[i] == _UNSTABLE:
            out.append(LoadChangeMetrics(stable=False))
        elif status[i] == _NO_CHANGE:
            out.append(LoadChangeMetrics(True, 0.0, 0.0, 0.0, jerk, oscillation, settled=True))
        else:
            settled = not np.isnan(entered)
            out.append(LoadChangeMetrics(True, overshoot, entered - start if settled else None,
                                         None if np.isnan(reached) else reached - start, jerk, oscillation,
                                         settled=settled))
    return out


@njit(cache=True)
def _metric_rows(t, acceleration, y, u_em, after, window, final, em_limit, check_limit, values):
    """The metrics of each row: a status (_STABLE, ...) and, in ``values``, overshoot, the instant the
    band is entered for good and the one 90 % is first reached (NaN: never), peak jerk and oscillation."""
    rows, n = acceleration.shape
    status = np.empty(rows, np.int64)
    values[:] = np.nan
    for i in range(rows):
        a_row, y_row = acceleration[i], y[i]
        finite = True
        for k in range(n):
            if not (np.isfinite(y_row[k]) and np.isfinite(a_row[k])):
                finite = False
                break
        if not finite:
            status[i] = _NOT_FINITE
            continue
        w = window[i]
        if n - w < 2 or n - after < 2:
            status[i] = _NO_WINDOW
            continue
        scale = 0.0                        # the transient's size: max |y - y_end| after the start
        for k in range(after, n):
            scale = max(scale, abs(y_row[k] - y_row[n - 1]))
        if not _settles(t[w:], y_row[w:], scale):
            status[i] = _UNSTABLE
            continue
        if check_limit:                    # the actuator at its limit in the last third of the window
            u = u_em[i, w:]
            level = (1.0 - 1e-9) * em_limit
            held = False
            for k in range(u.size - max(u.size // 3, 1), u.size):
                held = held or abs(u[k]) >= level
            if held:
                status[i] = _UNSTABLE
                continue
        ta, a = t[after:], a_row[after:]
        values[i, 3] = _peak_jerk(a, ta)
        values[i, 4] = _ptp(y_row[w:])
        a0 = a[0]
        change = final[i] - a0
        size = abs(change)
        if size == 0:
            status[i] = _NO_CHANGE
            continue
        direction = np.sign(change)
        peak = -np.inf
        for k in range(a.size):
            peak = max(peak, direction * (a[k] - final[i]))
        overshoot = peak / size
        values[i, 0] = 0.0 if 0.0 > overshoot else overshoot
        values[i, 1] = _entered(ta, a, final[i], SETTLING_BAND * size)
        level = RESPONSE_LEVEL * size
        for k in range(a.size):
            if direction * (a[k] - a0) >= level:
                values[i, 2] = ta[k]
                break
        status[i] = _STABLE
    return status


def _peak_rate(a: np.ndarray, t: np.ndarray) -> float:
    """max |np.gradient(a, t)|: second-order differences on the (possibly uneven) grid, first order at the ends."""
    if a.size < 2:
        return float(np.max(np.abs(np.gradient(a, t))))    # numpy's own error for a single sample
    return float(_peak_jerk(np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(t, dtype=float)))


@njit(cache=True)
def _peak_jerk(f: np.ndarray, t: np.ndarray) -> float:
    """:func:`_peak_rate` compiled, with numpy.gradient's formulas term by term (the same rounding);
    numpy.gradient takes its even-grid formula where every step equals the first."""
    n = f.size
    uniform = True
    for i in range(1, n - 1):
        uniform = uniform and (t[i + 1] - t[i]) == (t[1] - t[0])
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


@njit(cache=True)
def _entered(t: np.ndarray, a: np.ndarray, final: float, band: float) -> float:
    """:func:`settling_time` compiled (NaN for None)."""
    last = -1
    for k in range(a.size - 1, -1, -1):
        if abs(a[k] - final) > band:
            last = k
            break
    if last + 1 >= t.size:
        return np.nan
    entered = t[last + 1]
    if t[-1] - entered < SETTLED_HOLD - 1e-12:
        return np.nan
    return entered


def settling_time(t: np.ndarray, a: np.ndarray, final: float, band: float) -> float | None:
    """When ``a`` enters ``final +- band`` for good (s, on the clock of ``t``); None if not before the end.

    "For good" means it stays inside to the end of the record, and the record ends at
    least SETTLED_HOLD after it entered: a response that only just reached the band at
    the end has not been seen to stay there.
    """
    entered = _entered(np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(a, dtype=float),
                       float(final), float(band))
    return None if np.isnan(entered) else float(entered)
