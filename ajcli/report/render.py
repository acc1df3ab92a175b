"""HTML from the shipped (or the user's) jinja2 templates, and PDF from the same HTML."""

from __future__ import annotations

import base64
import re
from importlib import resources
from pathlib import Path

import jinja2

from ..errors import AjcliError

__all__ = ["ReportError", "render_html", "html_to_pdf"]


class ReportError(AjcliError, RuntimeError):
    """A report could not be built (a template is missing or broken, the PDF failed)."""


def _environment(template_dir: str | Path | None) -> jinja2.Environment:
    if template_dir is not None:
        loader = jinja2.FileSystemLoader(str(template_dir))
    else:
        loader = jinja2.FileSystemLoader(str(resources.files("ajcli.templates")))
    return jinja2.Environment(loader=loader, autoescape=True, undefined=jinja2.StrictUndefined,
                              keep_trailing_newline=True)


def render_html(template: str, view: dict, template_dir: str | Path | None = None) -> str:
    """Render ``template`` (e.g. ``report.html.j2``) with the view model.

    Parameters
    ----------
    template : str
        The template's file name.
    view : dict
        The names the template reads (e.g. :func:`ajcli.report.view.design_view`'s).
    template_dir : str or Path, optional
        A folder to take the templates from instead of the shipped ones.

    Returns
    -------
    str
        The rendered text.

    Raises
    ------
    ReportError
        If the template is missing, has a syntax error or fails while rendering (with its name and line).
    """
    try:
        return _environment(template_dir).get_template(template).render(**view)
    except jinja2.TemplateNotFound as err:
        where = template_dir or "the installed package"
        raise ReportError(f"template {err.name!r} not found in {where}") from err
    except jinja2.TemplateSyntaxError as err:
        raise ReportError(f"template {template} at {err.name or template} line {err.lineno}: {err.message}") from err
    except jinja2.TemplateError as err:           # an undefined name: its line from the traceback
        raise ReportError(f"template {template}{_template_line(err)}: {err}") from err
    except Exception as err:      # a template's own code failed (ZeroDivisionError, recursion, TypeError)
        raise ReportError(f"template {template} failed{_template_line(err)}: {type(err).__name__}: "
                          f"{_first_line(err)}") from err


def _template_line(err: BaseException) -> str:
    """`` at NAME line N``: the innermost template frame of the traceback (jinja2 maps them to template lines)."""
    found = ""
    tb = err.__traceback__
    while tb is not None:
        name = tb.tb_frame.f_code.co_filename
        if name.endswith((".j2", ".html", ".jinja")):
            found = f" at {Path(name).name} line {tb.tb_lineno}"
        tb = tb.tb_next
    return found


def _first_line(err: BaseException) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return text[:200]


_INLINE_SVG = re.compile(r"<svg\b.*?</svg>", re.S)


def _svg_as_image(match: re.Match) -> str:
    data = base64.b64encode(match.group(0).encode("utf-8")).decode("ascii")
    return f'<img class="plot" alt="plot" src="data:image/svg+xml;base64,{data}">'


def html_to_pdf(html: str) -> bytes:
    """The PDF of ``html`` by WeasyPrint (print CSS: A4, page numbers, each gear from a new page).

    The inline SVG plots are handed to WeasyPrint as data-URI images of the same
    SVG: it then neither cascades CSS through every plot element nor lays them
    out as part of the page, which halves the time of an 8-gear report.

    Parameters
    ----------
    html : str
        A report's HTML (:func:`ajcli.report.build.design_report_html` or the others).

    Returns
    -------
    bytes
        The PDF file.

    Raises
    ------
    ReportError
        If WeasyPrint fails (its message, no traceback).
    """

    import logging

    from weasyprint import HTML

    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    logging.getLogger("fontTools").setLevel(logging.ERROR)
    try:
        return HTML(string=_INLINE_SVG.sub(_svg_as_image, html), base_url=None).write_pdf()
    except Exception as err:  # WeasyPrint raises many kinds; the user needs the message, not a traceback
        raise ReportError(f"the PDF could not be rendered: {err}") from err
