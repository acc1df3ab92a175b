"""Ratings of simulated load changes from absolute thresholds, and the recommendation per gear.

A load change is rated on three criteria against the vehicle file's ``[report]``
thresholds (:class:`ajcli.vehicle.ReportThresholds`): the oscillation of y after
the transition, the overshoot of the acceleration and the residual Wd-weighted
vibration (ajcli.comfort). Each criterion is ``good`` up to its good threshold,
``acceptable`` up to its acceptable threshold and ``poor`` beyond; the rating is
the worst criterion's, ``unstable`` when the response does not settle.

The recommendation of a gear (:func:`recommend`) is the strategy whose worst
rating over the scenarios is best (ties: the smaller worst score, the score being
the largest ratio of a criterion to its good threshold), with the gain to use:

- a strategy that does not use the feedback gain: none;
- plain P feedback (the loop of the delay-margin analysis): the file's gain when
  its detailed delay margin keeps the safety factor, else the affordable gain
  (the largest that does, cut to 3 significant figures), whose comfort was not simulated;
- a dead-time compensated feedback: the file's gain (the compensation is what
  removes the dead time from the margin).

A strategy whose linear loop on the detailed chain is unstable at the file's dead
times with the gain it would get is not recommended, even where the nonlinear
simulation settles (lash or friction may hold it there, a linear-enough chain will not).

A gain above the file's is never recommended: only the file's gain was simulated.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from .comfort import ComfortMetrics
from .metrics import LoadChangeMetrics
from .vehicle import ReportThresholds

__all__ = ["LEVELS", "CRITERIA", "Rating", "Recommendation", "rate", "rank", "best_strategy", "recommend"]

#: Ratings from best to worst.
LEVELS = ("good", "acceptable", "poor", "unstable")
#: The rated criteria: (name, what it is, unit shown, scale from SI to the unit shown).
CRITERIA = (("oscillation", "oscillation", "rad/s", 1.0), ("overshoot", "overshoot", "%", 100.0),
            ("residual_mtvv", "residual weighted vibration", "m/s²", 1.0))


@dataclass(frozen=True)
class Rating:
    """One load change's rating; ``reasons`` name the criteria beyond their good threshold."""

    level: str
    score: float
    reasons: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"rating": self.level, "score": self.score, "reasons": list(self.reasons)}


def _value(name: str, metrics: LoadChangeMetrics, comfort: ComfortMetrics) -> float | None:
    return getattr(metrics, name) if hasattr(metrics, name) else getattr(comfort, name)


def rate(metrics: LoadChangeMetrics, comfort: ComfortMetrics, thresholds: ReportThresholds) -> Rating:
    """The rating of one load change (see the module docstring).

    Parameters
    ----------
    metrics : LoadChangeMetrics
        Its metrics (stability, overshoot, oscillation).
    comfort : ComfortMetrics
        Its comfort figures (the residual MTVV).
    thresholds : ReportThresholds
        The file's ``[report]`` table.

    Returns
    -------
    Rating
        ``unstable``, or the worst of good / acceptable / poor over the criteria, with a score (the largest
        value over its good threshold) and the reasons.
    """
    if not metrics.stable:
        return Rating("unstable", float("inf"), ("does not settle",))
    level, score, reasons = 0, 0.0, []
    for name, label, unit, scale in CRITERIA:
        value = _value(name, metrics, comfort)
        if value is None:                      # not measurable (e.g. no settled window): not rated on it
            continue
        good, acceptable = getattr(thresholds, f"{name}_good"), getattr(thresholds, f"{name}_acceptable")
        score = max(score, value / good)
        if value > acceptable:
            level = max(level, 2)
            reasons.append(f"{label} {value * scale:.3g} {unit} > {acceptable * scale:.3g} {unit}")
        elif value > good:
            level = max(level, 1)
            reasons.append(f"{label} {value * scale:.3g} {unit} > {good * scale:.3g} {unit}")
    return Rating(LEVELS[level], score, tuple(reasons))


def rank(rating: Rating) -> tuple[int, float]:
    """Sort key: better ratings first.

    Parameters
    ----------
    rating : Rating
        A load change's rating.

    Returns
    -------
    tuple of (int, float)
        The level's place (good first) and the score.
    """
    return LEVELS.index(rating.level), rating.score


def best_strategy(ratings: Mapping[str, Rating]) -> str | None:
    """The best rated strategy (first in order among equals); None when none settles.

    Parameters
    ----------
    ratings : mapping of str to Rating
        Per strategy, in the registry's order, its rating in one scenario.

    Returns
    -------
    str or None
        The strategy's name.
    """

    settled = [name for name, r in ratings.items() if r.level != "unstable"]
    return min(settled, key=lambda name: rank(ratings[name])) if settled else None


@dataclass(frozen=True)
class Recommendation:
    """What to use in one gear: a strategy, the gain (None: it uses none) and why."""

    strategy: str | None
    gain: float | None
    rating: str
    reason: str
    gain_simulated: bool = True

    def to_dict(self) -> dict:
        return {"strategy": self.strategy, "gain": self.gain, "rating": self.rating, "reason": self.reason,
                "gain_simulated": self.gain_simulated}


def _round_down(value: float, digits: int = 3) -> float:
    """``value`` cut (not rounded) to ``digits`` significant figures: never above it."""
    if value <= 0 or not math.isfinite(value):
        return value
    step = 10.0 ** (math.floor(math.log10(value)) - digits + 1)
    return math.floor(value / step + 1e-9) * step


def recommend(ratings: Mapping[str, Mapping[str, Rating]], file_gain: float, affordable_gain: float,
              safety_factor: float, gain_strategies: Iterable[str], p_loop: str | None,
              linear_stable: Mapping[str, bool]) -> Recommendation:
    """The recommendation of one gear (see the module docstring).

    Parameters
    ----------
    ratings : mapping
        Per scenario, per strategy, its :class:`Rating`.
    file_gain, affordable_gain : float
        The file's feedback gain and the largest gain whose detailed margin keeps ``safety_factor``.
    safety_factor : float
        The factor over the total dead time that the affordable gain's margin keeps (named in the reason).
    gain_strategies : iterable of str
        The strategies that use the feedback gain.
    p_loop : str or None
        The strategy whose loop is the delay-margin analysis's P loop.
    linear_stable : mapping
        Per strategy with a linear verdict on the detailed chain at the file's dead times, that verdict.

    Returns
    -------
    Recommendation
        The strategy with the best worst-case rating over the scenarios, its gain (None where it uses none;
        the affordable gain, marked not simulated, where plain P feedback's K lacks the margin) and why.
    """

    uses_gain = set(gain_strategies)
    order = list(next(iter(ratings.values()))) if ratings else []
    worst = {s: max((per[s] for per in ratings.values()), key=rank) for s in order}
    lowered = p_loop is not None and affordable_gain < file_gain      # P feedback gets a smaller gain
    candidates = [s for s in order if worst[s].level != "unstable" and
                  (linear_stable.get(s, True) or (s == p_loop and lowered))]
    if not candidates:
        return Recommendation(None, None, "unstable", "no strategy settles in every scenario")
    best = min(candidates, key=lambda s: rank(worst[s]))
    rating = worst[best].level
    why = f"best worst case over the scenarios: {rating}"
    if best not in uses_gain:
        return Recommendation(best, None, rating, f"{why}; uses no feedback gain")
    if best == p_loop and affordable_gain < file_gain:
        return Recommendation(best, _round_down(affordable_gain), rating,
                              f"{why}; the file's K = {file_gain:g} breaks the {safety_factor:g} × safety factor of "
                              "the detailed delay margin: the largest K that keeps it (not simulated)",
                              gain_simulated=False)
    if best == p_loop:
        return Recommendation(best, file_gain, rating,
                              f"{why}; the file's K keeps the {safety_factor:g} × safety factor of the delay margin")
    return Recommendation(best, file_gain, rating, f"{why}; its loop is stable on the detailed chain at the file's "
                          "dead times")
