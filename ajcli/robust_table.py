"""Terminal tables of ``ajcli robust`` (a run's summary, one sample alone)."""

from __future__ import annotations

from .robust import VALUE_METRICS, RobustResult, significant_correlation
from .tables import render_table

__all__ = ["summary_table", "sample_table"]


def _g(value: float | None, fmt: str = ".3g") -> str:
    return "-" if value is None else f"{value:{fmt}}"


def summary_table(result: RobustResult) -> str:
    """Per gear, strategy and scenario: P(unstable) with its interval, oscillation percentiles, drivers."""
    lash = result.crosses_lash
    headers = ["gear", "strategy", "scenario", "P(unstable)", "95 % CI", "osc p5", "p50", "p95 rad/s"] \
        + (["impact p95 rad/s"] if lash else []) + ["worst", "drives oscillation", "drives instability"]
    rows = []
    for s in result.summaries:
        osc = s.percentiles["oscillation"] or {}
        impact = [_g((s.percentiles["impact_speed"] or {}).get("p95"))] if lash else []
        drivers = []
        for target in ("oscillation", "instability"):
            top = s.driver(target)
            drivers.append(f"{top[0]} ({top[1]:+.2f})" if top else "-")
        rows.append([str(s.gear), s.strategy, s.scenario, f"{100 * s.probability:.1f} %",
                     f"{100 * s.interval[0]:.1f}-{100 * s.interval[1]:.1f} %", _g(osc.get("p5")),
                     _g(osc.get("p50")), _g(osc.get("p95")), *impact, f"#{s.worst['sample']}", *drivers])
    d = result.draws
    truncated = d.truncated_samples
    threshold = significant_correlation(result.samples, len(d.parameters))
    limit = "" if threshold is None else f"|rho| > {threshold:.2f} at {result.samples} samples: "
    note = (f"{result.samples} samples, seed {result.seed}, {result.uncertainty.sampling} "
            f"{result.uncertainty.distribution}, {len(d.parameters)} parameters"
            f"{'' if result.uncertainty.from_file else ' (default uncertainty: the file has no [uncertainty])'}; "
            f"{truncated} sample{'s' * (truncated != 1)} truncated at a physical bound; "
            f"drivers: the parameter with the largest Spearman rank correlation, where significant ({limit}"
            f"5 % family-wise over the {len(d.parameters)} parameters), else -")
    return render_table(headers, rows) + "\n" + note + "\n"


def sample_table(index: int, values: dict[str, float], rows: list[dict]) -> str:
    """One sample: its parameters, then its metrics per case."""
    params = render_table(["parameter", "value"], [[k, f"{v:.6g}"] for k, v in values.items()]) if values else \
        "no uncertain parameter"
    headers = ["gear", "strategy", "scenario", "stable"] + list(VALUE_METRICS)
    body = [[str(r["gear"]), r["strategy"], r["scenario"], "yes" if r["stable"] else "NO"]
            + [("yes" if r[m] else "no") if m == "settled" else _g(r[m], ".4g") for m in VALUE_METRICS] for r in rows]
    return (f"sample {index}\n" + params + "\n(relative parameters are factors of the nominal value, dead "
            "times in s)\n\n" + render_table(headers, body) + "\n")
