"""What several test modules share: the bundled vehicle files, a text editor for them, and
references built by hand (not by ajcli). Test modules import from here, never from each other
or from conftest (which only turns these into fixtures)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEDAN = ROOT / "vehicles" / "p2-sedan-8at.toml"
SUV = ROOT / "vehicles" / "p2-suv-7at-lash.toml"


def edited(text: str, old: str, new: str) -> str:
    """``text`` with the single occurrence of ``old`` replaced; fails loudly if absent."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


def assert_headed_tables(html: str) -> int:
    """Every table of ``html`` that has header cells has them in one ``<thead>`` row before a ``<tbody>``
    (so that a PDF repeats them on every page the table runs over); returns how many such tables."""
    headed = 0
    for table in re.findall(r"<table\b.*?</table>", html, re.S):
        if "<th>" in table:
            assert re.search(r"<table[^>]*>\s*<thead><tr>(<th>[^<]*</th>)+</tr></thead>\s*<tbody>", table), table[:200]
            headed += 1
    return headed


def stiffness_by_hand(c, r):
    """K from the potential energy 1/2 sum c_k (phi_k / r_k - phi_{k+1})^2, entry by entry."""
    n = len(c) + 1
    k = np.zeros((n, n))
    for i, (ci, ri) in enumerate(zip(c, r)):
        k[i, i] += ci / ri ** 2
        k[i, i + 1] -= ci / ri
        k[i + 1, i] -= ci / ri
        k[i + 1, i + 1] += ci
    return k


def toml_text(data: dict) -> str:
    """A small TOML writer for the test's edited files (tables, arrays of tables, scalars, lists)."""
    def scalar(v) -> str:
        if isinstance(v, bool):
            return str(v).lower()
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        return repr(v)

    out: list[str] = []

    def emit(table: dict, path: str) -> None:
        for k, v in table.items():
            if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
                out.append(f"{k} = {scalar(v)}")
        for k, v in table.items():
            sub = f"{path}.{k}" if path else k
            if isinstance(v, dict):
                out.append(f"\n[{sub}]")
                emit(v, sub)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for item in v:
                    out.append(f"\n[[{sub}]]")
                    emit(item, sub)

    emit(data, "")
    return "\n".join(out) + "\n"
