"""Metrics of a load change through the lash, from the contact events the simulation records.

A contact event is an instant at which the twist of the lash's coupling crosses
the edge of the gap (``|twist| = lash / 2``), found inside the integration steps
and interpolated; it carries the relative speed across the lash (the coupling's
twist rate, rad/s) and whether contact is made or lost.

- ``impact_speed``: |relative speed| at the first contact after the gap first
  opens (after the load change starts), rad/s at the lash's coupling;
- ``lash_crossings``: how many times contact is made again after being lost
  (one for a clean reversal; every rebound counts);
- ``gap_time``: total time out of contact after the start (s); a gap still open
  at the end counts until the end.

All three are None when the lash never opens after the start (no lash crossed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["REVERSAL_NAMES", "REVERSAL_DEFINITIONS", "ContactEvents", "ReversalMetrics", "reversal_metrics",
           "contact_events", "LashRecorder"]

#: The reversal metrics' names (fields of metrics.LoadChangeMetrics and sweep rows).
REVERSAL_NAMES = ("impact_speed", "lash_crossings", "gap_time")

REVERSAL_DEFINITIONS = {
    "impact_speed": "Relative speed across the lash (rad/s, at the lash's coupling) at the first contact after "
                    "the gap opens; null when no lash is crossed.",
    "lash_crossings": "How many times contact across the lash is made again after it was lost (rebounds count).",
    "gap_time": "Total time the lash is open after the load change starts (s).",
}


@dataclass(frozen=True)
class ContactEvents:
    """Contact events of one case: times (s), relative speeds (rad/s), made (True) or lost."""

    time: np.ndarray
    speed: np.ndarray
    made: np.ndarray


@dataclass(frozen=True)
class ReversalMetrics:
    """See the module docstring; every field None when the lash is not crossed."""

    impact_speed: float | None = None
    lash_crossings: int | None = None
    gap_time: float | None = None


def contact_events(time: list, speed: list, made: list) -> ContactEvents:
    """Events collected as lists (the simulation's), as arrays in time order."""
    order = np.argsort(np.asarray(time, dtype=float), kind="stable")
    return ContactEvents(np.asarray(time, dtype=float)[order], np.asarray(speed, dtype=float)[order],
                         np.asarray(made, dtype=bool)[order])


def reversal_metrics(events: ContactEvents, start: float, end: float) -> ReversalMetrics:
    """The reversal metrics of one case from its contact events between ``start`` and ``end``."""
    after = events.time >= start
    time, speed, made = events.time[after], events.speed[after], events.made[after]
    lost = np.nonzero(~made)[0]
    if lost.size == 0:
        return ReversalMetrics()
    first = lost[0]
    contacts = np.nonzero(made[first:])[0] + first
    impact = float(abs(speed[contacts[0]])) if contacts.size else None
    gap, opened = 0.0, None
    for t_event, m in zip(time[first:], made[first:]):
        if not m and opened is None:
            opened = t_event
        elif m and opened is not None:
            gap += t_event - opened
            opened = None
    if opened is not None:
        gap += end - opened
    return ReversalMetrics(impact, int(contacts.size), float(gap))


class LashRecorder:
    """Collects the contact events of every case while the simulation integrates.

    Parameters
    ----------
    plant : Plant
        The batch's plant (twist rates of its couplings).
    coupling : int
        Index of the coupling with lash. Contact is past the middle of a rounded
        flank, ``|twist| > backlash / 2`` (couplings.CouplingLaw.contact_state).
    """

    def __init__(self, plant, coupling: int):
        self.plant, self.coupling, self.half = plant, coupling, plant.laws[coupling].half_lash
        self._lists = [([], [], []) for _ in range(plant.size)]

    def _edge_distance(self, x: np.ndarray) -> np.ndarray:
        return np.abs(x[:, self.coupling]) - self.half

    def _rate(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Twist rate of the lash's coupling for the cases ``rows`` (x holds all cases)."""
        k, first = self.coupling, x.shape[1] - self.plant.inertias.shape[1]
        return x[rows, first + k] / self.plant.ratios[rows, k] - x[rows, first + k + 1]

    def step(self, x0: np.ndarray, x1: np.ndarray, t_start: np.ndarray, h: np.ndarray) -> None:
        """One integration step of every case from ``x0`` at ``t_start`` to ``x1`` (length ``h``)."""
        s0, s1 = self._edge_distance(x0), self._edge_distance(x1)
        crossed = np.nonzero((s0 > 0) != (s1 > 0))[0]
        if crossed.size == 0:
            return
        r0, r1 = self._rate(x0, crossed), self._rate(x1, crossed)
        for i, row in enumerate(crossed):
            f = s0[row] / (s0[row] - s1[row])
            times, speeds, made = self._lists[row]
            times.append(float(t_start[row] + f * h[row]))
            speeds.append(float(r0[i] + f * (r1[i] - r0[i])))
            made.append(bool(s1[row] > 0))

    def sample(self, x: np.ndarray, friction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Twist (rad) and torque (N m) of the lash's coupling at a sample instant."""
        return x[:, self.coupling].copy(), self.plant.coupling_torques(x, friction)[:, self.coupling]

    def events(self) -> tuple[ContactEvents, ...]:
        return tuple(contact_events(*lists) for lists in self._lists)
