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

    ``precision`` applies to the C code; JSON and MAT hold doubles.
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
