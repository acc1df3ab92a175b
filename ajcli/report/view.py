"""The report's view model: every number formatted here, templates only loop and print."""

from __future__ import annotations

import datetime as dt
import math
import os

from markupsafe import Markup

from .. import __version__, strategies as registry
from ..pipeline import DesignResult, GearDesign
from ..metrics import METRIC_DEFINITIONS, METRIC_NAMES, LoadChangeMetrics
from ..executor import parallel_map
from ..sweeps import SweepResult
from . import plots

METHOD = (
    "The detailed driveline has eight inertias (ICE, separation clutch, EM, gear clutch, input "
    "shaft, output shaft, final drive, vehicle) and seven couplings; its modes come from K v = w² M v, "
    "damping ratios from the damped eigenvalues.",
    "The three-mass control model (J1 = ICE, J2 = everything between damper and drive shaft at EM "
    "speed, J3 = vehicle at the wheel) has c1, c2 chosen so that its two modes have the detailed "
    "model's first two frequencies, and d1, d2 their damping ratios.",
    "The delay margin of P feedback u_EM = K (r − y) is the smallest delay that destabilises the "
    "loop, over every gain crossover, on the three-mass model and on the detailed chain. The sampled "
    "loop (zero-order hold at T0, dead times as delay states, fractional parts exact) is judged by "
    "its spectral radius at the file's dead times; stability is not monotonic in the delay.",
    "The feedforward on the ICE is flatness-based: a degree-9 trajectory of the flat output between "
    "the equilibria of the two ICE torques, lengthened if the ICE rate limit requires it.",
    "The compensated feedback observes the delayed state with a Luenberger observer fed with the "
    "inputs that acted on the plant, predicts the state over the measurement and actuator dead times "
    "with the commands already sent, and applies P feedback to the predicted output. With a perfect "
    "model its closed-loop eigenvalues do not depend on the dead times.",
    "Load changes run on the detailed nonlinear plant (damper characteristic with friction, lash, road "
    "load, EM saturation, ICE rate limit) with the dead times exact, the ECU sampled at T0.",
)


def _num(value: float | None, fmt: str = ".3g", scale: float = 1.0, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return f"{value * scale:{fmt}}{(' ' + unit) if unit else ''}"


def _cell(text: str, verdict: bool | None = None) -> dict:
    return {"text": text, "cls": "" if verdict is None else ("ok" if verdict else "bad")}


def _report_date() -> str:
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    when = dt.datetime.fromtimestamp(int(epoch), dt.timezone.utc) if epoch else dt.datetime.now(dt.timezone.utc)
    return when.strftime("%Y-%m-%d")


def _strategy_cell(m: LoadChangeMetrics, reference: LoadChangeMetrics | None) -> dict:
    if not m.stable:
        return _cell("unstable", False)
    text = f"{_num(m.oscillation, '.3g')} rad/s, {_num(m.overshoot, '.1f', 100)} %"
    verdict = None
    if reference is not None and reference.stable and reference.oscillation:
        verdict = m.oscillation <= 0.5 * reference.oscillation
    return _cell(text, verdict)


def _metrics_table(strategies: dict[str, LoadChangeMetrics]) -> dict:
    headers = ["strategy", "stable", "overshoot", "settling time", "response time", "peak jerk", "oscillation"]
    rows = []
    for name in registry.names():
        m = strategies[name]
        rows.append([_cell(name), _cell("yes" if m.stable else "no", m.stable),
                     _cell(_num(m.overshoot, ".1f", 100, "%")), _cell(_num(m.settling_time, ".3f", 1, "s")),
                     _cell(_num(m.response_time, ".3f", 1, "s")), _cell(_num(m.peak_jerk, ".3g", 1, "m/s³")),
                     _cell(_num(m.oscillation, ".3g", 1, "rad/s"))])
    return {"headers": headers, "rows": rows}


def _gear_view(result: DesignResult, gear: GearDesign) -> dict:
    v = result.vehicle
    s, c = gear.structure, gear.control
    m = s.three_mass
    p = c.p_control
    total = v.ecu.total_dead_time
    modes = [[_cell(str(i + 1)), _cell(_num(mode.frequency_hz, ".3f", 1, "Hz")), _cell(_num(mode.damping_ratio, ".3f")),
              _cell(mode.dominant_coupling.replace("_", " "))] for i, mode in enumerate(s.modal.modes)]
    p_rows = []
    for q in (p, *c.by_gain[1:]):
        p_rows.append([_cell(_num(q.gain, "g")), _cell(_num(q.three_mass.delay_margin, ".2f", 1e3, "ms")),
                       _cell(_num(q.three_mass.frequency, ".1f", 1, "rad/s")),
                       _cell(_num(q.detailed.delay_margin, ".2f", 1e3, "ms"), q.detailed.delay_margin > total),
                       _cell(_num(q.detailed.frequency, ".1f", 1, "rad/s")),
                       _cell(("stable" if q.sampled.stable else "unstable") + f" (ρ {q.sampled.spectral_radius:.4f})",
                             q.sampled.stable)])
    intervals = ", ".join(f"{1e3 * lo:.1f}–{1e3 * hi:.1f} ms" for lo, hi in p.sampled.stable_delay_intervals) or "none"
    facts = [
        ("gear ratio, total ratio i_g", f"{s.gear_ratio:.3f}, {s.total_ratio:.3f}"),
        ("three-mass J1, J2, J3", f"{m.J1:.4g}, {m.J2:.4g}, {m.J3:.4g} kg m²"),
        ("three-mass c1, d1", f"{m.c1:.4g} N m/rad, {m.d1:.3g} N m s/rad"),
        ("three-mass c2, d2 (at the wheel)", f"{m.c2:.4g} N m/rad, {m.d2:.3g} N m s/rad"),
        ("paper's shortcut c1 = c_td, c2 = c_ds: frequency error",
         ", ".join(f"{100 * e:+.1f} %" for e in s.identification.shortcut_frequency_error)),
        ("frequency-response error of u_EM → y up to 50 Hz", f"{100 * s.identification.frf_error:.1f} %"),
        ("sampled P loop stable for total dead times", f"{intervals} (scanned to {1e3 * p.sampled.scan_limit:.1f} ms)"),
        (f"largest gain with detailed margin ≥ {c.safety_factor:g} × total dead time", f"{c.affordable_gain:.4g} N m s/rad"),
        ("compensated loop on the detailed chain", ("stable" if gear.compensated.stable else "unstable")
         + f" (ρ {gear.compensated.spectral_radius_detailed:.4f})"),
    ]
    figures = [{"caption": "Mode shapes", "svg": Markup(plots.mode_shapes(gear))},
               {"caption": "Bode diagram of the P loop (paper Fig. 6)", "svg": Markup(plots.bode(gear))},
               {"caption": "Delay margin over the gain", "svg": Markup(plots.margin_over_gain(gear, total, v.controller.feedback_gain))}]
    scenarios = []
    for name, strategies in gear.scenarios.items():
        cases, trace = result.traces[name]
        stable = {k: mm.stable for k, mm in strategies.items()}
        scenarios.append({"name": name, "table": _metrics_table(strategies),
                          "svg": Markup(plots.load_change(cases, trace, s.gear, stable, f"{name}, gear {s.gear}"))})
    return {"id": f"gear-{s.gear}", "title": f"Gear {s.gear}", "facts": facts,
            "modes": {"headers": ["mode", "frequency", "damping ratio", "dominant coupling"], "rows": modes},
            "p_table": {"headers": ["K", "DM three-mass", "crossover", "DM detailed", "crossover", "sampled loop"],
                        "rows": p_rows},
            "figures": figures, "scenarios": scenarios}


def _strategy_definitions() -> list[tuple[str, str]]:
    """(name, one-line definition) of every strategy, from the registry."""
    return [(s.name, s.definition) for s in registry.strategies()]


def _gear_view_job(job: tuple[DesignResult, int]) -> dict:
    result, index = job
    return _gear_view(result, result.gears[index])


def design_view(result: DesignResult, jobs: int | None = None) -> dict:
    """Everything ``report.html.j2`` shows, as strings; the gears' plots drawn over ``jobs`` processes."""
    v = result.vehicle
    e = v.ecu
    total = e.total_dead_time
    summary = []
    comfort = []
    baseline = registry.baseline().name if registry.baseline() else None
    for gear in result.gears:
        s, p = gear.structure, gear.control.p_control
        f = s.modal.frequencies_hz
        summary.append([
            _cell(str(s.gear)), _cell(f"{f[0]:.2f}"), _cell(f"{f[1]:.1f}"),
            _cell(f"{s.three_mass.c1:.4g} / {s.three_mass.c2:.4g}"),
            _cell(_num(p.three_mass.delay_margin, ".1f", 1e3), p.three_mass.delay_margin > total),
            _cell(_num(p.detailed.delay_margin, ".1f", 1e3), p.detailed.delay_margin > total),
            _cell("stable" if p.sampled.stable else "unstable", p.sampled.stable),
            _cell(f"{gear.control.affordable_gain:.3g}"),
            _cell("stable" if gear.compensated.stable else "unstable", gear.compensated.stable)])
        for name, strategies in gear.scenarios.items():
            reference = strategies[baseline] if baseline else None
            comfort.append([_cell(str(s.gear)), _cell(name)] +
                           [_strategy_cell(strategies[k], None if k == baseline else reference)
                            for k in registry.names()])
    return {
        "title": f"Anti-jerk design: {v.name}",
        "vehicle_name": v.name, "vehicle_file": v.source, "version": __version__, "date": _report_date(),
        "ecu": [("sample time T0", f"{1e3 * e.sample_time:g} ms"),
                ("measurement dead time τ_ms", f"{1e3 * e.measurement_dead_time:g} ms"),
                ("actuator dead time τ_act", f"{1e3 * e.actuator_dead_time:g} ms"),
                ("total dead time τ_ms + τ_act + T0/2", f"{1e3 * total:g} ms"),
                ("feedback gain K", f"{v.controller.feedback_gain:g} N m s/rad"),
                ("observer bandwidth", f"{v.controller.observer_bandwidth:g} rad/s")],
        "summary": {"headers": ["gear", "f1 Hz", "f2 Hz", "c1 / c2 N m/rad", "DM 3-mass ms", "DM detailed ms",
                                "P at dead time", "K affordable", "compensated"], "rows": summary},
        "comfort": {"headers": ["gear", "scenario"] + list(registry.names()), "rows": comfort},
        "baseline": baseline or "",
        "strategy_definitions": _strategy_definitions(),
        "target_cost": _target_cost_table(result),
        "gears": list(parallel_map(_gear_view_job, [(result, i) for i in range(len(result.gears))], jobs)),
        "metric_definitions": [(name.replace("_", " "), METRIC_DEFINITIONS[name]) for name in METRIC_NAMES],
        "method": METHOD,
        "source_text": v.source_text,
    }


def _target_cost_table(result: DesignResult) -> dict:
    """The exported C step per gear and precision (``ajcli export``): multiply-adds and bytes."""
    rows = [[_cell(str(g.structure.gear)), _cell(c.precision), _cell(str(c.multiply_adds)),
             _cell(f"{c.constant_bytes} B"), _cell(f"{c.state_bytes} B")]
            for g in result.gears for c in g.compensated.target_cost]
    return {"headers": ["gear", "precision", "multiply-adds per step", "constants", "state per instance"],
            "rows": rows}


def sweep_view(result: SweepResult) -> dict:
    """Everything ``sweep.html.j2`` shows: per gear and gain a stability map and the comfort."""
    import numpy as np

    rows = result.rows
    sections = []
    for gear, gain in dict.fromkeys((r.gear, r.gain) for r in rows):
        mine = [r for r in rows if r.gear == gear and r.gain == gain]
        pairs = list(dict.fromkeys((r.measurement_dead_time, r.actuator_dead_time) for r in mine))
        totals = np.array([next(r.total_dead_time for r in mine if (r.measurement_dead_time, r.actuator_dead_time) == p)
                           for p in pairs]) * 1e3
        pick = {(r.strategy, r.measurement_dead_time, r.actuator_dead_time): r for r in mine}
        names = list(dict.fromkeys(r.strategy for r in mine))
        analysed = next((r.strategy for r in mine if r.analysis_stable is not None), None)   # the P-loop strategy
        labels = names + (["P exact (eigenvalues)"] if analysed else [])
        grid = np.array([[pick[(s,) + p].stable for p in pairs] for s in names]
                        + ([[pick[(analysed,) + p].analysis_stable for p in pairs]] if analysed else []))
        osc = {s: np.array([pick[(s,) + p].oscillation if pick[(s,) + p].stable else np.nan for p in pairs],
                           dtype=float) for s in names}
        title = f"Gear {gear}, K = {gain:g}"
        sections.append({"title": title,
                         "map": Markup(plots.sweep_map(totals, labels, grid, title)),
                         "comfort": Markup(plots.sweep_comfort(totals, osc, title + ": oscillation"))})
    return {"title": f"Dead-time sweep: {result.vehicle.name}", "vehicle_name": result.vehicle.name,
            "vehicle_file": result.vehicle.source, "mode": result.mode, "scenario": result.scenario,
            "version": __version__, "date": _report_date(), "sections": sections,
            "strategy_definitions": _strategy_definitions()}
