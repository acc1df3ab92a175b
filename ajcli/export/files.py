"""Every file of one export, built in memory (written by the caller in one atomic step)."""

from __future__ import annotations

from .c import c_files, check_prefix
from .cost import PRECISIONS
from .json_file import to_json
from .mat_file import to_mat
from .model import ControllerExport

__all__ = ["FORMATS", "PRECISIONS", "export_files"]

FORMATS = ("c", "json", "mat")


def export_files(exp: ControllerExport, formats: tuple[str, ...], prefix: str = "ajc",
                 precision: str = "double") -> dict[str, str | bytes]:
    """``{file name: content}``: PREFIX.h and PREFIX.c, PREFIX.json, PREFIX.mat as asked.

    Parameters
    ----------
    exp : ControllerExport
        What :func:`ajcli.export.build_export` made.
    formats : tuple of str
        Any of ``"c"``, ``"json"``, ``"mat"``.
    prefix : str
        Start of every generated C name and of the file names (a C identifier).
    precision : str
        ``"double"`` or ``"single"``: the C code's number type; JSON and MAT hold doubles.

    Returns
    -------
    dict of str to str or bytes
        The files' names and contents (text for C and JSON, bytes for MAT).

    Raises
    ------
    DesignError
        If ``prefix`` cannot start a C identifier.
    ValueError
        If ``precision`` is neither.
    """

    check_prefix(prefix)
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}")
    out: dict[str, str | bytes] = {}
    if "c" in formats:
        out.update(c_files(exp, prefix, precision))
    if "json" in formats:
        out[f"{prefix}.json"] = to_json(exp)
    if "mat" in formats:
        out[f"{prefix}.mat"] = to_mat(exp)
    return out
