"""Plain-text tables for the terminal and the cells of ajcli's CSV files (no numerics, no click)."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["csv_cell", "render_table"]


def render_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Right-aligned columns under a header line and a rule."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(headers), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


def csv_cell(value: object) -> str:
    """One cell of any CSV file ajcli writes (sweep.csv, robust.csv), spelled as in its JSON.

    Parameters
    ----------
    value : bool, int, float, str or None
        A Python or numpy scalar.

    Returns
    -------
    str
        ``""`` for None and NaN, ``true`` / ``false`` for a boolean, an integer without a decimal
        point, a float as its shortest text that reads back to the same double (``repr``), a
        string as it is.
    """
    if value is None:
        return ""
    kind = getattr(getattr(value, "dtype", None), "kind", None)   # numpy scalars, without importing numpy
    if isinstance(value, bool) or kind == "b":
        return "true" if value else "false"
    if isinstance(value, int) or kind in ("i", "u"):
        return str(int(value))
    if isinstance(value, float) or kind == "f":
        return "" if value != value else repr(float(value))
    return str(value)
