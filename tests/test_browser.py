"""The reports in a real browser: headless Chromium renders report.html and sweep.html.

Checked: the sections are there, every SVG plot is laid out with a non-zero size,
and the page fetches nothing (no resource entries, no request other than the
file itself in Chromium's network log). A copy of each page gets a small probe
script that writes what the browser laid out into the DOM, which Chromium dumps.
Skipped, with the reason, where no Chromium is installed (``.ci/run`` installs it).
"""

from __future__ import annotations

import html as html_lib
import json
import re
import shutil
import subprocess

import pytest

from ajcli.pipeline import design
from ajcli.report.build import design_report_html, sweep_report_html
from ajcli.sweeps import sweep

CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on this machine (.ci/run installs Debian's "
                                                         "chromium package)")

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-extensions", "--virtual-time-budget=10000", "--window-size=1200,900")

PROBE = """<script>
window.addEventListener("load", () => {
  const svgs = [...document.querySelectorAll("svg")].map(s => {
    const r = s.getBoundingClientRect(); return [r.width, r.height]; });
  const resources = performance.getEntriesByType("resource").map(e => e.name);
  const sections = [...document.querySelectorAll("section[id]")].map(s => s.id);
  const probe = document.createElement("pre"); probe.id = "ajcli-probe";
  probe.textContent = JSON.stringify({svgs, resources, sections});
  document.body.appendChild(probe);
});
</script>"""


def page_requests(netlog_text: str) -> list[str]:
    """URLs the page asked for, from Chromium's network log.

    Chromium's own background requests (time, update and account services) carry
    the initiator "not an origin"; a request of a file:// page has the opaque origin
    "null". The file itself and data: URIs are no network fetches.
    """
    try:
        log = json.loads(netlog_text)
    except json.JSONDecodeError:                       # a log cut at exit lacks its closing brackets
        log = json.loads(netlog_text.rstrip().rstrip(",") + "]}")
    start = log["constants"]["logEventTypes"]["URL_REQUEST_START_JOB"]
    params = [e.get("params", {}) for e in log["events"] if e["type"] == start]
    urls = [p["url"] for p in params if "url" in p and p.get("initiator") != "not an origin"]
    return sorted({u for u in urls if not u.startswith(("file:", "data:"))})


def render(page: str, tmp_path) -> tuple[dict, list[str]]:
    """What Chromium laid out for ``page`` and the URLs the page requested (from the network log)."""
    path = tmp_path / "page.html"
    path.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    netlog = tmp_path / "net.json"
    profile = tmp_path / "profile"
    profile.mkdir()
    out = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", f"--log-net-log={netlog}",
                          "--dump-dom", path.as_uri()], capture_output=True, text=True, timeout=120)
    match = re.search(r'<pre id="ajcli-probe">(.*?)</pre>', out.stdout, re.S)
    assert match, f"no probe output; chromium said: {out.stderr[-2000:]}"
    assert netlog.exists(), "Chromium wrote no network log"
    return json.loads(html_lib.unescape(match.group(1))), page_requests(netlog.read_text(encoding="utf-8"))


def test_the_network_check_sees_a_page_that_fetches(tmp_path):
    # the positive control: without it, an empty list below could mean a blind check
    page = '<html><body><img src="http://example.invalid/x.png"><svg width="10" height="10"></svg></body></html>'
    probe, urls = render(page, tmp_path)
    assert urls == ["http://example.invalid/x.png"]


@pytest.fixture(scope="module")
def design_result(sedan):
    return design(sedan, gears=(1, 8), jobs=1)


def test_report_renders_in_chromium(design_result, tmp_path):
    probe, urls = render(design_report_html(design_result, jobs=1), tmp_path)
    assert {"summary", "gear-1", "gear-8", "gear-1-p", "gear-1-load", "appendix"} <= set(probe["sections"])
    assert len(probe["svgs"]) == 2 + 4 * len(design_result.gears)     # overview (2); modes, Bode, margin, loads
    assert all(w > 100 and h > 50 for w, h in probe["svgs"]), probe["svgs"]
    assert probe["resources"] == [] and urls == []


def test_sweep_page_renders_in_chromium(sedan, tmp_path):
    result = sweep(sedan, measurement_dead_times=[0.0, 0.01, 0.02], gains=[100.0], gears=[1, 8], jobs=1)
    probe, urls = render(sweep_report_html(result), tmp_path)
    assert {"overview", "s-1", "s-2", "strategies"} <= set(probe["sections"])
    assert len(probe["svgs"]) == 1 + 2 * 2                            # overview; map and comfort per gear
    assert all(w > 100 and h > 50 for w, h in probe["svgs"]), probe["svgs"]
    assert probe["resources"] == [] and urls == []
