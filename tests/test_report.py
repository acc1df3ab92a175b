import io
import re
import subprocess
import sys
import zipfile
from html.parser import HTMLParser
from pathlib import Path

import pytest

from ajcli.pipeline import design
from ajcli.errors import AjcliError
from ajcli.report import plots
from ajcli.report.build import design_report_html, sweep_report_html
from ajcli.report.render import html_to_pdf
from ajcli.sweeps import sweep
from ajcli.vehicle import parse_vehicle

from references import ROOT, SEDAN, assert_headed_tables, edited

NASTY = '<script>alert("x")</script> & Co'


class Outline(HTMLParser):
    """Sections, plots per section and every URL-bearing attribute of a page."""

    def __init__(self):
        super().__init__()
        self.sections, self.urls, self.scripts = [], [], 0
        self._current = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "section":
            self._current = {"class": attrs.get("class"), "id": attrs.get("id"), "svg": 0}
            self.sections.append(self._current)
        if tag == "svg" and self._current is not None:
            self._current["svg"] += 1
        if tag == "script":
            self.scripts += 1
        for name in ("src", "href"):
            if name in attrs and not attrs[name].startswith("#"):
                self.urls.append(attrs[name])


@pytest.fixture(scope="module")
def result():
    text = edited(SEDAN.read_text(), 'name = "Reference P2 PHEV sedan, 8-speed automatic"', f"name = '{NASTY}'")
    return design(parse_vehicle(text, "nasty.toml"), gears=(1, 8), jobs=1)


@pytest.fixture(scope="module")
def html(result):
    return design_report_html(result, jobs=1)


def test_one_section_per_gear_with_its_plots(html, result):
    page = Outline()
    page.feed(html)
    gears = [s for s in page.sections if s["class"] == "gear"]
    assert [s["id"] for s in gears] == ["gear-1", "gear-8"]
    plots_of = {s["id"]: s["svg"] for s in page.sections}
    for g in (1, 8):
        # modes; Bode and margin next to the P-loop table; every scenario in one figure next to its table
        assert (plots_of[f"gear-{g}"], plots_of[f"gear-{g}-p"], plots_of[f"gear-{g}-load"]) == (1, 2, 1)
    assert plots_of["summary"] == 2                                   # the overview charts
    assert {s["class"] for s in page.sections} >= {"summary", "appendix"}


def test_contents_links_and_summary_links_reach_every_gear(html):
    targets = set(re.findall(r'id="([^"]+)"', html))
    links = re.findall(r'href="#([^"]+)"', html)
    assert {"gear-1", "gear-8", "recommendation", "overview", "ratings", "appendix"} <= set(links)
    assert set(links) <= targets
    assert html.count('href="#gear-8"') >= 4          # contents, recommendation, margins and ratings rows


def test_self_contained(html):
    page = Outline()
    page.feed(html)
    assert page.urls == [] and page.scripts == 0
    assert "<link" not in html and "@import" not in html
    assert "<style>" in html and "page-break-inside" in html          # CSS inlined


def test_user_text_is_escaped(html):
    assert "<script>" not in html
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt; &amp; Co" in html


def test_contents(html):
    for words in ("Recommendation per gear", "Overview across gears", "Ratings per gear and scenario",
                  "Strategies and thresholds", "Gear 1", "Gear 8", "Mode shapes", "Bode diagram",
                  "Delay margin of P feedback over the gain", "load changes on the detailed nonlinear plant",
                  "settling time", "residual MTVV", "MTVV", "VDV", "kick", "The vehicle file as read",
                  "format = 1", "ajcli 0.", "ζ", "m/s³"):
        assert words in html


def test_pdf_pages_and_text(html):
    pypdf = pytest.importorskip("pypdf")
    reader = pypdf.PdfReader(io.BytesIO(html_to_pdf(html)))
    pages = [p.extract_text() for p in reader.pages]
    assert len(pages) >= 6
    assert "Recommendation per gear" in pages[0] and "page 1 of" in pages[0]
    starts = [i for i, text in enumerate(pages) if "Recommended:" in text]          # a gear's first page
    appendix = next(i for i, text in enumerate(pages) if "Appendix: method and definitions" in text and i > 0)
    assert len(starts) == 2 and starts[0] >= 1                       # gears start on pages of their own
    for first, last in zip(starts, starts[1:] + [appendix]):
        assert last - first <= 3                                     # at most 3 pages per gear
        assert any("Bode" in pages[i] and "P feedback on the EM" in pages[i] for i in range(first, last))


def _row_pages(html: str) -> tuple[dict, dict]:
    """The pages (0-based) on which each body row and each header row of ``html``'s tables is laid out, by WeasyPrint."""
    from weasyprint import HTML

    body, head = {}, {}
    for n, page in enumerate(HTML(string=html).render().pages):
        parents = {}
        for box in page._page_box.descendants():          # WeasyPrint's layout boxes of the page
            for child in getattr(box, "children", ()):
                parents[id(child)] = box
            if getattr(box, "element_tag", None) == "tr":
                group = parents.get(id(box))
                kind = head if getattr(group, "element_tag", None) == "thead" else body
                kind.setdefault(box.element, set()).add(n)
    return body, head


def test_table_rows_are_not_split_across_pages_and_headers_repeat():
    from importlib import resources

    css = resources.files("ajcli.templates").joinpath("report.css").read_text()
    cell = "<td>" + "<br>".join(["several lines"] * 4) + "</td>"
    html = (f"<html><head><style>{css}</style></head><body><table><thead><tr><th>a</th><th>b</th></tr></thead>"
            f"<tbody>{''.join(f'<tr><td>row {i}</td>{cell}</tr>' for i in range(60))}</tbody></table></body></html>")
    body, head = _row_pages(html)
    pages = set().union(*body.values())
    assert len(pages) >= 3                                         # the table runs over several pages
    assert all(len(on) == 1 for on in body.values())               # no row is cut by a page break
    assert set().union(*head.values()) == pages                    # the header row is on every page of it


def test_every_report_table_has_its_header_row_in_thead(html):
    assert assert_headed_tables(html) >= 5


def test_plots_are_deterministic(result):
    gear = result.gears[0]
    cases, trace = result.traces["tip-in"]
    panel = plots.LoadChangePanel("tip-in", cases, trace, {}, (0.05, 0.6))
    for draw in (lambda: plots.mode_shapes(gear), lambda: plots.bode(gear),
                 lambda: plots.load_changes([panel], 1)):
        first, second = draw(), draw()
        assert first == second
        assert "<svg" in first and "Date" not in first


def test_own_templates(result, tmp_path):
    (tmp_path / "report.html.j2").write_text("<p>{{ vehicle_name }}: {{ gears | length }} gears</p>")
    out = design_report_html(result, tmp_path, jobs=1)
    assert out == f"<p>{NASTY.replace('&', '&amp;').replace('<', '&lt;').replace('>', '&gt;').replace(chr(34), '&#34;')}: 2 gears</p>"


def test_missing_template_is_a_clean_error(result, tmp_path):
    with pytest.raises(AjcliError, match="template 'report.html.j2' not found"):
        design_report_html(result, tmp_path, jobs=1)


def test_sweep_page(sedan):
    page_html = sweep_report_html(sweep(sedan, measurement_dead_times=[0.0, 0.02, 0.04], gains=[300.0], gears=[1], jobs=1))
    page = Outline()
    page.feed(page_html)
    # the gear x dead time overview, then per gear and gain the map and the comfort
    assert page.urls == [] and page_html.count("<svg") == 3 and 'gear 1, K = 300' in page_html
    assert assert_headed_tables(page_html) == 1


@pytest.mark.slow
def test_wheel_carries_templates_and_vehicle(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
                   check=True, capture_output=True)
    (wheel,) = Path(tmp_path).glob("ajcli-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("ajcli/templates/report.html.j2", "ajcli/templates/report.css", "ajcli/templates/sweep.html.j2",
                 "ajcli/vehicles/p2-sedan-8at.toml", "ajcli/report/plots.py"):
        assert name in names


def test_target_cost_block(html, result):
    """The exported C step's cost per gear and precision (ajcli export), from the result objects."""
    page = Outline()
    page.feed(html)
    assert any(s["id"] == "target-cost" for s in page.sections)
    block = html.split('id="target-cost"', 1)[1].split("</section>", 1)[0]
    for gear in result.gears:
        for cost in gear.compensated.target_cost:
            assert f">{cost.multiply_adds}</td>" in block and f">{cost.state_bytes} B</td>" in block
    assert block.count("<tr>") == 1 + 2 * len(result.gears)


# ------------------------------------------------------------------ the findings of issue 14, one test each
from ajcli.report import view  # noqa: E402
from ajcli.report.plots import log_ticks  # noqa: E402
from references import SUV  # noqa: E402


@pytest.fixture(scope="module")
def suv_result():
    """SUV gear 6: K affordable 53 below the file's 60, the sampled P loop unstable, the simulation settling."""
    return design(parse_vehicle(SUV.read_text(), "suv.toml"), gears=(6,), jobs=1)


@pytest.fixture(scope="module")
def suv_view(suv_result):
    return view.design_view(suv_result, jobs=1)


def test_phase_margin_labels_overlap_neither_each_other_nor_the_markers(monkeypatch):
    """An untuned van, 1st gear: the phase margins at K = 600 and 1200 (crossovers at 30.5 and 44.1 Hz, 10 degrees
    apart) were drawn on top of each other, the offsets being by gain, not by where the labels land."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    figures = []
    real = plots._svg

    def keep(fig, **kwargs):
        figures.append(fig)
        return real(fig, **kwargs)

    van = parse_vehicle((ROOT / "tests" / "data" / "p2-van-9at-two-lashes.toml").read_text(), "van.toml")
    gear = design(van, gears=(1,), jobs=1).gears[0]
    monkeypatch.setattr(plots, "_svg", keep)
    plots.bode(gear)
    fig = figures[-1]
    FigureCanvasAgg(fig)
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    phase = fig.axes[1]
    labels = [t.get_window_extent(renderer) for t in phase.texts]
    markers = [line.get_window_extent(renderer) for line in phase.lines if line.get_marker() == "s"]
    assert len(labels) == len(markers) == 3
    assert not [(a, b) for i, a in enumerate(labels) for b in labels[:i] if a.overlaps(b)]
    assert not [(a, b) for a in labels for b in markers if a.overlaps(b)]


def test_the_uncertainty_table_says_when_one_factor_scales_several_lashes():
    """The van's two lashes (0.012 and 0.02 rad) were listed as "lash 0.02 ±30 %", as if it had one."""
    from ajcli.report.robust_view import robust_view
    from ajcli.robust import robust

    van = parse_vehicle((ROOT / "tests" / "data" / "p2-van-9at-two-lashes.toml").read_text(), "van.toml")
    rows = robust_view(robust(van, 2, gears=[9], strategies=["compensated"], jobs=1))["section"]["uncertainty"]["rows"]
    nominal = {r[0]["text"]: r[1]["text"] for r in rows}
    assert nominal["lash"] == "0.02 (largest of 2)" and nominal["friction"] == "15"
    assert nominal["mass"] == "3100" and nominal["measurement dead time"] == "15 ms"


def test_the_lash_panel_names_the_lash_it_shows(suv_view):
    """With two lashes the panel showed "the lash's coupling" without saying which; it is the widest."""
    titles = [re.findall(r"<text\b[^>]*>([^<]*)</text>", str(g["lash_figure"])) for g in suv_view["gears"]
              if g["lash_figure"]]
    assert titles and all(any(t.endswith(": drive shaft lash (0.0300 rad)") for t in ts) for ts in titles)
    text = SUV.read_text()
    two = parse_vehicle(edited(text, "[couplings.gearbox]", "[couplings.gearbox]\nbacklash = 0.03"), "two.toml")
    wider = parse_vehicle(edited(text, "[couplings.gearbox]", "[couplings.gearbox]\nbacklash = 0.05"), "w.toml")
    assert view.lash_label(two) == "gearbox lash (0.0300 rad), the widest of 2"     # the first of equals
    assert view.lash_label(wider) == "gearbox lash (0.0500 rad), the widest of 2"
    assert two.coupling("gearbox").backlash == 0.03


def test_bode_covers_every_margin_setting_crossover(result, suv_result):
    # the sedan's 10 K and 20 K loops cross over at several hundred Hz, far above the old 200 Hz axis end
    highest = 0.0
    for gear in result.gears + suv_result.gears:
        lo, hi = plots.bode_range_hz(gear)
        for q in gear.control.by_gain:
            for margin in (q.three_mass, q.detailed):
                for c in margin.crossovers:
                    assert lo < c.frequency / (2 * 3.141592653589793) < hi
                    highest = max(highest, c.frequency / (2 * 3.141592653589793))
    assert highest > 300.0


def test_bode_marks_the_crossovers_and_phase_margins(result):
    svg = plots.bode(result.gears[1])
    assert "PM " in svg and "°" in svg and "sets the margin" in svg


def test_k_affordable_is_red_below_the_file_gain(suv_view, result):
    row = suv_view["summary"]["rows"][0]
    k_column = suv_view["summary"]["headers"].index("K affordable (N m s/rad)")
    assert row[k_column]["cls"] == "bad"                       # 53.2 < 60
    sedan = view.design_view(result, jobs=1)["summary"]
    for gear, row in zip(result.gears, sedan["rows"]):                # the sedan's gears: green where affordable
        affordable = gear.control.affordable_gain >= result.vehicle.controller.feedback_gain
        assert row[k_column]["cls"] == ("ok" if affordable else "bad")


def test_linear_and_nonlinear_verdicts_that_disagree_carry_a_footnote(suv_view):
    row = suv_view["summary"]["rows"][0]
    p_column = suv_view["summary"]["headers"].index("P at dead time")
    cell = row[p_column]
    assert cell["text"] == "unstable" and cell["note"] is not None
    note = suv_view["notes"][cell["note"] - 1]
    assert "settles" in note and "lash" in note and "friction" in note


def test_no_rating_cell_is_good_beyond_a_threshold(suv_result, suv_view):
    t = suv_result.vehicle.report
    gear = suv_result.gears[0]
    names = suv_view["ratings"]["headers"][2:]
    for row, (scenario, per) in zip(suv_view["ratings"]["rows"], gear.scenarios.items()):
        for name, cell in zip(names, row[2:]):
            m, c = per[name], gear.comfort[scenario][name]
            if "ok" in cell["cls"].split():
                assert m.overshoot <= t.overshoot_good and m.oscillation <= t.oscillation_good
                assert c.residual_mtvv <= t.residual_mtvv_good
    # the finding: the SUV's compensated tip-out overshoots 16 % in 6th gear and was green
    tip_out = suv_view["ratings"]["rows"][1]
    assert tip_out[2 + names.index("compensated")]["cls"].split()[0] == "bad"


def test_recommendation_on_page_one_and_in_each_gear(suv_view, suv_result):
    rec = suv_result.gears[0].recommendation
    row = suv_view["recommendations"]["rows"][0]
    assert row[1]["text"] == rec.strategy and row[0]["href"] == "#gear-6"
    if rec.strategy == "p_feedback":
        assert rec.gain < 60.0 and "not simulated" in row[2]["text"]
    assert suv_view["gears"][0]["recommendation"].startswith(rec.strategy)


def test_load_change_window_covers_transition_and_slowest_settling(result):
    gear = result.gears[0]
    _, trace = result.traces["tip-in"]
    end = float(trace.t[-1])
    lo, hi = view.load_change_window(gear, "tip-in", 0.1, 0.25, end)
    settled = [m.settling_time for m in gear.scenarios["tip-in"].values()
               if m.settled and 0.1 + m.settling_time < end - 1e-9]
    assert lo < 0.1 and hi >= 0.1 + max(settled + [0.25])
    assert hi - lo < 0.5 * (end - 0.0)                          # the window zooms in; the whole run is below it


def test_every_strategy_is_distinguishable_and_narrow_lines_lie_on_top():
    from ajcli import strategies
    looks = [(s.colour, s.line_style) for s in strategies.strategies()]
    assert len(set(looks)) == len(looks)
    order = plots._draw_order(strategies.names())
    widths = [strategies.get(n).line_width for n in order]
    assert widths == sorted(widths, reverse=True)


def test_unstable_traces_are_clipped_with_the_amplitude_stated(result):
    import dataclasses
    import numpy as np
    cases, trace = result.traces["tip-in"]
    rows = [i for i, c in enumerate(cases) if c.gear == 1]
    bad = next(i for i in rows if cases[i].strategy == "p_feedback")
    y = trace.y.copy()
    y[bad] = y[bad] + 1e3 * np.sin(200 * trace.t) * trace.t            # a growing oscillation
    panel = plots.LoadChangePanel("tip-in", cases, dataclasses.replace(trace, y=y),
                                  {c.strategy: c.strategy != "p_feedback" for c in cases}, (0.05, 0.8))
    svg = plots.load_changes([panel], 1)
    assert re.search(r"p_feedback clipped, \|y\| up to [0-9.e+]+ rad/s", svg)
    assert "p_feedback (unstable in a scenario)" in svg


def test_log_axes_label_1_2_5():
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots()
    ax.loglog([1, 500], [1, 500])
    log_ticks(ax.xaxis)
    fig.canvas.draw()
    labels = {t.get_text() for t in ax.get_xticklabels() if t.get_text()}
    plt.close(fig)
    assert {"1", "2", "5", "10", "20", "50", "100", "200", "500"} <= labels


def test_one_notation_in_the_report(html):
    text = re.sub(r"<svg.*?</svg>", "", html, flags=re.S)
    text = text[:text.index("The vehicle file as read")]           # the user's own file may say anything
    for ascii_form in ("zeta", "m/s^3", "m/s^2", "m/s^1.75", "rad/s^2", "omega", "tau_"):
        assert ascii_form not in text, ascii_form


def test_scan_limit_reads_as_going_on():
    from ajcli.ploop import SampledVerdict
    text = view.stable_intervals_text(SampledVerdict(True, 0.99, ((0.0005, 0.0505),), 0.0505))
    assert text == "0.500 ms to beyond 50.5 ms (the end of the scan)"
    assert view.stable_intervals_text(SampledVerdict(False, 1.1, ((0.0005, 0.01),), 0.05)) == "0.500–10.0 ms"


def test_three_significant_figures_with_trailing_zeros():
    assert [view._num(v) for v in (2.0, 142.0, 1500.0, 0.000672, 0.5)] == ["2.00", "142", "1500", "0.000672", "0.500"]


def test_strategies_defined_in_the_report(html):
    from ajcli import strategies
    for s in strategies.strategies():
        assert view.unicode_notation(s.definition).replace("'", "&#39;") in html


def test_sweep_ticks_are_the_given_values_and_the_axes_line_up(sedan):
    result = sweep(sedan, measurement_dead_times=[0.0, 0.0025, 0.01, 0.02], gains=[100.0], gears=[8], jobs=1)
    v = view.sweep_view(result)
    section = v["sections"][0]
    for svg in (section["map"], section["comfort"]):
        texts = re.findall(r"<text[^>]*>([^<]*)</text>", str(svg))
        given = [t for t in texts if t in ("0", "2.5", "10", "20")]
        assert given[:4] == ["0", "2.5", "10", "20"]                 # as typed, not rounded totals
        assert "total dead time (ms)" in texts and "file" in " ".join(texts)
    axes_box = r'<clipPath id="[^"]+">\s*<rect x="([0-9.]+)" y="[0-9.]+" width="([0-9.]+)"'
    clips = [re.search(axes_box, str(svg)).groups() for svg in (section["map"], section["comfort"])]
    assert clips[0] == clips[1]                                      # the same x position and width
    assert [c["text"] for c in section["table"]["rows"][-1][1:]] == ["8.50", "11.0", "18.5", "28.5"]   # totals


def test_a_response_that_did_not_settle_is_shown_so(html, result):
    """Sedan 1st gear without control: its shuffle (1.42 Hz, 2.8 % damping) outlasts the 2 s run."""
    m = result.gears[0].scenarios["tip-in"]["none"]
    assert m.stable and not m.settled and m.settling_time is None
    assert "not settled (&gt; 1.9 s)" in html.replace("\u00a0", " ")


def _overflowing_tables(html: str) -> list[tuple[int, float, float]]:
    """(page, right edge, right edge of the page's content area) of every table WeasyPrint lays out beyond it."""
    from weasyprint import HTML

    out = []
    for n, page in enumerate(HTML(string=html).render().pages):
        box = page._page_box
        right = box.content_box_x() + box.width
        out += [(n, round(b.position_x + b.margin_width(), 1), round(right, 1)) for b in box.descendants()
                if getattr(b, "element_tag", None) == "table" and b.position_x + b.margin_width() > right + 0.5]
    return out


def test_every_table_fits_across_its_page_the_load_table_with_the_lash_columns_too(suv_result):
    html = design_report_html(suv_result, jobs=1)
    assert "impact speed (rad/s)" in html                          # the widest load table: lash columns
    assert _overflowing_tables(html) == []
