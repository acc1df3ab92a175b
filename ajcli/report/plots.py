"""Report plots as deterministic inline SVG strings (matplotlib, no date, fixed ids)."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..pipeline import GearDesign  # noqa: E402
from .. import strategies as registry  # noqa: E402
from ..simulation import Case, Trace  # noqa: E402
from ..vehicle import INERTIA_NAMES  # noqa: E402

_RC = {"svg.hashsalt": "ajcli", "svg.fonttype": "none", "font.size": 8, "axes.grid": True,
       "grid.alpha": 0.3, "axes.titlesize": 9, "legend.fontsize": 7, "figure.dpi": 100,
       "lines.linewidth": 1.2}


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


def _svg(fig, left: float = 0.11, right: float = 0.98, bottom: float = 0.14, top: float = 0.9,
         hspace: float | None = None) -> str:
    # fixed margins: a "tight" bounding box would draw every figure twice
    fig.subplots_adjust(left=left, right=right, bottom=bottom, top=top, hspace=hspace)
    buffer = io.StringIO()
    fig.savefig(buffer, format="svg", metadata={"Date": None, "Creator": None})
    plt.close(fig)
    root = ET.fromstring(buffer.getvalue())
    for meta in root.findall(f"{{{_SVG_NS}}}metadata"):
        root.remove(meta)
    _flatten(root)
    # the prefix table is global to ElementTree and other libraries change it: set ours each time
    ET.register_namespace("", _SVG_NS)
    ET.register_namespace("xlink", _XLINK_NS)
    return ET.tostring(root, encoding="unicode")     # no XML prolog inside HTML


def mode_shapes(gear: GearDesign) -> str:
    """The first two mode shapes, each inertia's angle reflected to the ICE shaft (paper Fig. 3/4)."""
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(6.4, 2.4))
        x = np.arange(len(INERTIA_NAMES))
        for mode, marker in zip(gear.structure.modal.modes[:2], ("o", "s")):
            ax.plot(x, [mode.shape[n] for n in INERTIA_NAMES], marker=marker,
                    label=f"{mode.frequency_hz:.2f} Hz, zeta {mode.damping_ratio:.3f}")
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.set_xticks(x, [n.replace("_", " ") for n in INERTIA_NAMES], rotation=20)
        ax.set_ylabel("reflected angle (normalised)")
        ax.set_title("Mode shapes of the first two modes")
        ax.legend(loc="best")
        return _svg(fig, bottom=0.24)


def bode(gear: GearDesign) -> str:
    """|L| and arg L of P feedback for K, 10 K, 20 K: three-mass (solid) and detailed (thin)."""
    r = gear.loop_response
    r_points = slice(None, None, 2)        # 300 points draw the curves smoothly
    with plt.rc_context(_RC):
        fig, (mag, phase) = plt.subplots(2, 1, figsize=(6.4, 3.6), sharex=True)
        for i, k in enumerate(r.gains):
            colour = f"C{i}"
            mag.semilogx(r.frequency_hz[r_points], 20 * np.log10(np.abs(r.three_mass[i]))[r_points], color=colour,
                         label=f"K = {k:g} N m s/rad, three-mass")
            mag.semilogx(r.frequency_hz[r_points], 20 * np.log10(np.abs(r.detailed[i]))[r_points], color=colour,
                         linewidth=0.7, linestyle="--", label=f"K = {k:g}, detailed chain")
        phase.semilogx(r.frequency_hz, np.degrees(np.unwrap(np.angle(r.three_mass[0]))), color="C0")
        phase.semilogx(r.frequency_hz, np.degrees(np.unwrap(np.angle(r.detailed[0]))), color="C0",
                       linewidth=0.7, linestyle="--")
        mag.axhline(0.0, color="black", linewidth=0.6)
        phase.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        mag.set_ylabel("|L| (dB)")
        phase.set_ylabel("arg L (deg)")
        phase.set_xlabel("frequency (Hz)")
        mag.set_title("Open loop of P feedback on the EM (phase: the same for every K)")
        mag.legend(loc="lower left", ncol=2)
        return _svg(fig, bottom=0.11, top=0.93, hspace=0.12)


def margin_over_gain(gear: GearDesign, total_dead_time: float, file_gain: float) -> str:
    """Continuous delay margin over the gain on both models, the loop's total dead time marked."""
    c = gear.control.curve
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(6.4, 2.6))
        ax.loglog(c.gains, 1e3 * c.three_mass, label="three-mass model")
        ax.loglog(c.gains, 1e3 * c.detailed, linestyle="--", label="detailed chain")
        ax.axhline(1e3 * total_dead_time, color="#d62728", linewidth=0.9,
                   label=f"total dead time {1e3 * total_dead_time:.1f} ms")
        ax.axvline(file_gain, color="black", linewidth=0.6, linestyle=":", label=f"file's K = {file_gain:g}")
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel("feedback gain K (N m s/rad)")
        ax.set_ylabel("delay margin (ms)")
        ax.set_title("Delay margin of P feedback over the gain")
        ax.legend(loc="best")
        return _svg(fig, bottom=0.17)


def load_change(cases: tuple[Case, ...], trace: Trace, gear: int, stable: dict[str, bool], title: str) -> str:
    """Acceleration, jerk, y, u_ICE, u_EM of the four strategies in one gear."""
    rows = [i for i, c in enumerate(cases) if c.gear == gear]
    signals = [("vehicle acceleration (m/s²)", trace.acceleration), ("jerk (m/s³)", trace.jerk),
               ("y = ω_em/i_g − ω_wheel (rad/s)", trace.y), ("u_ICE (N m)", trace.u_ice),
               ("u_EM (N m)", trace.u_em)]
    with plt.rc_context(_RC):
        fig, axes = plt.subplots(len(signals), 1, figsize=(6.4, 7.2), sharex=True)
        for ax, (label, data) in zip(axes, signals):
            settled = [data[i] for i in rows if stable.get(cases[i].strategy, True)]
            for i in rows:
                strategy = registry.get(cases[i].strategy)
                name = strategy.name + ("" if stable.get(strategy.name, True) else " (unstable)")
                ax.plot(*_envelope(trace.t, data[i]), color=strategy.colour, linestyle=strategy.line_style,
                        linewidth=strategy.line_width, label=name)
            if settled:                       # scale to the settling responses; an unstable one is clipped
                lo, hi = np.min(settled), np.max(settled)
                pad = 0.08 * (hi - lo) if hi > lo else 1.0
                ax.set_ylim(lo - pad, hi + pad)
            ax.set_ylabel(label, fontsize=7)
        axes[-1].set_xlabel("time (s)")
        axes[0].set_title(title)
        axes[0].legend(loc="best", ncol=2)
        fig.align_ylabels(axes)
        return _svg(fig, left=0.13, bottom=0.06, top=0.96, hspace=0.15)


def sweep_map(axis_ms: np.ndarray, labels: list[str], stable: np.ndarray, title: str) -> str:
    """Stable (green) / unstable (red) cells: one row per strategy, one column per dead time."""
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(6.4, 0.45 * len(labels) + 0.9))
        colours = matplotlib.colors.ListedColormap(["#d62728", "#2ca02c"])
        ax.pcolormesh(np.arange(len(axis_ms) + 1), np.arange(len(labels) + 1), stable.astype(float),
                      cmap=colours, vmin=0, vmax=1, edgecolors="white", linewidth=0.5)
        step = max(1, len(axis_ms) // 12)
        ax.set_xticks(np.arange(len(axis_ms))[::step] + 0.5, [f"{v:.0f}" for v in axis_ms[::step]])
        ax.set_yticks(np.arange(len(labels)) + 0.5, labels)
        ax.set_xlabel("total dead time (ms)")
        ax.set_title(title + " (green stable, red unstable)")
        ax.grid(False)
        return _svg(fig, left=0.22, bottom=0.3 if len(labels) < 4 else 0.18, top=0.85)


def sweep_comfort(axis_ms: np.ndarray, series: dict[str, np.ndarray], title: str) -> str:
    """Oscillation over the total dead time per strategy (gaps where unstable)."""
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(6.4, 2.4))
        for name, values in series.items():
            strategy = registry.get(name)
            ax.semilogy(axis_ms, values, marker=".", color=strategy.colour, linestyle=strategy.line_style,
                        label=name)
        ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel("total dead time (ms)")
        ax.set_ylabel("oscillation of y (rad/s)")
        ax.set_title(title)
        ax.legend(loc="best", ncol=2)
        return _svg(fig, left=0.13, bottom=0.17)
