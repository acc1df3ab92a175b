"""Result objects to finished report documents (the entry points of the report package)."""

from __future__ import annotations

from pathlib import Path

from ..executor import Executor
from ..pipeline import DesignResult
from ..robust import RobustResult
from ..sweeps import SweepResult
from .render import render_html
from .view import design_view, sweep_view

__all__ = ["design_report_html", "sweep_report_html", "robust_report_html"]


def design_report_html(result: DesignResult, template_dir: str | Path | None = None,
                       jobs: int | None = None, robustness: RobustResult | None = None,
                       executor: Executor | None = None) -> str:
    """The self-contained HTML report of a design (CSS inlined, plots as inline SVG).

    Parameters
    ----------
    result : DesignResult
        What :func:`ajcli.design` returned.
    template_dir : str or Path, optional
        A folder with your own ``report.html.j2`` (and what it includes) instead of the shipped templates.
    jobs : int, optional
        Processes that draw the gears' plots; default: all cores.
    robustness : RobustResult, optional
        A Monte Carlo of the same vehicle (:func:`ajcli.robust.robust`): adds the robustness section.
    executor : Executor, optional
        A command's shared pool to draw the plots on, instead of ``jobs`` new processes.

    Returns
    -------
    str
        The HTML document; :func:`ajcli.report.render.html_to_pdf` makes the PDF of it.

    Raises
    ------
    ReportError
        If a template is missing or fails.
    """
    view = design_view(result, jobs, executor)
    if robustness is not None:
        from .robust_view import robustness_section
        view["robustness"] = robustness_section(robustness)
    return render_html("report.html.j2", view, template_dir)


def sweep_report_html(result: SweepResult, template_dir: str | Path | None = None) -> str:
    """The self-contained HTML page of a sweep: stability maps and comfort per gear and gain.

    Parameters
    ----------
    result : SweepResult
        What :func:`ajcli.sweep` returned.
    template_dir : str or Path, optional
        A folder with your own ``sweep.html.j2`` instead of the shipped one.

    Returns
    -------
    str
        The HTML document (sweep.html).

    Raises
    ------
    ReportError
        If a template is missing or fails.
    """
    return render_html("sweep.html.j2", sweep_view(result), template_dir)


def robust_report_html(result: RobustResult, template_dir: str | Path | None = None) -> str:
    """The self-contained HTML report of a Monte Carlo run (``ajcli robust``).

    Parameters
    ----------
    result : RobustResult
        What :func:`ajcli.robust.robust` returned.
    template_dir : str or Path, optional
        A folder with your own ``robust.html.j2`` instead of the shipped one.

    Returns
    -------
    str
        The HTML document (robust.html); :func:`ajcli.report.render.html_to_pdf` makes the PDF of it.

    Raises
    ------
    ReportError
        If a template is missing or fails.
    """

    from .robust_view import robust_view
    return render_html("robust.html.j2", robust_view(result), template_dir)
