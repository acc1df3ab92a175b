"""Text forms of a sweep: the stability map for the terminal and CSV."""

from __future__ import annotations

import csv
import io
import math

from .sweeps import COLUMNS, SweepResult
from .tables import csv_cell

__all__ = ["stability_map", "to_csv"]

STABLE, UNSTABLE = "o", "X"


def stability_map(result: SweepResult) -> str:
    """Per gear and gain, a line per strategy: one mark per dead-time pair, ``|`` at the delay margin.

    Columns are the swept (tau_ms, tau_act) pairs in order; the header gives
    their total dead time tau_ms + tau_act + T0/2 in ms.
    """
    rows = result.rows
    pairs = list(dict.fromkeys((r.measurement_dead_time, r.actuator_dead_time) for r in rows))
    totals = {(r.measurement_dead_time, r.actuator_dead_time): r.total_dead_time for r in rows}
    width = max(len(f"{1e3 * t:.0f}") for t in totals.values()) + 1
    lines = [f"{result.vehicle.name}: scenario {result.scenario}, mode {result.mode}",
             "'P exact': the sampled detailed P loop's eigenvalues at each dead time",
             f"{STABLE} stable, {UNSTABLE} unstable; '|' where the total dead time passes the detailed "
             "chain's continuous delay margin of P feedback",
             ""]
    header = "total dead time ms".rjust(27) + " " + "".join(f"{1e3 * totals[p]:.0f}".rjust(width) for p in pairs)
    lines.append(header)
    keys = list(dict.fromkeys((r.scenario, r.gear, r.gain) for r in rows))
    index = {(r.scenario, r.gear, r.gain, r.strategy, r.measurement_dead_time, r.actuator_dead_time): r
             for r in rows}
    several = len({r.scenario for r in rows}) > 1
    strategies = list(dict.fromkeys(r.strategy for r in rows))
    analysed = next((r.strategy for r in rows if r.analysis_stable is not None), None)   # the P-loop strategy
    for scenario, gear, gain in keys:
        margin = index[(scenario, gear, gain, analysed) + pairs[0]].delay_margin_detailed if analysed else None
        if several:
            lines.append(f"scenario {scenario}")
        for strategy in strategies + (["analysis"] if analysed else []):
            cells = []
            for p in pairs:
                row = index[(scenario, gear, gain, analysed if strategy == "analysis" else strategy) + p]
                ok = row.analysis_stable if strategy == "analysis" else row.stable
                mark = STABLE if ok else UNSTABLE
                crossed = margin is not None and math.isfinite(margin) and totals[p] > margin and \
                    (p == pairs[0] or totals[pairs[pairs.index(p) - 1]] <= margin)
                cells.append(("|" if crossed else " ").rjust(width - 1) + mark)
            label = f"gear {gear} K={gain:g} {strategy if strategy != 'analysis' else 'P exact'}"
            lines.append(label.rjust(27)[:27] + " " + "".join(cells))
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def to_csv(result: SweepResult) -> str:
    """A header and one line per row; empty cells for null values, booleans ``true``/``false``."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for r in result.rows:
        writer.writerow([csv_cell(getattr(r, c)) for c in COLUMNS])
    return buffer.getvalue()
