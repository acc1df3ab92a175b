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

from conftest import ROOT, SEDAN, edited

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
