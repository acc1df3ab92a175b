"""View model of the robustness report (robust.html) and of the design report's robustness section."""

from __future__ import annotations

from markupsafe import Markup

from .. import __version__
from ..robust import CaseSummary, RobustResult
from ..uncertainty import Parameter
from ..vehicle import Vehicle
from . import robust_plots
from .view import _report_date

__all__ = ["robust_view", "robustness_section"]

#: The interval's lower end above this is a design that fails too often to ship (red).
BAD_PROBABILITY = 0.05


def _cell(text: str, verdict: bool | None = None) -> dict:
    """A table cell of the robustness tables: green where good, red where bad."""
    return {"text": text, "cls": "" if verdict is None else ("ok" if verdict else "bad")}


def _num(value: float | None, fmt: str = ".3g", scale: float = 1.0, unit: str = "") -> str:
    if value is None:
        return "–"
    return f"{value * scale:{fmt}}" + (f" {unit}" if unit else "")


def _spread(p: Parameter, distribution: str) -> str:
    kind = "±" if distribution == "uniform" else "σ "
    return f"{kind}{1e3 * p.spread:g} ms" if not p.relative else f"{kind}{100 * p.spread:g} %"


def _nominal(p: Parameter, vehicle: Vehicle) -> str:
    if not p.relative:
        return f"{1e3 * p.nominal:g} ms"
    # friction and lash: one factor scales every coupling that has it; the nominal shown is the largest
    shared = {"friction": "hysteresis", "lash": "backlash"}.get(p.name)
    count = sum(getattr(c, shared) > 0 for c in vehicle.couplings) if shared else 1
    return f"{p.nominal:.4g}" + (f" (largest of {count})" if count > 1 else "")


def _bound(p: Parameter) -> str:
    """Where a draw is truncated: "≥ 0.1 × nominal", "≥ 0" (not "≥ 0 × nominal"), "≥ 0 s"."""
    if not p.relative:
        return f"≥ {p.lower:g} s"
    return f"≥ {p.lower:g} × nominal" if p.lower else "≥ 0"


def _uncertainty_table(result: RobustResult) -> dict:
    d = result.draws
    counts = d.truncated_by_parameter()
    rows = [[_cell(p.name.replace("_", " ")), _cell(_nominal(p, result.vehicle)), _cell(_spread(p, result.uncertainty.distribution)),
             _cell(_bound(p)), _cell(str(counts.get(p.name, 0)))]
            for p in d.parameters]
    return {"headers": ["parameter", "nominal", "spread", "bound", "draws truncated"], "rows": rows}


def _probability_cell(s: CaseSummary) -> dict:
    text = f"{100 * s.probability:.1f} % ({100 * s.interval[0]:.1f}–{100 * s.interval[1]:.1f} %)"
    return _cell(text, None if s.unstable == 0 and s.interval[1] < BAD_PROBABILITY else
                 (False if s.interval[0] > BAD_PROBABILITY else None))


def _summary_rows(result: RobustResult) -> dict:
    lash = result.crosses_lash
    rows = []
    for s in result.summaries:
        q = s.percentiles
        osc = q["oscillation"]
        impact = ([_cell(_num(q["impact_speed"]["p95"], ".3g") if q["impact_speed"] else "–")] if lash else [])
        rows.append([_cell(str(s.gear)), _cell(s.strategy), _cell(s.scenario), _probability_cell(s),
                     _cell(_num(s.nominal["oscillation"], ".3g") if s.nominal["stable"] else "unstable",
                           None if s.nominal["stable"] else False),
                     _cell(" / ".join(_num(osc[k], ".3g") for k in ("p5", "p50", "p95")) if osc else "–"),
                     _cell(_num(q["overshoot"]["p95"], ".1f", 100, "%") if q["overshoot"] else "–"),
                     _cell(_num(q["peak_jerk"]["p95"], ".3g", 1, "m/s³") if q["peak_jerk"] else "–"), *impact,
                     _cell(f"#{s.worst['sample']}" + ("" if s.worst["stable"] else " (unstable)"))])
    return {"headers": ["gear", "strategy", "scenario", "P(unstable) (95 % interval)", "nominal oscillation rad/s",
                        "oscillation p5 / p50 / p95 rad/s", "overshoot p95", "peak jerk p95"]
                       + (["impact speed p95 rad/s"] if lash else []) + ["worst sample"],
            "rows": rows}


def _facts(result: RobustResult) -> list[tuple[str, str]]:
    u, d = result.uncertainty, result.draws
    source = ("the file's [uncertainty] table" if u.from_file else
              "the defaults (the file has no [uncertainty] table)")
    return [("samples, seed", f"{result.samples}, {result.seed}"),
            ("sampling", f"scrambled Sobol sequence" if u.sampling == "sobol" else "Latin hypercube"),
            ("distribution", f"{u.distribution}, truncated at physical bounds"),
            ("uncertainty", source),
            ("samples with a truncated draw", f"{d.truncated_samples} of {result.samples}")]


def robustness_section(result: RobustResult) -> dict:
    """What the design report shows: the facts, the uncertainty, the summary table, one plot per scenario."""
    scenarios = list(dict.fromkeys(s.scenario for s in result.summaries))
    figures = [{"caption": f"Probability of instability, {name}",
                "svg": Markup(robust_plots.instability_bars([s for s in result.summaries if s.scenario == name],
                                                            f"Instability, {name}"))} for name in scenarios]
    return {"facts": _facts(result), "uncertainty": _uncertainty_table(result), "summary": _summary_rows(result),
            "figures": figures}


def robust_view(result: RobustResult) -> dict:
    """Everything ``robust.html.j2`` shows."""
    v = result.vehicle
    section = robustness_section(result)
    scenarios = list(dict.fromkeys(s.scenario for s in result.summaries))
    for name in scenarios:
        mine = [s for s in result.summaries if s.scenario == name]
        section["figures"].append({"caption": f"Oscillation over the samples, {name}",
                                   "svg": Markup(robust_plots.oscillation_ranges(mine, f"Oscillation, {name}"))})
    gears = []
    for gear in dict.fromkeys(s.gear for s in result.summaries):
        figures = []
        for name in scenarios:
            mine = [s for s in result.summaries if s.gear == gear and s.scenario == name]
            figures.append({"caption": f"What drives the oscillation: gear {gear}, {name}",
                            "svg": Markup(robust_plots.tornado(mine, f"Gear {gear}, {name}: sensitivity"))})
        gears.append({"title": f"Gear {gear}", "figures": figures})
    return {"title": f"Robustness: {v.name}", "vehicle_name": v.name, "vehicle_file": v.source,
            "version": __version__, "date": _report_date(), "section": section, "gears": gears}
