"""Plots of the robustness report: instability probability, oscillation spread, sensitivity tornado."""

from __future__ import annotations

import matplotlib
import numpy as np

from .. import strategies as registry
from ..robust import CaseSummary
from .plots import _RC, _subplots, _svg, log_ticks

__all__ = ["instability_bars", "oscillation_ranges", "tornado"]


def _strategies(summaries: list[CaseSummary]) -> list[str]:
    return list(dict.fromkeys(s.strategy for s in summaries))


def _grouped(summaries: list[CaseSummary]) -> tuple[list[int], list[str], dict, float]:
    """Gears (groups), strategies (members), summary by (gear, strategy), the width of a member."""
    gears, strategies = list(dict.fromkeys(s.gear for s in summaries)), _strategies(summaries)
    return gears, strategies, {(s.gear, s.strategy): s for s in summaries}, 0.8 / len(strategies)


def instability_bars(summaries: list[CaseSummary], title: str) -> str:
    """P(unstable) per gear (groups) and strategy (bars), with the Wilson 95 % interval."""
    gears, strategies, pick, width = _grouped(summaries)
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 2.4))
        x = np.arange(len(gears))
        for i, strategy in enumerate(strategies):
            rows = [pick[(g, strategy)] for g in gears]
            p = np.array([100 * s.probability for s in rows])
            lo = np.maximum(p - np.array([100 * s.interval[0] for s in rows]), 0.0)
            hi = np.maximum(np.array([100 * s.interval[1] for s in rows]) - p, 0.0)
            ax.bar(x + (i - (len(strategies) - 1) / 2) * width, p, width * 0.9, yerr=[lo, hi], capsize=2,
                   color=registry.get(strategy).colour, label=strategy, error_kw={"linewidth": 0.8})
        ax.set_xticks(x, [f"gear {g}" for g in gears])
        ax.set_ylim(0, 100)
        ax.set_ylabel("P(unstable) (%)")
        ax.set_title(title + " (bars: 95 % Wilson interval)")
        ax.legend(loc="upper left", ncol=len(strategies))
        return _svg(fig, bottom=0.14)


def oscillation_ranges(summaries: list[CaseSummary], title: str) -> str:
    """Oscillation over the stable samples: 5-95 % range and median per gear and strategy; x the nominal."""
    gears, strategies, pick, width = _grouped(summaries)
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 2.6))
        for i, strategy in enumerate(strategies):
            colour = registry.get(strategy).colour
            for j, g in enumerate(gears):
                s = pick[(g, strategy)]
                x = j + (i - (len(strategies) - 1) / 2) * width
                q = s.percentiles["oscillation"]
                if q is not None:
                    ax.plot([x, x], [q["p5"], q["p95"]], color=colour, linewidth=3, solid_capstyle="butt",
                            label=strategy if j == 0 else None)
                    ax.plot([x], [q["p50"]], marker="o", color="white", markeredgecolor=colour, markersize=4)
                if s.nominal["oscillation"] is not None:
                    ax.plot([x], [s.nominal["oscillation"]], marker="x", color="black", markersize=4,
                            label="nominal" if i == 0 and j == 0 else None)
        ax.set_yscale("log")
        log_ticks(ax.yaxis)                        # plain labels: matplotlib's own are mathtext, shown raw here
        ax.set_xticks(np.arange(len(gears)), [f"gear {g}" for g in gears])
        ax.set_ylabel("oscillation of y (rad/s)")
        ax.set_title(title + ": 5-95 % of the stable samples, o median")
        ax.legend(loc="best", ncol=3)
        return _svg(fig, bottom=0.14)


#: Parameters shown in a tornado.
TORNADO_BARS = 8
#: A tornado's margins (inches): below the axes the tick labels, the axis label and the legend (or no legend),
#: above them the title.
TORNADO_BOTTOM, TORNADO_BOTTOM_BARE, TORNADO_TOP = 0.7, 0.45, 0.3


def tornado(summaries: list[CaseSummary], title: str, target: str = "oscillation") -> str:
    """Rank correlation of the most influential parameters with ``target``, one bar per strategy; a grey band
    where a correlation is not significant (:func:`ajcli.robust.significant_correlation`)."""
    strategies = _strategies(summaries)
    names = list(summaries[0].sensitivity[target])
    strength = {n: max(abs(s.sensitivity[target][n] or 0.0) for s in summaries) for n in names}
    top = sorted(names, key=lambda n: (-strength[n], n))[:TORNADO_BARS][::-1]
    height = 0.8 / len(strategies)
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 0.28 * max(len(top), 1) * len(strategies) + 1.0))
        y = np.arange(len(top))
        for i, s in enumerate(summaries):
            values = [s.sensitivity[target][n] or 0.0 for n in top]
            ax.barh(y + (i - (len(summaries) - 1) / 2) * height, values, height * 0.9,
                    color=registry.get(s.strategy).colour, label=s.strategy)
        ax.axvline(0.0, color="black", linewidth=0.6)
        limits = [s.significance[target] for s in summaries if s.significance[target] is not None]
        if limits:                    # the widest band of the strategies (the fewest stable samples)
            band = min(max(limits), 1.0)
            ax.axvspan(-band, band, color="0.88", zorder=0, linewidth=0,
                       label=f"chance: |ρ| ≤ {band:.2f}")
        ax.set_yticks(y, [n.replace("_", " ") for n in top])
        ax.set_xlim(-1, 1)
        ax.set_xlabel(f"Spearman rank correlation with the {target}")
        ax.set_title(title)
        if top:                       # below the axes: inside, it hid the lowest bars
            fig.legend(loc="lower center", ncol=len(strategies) + 1, frameon=False)
        # margins in inches, not fractions: the figure grows with the bars, the title, tick labels and legend do not
        height = fig.get_figheight()
        return _svg(fig, left=0.3, bottom=(TORNADO_BOTTOM if top else TORNADO_BOTTOM_BARE) / height,
                    top=1.0 - TORNADO_TOP / height)
