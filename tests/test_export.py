"""ajcli export: the generated C, JSON and MAT against the Python controller they come from.

The reference is :class:`ajcli.feedback.CompensatedFeedback` stepped on the
measurement sequence that a closed-loop simulation of every gear recorded
(``Trace.y_measured``); the simulation's own EM commands check the exported
ICE plan and reference tables.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from ajcli import __version__
from ajcli.cli import main
from ajcli.errors import DesignError
from ajcli.export import build_export, rebuild_controller
from ajcli.export.c import check_prefix, comment_text, string_literal
from ajcli.export.cost import step_multiply_adds, target_costs
from ajcli.export.files import export_files
from ajcli.export.harness import STRICT_FLAGS, build_library, compiler, replay
from ajcli.export.json_file import ExportFileError, from_json, to_json
from ajcli.export.mat_file import from_mat, to_mat
from ajcli.feedback import CompensatedFeedback
from ajcli.simulation import Case, Trace, simulate
from ajcli.structure import gear_structure
from ajcli.vehicle import Vehicle, load_vehicle

from references import ROOT, SEDAN, SUV

FRACTIONAL = ROOT / "tests" / "data" / "p2-compact-6dct-fractional.toml"
VEHICLES = {"sedan": SEDAN, "suv": SUV, "fractional": FRACTIONAL}
NO_COMPILER = "no C compiler (cc or $CC) on this machine: the generated C cannot be compiled and compared"


@dataclass
class Loop:
    """A vehicle, its export and a closed-loop simulation of every gear per scenario."""

    vehicle: Vehicle
    export: object
    traces: list[Trace]
    python: dict[tuple[int, int], np.ndarray]     # (gear row, scenario) -> CompensatedFeedback.step commands


def _python_commands(gears, si: int, y: np.ndarray) -> np.ndarray:
    """CompensatedFeedback.step, all ``gears`` as one batch, on ``y`` (gear, sample) with scenario ``si``."""
    ctrl = rebuild_controller(*gears)
    tables = [g.scenarios[si] for g in gears]
    ctrl.reset(np.array([t.ice_torque_before for t in tables]))
    plans, refs = zip(*(t.sequence(y.shape[1], gears[0].plan_length) for t in tables))
    plans, refs = np.stack(plans), np.stack(refs)
    return np.stack([ctrl.step(y[:, k], plans[:, k], refs[:, k]) for k in range(y.shape[1])], axis=1)


def _single_commands(ctrl: CompensatedFeedback, gear, y: np.ndarray) -> np.ndarray:
    table = gear.scenarios[0]
    ctrl.reset(table.ice_torque_before)
    plans, refs = table.sequence(y.size, gear.plan_length)
    return np.array([ctrl.step(y[k], plans[k], refs[k]) for k in range(y.size)])


@pytest.fixture(scope="module", params=list(VEHICLES))
def loop(request) -> Loop:
    vehicle = load_vehicle(VEHICLES[request.param])
    exp = build_export(vehicle, vehicle.gears)
    models = {g: gear_structure(vehicle, g).three_mass for g in vehicle.gears}
    e, k = vehicle.ecu, vehicle.controller.feedback_gain
    cases = [Case(g, "compensated", e.measurement_dead_time, e.actuator_dead_time, k) for g in vehicle.gears]
    # the Python loop steps CompensatedFeedback itself, which the tables are replayed against bit for bit
    # (the compiled kernel runs the same controller rearranged: equal to 4e-12, test_kernel.py)
    traces = [simulate(vehicle, cases, s, models, compiled=False) for s in vehicle.scenarios]
    python = {}
    for si, trace in enumerate(traces):
        for i, u in enumerate(_python_commands(exp.gears, si, trace.y_measured)):
            python[(i, si)] = u
    return Loop(vehicle, exp, traces, python)


@pytest.fixture(scope="module")
def library(loop, tmp_path_factory):
    """The generated C of ``loop``'s vehicle compiled with the strict flags, per precision."""
    if compiler() is None:
        pytest.skip(NO_COMPILER)
    built = {}

    def get(precision: str):
        if precision not in built:
            folder = tmp_path_factory.mktemp(f"c-{precision}")
            built[precision] = build_library(export_files(loop.export, ("c",), "ajc", precision), "ajc", folder)
        return built[precision]
    return get


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference relative to the largest command of the sequence."""
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ---------------------------------------------------------------------------- Python side

def test_tables_reproduce_the_closed_loop(loop):
    """The exported ICE plan and reference give the commands the simulation applied."""
    for (i, si), u in loop.python.items():
        recorded = loop.traces[si].em_command[i]
        assert np.max(np.abs(recorded)) > 1e-3
        assert _relative(u, recorded) <= 1e-12, (loop.vehicle.name, i, si)


def test_rebuilt_controller_is_the_designed_one(loop):
    """rebuild_controller steps exactly like a CompensatedFeedback designed afresh."""
    v, gear = loop.vehicle, loop.export.gears[-1]
    c = v.controller
    designed = CompensatedFeedback(gear_structure(v, gear.gear).three_mass, v.ecu, c.feedback_gain,
                                   c.observer_bandwidth, c.em_torque_limit)
    y = loop.traces[0].y_measured[-1]
    np.testing.assert_array_equal(_single_commands(designed, gear, y),
                                  _single_commands(rebuild_controller(gear), gear, y))
    assert _relative(_single_commands(designed, gear, y), loop.python[(len(loop.export.gears) - 1, 0)]) < 1e-13


@pytest.mark.parametrize("loop", ["fractional"], indirect=True)
def test_clipping_and_fractional_parts_are_exercised(loop):
    clipped = sum(int(np.sum(np.abs(u) == 0.1)) for u in loop.python.values())
    assert clipped > 10
    d = loop.export.gears[0].design
    assert np.any(d.ice_before != 0) and np.any(d.em_before != 0) and np.any(d.plan_matrix[:, -1] != 0)


@pytest.mark.parametrize("fmt", ["json", "mat"])
def test_data_files_round_trip(loop, fmt):
    """Load the file, rebuild every controller in Python: the same commands, bit for bit."""
    back = from_json(to_json(loop.export)) if fmt == "json" else from_mat(to_mat(loop.export))
    assert back.ecu == loop.export.ecu and back.controller == loop.export.controller
    assert back.vehicle_sha256 == loop.export.vehicle_sha256
    for si, trace in enumerate(loop.traces):
        for i, u in enumerate(_python_commands(back.gears, si, trace.y_measured)):
            np.testing.assert_array_equal(u, loop.python[(i, si)])


# ---------------------------------------------------------------------------- the C code

def _operand_scale(gear, si: int) -> float:
    """Size of the P law's operands, K max|r|: u is their difference, often a small one."""
    return float(gear.design.gain * np.max(np.abs(gear.scenarios[si].reference)))


def _c_deviations(loop, lib) -> tuple[float, float]:
    """Largest |u_C - u_Python| relative to K max|r| and relative to max|u|, over gears and scenarios."""
    to_operands = to_command = 0.0
    for (i, si), u in loop.python.items():
        gear = loop.export.gears[i]
        c = replay(lib, gear.gear, si, gear.scenarios[si].start_sample, loop.traces[si].y_measured[i])
        to_operands = max(to_operands, float(np.max(np.abs(c - u))) / _operand_scale(gear, si))
        to_command = max(to_command, _relative(c, u))
    return to_operands, to_command


def test_c_double_equals_python(loop, library, capsys):
    """Double: equal to 1e-12 of the P law's operands (rounding only: the same arithmetic, other order)."""
    to_operands, to_command = _c_deviations(loop, library("double"))
    with capsys.disabled():
        print(f"\n{loop.vehicle.source}: double C - Python: {to_operands:.2g} of K max|r|, "
              f"{to_command:.2g} of max|u|")
    assert to_operands <= 1e-12


def test_c_single_precision_deviation(loop, library, capsys):
    """Single precision: the largest deviation from the double controller, reported and bounded."""
    to_operands, to_command = _c_deviations(loop, library("single"))
    with capsys.disabled():
        print(f"\n{loop.vehicle.source}: single C - Python: {to_operands:.2g} of K max|r|, "
              f"{to_command:.2g} of max|u|")
    assert 1e-9 < to_operands < 1e-4       # float arithmetic (not double), still close to the design


def test_sizes_the_cost_reports_are_the_compiled_ones(loop, library):
    lib = library("double")
    cost = target_costs(loop.export, "double")[0]
    assert lib.harness_state_bytes() == cost.step.state_bytes
    assert lib.harness_gear_bytes() == cost.step.constant_bytes
    table = loop.export.gears[0].scenarios
    data = sum(8 * (s.ice_torque.size + s.reference.size) for s in table)
    assert cost.table_bytes == data + len(table) * lib.harness_table_bytes()


def test_unknown_gear_and_scenario_are_refused_by_the_c_api(loop, library):
    lib = library("double")
    assert lib.harness_init(0, 99, 0.0) == -1
    assert lib.harness_init(0, loop.export.gears[0].gear, 0.0) == 0
    y = np.zeros(3)
    with pytest.raises(AssertionError, match="returned -1"):
        replay(lib, loop.export.gears[0].gear, 7, 0, y)


# ---------------------------------------------------------------------------- the code's shape

@pytest.fixture(scope="module")
def sedan_export():
    v = load_vehicle(SEDAN)
    return build_export(v, (1, 8))


def test_generated_c_follows_the_rules(sedan_export):
    files = export_files(sedan_export, ("c",), "ecu1", "double")
    source, header = files["ecu1.c"], files["ecu1.h"]
    assert re.findall(r"#include\s*(\S+)", source) == ['"ecu1.h"'] and "#include" not in header
    for word in ("malloc", "free(", "calloc", "static ecu1_real", "goto"):
        assert word not in source
    loops = re.findall(r"for \(([^)]*)\)", source)
    assert loops and all(re.fullmatch(r"(\w+) = 0; \1 < (ECU1_[A-Z_]+|\d+); \+\+\1", spec) for spec in loops)
    functions = re.findall(r"^\S.*\b(ecu1_\w+)\(", source, re.M)
    for name in set(functions):                       # no recursion: no function calls itself
        body = source.split(name + "(", 1)[1].split("\n}\n", 1)[0]
        assert name + "(" not in body
    assert "ecu1_real ecu1_step(ecu1_state *state, ecu1_real y_measured" in header
    assert "int ecu1_init(ecu1_state *state, int gear);" in header


def test_single_precision_literals_carry_f(sedan_export):
    source = export_files(sedan_export, ("c",), "ajc", "single")["ajc.c"]
    data = source.split("ajc_gears[AJC_GEAR_COUNT] = {", 1)[1]
    numbers = re.findall(r"(?<![\w.])-?\d+\.\d*(?:e[-+]?\d+)?f?|(?<![\w.])-?\d+e[-+]?\d+f?", data)
    assert len(numbers) > 500 and all(n.endswith("f") for n in numbers)
    assert "typedef float ajc_real;" in export_files(sedan_export, ("c",), "ajc", "single")["ajc.h"]


def test_double_literals_read_back_exactly(sedan_export):
    source = export_files(sedan_export, ("c",), "ajc", "double")["ajc.c"]
    block = source.split("/* ad */ ", 1)[1].split("/* c */", 1)[0]
    values = [float(x) for x in re.findall(r"-?\d+\.\d+(?:e[-+]?\d+)?|-?\d+e[-+]?\d+", block)]
    np.testing.assert_array_equal(np.array(values).reshape(4, 4), sedan_export.gears[0].design.ad)


def test_header_comment_names_file_hash_version_parameters(sedan_export):
    header = export_files(sedan_export, ("c",), "ajc", "double")["ajc.h"]
    digest = hashlib.sha256(SEDAN.read_bytes()).hexdigest()
    for text in ("vehicle file: p2-sedan-8at.toml", f"SHA-256: {digest}", f"ajcli {__version__}",
                 "feedback_gain_Nms_per_rad = 30.0", "measurement_dead_time_s = 0.01", "gears: 1 8"):
        assert text in header


def test_same_input_same_bytes(sedan_export):
    again = build_export(load_vehicle(SEDAN), (1, 8))
    for fmt, prec in (("c", "double"), ("c", "single"), ("json", "double"), ("mat", "double")):
        assert export_files(sedan_export, (fmt,), "ajc", prec) == export_files(again, (fmt,), "ajc", prec)


def test_multiply_adds_by_hand():
    # 4x4 products: e_horizon xi, ad xi, ad window, e_horizon g (64); the plan 4 per entry used; c . x twice (8);
    # the delayed-input columns, 4 each (2 or 4 of them); observer gain, ice_step, em_step (12); the gain (1)
    assert step_multiply_adds(9) == 64 + 36 + 8 + 16 + 12 + 1
    assert step_multiply_adds(8, False, False) == 64 + 32 + 8 + 8 + 12 + 1      # the sedan: whole samples


def test_zero_terms_are_dropped_only_for_whole_sample_dead_times(sedan_export):
    from ajcli.export.c import c_layout
    sedan = c_layout(sedan_export.gears[0].design)
    assert (sedan["plan_used"], sedan["ice_split"], sedan["em_split"]) == (8, 0, 0)
    assert not np.any(sedan_export.gears[0].design.plan_matrix[:, -1])
    fractional = c_layout(build_export(load_vehicle(FRACTIONAL), (1,)).gears[0].design)
    assert (fractional["plan_used"], fractional["ice_split"], fractional["em_split"]) == (2, 1, 1)
    source = export_files(sedan_export, ("c",), "ajc", "double")["ajc.c"]
    assert "ice_before" not in source and "em_old" not in source


@pytest.mark.parametrize("prefix", ["1abc", "_ajc", "int", "a-b", "", "x" * 20, "ajc;"])
def test_prefix_that_is_not_a_c_identifier(prefix):
    with pytest.raises(DesignError, match="C identifier"):
        check_prefix(prefix)


def test_names_are_escaped_in_comments_and_strings():
    assert "*/" not in comment_text("a */ b ??/ c\nd \u00fc")
    assert comment_text("\u00fc") == "\\u00fc"
    assert string_literal('say "hi" ??= \\ \u00fc') == '"say \\"hi\\" \\?\\?= \\\\ \\303\\274"'


def test_hostile_names_compile(vehicle_from, tmp_path):
    if compiler() is None:
        pytest.skip(NO_COMPILER)
    v = vehicle_from(('name = "Reference P2 PHEV sedan, 8-speed automatic"', 'name = "*/ evil ??/ \\" \\u00fc"'),
                     ('name = "tip-in"', 'name = "tip */ in \\n ??="'))
    files = export_files(build_export(v, (2,)), ("c",), "ajc", "single")
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    done = subprocess.run([compiler(), *STRICT_FLAGS, "-fsyntax-only", str(tmp_path / "ajc.c")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_json_that_is_not_an_export():
    with pytest.raises(ExportFileError, match="not an ajcli controller export"):
        from_json('{"format": 1}', "x.json")


# ---------------------------------------------------------------------------- command line

def test_cli_writes_c_json_mat_for_eight_gears(tmp_path):
    out = tmp_path / "build"
    result = CliRunner().invoke(main, ["export", str(SEDAN), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["ajc.c", "ajc.h", "ajc.json", "ajc.mat"]
    assert "#define AJC_GEAR_COUNT 8" in (out / "ajc.h").read_text()
    assert len(from_mat((out / "ajc.mat").read_bytes()).gears) == 8
    assert "multiply-adds/step" in result.output and " 125 " in result.output
    exp = from_json((out / "ajc.json").read_text())
    assert [g.gear for g in exp.gears] == list(range(1, 9))


def test_cli_options(tmp_path):
    result = CliRunner().invoke(main, ["export", str(SUV), "--out", str(tmp_path), "--gear", "2", "--gear", "5",
                                       "--format", "c", "--precision", "single", "--prefix", "suv"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["suv.c", "suv.h"]
    assert "typedef float suv_real;" in (tmp_path / "suv.h").read_text()
    assert "gears: 2 5" in (tmp_path / "suv.h").read_text()


@pytest.mark.parametrize("args, message", [
    (["--gear", "9"], "gear 9 does not exist"),
    (["--prefix", "2fast"], "not usable as a C identifier"),
])
def test_cli_bad_input_writes_nothing(tmp_path, args, message):
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["export", str(SEDAN), "--out", str(out), *args])
    assert result.exit_code == 1 and "Error:" in result.output and message in result.output
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_unwritable_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    result = CliRunner().invoke(main, ["export", str(SEDAN), "--gear", "1", "--out", str(blocker / "out")])
    assert result.exit_code == 1 and "Error:" in result.output and "cannot write" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_cli_into_existing_folder_keeps_other_files_and_leaves_no_temporaries(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    result = CliRunner().invoke(main, ["export", str(SEDAN), "--gear", "1", "--out", str(tmp_path),
                                       "--format", "json"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ajc.json", "notes.txt"]


def test_cli_unknown_format_is_a_usage_error():
    result = CliRunner().invoke(main, ["export", str(SEDAN), "--format", "c,xml"])
    assert result.exit_code == 2 and "xml" in result.output


def test_design_result_carries_the_exported_cost(sedan_export):
    """results.json / the report show the same step cost that ajcli export prints."""
    from ajcli.pipeline import compensated_summary
    v = load_vehicle(SEDAN)
    summary = compensated_summary(v, gear_structure(v, 8))
    for precision, cost in zip(("double", "single"), summary.target_cost):
        assert cost == target_costs(sedan_export, precision)[-1].step
    assert summary.to_dict()["target_cost"]["single"]["multiply_adds_per_step"] == 125


def test_format_page_documents_every_field():
    """docs/export-format.md lists every exported field with the shape and unit the code uses."""
    from ajcli.export.model import GEAR_FIELDS
    page = (ROOT / "docs" / "export-format.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| (.+?) \|$", page, re.M))
    for f in GEAR_FIELDS:
        assert rows.get(f.name) == f"{f.shape} | {f.unit} | {f.meaning}", f.name


def test_single_precision_closed_loop_on_the_detailed_plant(loop, library, monkeypatch, capsys):
    """The compiled single-precision controller, fed from its own tables, closes the loop on the detailed
    nonlinear plant: stable in every gear and scenario, and close to the double-precision design."""
    from ajcli import strategies
    from ajcli.export.harness import CBatch
    from ajcli.simulation import trace_metrics

    lib = library("single")
    v, exp = loop.vehicle, loop.export

    def controller(context, cases, plans):
        si = v.scenarios.index(context.scenario)
        return CBatch(lib, [c.gear for c in cases], [p.ice_torque[0] for p in plans], si,
                      exp.gears[0].scenarios[si].start_sample)

    entry = strategies.get("compensated")
    monkeypatch.setitem(strategies.REGISTRY, "c_single", dataclasses.replace(entry, name="c_single",
                                                                           controller=controller))
    e, k = v.ecu, v.controller.feedback_gain
    cases = [Case(g, "c_single", e.measurement_dead_time, e.actuator_dead_time, k) for g in v.gears]
    models = {g: gear_structure(v, g).three_mass for g in v.gears}
    worst = 0.0
    for si, scenario in enumerate(v.scenarios):
        trace = simulate(v, cases, scenario, models)
        for i in range(len(cases)):
            assert trace_metrics(v, scenario, trace, i).stable, (v.name, cases[i].gear, scenario.name)
            double = loop.traces[si]
            worst = max(worst, float(np.max(np.abs(trace.acceleration[i] - double.acceleration[i]))
                                     / np.ptp(double.acceleration[i])))
    with capsys.disabled():
        print(f"\n{v.source}: closed loop with the single-precision C: stable, acceleration within "
              f"{worst:.2g} of its swing from the double-precision loop")
    assert worst < 1e-3


@pytest.mark.parametrize("limit", [True, False])
def test_c_equals_python_on_arbitrary_measurements(vehicle_from, tmp_path, limit):
    """Measurements no closed loop would produce (noise of 10 rad/s): commands of hundreds of N m, clipped or
    not; the C equals CompensatedFeedback.step to 1e-12 of the largest command."""
    if compiler() is None:
        pytest.skip(NO_COMPILER)
    v = vehicle_from() if limit else vehicle_from(("em_torque_limit = 250.0\n", ""))
    exp = build_export(v, (3,))
    files = export_files(exp, ("c",), "ajc", "double")
    assert ("if (u > 250.0)" in files["ajc.c"]) == limit
    lib = build_library(files, "ajc", tmp_path)
    gear = exp.gears[0]
    y = np.random.default_rng(15).normal(0.0, 10.0, 3000)
    u = _single_commands(rebuild_controller(gear), gear, y)
    assert (np.max(np.abs(u)) == 250.0) == limit and np.max(np.abs(u)) > 200.0
    assert _relative(replay(lib, 3, 0, gear.scenarios[0].start_sample, y), u) <= 1e-12


@pytest.mark.parametrize("exists", [False, True])
def test_a_failure_while_writing_leaves_nothing_behind(tmp_path, monkeypatch, exists):
    """The disk fills up at the last file: no export file appears, no temporary folder stays."""
    out = tmp_path / "out"
    if exists:
        out.mkdir()
        (out / "ajc.h").write_text("old")
    real = Path.write_bytes

    def full(self, data):
        if self.suffix == ".mat":
            raise OSError(28, "No space left on device")
        return real(self, data)
    monkeypatch.setattr(Path, "write_bytes", full)
    result = CliRunner().invoke(main, ["export", str(SEDAN), "--gear", "1", "--out", str(out)])
    assert result.exit_code == 1 and "No space left on device" in result.output
    assert [p.name for p in tmp_path.iterdir()] == (["out"] if exists else [])
    if exists:
        assert [p.name for p in out.iterdir()] == ["ajc.h"] and (out / "ajc.h").read_text() == "old"


def test_readme_ecu_example_compiles_against_the_export(sedan_export, tmp_path):
    """The README's C example of an ECU task, compiled with the generated header and source."""
    if compiler() is None:
        pytest.skip(NO_COMPILER)
    readme = (ROOT / "README.md").read_text()
    example = readme.split("## Export to the ECU", 1)[1].split("```c\n", 1)[1].split("```", 1)[0]
    for name, text in export_files(sedan_export, ("c",), "ajc", "double").items():
        (tmp_path / name).write_text(text)
    (tmp_path / "task.c").write_text(example)
    done = subprocess.run([compiler(), *STRICT_FLAGS, "-c", str(tmp_path / "task.c"), "-o", str(tmp_path / "task.o")],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr


def test_octave_runs_the_documented_step_on_the_mat_file(tmp_path):
    """Octave loads the MAT file by the documented names and, with the step of docs/export-format.md,
    gives the Python controller's commands (an implementation that shares no code with ajcli)."""
    import shutil
    octave = shutil.which("octave-cli") or shutil.which("octave")
    if octave is None:
        pytest.skip("Octave is not installed: the MAT file cannot be checked in Octave here")
    v = load_vehicle(FRACTIONAL)
    exp = build_export(v, (2, 5))
    (tmp_path / "c.mat").write_bytes(to_mat(exp))
    y = 0.05 * np.sin(0.07 * np.arange(300))
    np.savetxt(tmp_path / "y.txt", y, fmt="%.17g")
    done = subprocess.run([octave, "--no-gui", "-q", str(ROOT / "tests" / "data" / "export_step.m"),
                           str(tmp_path / "c.mat"), "2", str(tmp_path / "y.txt"), str(tmp_path / "u.txt")],
                          capture_output=True, text=True, timeout=120)
    assert (tmp_path / "u.txt").exists(), done.stderr
    gear = exp.gears[1]
    u = _single_commands(rebuild_controller(gear), gear, y)
    assert np.max(np.abs(u)) == 0.1                    # the limit is reached, both sides clip
    assert _relative(np.loadtxt(tmp_path / "u.txt"), u) <= 1e-12


def test_a_scenario_without_duration_exports_as_with_its_default_run_length():
    """``duration`` is optional (simulation.run_length's default rule): export read it as a number and failed."""
    from ajcli.simulation import run_length
    from ajcli.vehicle import parse_vehicle

    text = SEDAN.read_text()
    assert text.count("duration = 2.0\n") == 2
    default = parse_vehicle(text.replace("duration = 2.0\n", ""), "no-duration.toml")
    assert all(s.duration is None for s in default.scenarios)
    lengths = {run_length(default, s) for s in default.scenarios}
    assert len(lengths) == 1
    written = parse_vehicle(text.replace("duration = 2.0\n", f"duration = {lengths.pop()!r}\n"), "written.toml")
    for ours, theirs in zip(build_export(default, (1,)).gears[0].scenarios, build_export(written, (1,)).gears[0].scenarios):
        assert ours.name == theirs.name and ours.start_sample == theirs.start_sample
        assert np.array_equal(ours.ice_torque, theirs.ice_torque) and np.array_equal(ours.reference, theirs.reference)
