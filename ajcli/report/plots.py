"""Report plots as deterministic inline SVG strings (matplotlib, no date, fixed ids).

Conventions of every plot: Unicode notation (ζ, ω, m/s²), log axes labelled at 1, 2
and 5 of each decade, legends outside the data, strategies in their registry
colour and line style, unstable traces clipped to the settling ones with the
clipped amplitude written in the panel.
"""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import matplotlib
import matplotlib.colors
import matplotlib.ticker as mticker
import numpy as np
from matplotlib.figure import Figure

from .. import strategies as registry
from ..pipeline import GearDesign
from ..simulation import Case, Trace
from ..vehicle import INERTIA_NAMES

__all__ = ["LoadChangePanel", "mode_shapes", "bode", "bode_range_hz", "margin_over_gain", "load_changes",
           "crosses_lash", "lash_panel", "overview_margins", "overview_ratings", "sweep_map", "sweep_comfort", "sweep_overview", "log_ticks"]

# text.parse_math off: a scenario named "$\\foo$" is a label, not a formula matplotlib must parse (no
# plot uses mathtext on purpose; the legend's star is the plain "*" marker)
_RC = {"svg.hashsalt": "ajcli", "svg.fonttype": "none", "text.parse_math": False, "font.size": 8, "axes.grid": True,
       "grid.alpha": 0.3, "axes.titlesize": 9, "legend.fontsize": 7, "figure.dpi": 100,
       "lines.linewidth": 1.2, "axes.formatter.use_mathtext": False, "axes.unicode_minus": True}
#: Colours of the ratings (the report's table colours, darker).
RATING_COLOURS = {"good": "#59a14f", "acceptable": "#edc948", "poor": "#e15759", "unstable": "#9c2f2f"}
#: Traces are drawn with at most this many points (min/max per bin keeps every peak).
PLOT_POINTS = 600


def _envelope(t: np.ndarray, y: np.ndarray, points: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Thin a trace for drawing: the minimum and the maximum of each bin, in time order."""
    bins = points // 2
    if y.size <= points:
        return t, y
    edges = np.linspace(0, y.size, bins + 1).astype(int)
    tt, yy = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        seg = y[a:b]
        i, j = a + int(np.argmin(seg)), a + int(np.argmax(seg))
        for k in sorted((i, j)):
            tt.append(t[k])
            yy.append(y[k])
    return np.array(tt), np.array(yy)


def _tick_label(value: float, _pos=None) -> str:
    return f"{value:g}"


#: Up to this many decades a log axis labels 1, 2 and 5 of each; beyond, the labels would overlap
#: and only the decades are labelled (2 and 5 stay as ticks).
LABELLED_DECADES = 3.5


def log_ticks(axis) -> None:
    """Label a log axis (``ax.xaxis`` or ``ax.yaxis``, after plotting) at 1, 2 and 5 of every decade."""
    ax = axis.axes
    lo, hi = sorted(ax.get_xlim() if axis is ax.xaxis else ax.get_ylim())      # get_*lim applies autoscaling
    decades = math.log10(hi / lo) if lo > 0 and hi > 0 else 0.0
    labelled = (1.0, 2.0, 5.0) if decades <= LABELLED_DECADES else (1.0,)
    axis.set_major_locator(mticker.LogLocator(base=10.0, subs=labelled, numticks=100))
    axis.set_major_formatter(mticker.FuncFormatter(_tick_label))
    axis.set_minor_locator(mticker.LogLocator(base=10.0, subs=tuple(sorted({2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0}
                                                                           - set(labelled))), numticks=100))
    axis.set_minor_formatter(mticker.NullFormatter())


_SVG_NS = "http://www.w3.org/2000/svg"
_XLINK_NS = "http://www.w3.org/1999/xlink"


def _flatten(element: ET.Element) -> None:
    """Lift the children of groups that carry nothing but an id (matplotlib wraps every artist).

    A third of a matplotlib SVG's elements are such groups; without them the
    picture is the same and WeasyPrint draws the PDF much faster.
    """
    children = []
    for child in list(element):
        _flatten(child)
        if child.tag == f"{{{_SVG_NS}}}g" and set(child.attrib) <= {"id"}:
            children.extend(list(child))
        else:
            children.append(child)
    element[:] = children


def _subplots(*grid: int, figsize: tuple[float, float], **kwargs):
    """``pyplot.subplots`` without pyplot: no backend chosen (no ``matplotlib.use``), no global
    figure list, so importing and plotting leave a user's matplotlib as it was."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*grid, **kwargs)


def _svg(fig, left: float = 0.11, right: float = 0.98, bottom: float = 0.14, top: float = 0.9,
         hspace: float | None = None, wspace: float | None = None) -> str:
    # fixed margins: a "tight" bounding box would draw every figure twice
    fig.subplots_adjust(left=left, right=right, bottom=bottom, top=top, hspace=hspace, wspace=wspace)
    buffer = io.StringIO()
    fig.savefig(buffer, format="svg", metadata={"Date": None, "Creator": None})
    root = ET.fromstring(buffer.getvalue())
    for meta in root.findall(f"{{{_SVG_NS}}}metadata"):
        root.remove(meta)
    _flatten(root)
    # the prefix table is global to ElementTree and other libraries change it: set ours each time
    ET.register_namespace("", _SVG_NS)
    ET.register_namespace("xlink", _XLINK_NS)
    return ET.tostring(root, encoding="unicode")     # no XML prolog inside HTML


def _style(name: str) -> dict:
    """Matplotlib keywords of a strategy's line (registry colour, style, width)."""
    s = registry.get(name)
    return {"color": s.colour, "linestyle": s.line_style, "linewidth": s.line_width}


def mode_shapes(gear: GearDesign) -> str:
    """The first two mode shapes, each inertia's angle reflected to the ICE shaft (paper Fig. 3/4)."""
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 2.2))
        x = np.arange(len(INERTIA_NAMES))
        for mode, marker in zip(gear.structure.modal.modes[:2], ("o", "s")):
            ax.plot(x, [mode.shape[n] for n in INERTIA_NAMES], marker=marker,
                    label=f"{mode.frequency_hz:.3g} Hz, ζ = {mode.damping_ratio:.3g}")
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_xticks(x, [n.replace("_", " ") for n in INERTIA_NAMES], rotation=15)
        ax.set_ylabel("reflected angle (normalised)")
        fig.legend(loc="upper center", ncol=2, frameon=False)
        return _svg(fig, bottom=0.22, top=0.86)


def _crossovers_hz(gear: GearDesign) -> list[tuple[int, str, float, float, bool]]:
    """(gain index, model, crossover Hz, phase margin °, sets the margin) of every P loop shown."""
    out = []
    for i, q in enumerate(gear.control.by_gain or (gear.control.p_control,)):
        for model, margin in (("three-mass", q.three_mass), ("detailed", q.detailed)):
            for c in margin.crossovers:
                sets = math.isfinite(margin.frequency) and math.isclose(c.frequency, margin.frequency, rel_tol=1e-9)
                out.append((i, model, c.frequency / (2 * math.pi), c.phase_margin_deg, sets))
    return out


def bode_range_hz(gear: GearDesign) -> tuple[float, float]:
    """The Bode diagram's frequency range: the loop response's grid (it covers every crossover)."""
    f = gear.loop_response.frequency_hz
    return float(f[0]), float(f[-1])


def bode(gear: GearDesign) -> str:
    """|L| and arg L of P feedback for K, 10 K, 20 K: three-mass (solid) and detailed (dashed), crossovers marked.

    Every gain crossover is marked on the 0 dB line (○ three-mass, □ detailed), the
    one that sets each loop's delay margin filled; the phase plot marks the phase
    margin of the detailed chain's margin-setting crossover of each gain.
    """
    r = gear.loop_response
    step = max(1, r.frequency_hz.size // 400)
    f = r.frequency_hz[::step]
    crossings = _crossovers_hz(gear)
    with matplotlib.rc_context(_RC):
        fig, (mag, phase) = _subplots(2, 1, figsize=(6.4, 3.9), sharex=True)
        for i, k in enumerate(r.gains):
            colour = f"C{i}"
            mag.semilogx(f, 20 * np.log10(np.abs(r.three_mass[i, ::step])), color=colour,
                         label=f"K = {k:g} N m s/rad, three-mass")
            mag.semilogx(f, 20 * np.log10(np.abs(r.detailed[i, ::step])), color=colour, linewidth=0.8,
                         linestyle="--", label=f"K = {k:g}, detailed chain")
        phase3 = np.degrees(np.unwrap(np.angle(r.three_mass[0])))
        phase8 = np.degrees(np.unwrap(np.angle(r.detailed[0])))
        phase.semilogx(f, phase3[::step], color="C0", label="three-mass")
        phase.semilogx(f, phase8[::step], color="C0", linewidth=0.8, linestyle="--", label="detailed chain")
        labels = []
        for i, model, fc, pm, sets in crossings:
            marker = "o" if model == "three-mass" else "s"
            mag.plot([fc], [0.0], marker=marker, markersize=5 if sets else 3.5, color=f"C{i}",
                     markerfacecolor=f"C{i}" if sets else "white", linestyle="none", zorder=5)
            if sets and model == "detailed":
                at = float(np.interp(math.log(fc), np.log(r.frequency_hz), phase8))
                phase.plot([fc], [at], marker="s", markersize=5, color=f"C{i}", linestyle="none", zorder=5)
                labels.append((at, fc, pm, i))
        fig.subplots_adjust(bottom=0.22, top=0.93, hspace=0.1)          # as _svg below: the axes' size in points
        low, high = phase.get_ylim()
        points_per_degree = phase.get_position().height * fig.get_figheight() * 72.0 / (high - low)
        centre = 0.5 * (math.log(r.frequency_hz[0]) + math.log(r.frequency_hz[-1]))
        bottoms: dict[bool, float] = {}        # per side of the plot, the highest label so far (points)
        # a label runs from its marker towards the middle of the plot (right-aligned in the right half): taken
        # from the middle outwards, each goes above the labels and markers it runs across
        for at, fc, pm, i in sorted(labels, key=lambda label: abs(math.log(label[1]) - centre)):
            right_half = math.log(fc) > centre
            anchor = (at - low) * points_per_degree
            bottom = max(anchor + 4.0, bottoms.get(right_half, -math.inf) + 9.0)
            bottoms[right_half] = bottom
            phase.annotate(f"PM {pm:.3g}° at {fc:.3g} Hz", (fc, at), xytext=(-4 if right_half else 4, bottom - anchor),
                           textcoords="offset points", fontsize=6.5, color=f"C{i}",
                           ha="right" if right_half else "left",
                           bbox={"facecolor": "white", "alpha": 0.8, "pad": 0.5, "linewidth": 0})
        mag.axhline(0.0, color="black", linewidth=0.6)
        mag.set_xlim(r.frequency_hz[0], r.frequency_hz[-1])
        log_ticks(phase.xaxis)
        mag.set_ylabel("|L| (dB)")
        phase.set_ylabel("arg L (°)")
        phase.set_xlabel("frequency (Hz)")
        mag.set_title("Open loop L of P feedback (phase: the same for every K); ○ □ crossovers, filled: "
                      "the one that sets the margin", fontsize=7.5)
        fig.legend(*mag.get_legend_handles_labels(), loc="lower center", ncol=3, frameon=False)
        return _svg(fig, bottom=0.22, top=0.93, hspace=0.1)


def margin_over_gain(gear: GearDesign, total_dead_time: float, file_gain: float) -> str:
    """Continuous delay margin over the gain on both models; dead time, safety line, file's and affordable K."""
    c = gear.control.curve
    safety = gear.control.safety_factor
    affordable = gear.control.affordable_gain
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 2.7))
        ax.loglog(c.gains, 1e3 * c.three_mass, label="three-mass model")
        ax.loglog(c.gains, 1e3 * c.detailed, linestyle="--", label="detailed chain")
        ax.axhline(1e3 * total_dead_time, color="#d62728", linewidth=0.9,
                   label=f"total dead time {1e3 * total_dead_time:.3g} ms")
        ax.axhline(1e3 * safety * total_dead_time, color="#d62728", linewidth=0.7, linestyle=":",
                   label=f"{safety:g} × total dead time")
        ax.axvline(file_gain, color="black", linewidth=0.7, linestyle="-.", label=f"file's K = {file_gain:g}")
        ax.axvline(affordable, color="#9467bd", linewidth=0.9, linestyle=":",
                   label=f"K affordable = {affordable:.3g}")
        log_ticks(ax.xaxis)
        log_ticks(ax.yaxis)
        ax.set_xlabel("feedback gain K (N m s/rad)")
        ax.set_ylabel("delay margin (ms)")
        fig.legend(loc="upper center", bbox_to_anchor=(0.5, 0.99), ncol=3, frameon=False)
        return _svg(fig, bottom=0.16, top=0.78)


@dataclass(frozen=True)
class LoadChangePanel:
    """One scenario's column of the load-change figure.

    ``window`` is the zoomed time range (s) of the detailed panels; the last panel
    shows y over the whole run with the window shaded.
    """

    name: str
    cases: tuple[Case, ...]
    trace: Trace
    stable: dict[str, bool]
    window: tuple[float, float]


_SIGNALS = (("a (m/s²)", "acceleration"), ("jerk (m/s³)", "jerk"), ("y (rad/s)", "y"),
            ("u_ICE (N m)", "u_ice"), ("u_EM (N m)", "u_em"))
_UNITS = {"acceleration": "m/s²", "jerk": "m/s³", "y": "rad/s", "u_ice": "N m", "u_em": "N m"}


def _draw_order(names: Sequence[str]) -> list[str]:
    """Wide lines first, so that a narrower (or dashed) one on top stays visible where they coincide."""
    return sorted(names, key=lambda n: -registry.get(n).line_width)


def load_changes(panels: Sequence[LoadChangePanel], gear: int) -> str:
    """Acceleration, jerk, y, u_ICE, u_EM of every strategy in one gear, one column per scenario.

    The detailed panels show the panel's window; the last row y over the whole run.
    Each panel is scaled to the settling responses; an unstable one is clipped and
    its largest magnitude is written in the panel.
    """
    columns = len(panels)
    with matplotlib.rc_context(_RC):
        fig, axes = _subplots(len(_SIGNALS) + 1, columns, figsize=(6.9, 6.6), squeeze=False,
                                 gridspec_kw={"height_ratios": [1] * len(_SIGNALS) + [0.7]})
        handles = {}
        for col, panel in enumerate(panels):
            rows = [i for i, c in enumerate(panel.cases) if c.gear == gear]
            by_name = {panel.cases[i].strategy: i for i in rows}
            order = _draw_order(list(by_name))
            t = panel.trace.t
            lo_t, hi_t = panel.window
            inside = (t >= lo_t) & (t <= hi_t)
            for r, (label, attribute) in enumerate(_SIGNALS):
                ax = axes[r, col]
                data = getattr(panel.trace, attribute)
                settled = [data[by_name[n]][inside] for n in order if panel.stable.get(n, True)]
                lo = hi = None
                if settled:
                    lo, hi = float(np.min(settled)), float(np.max(settled))
                    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
                    lo, hi = lo - pad, hi + pad
                clipped = []
                for name in order:
                    series = data[by_name[name]][inside]
                    line, = ax.plot(*_envelope(t[inside], series), **_style(name),
                                    alpha=1.0 if panel.stable.get(name, True) else 0.6)
                    handles.setdefault(name, line)
                    if lo is not None and (np.nanmin(series) < lo or np.nanmax(series) > hi):
                        peak = float(np.nanmax(np.abs(series))) if np.any(np.isfinite(series)) else float("inf")
                        clipped.append(f"{name} clipped, |{attribute.replace('_', '')}| up to "
                                       f"{peak:.3g} {_UNITS[attribute]}")
                if lo is not None:
                    ax.set_ylim(lo, hi)
                if clipped:
                    ax.text(0.99, 0.04, "; ".join(clipped), transform=ax.transAxes, ha="right", va="bottom",
                            fontsize=6, color="#9c2f2f", bbox={"facecolor": "white", "alpha": 0.8, "pad": 1,
                                                               "edgecolor": "none"})
                ax.set_xlim(lo_t, hi_t)
                if col == 0:
                    ax.set_ylabel(label, fontsize=7)
                if r < len(_SIGNALS) - 1:
                    ax.tick_params(labelbottom=False)
            axes[0, col].set_title(f"{panel.name}, gear {gear}")
            axes[len(_SIGNALS) - 1, col].set_xlabel("time (s)", fontsize=7)
            whole = axes[-1, col]
            for name in order:
                series = panel.trace.y[by_name[name]]
                whole.plot(*_envelope(t, series), **_style(name))
            settled_y = [panel.trace.y[by_name[n]] for n in order if panel.stable.get(n, True)]
            if settled_y:
                lo, hi = float(np.min(settled_y)), float(np.max(settled_y))
                pad = 0.08 * (hi - lo) if hi > lo else 1.0
                whole.set_ylim(lo - pad, hi + pad)
            whole.axvspan(lo_t, hi_t, color="#bbbbbb", alpha=0.3, linewidth=0)
            whole.set_xlim(t[0], t[-1])
            whole.set_xlabel("time (s): the whole run, the window above shaded", fontsize=7)
            if col == 0:
                whole.set_ylabel("y (rad/s)", fontsize=7)
        shown = [n for n in registry.names() if n in handles]
        labels = [n + ("" if all(p.stable.get(n, True) for p in panels) else " (unstable in a scenario)")
                  for n in shown]
        fig.legend([handles[n] for n in shown], labels, loc="upper center", ncol=len(handles), frameon=False)
        fig.align_ylabels(axes[:, 0])
        return _svg(fig, left=0.1, right=0.99, bottom=0.07, top=0.91, hspace=0.35, wspace=0.18)


def crosses_lash(panel: LoadChangePanel, gear: int) -> bool:
    """Some strategy of ``gear`` loses contact across the lash in this scenario (a lash panel is drawn)."""
    trace = panel.trace
    return trace.contacts is not None and any((~trace.contacts[i].made).any()
                                              for i, c in enumerate(panel.cases) if c.gear == gear)


def lash_panel(panels: Sequence[LoadChangePanel], gear: int, lash: str = "the lash's coupling") -> str:
    """The lash's coupling through each scenario that crosses it: torque, and twist with the gap as a band.

    One column per scenario in ``panels`` (each with lash); triangles mark the instants
    contact is made. Time: the panel's window; the scale: the controlled strategies (the
    uncontrolled baseline may be clipped). ``lash`` names the lash in each title.
    """
    with matplotlib.rc_context(_RC):
        fig, axes = _subplots(2, len(panels), figsize=(6.9, 3.6), squeeze=False, sharex="col")
        handles = {}
        for col, panel in enumerate(panels):
            trace = panel.trace
            half = 0.5 * trace.lash_width
            rows = [i for i, c in enumerate(panel.cases) if c.gear == gear]
            torque_ax, twist_ax = axes[0, col], axes[1, col]
            twist_ax.axhspan(-half, half, color="#bbbbbb", alpha=0.35, linewidth=0)
            lo_t, hi_t = panel.window
            inside = (trace.t >= lo_t) & (trace.t <= hi_t)
            scaled = [i for i in rows if not registry.get(panel.cases[i].strategy).baseline] or rows
            for ax, data, floor in ((torque_ax, trace.lash_torque, 1.0), (twist_ax, trace.lash_twist, 3 * half)):
                reach = max(floor, float(np.max(np.abs(data[scaled][:, inside]))))
                ax.set_ylim(-1.1 * reach, 1.1 * reach)        # the uncontrolled baseline may be clipped
            for i in sorted(rows, key=lambda r: -registry.get(panel.cases[r].strategy).line_width):
                name = panel.cases[i].strategy
                line, = torque_ax.plot(*_envelope(trace.t, trace.lash_torque[i]), **_style(name))
                handles.setdefault(name, line)
                twist_ax.plot(*_envelope(trace.t, trace.lash_twist[i]), **_style(name))
                events = trace.contacts[i]
                made = events.time[events.made]
                flank = np.sign(np.interp(made, trace.t, trace.lash_twist[i])) * half
                twist_ax.plot(made, flank, linestyle="none", marker="v", markersize=4, color=registry.get(name).colour)
            torque_ax.set_xlim(lo_t, hi_t)
            torque_ax.axhline(0.0, color="black", linewidth=0.6)
            torque_ax.set_title(f"{panel.name}, gear {gear}: {lash}")
            torque_ax.tick_params(labelbottom=False)
            twist_ax.set_xlabel("time (s); ▼ contact made, gap shaded", fontsize=7)
            if col == 0:
                torque_ax.set_ylabel("torque (N m)", fontsize=7)
                twist_ax.set_ylabel("twist (rad)", fontsize=7)
        shown = [n for n in registry.names() if n in handles]
        fig.legend([handles[n] for n in shown], shown, loc="upper center", ncol=len(shown), frameon=False)
        fig.align_ylabels(axes[:, 0])
        return _svg(fig, left=0.1, right=0.99, bottom=0.13, top=0.84, hspace=0.12, wspace=0.2)


def overview_margins(gears: Sequence[int], dm_three_mass_ms: Sequence[float], dm_detailed_ms: Sequence[float],
                     total_dead_time_ms: float, safety: float, affordable: Sequence[float], file_gain: float) -> str:
    """Across gears: the delay margins of P at the file's K against the dead time; K affordable against the file's K."""
    x = np.arange(len(gears))
    with matplotlib.rc_context(_RC):
        fig, (dm, k) = _subplots(1, 2, figsize=(6.9, 2.3))
        dm.semilogy(x, dm_three_mass_ms, marker="o", linestyle="none", label="three-mass")
        dm.semilogy(x, dm_detailed_ms, marker="s", linestyle="none", markerfacecolor="none", label="detailed")
        dm.axhline(total_dead_time_ms, color="#d62728", linewidth=0.9, label="total dead time")
        dm.axhline(safety * total_dead_time_ms, color="#d62728", linewidth=0.7, linestyle=":",
                   label=f"{safety:g} × dead time")
        log_ticks(dm.yaxis)
        dm.set_xticks(x, [str(g) for g in gears])
        dm.set_xlim(-0.5, len(gears) - 0.5)
        dm.set_xlabel("gear")
        dm.set_ylabel("delay margin of P (ms)")
        dm.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, frameon=False, fontsize=6.5)
        colours = ["#e15759" if a < file_gain else "#59a14f" for a in affordable]
        k.bar(x, affordable, color=colours, width=0.6, label="K affordable (red: below the file's K)")
        k.axhline(file_gain, color="black", linewidth=0.9, linestyle="-.", label=f"file's K = {file_gain:g}")
        k.set_xticks(x, [str(g) for g in gears])
        k.set_xlim(-0.5, len(gears) - 0.5)
        k.set_xlabel("gear")
        k.set_ylabel("gain (N m s/rad)")
        k.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=1, frameon=False, fontsize=6.5)
        return _svg(fig, left=0.09, right=0.99, bottom=0.18, top=0.79, wspace=0.3)


def overview_ratings(gears: Sequence[int], ratings: dict[str, dict[str, list[str]]],
                     best: dict[str, list[str | None]]) -> str:
    """Across gears: the rating of every strategy, one map per scenario, the best of each gear starred.

    ``ratings[scenario][strategy]`` holds the rating of each gear, ``best[scenario]`` the
    best strategy of each gear.
    """
    levels = list(RATING_COLOURS)
    cmap = matplotlib.colors.ListedColormap([RATING_COLOURS[lv] for lv in levels])
    scenarios = list(ratings)
    strategies_shown = max((len(v) for v in ratings.values()), default=1)
    with matplotlib.rc_context(_RC):
        fig, axes = _subplots(1, len(scenarios), figsize=(6.9, 0.28 * strategies_shown + 1.1), squeeze=False)
        for ax, scenario in zip(axes[0], scenarios):
            names = list(ratings[scenario])
            codes = np.array([[levels.index(v) for v in ratings[scenario][n]] for n in names], dtype=float)
            ax.pcolormesh(np.arange(len(gears) + 1), np.arange(len(names) + 1), codes, cmap=cmap, vmin=-0.5,
                          vmax=len(levels) - 0.5, edgecolors="white", linewidth=1.0)
            for j, b in enumerate(best[scenario]):
                if b is not None:
                    ax.text(j + 0.5, names.index(b) + 0.5, "★", ha="center", va="center", fontsize=8)
            ax.set_xticks(np.arange(len(gears)) + 0.5, [str(g) for g in gears])
            ax.set_yticks(np.arange(len(names)) + 0.5, names if ax is axes[0, 0] else [])
            ax.set_xlabel("gear")
            ax.invert_yaxis()
            ax.grid(False)
            ax.set_title(f'"{scenario}"')
        handles = [matplotlib.patches.Patch(color=RATING_COLOURS[lv], label=lv) for lv in levels]
        fig.legend(handles=handles + [matplotlib.lines.Line2D([], [], linestyle="none", marker="*", color="black",
                                                              label="best")],
                   loc="upper center", ncol=len(levels) + 1, frameon=False)
        return _svg(fig, left=0.14, right=0.99, bottom=0.3, top=0.7, wspace=0.08)


def _second_axis_ticks(ax, positions: np.ndarray, labels: Sequence[str], title: str) -> None:
    top = ax.secondary_xaxis("top")
    top.set_xticks(positions, labels)
    top.set_xlabel(title, fontsize=7)
    top.tick_params(labelsize=6.5)


def sweep_map(values: Sequence[str], totals_ms: np.ndarray, labels: list[str], stable: np.ndarray,
              file_index: float | None, margin_index: float | None, axis_title: str) -> str:
    """Stable (green) / unstable (red) cells: a row per strategy, a column per swept value.

    Columns are labelled with the values as given (``values``) and, on top, the total
    dead time; the file's dead time and the delay margin are marked where they fall.
    """
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 0.42 * len(labels) + 1.3))
        colours = matplotlib.colors.ListedColormap(["#e15759", "#59a14f"])
        ax.pcolormesh(np.arange(len(values) + 1), np.arange(len(labels) + 1), stable.astype(float),
                      cmap=colours, vmin=0, vmax=1, edgecolors="white", linewidth=0.5)
        _sweep_axes(ax, values, totals_ms, file_index, margin_index, axis_title)
        ax.set_yticks(np.arange(len(labels)) + 0.5, labels)
        ax.invert_yaxis()
        ax.grid(False)
        return _svg(fig, left=0.24, bottom=0.32 if len(labels) < 4 else 0.22, top=0.72 if len(labels) < 4 else 0.8)


def _sweep_axes(ax, values: Sequence[str], totals_ms: np.ndarray, file_index: float | None,
                margin_index: float | None, axis_title: str) -> None:
    """Cell-centred columns: the given values below, the total dead time on top, markers."""
    centres = np.arange(len(values)) + 0.5
    step = max(1, math.ceil(len(values) / 14))
    ax.set_xticks(centres[::step], list(values)[::step])
    ax.set_xlim(0, len(values))
    ax.set_xlabel(axis_title)
    _second_axis_ticks(ax, centres[::step], [f"{v:.3g}" for v in totals_ms[::step]], "total dead time (ms)")
    if file_index is not None:
        ax.axvline(file_index + 0.5, color="black", linewidth=1.4, linestyle="-")
        ax.text(file_index + 0.5, 1.0, " file", transform=ax.get_xaxis_transform(), fontsize=6.5, va="bottom")
    if margin_index is not None:
        ax.axvline(margin_index + 0.5, color="#9467bd", linewidth=1.4, linestyle=":")
        ax.text(margin_index + 0.5, 0.0, " delay margin", transform=ax.get_xaxis_transform(), fontsize=6.5,
                va="bottom", color="#9467bd")


def sweep_comfort(values: Sequence[str], totals_ms: np.ndarray, series: dict[str, np.ndarray],
                  file_index: float | None, margin_index: float | None, axis_title: str) -> str:
    """Oscillation over the swept values per strategy (gaps where unstable), columns as in sweep_map."""
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 2.6))
        centres = np.arange(len(values)) + 0.5
        for name, data in series.items():
            ax.plot(centres, data, marker=".", label=name, **_style(name))
        if any(np.any(np.isfinite(d) & (d > 0)) for d in series.values()):
            ax.set_yscale("log")
            log_ticks(ax.yaxis)
        _sweep_axes(ax, values, totals_ms, file_index, margin_index, axis_title)
        ax.set_ylabel("oscillation of y (rad/s)")
        fig.legend(loc="lower center", ncol=len(series), frameon=False)
        # the same left and right margins as sweep_map: the columns line up
        return _svg(fig, left=0.24, bottom=0.3, top=0.75)


def sweep_overview(gears: Sequence[int], values: Sequence[str], share: np.ndarray, title: str,
                   axis_title: str, file_index: float | None) -> str:
    """Gear × dead time map: the share of strategies (or the P loop) that is stable in each cell."""
    with matplotlib.rc_context(_RC):
        fig, ax = _subplots(figsize=(6.4, 0.35 * len(gears) + 1.4))
        mesh = ax.pcolormesh(np.arange(len(values) + 1), np.arange(len(gears) + 1), share, cmap="RdYlGn",
                             vmin=0, vmax=1, edgecolors="white", linewidth=0.5)
        centres = np.arange(len(values)) + 0.5
        step = max(1, math.ceil(len(values) / 14))
        ax.set_xticks(centres[::step], list(values)[::step])
        ax.set_xlim(0, len(values))
        ax.set_xlabel(axis_title)
        ax.set_yticks(np.arange(len(gears)) + 0.5, [str(g) for g in gears])
        ax.set_ylabel("gear")
        ax.invert_yaxis()
        if file_index is not None:
            ax.axvline(file_index + 0.5, color="black", linewidth=1.4)
        ax.grid(False)
        ax.set_title(title)
        fig.colorbar(mesh, ax=ax, label="share stable", fraction=0.04, pad=0.02)
        return _svg(fig, left=0.24, right=0.9, bottom=0.25, top=0.85)
