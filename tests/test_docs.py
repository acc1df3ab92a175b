"""docs/vehicle-format.md against the validator: keys, defaults and constraints cannot drift.

The key table of the document is parsed and compared with what the reader really accepts:
the reader's own "unknown key (allowed: ...)" message lists the keys of each table, so a key
added to the validator without documentation (or documented but not read) fails here.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from ajcli.errors import VehicleFileError
from ajcli.vehicle import COUPLING_NAMES, parse_vehicle

from references import toml_text

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "vehicle-format.md"
SEDAN = ROOT / "vehicles" / "p2-sedan-8at.toml"
BOGUS = "zz_not_a_key"


def documented_rows() -> dict[str, dict[str, str]]:
    """Rows of the key table, ``couplings.*`` expanded to every coupling."""
    rows: dict[str, dict[str, str]] = {}
    columns = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[:1] == ["key"]:
            columns = cells
            continue
        if columns is None or not line.startswith("| `"):
            continue
        row = dict(zip(columns, cells))
        key = row["key"].strip("`")
        names = COUPLING_NAMES if ".*" in key else (None,)
        for name in names:
            rows[key.replace("*", name) if name else key] = row
    return rows


ROWS = documented_rows()


def sedan() -> dict:
    data = tomllib.loads(SEDAN.read_text(encoding="utf-8"))
    data.setdefault("scenario", [{"name": "tip-in", "ice_torque": [0.0, 150.0]}])
    return data


def problems_of(data: dict) -> list[tuple[str, str]]:
    try:
        parse_vehicle(toml_text(data), "doc.toml")
    except VehicleFileError as err:
        return list(err.problems)
    return []


def container(data: dict, table: str) -> dict:
    """The (possibly new) table at dotted path ``table``; ``x[]`` is the first entry of an array."""
    node = data
    for part in filter(None, table.split(".")):
        if part.endswith("[]"):
            node = node.setdefault(part[:-2], [{}])[0]
        else:
            node = node.setdefault(part, {})
    return node


def accepted_keys(table: str) -> set[str]:
    """The keys the validator allows in ``table``, from its own unknown-key message."""
    data = sedan()
    container(data, table)[BOGUS] = 1.0
    path = f"{table}.{BOGUS}" if table else BOGUS
    for key, message in problems_of(data):
        if key.replace("[0]", "[]") == path:
            match = re.search(r"allowed: ([^)]*)\)", message)
            assert match, f"no list of allowed keys in {message!r}"
            return {k.strip() for k in match.group(1).split(",")}
    raise AssertionError(f"the validator did not refuse the unknown key {path}")


def documented_children(table: str) -> set[str]:
    prefix = f"{table}." if table else ""
    return {k[len(prefix):].split(".")[0].removesuffix("[]") for k in ROWS if k.startswith(prefix)}


def tables() -> list[str]:
    """Every documented table (those whose type says table or array of tables), the root first."""
    return [""] + [k + ("[]" if r["type"] == "array of tables" else "")
                   for k, r in ROWS.items() if "table" in r["type"]]


@pytest.mark.parametrize("table", tables())
def test_every_key_the_validator_accepts_is_documented_and_vice_versa(table):
    name = table.removesuffix("[]")
    accepted = accepted_keys(table)
    documented = documented_children(table)
    assert accepted - documented == set(), (
        f"keys of [{name or 'root'}] that docs/vehicle-format.md does not document: add a row for each")
    assert documented - accepted == set(), f"documented keys of [{name or 'root'}] the validator refuses"


def test_the_key_table_is_not_empty_and_the_example_is_valid():
    assert len(ROWS) > 40
    example = re.search(r"```toml\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S).group(1)
    vehicle = parse_vehicle(example, "example.toml")
    assert vehicle.coupling("drive_shaft").stiffness == 5600.0
    assert [s.name for s in vehicle.scenarios] == ["tip-in", "tip-out"]


def required_only() -> dict:
    """The sedan with every key the document does not mark required removed."""
    data = sedan()

    def prune(node: dict, path: str) -> None:
        for key in list(node):
            sub = f"{path}.{key}" if path else key
            value = node[key]
            if sub == "scenario":
                for item in value:
                    prune(item, "scenario[]")
            elif ROWS.get(sub, {}).get("default") == "required":
                if isinstance(value, dict):
                    prune(value, sub)
            else:
                del node[key]

    prune(data, "")
    return data


def _attribute(vehicle, key: str):
    """The Vehicle attribute a documented key ends up in, or raise LookupError."""
    table, _, name = key.rpartition(".")
    if table == "vehicle":
        return getattr(vehicle, name)
    if table.startswith("couplings."):
        coupling = vehicle.coupling(table.split(".")[1])
        return coupling.characteristic if name in ("twist", "torque") else getattr(coupling, name)
    if table == "scenario[]":
        return getattr(vehicle.scenarios[0], name)
    if table in ("road", "controller", "ecu", "report"):
        return getattr(getattr(vehicle, table), name)
    raise LookupError(key)


def _expected(default: str):
    if default == "none":
        return None
    if default == "scenario-N":
        return "scenario-1"
    return float(default)


def test_documented_defaults_are_the_ones_the_reader_applies():
    data = required_only()
    vehicle = parse_vehicle(toml_text(data), "minimal.toml")
    checked = 0
    for key, row in ROWS.items():
        default = row["default"]
        if row["type"] in ("table", "array of tables") or default in ("required", "optional"):
            continue
        try:
            actual = _attribute(vehicle, key)
            expected = _expected(default)
        except (LookupError, ValueError):
            continue          # a default that is a rule, or a table this test does not map
        assert actual == expected, f"{key}: documented default {default}, the reader gives {actual}"
        checked += 1
    assert checked >= 10


def test_documented_required_keys_are_required():
    for key, row in ROWS.items():
        if row["default"] != "required":
            continue
        data = sedan()
        table, _, name = key.rpartition(".")
        del container(data, table)[name]
        assert any(path.replace("[0]", "[]") == key for path, _ in problems_of(data)), (
            f"{key} is documented as required but may be left out")


@pytest.mark.parametrize("key", [k for k, r in ROWS.items()
                                 if r["type"] == "number" and r["constraint"].startswith((">", "="))])
def test_documented_lower_bounds_are_enforced(key):
    bound = ROWS[key]["constraint"]
    bad = 0.0 if bound.startswith("> 0") else -1.0
    data = sedan()
    table, _, name = key.rpartition(".")
    container(data, table)[name] = bad
    assert any(path.replace("[0]", "[]") == key for path, _ in problems_of(data)), (
        f"{key} = {bad} is refused by the documented constraint '{bound}' but the reader accepts it")


#: The design notes' folder beside the repository, which users of the package do not have
#: (spelled in parts so that this test does not cite it itself).
FOLDER_OUTSIDE_THE_PACKAGE = "/".join(("shared", ""))


def test_no_file_of_the_project_cites_the_shared_folder():
    offenders = []
    for path in ROOT.rglob("*"):
        if any(part.startswith(".") or part in ("reports", "build") or part.endswith(".egg-info")
               for part in path.relative_to(ROOT).parts):
            continue
        if path.is_file() and path.suffix in (".py", ".md", ".j2", ".toml", ".css", ".html", ""):
            text = path.read_text(encoding="utf-8", errors="replace")
            if FOLDER_OUTSIDE_THE_PACKAGE in text:
                offenders.append(str(path.relative_to(ROOT)))
    assert offenders == []


def test_method_doc_has_the_sections_the_code_cites():
    """Every "method.md section N" of the code, the README and the other docs names a heading of it."""
    text = (ROOT / "docs" / "method.md").read_text(encoding="utf-8")
    headings = {int(m) for m in re.findall(r"^## (\d+)\.", text, re.M)}
    cited = set()
    citing = [*(ROOT / "ajcli").rglob("*.py"), ROOT / "README.md", *(ROOT / "docs").glob("*.md")]
    for path in citing:
        cited |= {int(m) for m in re.findall(r"method\.md\)? section (\d+)", path.read_text(encoding="utf-8"))}
    assert cited and cited <= headings
    assert {9, 10, 11} <= cited            # the README points to the sections beyond the paper


#: A constant and its value as docs/method.md states them: "`NAME` = 0.5 s", "`module.NAME` = 2 %",
#: "`NAME = "text"`". A unit of ms or % scales the number; other units are SI already.
_STATED_NUMBER = re.compile(r"`((?:[a-z_]+\.)*)([A-Z][A-Z0-9_]*)`\s+=\s+(-?\d+(?:\.\d+)?(?:e[-+]?\d+)?)(\s+(?:%|ms\b))?")
_STATED_TEXT = re.compile(r"`((?:[a-z_]+\.)*)([A-Z][A-Z0-9_]*) = \"(\w+)\"`")


def _module_constants() -> dict[str, dict[str, object]]:
    """Literal module-level constants of every ajcli module, by dotted module name (no import)."""
    import ast

    out: dict[str, dict[str, object]] = {}
    for path in (ROOT / "ajcli").rglob("*.py"):
        module = ".".join(path.relative_to(ROOT / "ajcli").with_suffix("").parts)
        values: dict[str, object] = {}
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            target = node.target if isinstance(node, ast.AnnAssign) else (
                node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else None)
            if target is None or node.value is None:
                continue
            try:
                value = ast.literal_eval(node.value)
            except ValueError:
                continue
            if isinstance(target, ast.Name):
                values[target.id] = value
            elif isinstance(target, ast.Tuple) and isinstance(value, tuple) and len(value) == len(target.elts):
                values.update({t.id: v for t, v in zip(target.elts, value) if isinstance(t, ast.Name)})
        out[module] = values
    return out


def test_constants_stated_in_the_method_doc_are_the_code_s():
    """Every "`NAME` = value" of docs/method.md equals the constant of that name in the code.

    A qualified name (`couplings.LASH_ROUNDING`) must be in that module, a bare one in every
    module that defines it (at least one).
    """
    text = (ROOT / "docs" / "method.md").read_text(encoding="utf-8")
    constants = _module_constants()
    stated = [(m.group(1), m.group(2), float(m.group(3)) * {"%": 0.01, "ms": 1e-3}.get((m.group(4) or "").strip(), 1.0))
              for m in _STATED_NUMBER.finditer(text)]
    stated += [(m.group(1), m.group(2), m.group(3)) for m in _STATED_TEXT.finditer(text)]
    wrong = []
    for prefix, name, value in stated:
        modules = [prefix.rstrip(".")] if prefix else [m for m, values in constants.items() if name in values]
        actual = [constants.get(m, {}).get(name, "undefined") for m in modules] or ["undefined"]
        for a in actual:
            same = a == value if isinstance(value, str) else (
                isinstance(a, (int, float)) and not isinstance(a, bool) and abs(a - value) <= 1e-12 * abs(value))
            if not same:
                wrong.append(f"{prefix}{name}: docs say {value!r}, the code has {a!r}")
    assert len(stated) >= 15, stated
    assert wrong == []
