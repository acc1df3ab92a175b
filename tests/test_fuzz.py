"""Random mutations of a vehicle file: ``check`` and ``design`` answer or refuse, never crash (issue 10).

Each example takes the bundled sedan (cut to two gears and one short load change,
so that a valid mutation designs in well under a second), changes a few values
anywhere in the file (extreme, zero, negative, non-finite, wrong type, removed,
unknown keys added) and runs ``ajcli check`` and ``ajcli design --format json``.
Either the command exits 0 with finite results, or it exits 1 with one
``Error:`` line and no traceback. Seeded: the same examples every run.
"""

from __future__ import annotations

import json
import math
import tomllib

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, seed, settings
from hypothesis import strategies as st

import ajcli.jsonout
from ajcli.cli import main

from references import SEDAN, toml_text

EXAMPLES = 250


def _base() -> dict:
    data = tomllib.loads(SEDAN.read_text(encoding="utf-8"))
    data["vehicle"]["gear_ratios"] = [5.0, 0.64]
    data["scenario"] = [{"name": "tip-in", "ice_torque": [0.0, 150.0], "start": 0.05, "duration": 0.6}]
    data["controller"]["transition_time"] = 0.2
    return data


BASE = _base()


def _leaves(table: dict, path: tuple = ()) -> list[tuple]:
    out = []
    for key, value in table.items():
        if isinstance(value, dict):
            out += _leaves(value, path + (key,))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for i, item in enumerate(value):
                out += _leaves(item, path + (key, i))
        elif isinstance(value, list):
            out += [path + (key, i) for i in range(len(value))] + [path + (key,)]
        else:
            out.append(path + (key,))
    return out


LEAVES = _leaves(BASE)

_FLOATS = st.one_of(
    st.sampled_from([0.0, -0.0, -1.0, 1e-308, 1e308, -1e308, 5e-324, math.inf, -math.inf, math.nan,
                     1e-12, 1e12, 242.0, 1e6, 1e-5]),
    st.floats(min_value=-8, max_value=8).map(lambda e: 10.0 ** e),       # log-uniform magnitudes
    st.floats(allow_nan=True, allow_infinity=True),
)
_VALUES = st.one_of(
    _FLOATS, _FLOATS, _FLOATS,
    st.integers(min_value=-(10 ** 320), max_value=10 ** 320),
    st.sampled_from(["", "x", "$\\foo$", "tip-in", True, [], [1.0], [1.0, 2.0, 3.0], {"a": 1}]),
)


def _set(data: dict, path: tuple, value) -> None:
    for part in path[:-1]:
        data = data[part]
    data[path[-1]] = value


def _delete(data: dict, path: tuple) -> None:
    for part in path[:-1]:
        data = data[part]
    if isinstance(data, dict):
        data.pop(path[-1], None)


_MUTATION = st.one_of(
    st.tuples(st.just("set"), st.sampled_from(LEAVES), _VALUES),
    st.tuples(st.just("scale"), st.sampled_from(LEAVES), st.floats(min_value=-6, max_value=6)),
    st.tuples(st.just("delete"), st.sampled_from(LEAVES), st.none()),
    st.tuples(st.just("add"), st.sampled_from(LEAVES), _VALUES),
)


def _mutated(mutations) -> dict:
    data = json.loads(json.dumps(BASE))
    for kind, path, value in mutations:
        try:
            if kind == "set":
                _set(data, path, value)
            elif kind == "scale":
                holder = data
                for part in path[:-1]:
                    holder = holder[part]
                old = holder[path[-1]]
                if isinstance(old, (int, float)) and not isinstance(old, bool):
                    holder[path[-1]] = float(old) * 10.0 ** value
            elif kind == "delete":
                _delete(data, path)
            else:
                _set(data, path[:-1] + ("zz_unknown",), value)
        except (KeyError, IndexError, TypeError, OverflowError):
            pass                                  # an earlier mutation removed or replaced the parent
    return data


def _finite_everywhere(value, where="") -> list[str]:
    """Paths of NaN values. Infinite delay margins are legitimate, and so is the NaN crossover
    frequency of a loop without a crossover (results.json: null, README "Delay margins");
    any other NaN is a numerical failure."""
    if isinstance(value, dict):
        return [p for k, v in value.items() if not str(k).startswith("crossover")
                for p in _finite_everywhere(v, f"{where}.{k}")]
    if isinstance(value, (list, tuple)):
        return [p for i, v in enumerate(value) for p in _finite_everywhere(v, f"{where}[{i}]")]
    try:
        return [where] if isinstance(value, float) and math.isnan(value) else []
    except TypeError:
        return []


def _assert_answer_or_error(result, what: str) -> None:
    assert result.exit_code in (0, 1), (what, result.exit_code, result.output[-2000:])
    assert result.exception is None or isinstance(result.exception, SystemExit), (what, repr(result.exception))
    assert "Traceback" not in result.output
    if result.exit_code == 1:
        assert result.output.startswith("Error: "), (what, result.output[:500])


class _Recorded(list):
    def __repr__(self) -> str:                  # hypothesis prints the arguments of a failing example
        return f"<{len(self)} results>"


@pytest.fixture(scope="module")
def raw_results(monkeypatch_module):
    """Every results.json the CLI builds, before NaN would become null."""
    seen = _Recorded()
    original = ajcli.jsonout.dumps

    def recording(value):
        seen.append(value)
        return original(value)
    monkeypatch_module.setattr(ajcli.jsonout, "dumps", recording)
    return seen


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@seed(20261213)
@settings(max_examples=EXAMPLES, deadline=None, derandomize=False, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(mutations=st.lists(_MUTATION, min_size=1, max_size=3))
def test_random_mutations_are_answered_or_refused(tmp_path_factory, raw_results, mutations):
    folder = tmp_path_factory.mktemp("fuzz")
    path = folder / "mutant.toml"
    path.write_text(toml_text(_mutated(mutations)), encoding="utf-8")
    runner = CliRunner()
    checked = runner.invoke(main, ["check", str(path)])
    _assert_answer_or_error(checked, "check")
    if checked.exit_code != 0:
        event("refused by check")
        return
    before = len(raw_results)
    designed = runner.invoke(main, ["design", str(path), "--format", "json", "--jobs", "1", "--gear", "1",
                                    "--out", str(folder / "out")])
    _assert_answer_or_error(designed, "design")
    event("designed" if designed.exit_code == 0 else "refused by design")
    if designed.exit_code == 0:
        assert len(raw_results) == before + 1
        assert _finite_everywhere(raw_results[-1]) == []
        data = json.loads((folder / "out" / "mutant" / "results.json").read_text())
        for gear in data["gears"]:
            for strategies in gear["scenarios"].values():
                for name, m in strategies.items():
                    if m["stable"]:
                        assert m["overshoot"] is not None and m["oscillation"] is not None, (name, m)
