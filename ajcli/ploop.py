"""Analysis of plain P feedback on the EM with dead time (docs/method.md section 3).

Three views, because each alone misled on realistic vehicles: the continuous
delay margin on the three-mass model (the paper's analysis), the same on the
detailed chain (the truth for the plant), and the sampled detailed loop (ZOH at
T0, dead times exact) evaluated at the file's dead times, with the intervals of
total dead time over which it is stable (stability is not monotonic in the delay).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .freqresp import siso_response
from .structure import GearStructure
from .discretize import SampledPLoop, propagate
from .margins import DelayMargin, GainFamily, state_space_delay_margin
from .vehicle import Ecu

__all__ = ["SCAN_FACTOR", "SCAN_MIN", "SCAN_POINTS", "BOUNDARY_TOLERANCE", "em_loop", "three_mass_margin",
           "detailed_margin", "SampledVerdict", "PLoopAnalysis", "sampled_loop", "sampled_radius", "sampled_plant",
           "sampled_verdict",
           "analyse_p_loop", "MarginCurve", "margin_curve", "detailed_family", "default_gain_grid", "affordable_gain",
           "LoopResponse", "loop_response"]

#: Delays are scanned up to this multiple of the file's dead time (and at least SCAN_MIN).
SCAN_FACTOR = 2.0
SCAN_MIN = 0.05
#: At most this many delays are scanned (then the step is coarser than a sample).
SCAN_POINTS = 100
#: Boundaries of stable intervals are located to this fraction of a sample.
BOUNDARY_TOLERANCE = 1e-4


def em_loop(a: np.ndarray, b: np.ndarray, c: np.ndarray, gain: float):
    """The open loop ``L(s) = K C (sI - A)^-1 B[:, EM]`` as a python-control system."""
    import control  # only for callers who want the object; the analyses below do not need it

    return control.ss(a, np.asarray(b)[:, 1:2], gain * np.atleast_2d(c), 0.0)


def _three_mass_loop(structure: GearStructure) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, b_EM, C)`` of the three-mass model: the P loop at unit gain."""
    m = structure.three_mass
    return m.A, m.B[:, 1], m.C[0]


def _detailed_loop(structure: GearStructure) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, b_EM, C)`` of the detailed chain: the P loop at unit gain."""
    a, b, c = structure.driveline.relative_state_space()
    return a, b[:, 1], c[0]


def three_mass_margin(structure: GearStructure, gain: float) -> DelayMargin:
    """Continuous delay margin of P feedback on the three-mass model."""
    a, b, c = _three_mass_loop(structure)
    return state_space_delay_margin(a, b, gain * c)


def detailed_margin(structure: GearStructure, gain: float) -> DelayMargin:
    """Continuous delay margin of P feedback on the detailed eight-inertia chain."""
    a, b, c = _detailed_loop(structure)
    return state_space_delay_margin(a, b, gain * c)


@dataclass(frozen=True)
class SampledVerdict:
    """The sampled detailed P loop at a dead time, and where it is stable.

    ``stable_delay_intervals`` are in total dead time (tau_ms + tau_act + T0/2, s),
    the quantity ``ecu.total_dead_time`` reports; the scan covers total dead
    times up to ``scan_limit``, an interval ending there may go on beyond it.
    """

    stable: bool
    spectral_radius: float
    stable_delay_intervals: tuple[tuple[float, float], ...]
    scan_limit: float


@dataclass(frozen=True)
class PLoopAnalysis:
    """P feedback with gain K in one gear (results.json ``p_control``)."""

    gain: float
    three_mass: DelayMargin
    detailed: DelayMargin
    sampled: SampledVerdict
    total_dead_time: float

    def to_dict(self) -> dict:
        return {
            "gain": self.gain,
            "delay_margin": self.three_mass.delay_margin,
            "crossover": self.three_mass.frequency,
            "delay_margin_detailed": self.detailed.delay_margin,
            "crossover_detailed": self.detailed.frequency,
            "stable_with_dead_time": self.sampled.stable,
            "spectral_radius": self.sampled.spectral_radius,
            "stable_delay_intervals": ([list(i) for i in self.sampled.stable_delay_intervals]
                                       if self.sampled.scan_limit else None),
            "delay_scan_limit": self.sampled.scan_limit or None,
            "total_dead_time": self.total_dead_time,
            "crossovers": [c.to_dict() for c in self.three_mass.crossovers],
            "crossovers_detailed": [c.to_dict() for c in self.detailed.crossovers],
        }


def sampled_loop(structure: GearStructure, sample_time: float,
                 zoh: tuple[np.ndarray, np.ndarray] | None = None) -> SampledPLoop:
    """The sampled detailed P loop of a gear, for its spectral radius at any dead time and gain.

    ``zoh``: the gear's :func:`sampled_plant` if already known.
    """
    return SampledPLoop(*_detailed_loop(structure), sample_time, zoh)


def sampled_radius(structure: GearStructure, gain: float, sample_time: float, dead_time: float,
                   zoh: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """Spectral radius of the sampled detailed P loop with ``dead_time`` = tau_ms + tau_act.

    ``zoh``: the loop's :func:`sampled_plant` where several dead times are evaluated.
    """
    return sampled_loop(structure, sample_time, zoh).radius(dead_time, gain)


def sampled_plant(structure: GearStructure, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold ``(Ad, Bd_EM)`` of the detailed chain: what every dead time's sampled loop shares."""
    a, b, _ = structure.driveline.relative_state_space()
    return propagate(a, b[:, 1], sample_time)


def sampled_verdict(structure: GearStructure, gain: float, ecu: Ecu,
                    scan_to: float | None = None, zoh: tuple[np.ndarray, np.ndarray] | None = None) -> SampledVerdict:
    """Stability of the sampled detailed loop at the ECU's dead times and over a delay scan.

    The scan steps one sample at a time, or coarser when that would take more
    than SCAN_POINTS steps (a stable band narrower than the step can be missed),
    and bisects each change of stability to BOUNDARY_TOLERANCE of a sample.
    """
    t0 = ecu.sample_time
    loop = sampled_loop(structure, t0, zoh)

    def radius(d: float) -> float:
        return loop.radius(d, gain)

    rho = radius(ecu.dead_time)
    limit = scan_to if scan_to is not None else max(SCAN_FACTOR * ecu.dead_time, SCAN_MIN)
    step = max(t0, limit / SCAN_POINTS)          # long dead times: bounded work, coarser than a sample
    grid = np.arange(0.0, limit + 0.5 * step, step)
    stable = np.array([radius(d) < 1.0 for d in grid])
    edges = []
    for i in np.nonzero(stable[1:] != stable[:-1])[0]:
        lo, hi = grid[i], grid[i + 1]
        while hi - lo > BOUNDARY_TOLERANCE * t0:
            mid = 0.5 * (lo + hi)
            if (radius(mid) < 1.0) == stable[i]:
                lo = mid
            else:
                hi = mid
        edges.append(0.5 * (lo + hi))
    bounds = [grid[0]] + edges + [grid[-1]]
    first_stable = bool(stable[0])
    intervals = tuple((float(bounds[j] + 0.5 * t0), float(bounds[j + 1] + 0.5 * t0))
                      for j in range(len(bounds) - 1) if (j % 2 == 0) == first_stable)
    return SampledVerdict(bool(rho < 1.0), rho, intervals, float(grid[-1] + 0.5 * t0))


def analyse_p_loop(structure: GearStructure, gain: float, ecu: Ecu, scan: bool = True,
                   zoh: tuple[np.ndarray, np.ndarray] | None = None) -> PLoopAnalysis:
    """Delay margins of P feedback on both models and the sampled verdict.

    ``scan=False`` evaluates the sampled loop at the ECU's dead times only (no
    stable intervals), for the extra gains of the paper's Fig. 6. ``zoh``: the
    gear's :func:`sampled_plant` where several gains are analysed.
    """
    if scan:
        sampled = sampled_verdict(structure, gain, ecu, zoh=zoh)
    else:
        rho = sampled_radius(structure, gain, ecu.sample_time, ecu.dead_time, zoh)
        sampled = SampledVerdict(bool(rho < 1.0), rho, (), 0.0)
    return PLoopAnalysis(
        gain=gain,
        three_mass=three_mass_margin(structure, gain),
        detailed=detailed_margin(structure, gain),
        sampled=sampled,
        total_dead_time=ecu.total_dead_time,
    )


@dataclass(frozen=True)
class MarginCurve:
    """Continuous delay margin over the gain, on both models (inf where none)."""

    gains: np.ndarray
    three_mass: np.ndarray
    detailed: np.ndarray

    def to_dict(self) -> dict:
        return {"gains": self.gains, "delay_margin": self.three_mass, "delay_margin_detailed": self.detailed}


def detailed_family(structure: GearStructure) -> GainFamily:
    """The gain family of the detailed chain's P loop, for :func:`margin_curve` and :func:`affordable_gain` to share."""
    return GainFamily.of(*_detailed_loop(structure))


def margin_curve(structure: GearStructure, gains: np.ndarray, detailed: GainFamily | None = None) -> MarginCurve:
    """Delay margin vs gain (the paper's argument for dead-time compensation).

    Equal to :func:`three_mass_margin` and :func:`detailed_margin` at every gain;
    what does not depend on the gain is computed once per model (:class:`GainFamily`;
    ``detailed``: the structure's :func:`detailed_family` if already made).
    """
    gains = np.asarray(gains, dtype=float)
    three_mass = GainFamily.of(*_three_mass_loop(structure))
    detailed = detailed or detailed_family(structure)
    return MarginCurve(
        gains,
        np.array([three_mass.delay_margin(k) for k in gains]),
        np.array([detailed.delay_margin(k) for k in gains]),
    )


def default_gain_grid(gain: float, points: int = 41) -> np.ndarray:
    """Log grid from K/10 to 30 K around the file's gain."""
    return np.geomspace(gain / 10.0, gain * 30.0, points)


def affordable_gain(structure: GearStructure, total_dead_time: float, safety: float = 1.5,
                    k_min: float = 1e-2, k_max: float = 1e5, detailed: GainFamily | None = None) -> float:
    """Largest K such that every gain up to it keeps the detailed margin above ``safety`` x dead time.

    Scans a log grid of gains and bisects the first failure; ``k_max`` when none fails. ``detailed``: the
    structure's :func:`detailed_family` if already made.
    """
    need = safety * total_dead_time
    family = detailed or detailed_family(structure)

    def ok(k: float) -> bool:
        return family.delay_margin(k) > need

    grid = np.geomspace(k_min, k_max, 71)
    if not ok(grid[0]):
        return 0.0
    for lo, hi in zip(grid[:-1], grid[1:]):
        if not ok(hi):
            for _ in range(40):
                mid = np.sqrt(lo * hi)
                lo, hi = (mid, hi) if ok(mid) else (lo, mid)
                if hi / lo < 1 + 1e-6:
                    break
            return float(lo)
    return float(k_max)


@dataclass(frozen=True)
class LoopResponse:
    """Frequency responses of the P loop L(j w) on both models, one row per gain."""

    frequency_hz: np.ndarray
    gains: np.ndarray
    three_mass: np.ndarray
    detailed: np.ndarray


def loop_response(structure: GearStructure, gains, f_hz: np.ndarray | None = None) -> LoopResponse:
    """L(j w) = K C (j w I - A)^-1 b_EM of the three-mass model and the detailed chain (the paper's Fig. 6)."""
    f = np.geomspace(0.1, 200.0, 600) if f_hz is None else np.asarray(f_hz, dtype=float)
    s = 2j * np.pi * f
    m = structure.three_mass
    a, b, c = structure.driveline.relative_state_space()
    g3 = siso_response(m.A, m.B[:, 1], m.C[0], s)
    g8 = siso_response(a, b[:, 1], c[0], s)
    gains = np.asarray(list(gains), dtype=float)
    return LoopResponse(f, gains, gains[:, None] * g3[None], gains[:, None] * g8[None])
