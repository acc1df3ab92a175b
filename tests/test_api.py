"""The public API: one meaning per name, __all__ everywhere, no global side effects of importing ajcli."""

import ast
import importlib
import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import ajcli

PACKAGE = Path(ajcli.__file__).parent

def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(("ajcli",) + (parts[:-1] if parts[-1] == "__init__" else parts))


MODULES = sorted(_module_name(p) for p in PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("name", MODULES)
def test_every_module_declares_all_and_lists_what_it_defines(name):
    module = importlib.import_module(name)
    assert hasattr(module, "__all__"), f"{name} has no __all__"
    for public in module.__all__:
        assert hasattr(module, public), f"{name}.__all__ lists {public!r}, which does not exist"
    source = Path(module.__file__).read_text()
    defined = [n.name for n in ast.parse(source).body
               if isinstance(n, (ast.FunctionDef, ast.ClassDef)) and not n.name.startswith("_")]
    if name != "ajcli.cli":                                     # click commands are reached through main
        missing = [d for d in defined if d not in module.__all__]
        assert not missing, f"{name} defines {missing} but leaves them out of __all__"


def test_each_name_means_one_thing():
    assert inspect.isfunction(ajcli.design) and inspect.isfunction(ajcli.sweep)
    from ajcli import pipeline, sweeps
    assert ajcli.design is pipeline.design and ajcli.sweep is sweeps.sweep
    assert ajcli.DesignResult is pipeline.DesignResult and ajcli.SweepResult is sweeps.SweepResult
    for name in ajcli.__all__:
        assert getattr(ajcli, name) is not None
    assert issubclass(ajcli.VehicleFileError, ajcli.AjcliError) and issubclass(ajcli.ReportError, ajcli.AjcliError)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        ajcli.nothing


def test_python_dead_times_are_seconds_and_the_phase_margin_says_degrees(sedan):
    params = inspect.signature(ajcli.sweep).parameters
    assert "measurement_dead_times" in params and "actuator_dead_times" in params
    assert not [p for p in params if p.endswith("_ms") or p.startswith("tau")]
    dm = ajcli.delay_margin(__import__("control").tf([2.0], [1.0, 1.0]))
    assert set(dm.crossovers[0].to_dict()) == {"frequency", "phase_margin_deg", "delay"}


def test_importing_ajcli_changes_nothing_global():
    code = ("import os, sys; before = dict(os.environ); import ajcli, ajcli.report.plots; "
            "import json; print(json.dumps({'env': sorted(set(os.environ) - set(before)), "
            "'pyplot': 'matplotlib.pyplot' in sys.modules}))")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert json.loads(out.stdout) == {"env": [], "pyplot": False}
    lazy = subprocess.run([sys.executable, "-c", "import ajcli, sys; print('numpy' in sys.modules)"],
                          capture_output=True, text=True, check=True, env=env)
    assert lazy.stdout.strip() == "False"            # ajcli --version needs no numerics


def test_no_test_module_imports_another():
    """Shared references live in tests/references.py; conftest only provides fixtures."""
    offenders = []
    for path in sorted(Path(__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            offenders += [f"{path.name}: {n}" for n in names if n == "conftest" or n.startswith("test_")]
    assert not offenders


def _documented_keys(section: str) -> set[str]:
    """The backticked keys in the first column of a table under ``## section`` of docs/results-json.md."""
    text = (Path(__file__).parents[1] / "docs" / "results-json.md").read_text()
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    keys = set()
    for line in body.splitlines():
        if line.startswith("| `"):
            keys |= {k.strip(" `") for k in line.split("|")[1].split(",")}
    return keys


def test_results_json_is_documented(sedan):
    from ajcli.jsonout import dumps
    data = json.loads(dumps(ajcli.design(sedan, gears=[1], jobs=1).to_dict()))
    message = "document the key in docs/results-json.md"
    assert _documented_keys("The envelope") | _documented_keys("Top level of results.json") == set(data), message
    assert _documented_keys("Per gear") == set(data["gears"][0]), message
    assert {"frequency", "phase_margin_deg", "delay"} == set(data["gears"][0]["p_control"]["crossovers"][0])


#: Public functions held to numpydoc Parameters and Returns sections: the package's own API and the
#: per-module functions the Monte Carlo and lash_aware code is built on.
DOCUMENTED = ["ajcli." + n for n in ("load_vehicle", "parse_vehicle", "default_vehicle_path", "design", "sweep",
                                     "delay_margin")] + [
    "ajcli.simulation.simulate", "ajcli.simulation.simulate_plants", "ajcli.simulation.simulate_scenarios", "ajcli.simulation.trace_metrics",
    "ajcli.simulation.batch_metrics", "ajcli.simulation.window_start", "ajcli.robust.robust",
    "ajcli.robust.run_samples", "ajcli.robust.run_one_sample", "ajcli.robust.make_plan",
    "ajcli.robust.nominal_rows", "ajcli.robust.queue", "ajcli.robust.one_sample",
    "ajcli.lash_control.compensated_twins", "ajcli.lash_control.reversal_plan", "ajcli.lash_control.lash_aware_plan",
    "ajcli.pipeline.select_gears", "ajcli.output.write_folder_atomic", "ajcli.output.staged_file",
    "ajcli.gap_kernel.kernel_args", "ajcli.gap_kernel.dead_zone_torque", "ajcli.gap_kernel.contact_offsets",
    "ajcli.gap_kernel.gap_terms", "ajcli.gap_kernel.ecu_terms", "ajcli.gap_kernel.add_observer"] + [
    # the steps of a design a library user calls first, the reports, the export and reading it back
    "ajcli.structure.gear_structure", "ajcli.pipeline.gear_control", "ajcli.modal.modal_analysis",
    "ajcli.reduction.identify", "ajcli.feedback.observer_poles", "ajcli.feedback.observer_gain",
    "ajcli.feedforward.flat_output", "ajcli.feedforward.paper_flat_output", "ajcli.feedforward.transition",
    "ajcli.feedforward.fit_transition", "ajcli.margins.state_space_delay_margin", "ajcli.jsonout.plain",
    "ajcli.jsonout.vehicle_header", "ajcli.jsonout.envelope", "ajcli.jsonout.dumps",
    "ajcli.uncertainty.read_uncertainty", "ajcli.uncertainty.parameters", "ajcli.uncertainty.unit_draws",
    "ajcli.uncertainty.draw", "ajcli.uncertainty.perturbed", "ajcli.robust.wilson_interval",
    "ajcli.robust.rank_correlation", "ajcli.robust.significant_correlation",
    "ajcli.report.build.design_report_html", "ajcli.report.build.sweep_report_html",
    "ajcli.report.build.robust_report_html", "ajcli.report.render.render_html", "ajcli.report.render.html_to_pdf",
    "ajcli.export.build_export", "ajcli.export.rebuild_controller", "ajcli.export.files.export_files",
    "ajcli.export.json_file.to_json", "ajcli.export.json_file.to_dict", "ajcli.export.json_file.from_dict",
    "ajcli.export.json_file.from_json", "ajcli.export.mat_file.to_mat", "ajcli.export.mat_file.from_mat",
    "ajcli.tables.csv_cell", "ajcli.comfort.comfort_metrics", "ajcli.metrics.load_change_metrics",
    "ajcli.rating.recommend", "ajcli.rating.rate", "ajcli.rating.rank", "ajcli.rating.best_strategy",
    "ajcli.driveline.coupling_ratios", "ajcli.driveline.linear_driveline", "ajcli.driveline.build_chain",
    "ajcli.driveline.road_load_force", "ajcli.modal.undamped_modes", "ajcli.modal.damped_eigenvalues",
    "ajcli.reduction.lumped_inertias", "ajcli.reduction.behind_em_stiffness",
    "ajcli.reduction.frequency_response_error"]


@pytest.mark.parametrize("dotted", DOCUMENTED)
def test_public_functions_have_numpydoc_parameters_and_returns(dotted):
    module, name = dotted.rsplit(".", 1)
    func = getattr(importlib.import_module(module), name)
    func = getattr(func, "py_func", func)                       # numba's dispatcher: the Python function
    doc = inspect.getdoc(func)
    if inspect.signature(func).parameters:
        assert "\nParameters\n----------\n" in doc, f"{dotted}: no Parameters section"
        documented = " ".join(line for line in doc.split("\nParameters\n")[1].splitlines()
                              if line and not line.startswith(" "))
        for param in inspect.signature(func).parameters:
            assert param in documented.replace(",", " ").replace("*", "").split(), \
                f"{dotted}: parameter {param!r} not documented"
    if inspect.signature(func).return_annotation not in (None, "None"):   # works in place: nothing to return
        assert "\nReturns\n-------\n" in doc or "\nYields\n------\n" in doc, f"{dotted}: no Returns section"
