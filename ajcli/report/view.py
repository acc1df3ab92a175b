"""The report's view model: every number formatted here, templates only loop and print.

Numbers are shown to three significant figures (spectral radii, compared with 1,
to four decimals), frequencies in Hz, in Unicode notation.
"""

from __future__ import annotations

import datetime as dt
import math
import os

import numpy as np
from markupsafe import Markup

from .. import __version__
from .. import strategies as registry
from ..comfort import COMFORT_DEFINITIONS, JERK_LOWPASS_HZ, ComfortMetrics
from ..executor import Executor, parallel_map
from ..metrics import METRIC_DEFINITIONS, METRIC_NAMES, LoadChangeMetrics
from ..pipeline import DesignResult, GearDesign
from ..ploop import SampledVerdict
from ..rating import CRITERIA, Rating, best_strategy
from ..reversal import REVERSAL_DEFINITIONS
from ..sweeps import SweepResult
from ..vehicle import Vehicle
from . import plots

__all__ = ["design_view", "sweep_view", "load_change_window", "stable_intervals_text", "unicode_notation",
           "METHOD", "settling_text", "lash_label"]

METHOD = (
    "The detailed driveline has eight inertias (ICE, separation clutch, EM, gear clutch, input "
    "shaft, output shaft, final drive, vehicle) and seven couplings; its modes come from K v = ω² M v, "
    "damping ratios ζ from the damped eigenvalues.",
    "The three-mass control model (J1 = ICE, J2 = everything between damper and drive shaft at EM "
    "speed, J3 = vehicle at the wheel) has c1, c2 chosen so that its two modes have the detailed "
    "model's first two frequencies, and d1, d2 their damping ratios.",
    "The delay margin of P feedback u_EM = K (r − y) is the smallest delay that destabilises the "
    "loop, over every gain crossover, on the three-mass model and on the detailed chain. The sampled "
    "loop (zero-order hold at T0, dead times as delay states, fractional parts exact) is judged by "
    "its spectral radius ρ at the file's dead times; stability is not monotonic in the delay.",
    "The feedforward on the ICE is flatness-based: a degree-9 trajectory of the flat output between "
    "the equilibria of the two ICE torques, lengthened if the ICE rate limit requires it.",
    "The compensated feedback observes the delayed state with a Luenberger observer fed with the "
    "inputs that acted on the plant, predicts the state over the measurement and actuator dead times "
    "with the commands already sent, and applies P feedback to the predicted output. With a perfect "
    "model its closed-loop eigenvalues do not depend on the dead times.",
    "Load changes run on the detailed nonlinear plant (damper characteristic with friction, lash, road "
    "load, EM saturation, ICE rate limit) with the dead times exact, the ECU sampled at T0. Comfort "
    "follows ISO 2631-1:1997: the longitudinal acceleration weighted with Wd (band limits 0.4 Hz and "
    "100 Hz, acceleration-velocity transition at 2 Hz).",
    "Ratings: each load change is good, acceptable or poor by the worst of its oscillation, overshoot "
    "and residual weighted vibration against the [report] thresholds of the vehicle file, unstable "
    "when it does not settle. The recommendation per gear is the strategy with the best worst-case "
    "rating over the scenarios; plain P feedback gets the file's gain if its detailed delay margin "
    "keeps the safety factor, else the affordable gain; a strategy whose linear loop is unstable at "
    "the file's dead times is not recommended.",
)

_LEVEL_CLASS = {"good": "ok", "acceptable": "warn", "poor": "bad", "unstable": "bad"}


def _num(value: float | None, unit: str = "", scale: float = 1.0, digits: int = 3) -> str:
    """``value * scale`` to ``digits`` significant figures, with its unit; – for none, ∞ for infinity."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    v = value * scale
    text = f"{v:#.{digits}g}".rstrip(".")            # trailing zeros kept: 2.00, not 2
    if "e" in text and 1e-4 < abs(v) < 1e6:          # the same figures without an exponent where it fits
        text = f"{round(v, digits - 1 - math.floor(math.log10(abs(v)))):.0f}" if abs(v) >= 1 else \
            f"{v:.{digits - 1 - math.floor(math.log10(abs(v)))}f}"
    return f"{text} {unit}" if unit else text


def _cell(text: str, cls: str = "", href: str = "", note: int | None = None) -> dict:
    return {"text": text, "cls": cls, "href": href, "note": note}


def _verdict(ok: bool) -> str:
    return "ok" if ok else "bad"


def _report_date() -> str:
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    when = dt.datetime.fromtimestamp(int(epoch), dt.timezone.utc) if epoch else dt.datetime.now(dt.timezone.utc)
    return when.strftime("%Y-%m-%d")


#: ASCII notation in texts from elsewhere (docstrings, definitions) and its Unicode form in reports.
_UNICODE = (("m/s^1.75", "m/s¹·⁷⁵"), ("m/s^3", "m/s³"), ("m/s^2", "m/s²"), ("omega_em", "ω_EM"), ("omega_wheel", "ω_wheel"),
            ("omega", "ω"), ("zeta", "ζ"), ("tau_ms", "τ_ms"), ("tau_act", "τ_act"), ("kg m^2", "kg m²"))


def unicode_notation(text: str) -> str:
    """``text`` in the report's one notation (m/s³, ω, ζ, τ)."""
    for ascii_form, unicode_form in _UNICODE:
        text = text.replace(ascii_form, unicode_form)
    return text


class _Notes:
    """Numbered footnotes of the summary, each text once."""

    def __init__(self):
        self.texts: list[str] = []

    def add(self, text: str) -> int:
        if text not in self.texts:
            self.texts.append(text)
        return self.texts.index(text) + 1


def stable_intervals_text(sampled: SampledVerdict) -> str:
    """The stable total dead times, an interval that reaches the scan's end read as going on."""
    parts = []
    for lo, hi in sampled.stable_delay_intervals:
        if hi >= sampled.scan_limit * (1 - 1e-9):
            parts.append(f"{_num(lo, 'ms', 1e3)} to beyond {_num(hi, 'ms', 1e3)} (the end of the scan)")
        else:
            parts.append(f"{_num(lo, scale=1e3)}–{_num(hi, 'ms', 1e3)}")
    return ", ".join(parts) or f"none up to {_num(sampled.scan_limit, 'ms', 1e3)}"


def _nonlinearities(vehicle: Vehicle, saturated: bool) -> str:
    """What the simulated plant has that the linear loop does not: lash, friction, characteristics, saturation."""
    parts = []
    for c in vehicle.couplings:
        name = c.name.replace("_", " ")
        if c.backlash > 0:
            parts.append(f"{_num(c.backlash, 'rad')} of lash in the {name}")
        if c.hysteresis > 0:
            parts.append(f"{_num(c.hysteresis, 'N m')} of friction in the {name}")
        if c.characteristic is not None:
            parts.append(f"the {name}'s nonlinear characteristic")
    if saturated:
        parts.append("the EM at its torque limit")
    return ", ".join(parts) if parts else "road load only (the chain itself is linear)"


def _saturated(result: DesignResult, gear: int, strategy: str) -> bool:
    """The EM of ``strategy`` in ``gear`` reaches its torque limit in some scenario."""
    limit = result.vehicle.controller.em_torque_limit
    if limit is None:
        return False
    for cases, trace in result.traces.values():
        for i, c in enumerate(cases):
            if c.gear == gear and c.strategy == strategy and np.nanmax(np.abs(trace.u_em[i])) >= (1 - 1e-9) * limit:
                return True
    return False


def _linear_verdicts(gear: GearDesign) -> dict[str, tuple[bool, str]]:
    """Per strategy with a linear verdict at the file's dead times: (stable, what the verdict is of)."""
    out = {}
    p_loop = registry.p_loop_strategy()
    if p_loop is not None:
        out[p_loop.name] = (gear.control.p_control.sampled.stable, "the sampled linear P loop")
    for s in registry.strategies():
        if s.designed_for_dead_time:
            out[s.name] = (gear.compensated.stable, "the compensated loop on the linear detailed chain")
    return out


def _disagreement(result: DesignResult, gear: GearDesign, strategy: str, simulated: bool) -> str | None:
    """The footnote when the linear verdict and the nonlinear simulation of ``strategy`` disagree."""
    verdicts = _linear_verdicts(gear)
    if strategy not in verdicts or verdicts[strategy][0] == simulated:
        return None
    linear, what = verdicts[strategy]
    causes = _nonlinearities(result.vehicle, _saturated(result, gear.structure.gear, strategy))
    if simulated:
        return (f"Gear {gear.structure.gear}, {strategy}: {what} is unstable at the file's dead times, yet the "
                f"simulated load change settles. The simulation has what the linear loop does not: {causes}; "
                "these can hold an oscillation the linear loop lets grow. Not a safe operating point.")
    return (f"Gear {gear.structure.gear}, {strategy}: {what} is stable at the file's dead times, yet the "
            f"simulated load change does not settle. The simulation has what the linear loop does not: {causes} "
            "(a limit cycle of lash, friction or saturation).")


def _rating_cell(rating: Rating, m: LoadChangeMetrics, c: ComfortMetrics, best: bool,
                 note: int | None = None) -> dict:
    if rating.level == "unstable":
        return _cell("unstable", "bad", note=note)
    text = (f"{'★ ' if best else ''}{rating.level}: {_num(m.oscillation, 'rad/s')}, {_num(m.overshoot, '%', 100)}, "
            f"{_num(c.residual_mtvv, 'm/s²')}")
    return _cell(text, _LEVEL_CLASS[rating.level] + (" best" if best else ""), note=note)


def load_change_window(gear: GearDesign, scenario: str, start: float, transition: float,
                       end: float) -> tuple[float, float]:
    """The zoomed window of a load change: the transition and the settling of the slowest strategy that settles.

    A strategy settles when its settling time ends before the run does. The window
    runs from shortly before ``start`` to 1.25 times the later of the two, within the run.
    """
    settles = [m.settling_time for m in gear.scenarios[scenario].values()
               if m.stable and m.settling_time is not None and start + m.settling_time < end - 1e-9]
    length = 1.25 * max([transition] + settles)
    return max(start - 0.08 * length, start - 0.05, 0.0), min(start + length, end)


def _transition(result: DesignResult, scenario: str, gear: int) -> float:
    """From the load change to the gear's shared oscillation window (s): its longest planned transition."""
    cases, trace = result.traces[scenario]
    start = next(sc.start for sc in result.vehicle.scenarios if sc.name == scenario)
    return max(float(trace.window_start[i]) for i, c in enumerate(cases) if c.gear == gear) - start


def _two_lines(text: str) -> str:
    """``text`` that may break only before its parenthesis (a narrow table column)."""
    head, sep, tail = text.partition(" (")
    return head.replace(" ", "\u00a0") + (" (" + tail.replace(" ", "\u00a0") if sep else "")


def settling_text(m: LoadChangeMetrics, observed: float) -> str:
    """The settling time (s) as shown, or "not settled (> T s)" with T the time simulated after t0."""
    if m.stable and not m.settled:
        return f"not settled (> {observed:.3g} s)"
    return _num(m.settling_time)


_LOAD_HEADERS = ["scenario", "strategy", "rating", "overshoot (%)", "settling time (s)", "response time (s)",
                 "oscillation (rad/s)", "peak jerk (m/s³)", f"peak jerk, {JERK_LOWPASS_HZ:g} Hz low-pass (m/s³)",
                 "kick (m/s²)", "delay (s)", "a_w (m/s²)", "MTVV (m/s²)", "VDV (m/s¹·⁷⁵)", "residual MTVV (m/s²)"]


def _load_table(gear: GearDesign, observed: dict[str, float]) -> dict:
    """One row per scenario and strategy: the rating, today's metrics and the comfort figures (units in the headers).

    ``observed`` is the simulated time after the load change (s) per scenario. Strategies
    with identical results share a row (:func:`_identical_groups`).
    """
    rows, shown = [], []
    for name, per in gear.scenarios.items():
        best = _best(gear, name)
        for k, group in enumerate(_identical_groups(gear, name)):
            strategy = group[0]
            m, c, r = per[strategy], gear.comfort[name][strategy], gear.ratings[name][strategy]
            shown.append(m)
            rows.append([_cell(name if k == 0 else ""), _cell(("★\u00a0" if best in group else "") + strategy),
                         _cell(r.level, _LEVEL_CLASS[r.level]), _cell(_num(m.overshoot, scale=100)),
                         _cell(_two_lines(settling_text(m, observed[name])))]
                        + [_cell(_num(value, scale=scale)) for value, scale in (
                            (m.response_time, 1), (m.oscillation, 1),
                            (m.peak_jerk, 1), (c.peak_jerk_filtered, 1), (c.kick, 1), (c.response_delay, 1),
                            (c.a_w, 1), (c.mtvv, 1), (c.vdv, 1), (c.residual_mtvv, 1))])
    return _with_reversal_columns({"headers": _LOAD_HEADERS, "rows": rows, "wide": False}, shown)


#: Strategies that are another one by definition where their own case does not arise.
_REDUCES_TO = {"lash_aware": "compensated"}


def _identical_note(gear: GearDesign) -> str | None:
    """Which strategies the load table shows once because their results equal an earlier one's."""
    same = {}
    for name in gear.scenarios:
        for group in _identical_groups(gear, name):
            for other in group[1:]:
                same.setdefault((other, group[0]), []).append(name)
    if not same:
        return None
    return "; ".join(f"{other} = {first} in {', '.join(names)}" for (other, first), names in same.items()) \
        + " (identical results, one row)."


def _identical_groups(gear: GearDesign, scenario: str) -> list[list[str]]:
    """The scenario's strategies in registry order; a strategy that reduces to another one by
    its definition shares that one's row when their results are identical.

    ``lash_aware`` is ``compensated`` where nothing reverses the lash torque: one row then.
    """
    per, comfort = gear.scenarios[scenario], gear.comfort[scenario]
    groups: list[list[str]] = []
    for n in (n for n in registry.names() if n in per):
        same = next((g for g in groups if _REDUCES_TO.get(n) == g[0] and per[g[0]] == per[n]
                     and comfort[g[0]] == comfort[n]), None)
        if same is None:
            groups.append([n])
        else:
            same.append(n)
    return groups


def _with_reversal_columns(table: dict, per_row: list[LoadChangeMetrics]) -> dict:
    """The load table with impact speed, lash crossings and time in gap when some case crosses a lash."""
    if all(m.lash_crossings is None for m in per_row):
        return table
    table = {"wide": True,                           # printed on a landscape page (report.css)
             "headers": table["headers"] + ["impact speed (rad/s)", "lash crossings", "time in gap (s)"],
             "rows": [row + [_cell(_num(m.impact_speed)), _cell("–" if m.lash_crossings is None else str(m.lash_crossings)),
                             _cell(_num(m.gap_time))] for row, m in zip(table["rows"], per_row)]}
    return table


def _best(gear: GearDesign, scenario: str) -> str | None:
    return best_strategy(gear.ratings.get(scenario, {}))


def _gear_view(result: DesignResult, gear: GearDesign) -> dict:
    v = result.vehicle
    s, c = gear.structure, gear.control
    m = s.three_mass
    p = c.p_control
    total = v.ecu.total_dead_time
    k_file = v.controller.feedback_gain
    modes = [[_cell(str(i + 1)), _cell(_num(mode.frequency_hz, "Hz")), _cell(_num(mode.damping_ratio)),
              _cell(mode.dominant_coupling.replace("_", " "))] for i, mode in enumerate(s.modal.modes)]
    p_rows = []
    for q in (p, *c.by_gain[1:]):
        p_rows.append([_cell(_num(q.gain)), _cell(_num(q.three_mass.delay_margin, "ms", 1e3)),
                       _cell(_num(q.three_mass.frequency, "Hz", 1 / (2 * math.pi))),
                       _cell(_num(q.detailed.delay_margin, "ms", 1e3), _verdict(q.detailed.delay_margin > total)),
                       _cell(_num(q.detailed.frequency, "Hz", 1 / (2 * math.pi))),
                       _cell(("stable" if q.sampled.stable else "unstable")
                             + f" (ρ = {q.sampled.spectral_radius:.4f})", _verdict(q.sampled.stable))])
    facts = [
        ("gear ratio, total ratio i_g", f"{_num(s.gear_ratio)}, {_num(s.total_ratio)}"),
        ("three-mass J1, J2, J3", f"{_num(m.J1)}, {_num(m.J2)}, {_num(m.J3)} kg m²"),
        ("three-mass c1, d1", f"{_num(m.c1, 'N m/rad')}, {_num(m.d1, 'N m s/rad')}"),
        ("three-mass c2, d2 (at the wheel)", f"{_num(m.c2, 'N m/rad')}, {_num(m.d2, 'N m s/rad')}"),
        ("shortcut c1 = c_td, c2 = c_ds, frequency errors: paper's J (J2 = J_EM, J3 = m r²); lumped J",
         "; ".join(", ".join(f"{100 * e:+.2g} %" for e in errors) for errors in (
             s.identification.shortcut_frequency_error, s.identification.lumped_shortcut_frequency_error))),
        ("frequency-response error of u_EM → y up to 50 Hz", _num(s.identification.frf_error, "%", 100)),
    ]
    p_facts = [
        ("sampled P loop (file's K) stable for total dead times", stable_intervals_text(p.sampled)),
        (f"largest gain with detailed margin ≥ {c.safety_factor:g} × total dead time (K affordable)",
         _num(c.affordable_gain, "N m s/rad") + ("" if c.affordable_gain >= k_file else
                                                 f", below the file's K = {_num(k_file)}")),
        ("compensated loop on the detailed chain", ("stable" if gear.compensated.stable else "unstable")
         + f" (ρ = {gear.compensated.spectral_radius_detailed:.4f})"),
    ]
    panels, observed = [], {}
    for name in gear.scenarios:
        cases, trace = result.traces[name]
        scenario = next(sc for sc in v.scenarios if sc.name == name)
        observed[name] = float(trace.t[-1]) - scenario.start
        window = load_change_window(gear, name, scenario.start, _transition(result, name, s.gear), float(trace.t[-1]))
        stable = {k: mm.stable for k, mm in gear.scenarios[name].items()}
        panels.append(plots.LoadChangePanel(name, cases, trace, stable, window))
    rec = gear.recommendation
    notes = list(dict.fromkeys(text for per in gear.scenarios.values() for k, mm in per.items()
                               if (text := _disagreement(result, gear, k, mm.stable))))
    if (same := _identical_note(gear)) is not None:
        facts.append(("shown once in the load-change table", same))
    return {"id": f"gear-{s.gear}", "title": f"Gear {s.gear}", "facts": facts,
            "recommendation": _recommendation_text(rec),
            "modes": {"headers": ["mode", "frequency", "damping ratio ζ", "dominant coupling"], "rows": modes},
            "mode_figure": Markup(plots.mode_shapes(gear)),
            "p_table": {"headers": ["K (N m s/rad)", "DM three-mass", "crossover", "DM detailed", "crossover",
                                    "sampled loop at the file's dead times"], "rows": p_rows},
            "p_facts": p_facts,
            "bode": Markup(plots.bode(gear)),
            "margin": Markup(plots.margin_over_gain(gear, total, k_file)),
            "load_table": _load_table(gear, observed), "notes": notes,
            "load_figure": Markup(plots.load_changes(panels, s.gear)),
            "lash_figure": _lash_figure(panels, s.gear, v)}


def _lash_figure(panels: list, gear: int, vehicle: Vehicle) -> Markup | None:
    """The lash panel of the scenarios that cross the lash in ``gear`` (None if none does)."""
    crossing = [p for p in panels if plots.crosses_lash(p, gear)]
    return Markup(plots.lash_panel(crossing, gear, lash_label(vehicle))) if crossing else None


def lash_label(vehicle: Vehicle) -> str:
    """Which lash the lash panel shows: the widest (the first of equals, as ``Plant.lash_coupling``), by name."""
    lashes = [c for c in vehicle.couplings if c.backlash > 0]
    shown = max(lashes, key=lambda c: c.backlash)
    label = f"{shown.name.replace('_', ' ')} lash ({_num(shown.backlash, 'rad')})"
    return label if len(lashes) == 1 else f"{label}, the widest of {len(lashes)}"


def _recommendation_text(rec) -> str:
    if rec is None or rec.strategy is None:
        return "no strategy settles in every scenario"
    gain = "" if rec.gain is None else f" with K = {_num(rec.gain, 'N m s/rad')}"
    return f"{rec.strategy}{gain} ({rec.rating}): {rec.reason}"


def _gear_view_job(job: tuple[DesignResult, int]) -> dict:
    result, index = job
    return _gear_view(result, result.gears[index])


def _summary(result: DesignResult, notes: _Notes) -> dict:
    v = result.vehicle
    total = v.ecu.total_dead_time
    k_file = v.controller.feedback_gain
    p_loop = registry.p_loop_strategy()
    rows = []
    for gear in result.gears:
        s, p = gear.structure, gear.control.p_control
        f = s.modal.frequencies_hz
        href = f"#gear-{s.gear}"
        dm_note = None
        if p.detailed.delay_margin <= total and p.sampled.stable:
            dm_note = notes.add(
                "A continuous delay margin below the total dead time next to a stable sampled loop is no "
                "contradiction: the sampled loop holds the command over T0 and its stability is not monotonic "
                "in the dead time (see the stable intervals of the gear).")
        p_note = None
        if p_loop is not None:
            simulated = all(per[p_loop.name].stable for per in gear.scenarios.values() if p_loop.name in per)
            text = _disagreement(result, gear, p_loop.name, simulated)
            p_note = notes.add(text) if text else None
        comp_note = None
        for strat in registry.strategies():
            if strat.designed_for_dead_time:
                sim = all(per[strat.name].stable for per in gear.scenarios.values() if strat.name in per)
                text = _disagreement(result, gear, strat.name, sim)
                comp_note = notes.add(text) if text else comp_note
        affordable = gear.control.affordable_gain
        rows.append([
            _cell(str(s.gear), href=href), _cell(_num(f[0])), _cell(_num(f[1])),
            _cell(_num(p.three_mass.delay_margin, scale=1e3), _verdict(p.three_mass.delay_margin > total)),
            _cell(_num(p.detailed.delay_margin, scale=1e3), _verdict(p.detailed.delay_margin > total), note=dm_note),
            _cell("stable" if p.sampled.stable else "unstable", _verdict(p.sampled.stable), note=p_note),
            _cell(_num(affordable), _verdict(affordable >= k_file)),
            _cell("stable" if gear.compensated.stable else "unstable", _verdict(gear.compensated.stable),
                  note=comp_note)])
    return {"headers": ["gear", "f1 (Hz)", "f2 (Hz)", "DM three-mass (ms)", "DM detailed (ms)", "P at dead time",
                        "K affordable (N m s/rad)", "compensated"], "rows": rows}


def _ratings_table(result: DesignResult, notes: _Notes) -> dict:
    rows = []
    names = registry.names()
    for gear in result.gears:
        first = True
        for scenario, per in gear.scenarios.items():
            best = _best(gear, scenario)
            cells = [_cell(str(gear.structure.gear) if first else "", href=f"#gear-{gear.structure.gear}"),
                     _cell(scenario)]
            first = False
            for k in names:
                if k not in per:
                    cells.append(_cell("–"))
                    continue
                text = _disagreement(result, gear, k, per[k].stable)
                cells.append(_rating_cell(gear.ratings[scenario][k], per[k], gear.comfort[scenario][k], k == best,
                                          notes.add(text) if text else None))
            rows.append(cells)
    return {"headers": ["gear", "scenario", *names], "rows": rows}


def _recommendations(result: DesignResult) -> dict:
    rows = []
    for gear in result.gears:
        rec = gear.recommendation
        g = gear.structure.gear
        if rec is None or rec.strategy is None:
            rows.append([_cell(str(g), href=f"#gear-{g}"), _cell("none", "bad"), _cell("–"), _cell("unstable", "bad"),
                         _cell("no strategy settles in every scenario")])
            continue
        gain = "not used" if rec.gain is None else _num(rec.gain) + ("" if rec.gain_simulated else " (not simulated)")
        rows.append([_cell(str(g), href=f"#gear-{g}"), _cell(rec.strategy), _cell(gain),
                     _cell(rec.rating, _LEVEL_CLASS[rec.rating]), _cell(rec.reason)])
    return {"headers": ["gear", "strategy", "K (N m s/rad)", "worst rating", "why"], "rows": rows}


def _overview(result: DesignResult) -> tuple[str, str]:
    v = result.vehicle
    gears = [g.structure.gear for g in result.gears]
    scenarios = list(result.gears[0].scenarios) if result.gears else []
    ratings = {sc: {k: [g.ratings[sc][k].level for g in result.gears] for k in registry.names()
                    if k in result.gears[0].ratings.get(sc, {})} for sc in scenarios}
    best = {sc: [_best(g, sc) for g in result.gears] for sc in scenarios}
    return (plots.overview_margins(gears, [1e3 * g.control.p_control.three_mass.delay_margin for g in result.gears],
                                   [1e3 * g.control.p_control.detailed.delay_margin for g in result.gears],
                                   1e3 * v.ecu.total_dead_time, result.gears[0].control.safety_factor,
                                   [g.control.affordable_gain for g in result.gears], v.controller.feedback_gain),
            plots.overview_ratings(gears, ratings, best))


def _thresholds(v: Vehicle) -> list[list[dict]]:
    t = v.report
    return [[_cell(label), _cell(f"≤ {_num(getattr(t, name + '_good'), unit, scale)}", "ok"),
             _cell(f"≤ {_num(getattr(t, name + '_acceptable'), unit, scale)}", "warn"),
             _cell(f"[report] {name}_good, {name}_acceptable")]
            for name, label, unit, scale in CRITERIA]


def design_view(result: DesignResult, jobs: int | None = None, executor: Executor | None = None) -> dict:
    """Everything ``report.html.j2`` shows, as strings; the gears' plots drawn over ``jobs`` processes
    (or on ``executor``)."""
    v = result.vehicle
    e = v.ecu
    notes = _Notes()
    summary = _summary(result, notes)
    ratings = _ratings_table(result, notes)
    tasks = [(result, i) for i in range(len(result.gears))]
    gears = list(executor.map(_gear_view_job, tasks) if executor is not None
                 else parallel_map(_gear_view_job, tasks, jobs))
    toc = [("recommendation", "Recommendation per gear"), ("overview", "Overview across gears"),
           ("margins", "Margins and gains per gear"), ("ratings", "Ratings per gear and scenario"),
           ("strategies", "Strategies and thresholds")]
    target_cost = _target_cost_table(result)
    toc += [("target-cost", "The compensated controller on the ECU")] if target_cost["rows"] else []
    toc += [(g["id"], g["title"]) for g in gears] + [("appendix", "Appendix: method and definitions")]
    return {
        "title": f"Anti-jerk design: {v.name}",
        "vehicle_name": v.name, "vehicle_file": v.source, "version": __version__, "date": _report_date(),
        "toc": toc,
        "ecu": [("sample time T0", _num(e.sample_time, "ms", 1e3)),
                ("measurement dead time τ_ms", _num(e.measurement_dead_time, "ms", 1e3)),
                ("actuator dead time τ_act", _num(e.actuator_dead_time, "ms", 1e3)),
                ("total dead time τ_ms + τ_act + T0/2", _num(e.total_dead_time, "ms", 1e3)),
                ("feedback gain K", _num(v.controller.feedback_gain, "N m s/rad")),
                ("observer bandwidth", _num(v.controller.observer_bandwidth, "rad/s"))],
        "recommendations": _recommendations(result),
        "overview": [Markup(svg) for svg in _overview(result)] if result.gears else [],
        "summary": summary, "ratings": ratings, "notes": notes.texts,
        "strategy_definitions": [(s.name, unicode_notation(s.definition)) for s in registry.strategies()],
        "target_cost": target_cost,
        "thresholds": {"headers": ["criterion", "good", "acceptable", "vehicle-file keys"], "rows": _thresholds(v)},
        "gears": gears,
        "metric_definitions": [(name.replace("_", " "), unicode_notation(METRIC_DEFINITIONS[name]))
                               for name in METRIC_NAMES]
        + [(name.replace("_", " "), unicode_notation(text)) for name, text in COMFORT_DEFINITIONS.items()]
        + [(name.replace("_", " "), unicode_notation(text)) for name, text in REVERSAL_DEFINITIONS.items()],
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


def _ms(value: float) -> str:
    """A dead time in ms as the user typed it (no float noise)."""
    return f"{round(1e3 * value, 9):g}"


def _position(target: float | None, totals: np.ndarray) -> float | None:
    """Fractional column index of ``target`` on increasing ``totals``; None outside or unordered."""
    if target is None or not math.isfinite(target) or totals.size == 0:
        return None
    if totals.size == 1:
        return 0.0 if math.isclose(target, totals[0], rel_tol=1e-9) else None
    if np.any(np.diff(totals) <= 0) or not totals[0] <= target <= totals[-1]:
        return None
    return float(np.interp(target, totals, np.arange(totals.size)))


def sweep_view(result: SweepResult) -> dict:
    """Everything ``sweep.html.j2`` shows: per scenario, gear and gain a stability map, the comfort and a table.

    Columns are the swept dead-time pairs in the order given, labelled with the
    values as given (τ_ms, τ_act or both, in ms) and with the total dead time on a
    second axis; the file's dead time and the P loop's delay margin are marked.
    """
    rows = result.rows
    v = result.vehicle
    e = v.ecu
    pairs = list(dict.fromkeys((r.measurement_dead_time, r.actuator_dead_time) for r in rows))
    if len({a for _, a in pairs}) == 1:
        values, axis_title = [_ms(m) for m, _ in pairs], "measurement dead time τ_ms (ms), as given"
    elif len({m for m, _ in pairs}) == 1:
        values, axis_title = [_ms(a) for _, a in pairs], "actuator dead time τ_act (ms), as given"
    else:
        values, axis_title = [f"{_ms(m)}/{_ms(a)}" for m, a in pairs], "τ_ms / τ_act (ms), as given"
    totals = np.array([m + a + 0.5 * e.sample_time for m, a in pairs])
    file_pair = (e.measurement_dead_time, e.actuator_dead_time)
    exact = [i for i, p in enumerate(pairs) if all(math.isclose(x, y, abs_tol=1e-12) for x, y in zip(p, file_pair))]
    file_index = float(exact[0]) if exact else _position(e.total_dead_time, totals)
    p_loop = registry.p_loop_strategy()
    names = [n for n in registry.names() if any(r.strategy == n for r in rows)]
    pick = {(r.scenario, r.gear, r.gain, r.strategy, r.measurement_dead_time, r.actuator_dead_time): r for r in rows}
    scenarios = list(dict.fromkeys(r.scenario for r in rows))
    gears = list(dict.fromkeys(r.gear for r in rows))
    gains = list(dict.fromkeys(r.gain for r in rows))
    sections, overviews = [], []
    for scenario in scenarios:
        for gain in gains:
            share = np.array([[np.mean([pick[(scenario, g, gain, n) + p].stable for n in names]) for p in pairs]
                              for g in gears])
            overviews.append(Markup(plots.sweep_overview(
                gears, values, share, f'"{scenario}", K = {_num(gain)}: share of the strategies that settle',
                axis_title, file_index)))
        for gear in gears:
            for gain in gains:
                key = (scenario, gear, gain)
                labels = list(names)
                grid = [[pick[key + (n,) + p].stable for p in pairs] for n in names]
                margin = None
                if p_loop is not None and p_loop.name in names:
                    labels.append("P exact (eigenvalues)")
                    grid.append([bool(pick[key + (p_loop.name,) + p].analysis_stable) for p in pairs])
                    margin = pick[key + (p_loop.name,) + pairs[0]].delay_margin_detailed
                margin_index = _position(margin, totals)
                osc = {n: np.array([pick[key + (n,) + p].oscillation if pick[key + (n,) + p].stable else np.nan
                                    for p in pairs], dtype=float) for n in names}
                title = f'"{scenario}", gear {gear}, K = {_num(gain)}'
                table = {"headers": ["strategy"] + values,
                         "rows": [[_cell(n)] + [_cell(_num(pick[key + (n,) + p].oscillation))
                                                if pick[key + (n,) + p].stable else _cell("unstable", "bad")
                                                for p in pairs] for n in names]}
                table["rows"].append([_cell("total dead time (ms)")] + [_cell(_num(t, scale=1e3)) for t in totals])
                sections.append({
                    "id": f"s-{len(sections) + 1}", "title": title,
                    "margin": "–" if margin is None else _num(margin, "ms", 1e3),
                    "map": Markup(plots.sweep_map(values, 1e3 * totals, labels, np.array(grid), file_index,
                                                  margin_index, axis_title)),
                    "comfort": Markup(plots.sweep_comfort(values, 1e3 * totals, osc, file_index, margin_index,
                                                          axis_title)),
                    "table": table})
    return {"title": f"Dead-time sweep: {v.name}", "vehicle_name": v.name, "vehicle_file": v.source,
            "mode": result.mode, "scenario": ", ".join(scenarios), "version": __version__, "date": _report_date(),
            "file_dead_time": f"τ_ms = {_ms(e.measurement_dead_time)} ms, τ_act = {_ms(e.actuator_dead_time)} ms, "
                              f"total {_num(e.total_dead_time, 'ms', 1e3)}",
            "overviews": overviews, "sections": sections,
            "strategy_definitions": [(s.name, unicode_notation(s.definition)) for s in registry.strategies()
                                     if s.name in names]}
