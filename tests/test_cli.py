import json
import os
import subprocess
import sys

import pytest
from click.testing import CliRunner

from ajcli import __version__
from ajcli.cli import main
from ajcli.strategies import names

from references import ROOT, SEDAN, SUV, edited


@pytest.fixture
def run():
    def invoke(*args):
        return CliRunner().invoke(main, [str(a) for a in args])
    return invoke


def assert_clean_error(result, *words):
    assert result.exit_code == 1, result.output
    assert isinstance(result.exception, SystemExit)       # no traceback
    assert "\nError: " in "\n" + result.output
    for word in words:
        assert word in result.output


def test_version_and_help(run):
    assert __version__ in run("--version").output
    for cmd in ([], ["check"], ["modal"]):
        result = run(*cmd, "--help")
        assert result.exit_code == 0 and "Example" in result.output


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["check", str(SEDAN)], ["sweep", "--help"]])
def test_start_up_imports_no_numerical_stack(args):
    """--help, --version and check load no numpy, scipy, numba, control or matplotlib (fresh process)."""
    code = ("import sys\nfrom ajcli.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "heavy = ('numpy', 'scipy', 'numba', 'control', 'matplotlib')\n"
            "print('LOADED', [m for m in heavy if m in sys.modules])")
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, check=True)
    loaded = done.stdout.rsplit("LOADED", 1)[1].strip()
    # the sweep's help lists the registered strategies, which needs the registry (and numpy)
    assert loaded == "[]" or args == ["sweep", "--help"], loaded
    assert "(none, feedforward, p_feedback" in " ".join(done.stdout.split()) or args != ["sweep", "--help"]


def test_check_valid_files(run):
    result = run("check", SEDAN, SUV)
    assert result.exit_code == 0
    assert result.output.count(": ok (") == 2


def test_check_reports_bad_file_and_key(run, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(edited(SEDAN.read_text(), "stiffness = 5600.0", "stiffnes = 5600.0"))
    result = run("check", SEDAN, bad)
    assert_clean_error(result, "bad.toml", "couplings.drive_shaft.stiffnes", "did you mean 'stiffness'",
                       "couplings.drive_shaft.stiffness: missing")


@pytest.mark.parametrize("content, words", [
    ("format = 1\n[vehicle\n", ["not valid TOML"]),
    ("", ["format: missing", "vehicle: missing"]),
    (b"\xff\xfe", ["not UTF-8"]),
])
def test_check_broken_files(run, tmp_path, content, words):
    bad = tmp_path / "broken.toml"
    (bad.write_bytes if isinstance(content, bytes) else bad.write_text)(content)
    assert_clean_error(run("check", bad), "broken.toml", *words)


def test_check_missing_file(run, tmp_path):
    assert_clean_error(run("check", tmp_path / "none.toml"), "none.toml", "cannot read")


def test_modal_table_default_vehicle(run):
    result = run("modal")
    assert result.exit_code == 0
    assert "Reference P2 PHEV sedan" in result.output
    lines = [l for l in result.output.splitlines() if l.strip()[:1].isdigit()]
    assert len(lines) == 8


def test_modal_json_fields(run):
    result = run("modal", SUV, "--format", "json", "--gear", "2", "--gear", "1")
    assert result.exit_code == 0
    data = json.loads(result.output)
    assert data["format"] == 1 and data["vehicle"]["file"] == str(SUV)
    assert [g["gear"] for g in data["gears"]] == [1, 2]
    gear = data["gears"][0]
    assert {"gear", "gear_ratio", "total_ratio", "modes", "three_mass"} <= set(gear)
    assert len(gear["modes"]) == 7
    assert {"frequency_hz", "damping_ratio", "shape"} <= set(gear["modes"][0])
    assert set(gear["modes"][0]["shape"]) == {"ice", "separation_clutch", "em", "gear_clutch",
                                              "input_shaft", "output_shaft", "final_drive", "vehicle"}
    assert set(gear["three_mass"]) == {"J1", "J2", "J3", "c1", "d1", "c2", "d2", "ig"}
    assert gear["three_mass"]["ig"] == pytest.approx(4.377 * 3.27)


def test_modal_unknown_gear(run):
    assert_clean_error(run("modal", SEDAN, "--gear", "9"), "gear 9 does not exist")


def test_modal_bad_file(run, tmp_path):
    bad = tmp_path / "neg.toml"
    bad.write_text(edited(SEDAN.read_text(), "mass = 1950.0", "mass = -1950.0"))
    assert_clean_error(run("modal", bad), "neg.toml: vehicle.mass: must be positive")


def test_margin_table(run):
    result = run("margin", SEDAN, "--gear", "1", "--gear", "8")
    assert result.exit_code == 0, result.output
    assert "total dead time" in result.output and "18.50 ms" in result.output
    rows = [l for l in result.output.splitlines() if l.strip()[:1].isdigit()]
    assert len(rows) == 2 and "stable" in rows[0]


def test_margin_table_shows_each_gain_once(run):
    # the file's K (30) listed in --gain, and a gain listed twice: one row each, K affordable on the file's row only
    result = run("margin", SEDAN, "--gear", "1", "--gain", "100,30,100")
    assert result.exit_code == 0, result.output
    rows = [l.split() for l in result.output.splitlines() if l.strip()[:1].isdigit()]
    assert [r[1] for r in rows] == ["30", "100"]
    assert rows[0][-1] == "187.9" and rows[1][-1] != "187.9"


def test_margin_json_with_gains(run):
    result = run("margin", SUV, "--gear", "5", "--gain", "60,600", "--format", "json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["ecu"]["total_dead_time"] == pytest.approx(0.023)
    gear = data["gears"][0]
    assert {"gear", "three_mass", "p_control", "p_control_by_gain"} <= set(gear)
    p = gear["p_control"]
    assert p["gain"] == 60.0
    assert {"delay_margin", "crossover", "delay_margin_detailed", "stable_with_dead_time",
            "stable_delay_intervals"} <= set(p)
    assert [e["gain"] for e in gear["p_control_by_gain"]] == [60.0, 600.0]
    assert p["delay_margin"] > 2 * p["delay_margin_detailed"]


@pytest.mark.parametrize("spec", ["1:x", "0,5", "", "10:1:1"])
def test_margin_bad_gain_is_a_usage_error(run, spec):
    result = run("margin", SEDAN, "--gain", spec)
    assert result.exit_code == 2
    assert "--gain" in result.output


def test_design_default_vehicle_writes_results(run, tmp_path):
    result = run("design", "--out", tmp_path, "--gear", "3", "--robust-samples", 0)
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "p2-sedan-8at" / "results.json").read_text())
    assert [g["gear"] for g in data["gears"]] == [3]
    assert not list((tmp_path / "p2-sedan-8at").glob(".*tmp"))


def test_design_with_file(run, tmp_path):
    result = run("design", SUV, "--out", tmp_path, "--gear", "1", "--format", "json", "--robust-samples", 0)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "p2-suv-7at-lash" / "results.json").is_file()


def test_design_starts_one_pool_for_every_stage_and_file_with_the_bytes_of_one_process(run, tmp_path, monkeypatch):
    """Two files, each with gear analyses, scenarios and a robustness section: one set of workers."""
    import ajcli.executor

    pools = []
    real = ajcli.executor.ProcessPoolExecutor

    def counted(*args, **kwargs):
        pools.append(kwargs.get("max_workers"))
        return real(*args, **kwargs)

    args = ["design", SEDAN, SUV, "--gear", "1", "--robust-samples", "2", "--format", "json"]
    assert run(*args, "--out", tmp_path / "one", "--jobs", 1).exit_code == 0 and pools == []
    monkeypatch.setattr(ajcli.executor, "ProcessPoolExecutor", counted)
    result = run(*args, "--out", tmp_path / "two", "--jobs", 2)
    assert result.exit_code == 0, result.output
    assert pools == [2]
    for stem in (SEDAN.stem, SUV.stem):
        assert (tmp_path / "two" / stem / "results.json").read_bytes() == \
            (tmp_path / "one" / stem / "results.json").read_bytes()


def test_design_bad_second_file_writes_nothing(run, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(edited(SEDAN.read_text(), "sample_time = 0.001", "sample_time = -0.001"))
    result = run("design", SEDAN, bad, "--out", tmp_path / "out", "--robust-samples", 0)
    assert_clean_error(result, "bad.toml: ecu.sample_time: must be positive")
    assert not (tmp_path / "out").exists()


def test_design_unknown_format(run, tmp_path):
    result = run("design", "--format", "docx", "--out", tmp_path)
    assert result.exit_code == 2 and "docx" in result.output


def test_sweep_json(run):
    result = run("sweep", SEDAN, "--tau-ms", "0:10:5", "--gear", "2", "--format", "json", "--jobs", "1")
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["format"] == 1 and len(data["rows"]) == 3 * len(names())
    assert {"gear", "measurement_dead_time", "actuator_dead_time", "gain", "strategy", "stable",
            "overshoot", "settling_time", "response_time", "peak_jerk", "oscillation"} <= set(data["rows"][0])
    assert sorted({r["measurement_dead_time"] for r in data["rows"]}) == [0.0, 0.005, 0.01]


def _worker_dies(job):
    """A sweep chunk whose worker process is killed (as by the out-of-memory killer)."""
    import os
    os._exit(9)


def test_a_worker_that_dies_is_an_error_not_a_traceback(run, monkeypatch, tmp_path):
    # the pool forks after the patch, so its workers run the patched chunk function
    monkeypatch.setattr("ajcli.sweeps._simulate_chunk", _worker_dies)
    result = run("sweep", SEDAN, "--tau-ms", "0:10:5", "--gear", "2", "--jobs", "2", "--out", tmp_path / "out")
    assert_clean_error(result, "worker process ended abruptly", "--jobs 1")
    assert not (tmp_path / "out").exists()


def test_sweep_table_and_out(run, tmp_path):
    result = run("sweep", SEDAN, "--tau-ms", "5ms,0.01s", "--tau-act", "2", "--gain", "30", "--gear", "8",
                 "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert "total dead time ms" in result.output and "gear 8 K=30" in result.output
    assert json.loads((tmp_path / "sweep.json").read_text())["rows"][0]["actuator_dead_time"] == 0.002
    assert (tmp_path / "sweep.csv").read_text().startswith("gear,scenario,")


@pytest.mark.parametrize("option, spec", [("--tau-ms", "0:10"), ("--tau-ms", "a"), ("--tau-act", "-3"),
                                          ("--gain", "0"), ("--tau-ms", "10:0:1")])
def test_sweep_bad_spec_is_a_usage_error(run, option, spec):
    result = run("sweep", SEDAN, option, spec)
    assert result.exit_code == 2
    assert option in result.output and "Error" in result.output


@pytest.mark.parametrize("spec", ["local:0", "127.0.0.1:8786", "http://host:1"])
def test_sweep_malformed_scheduler_is_a_usage_error(run, spec):
    result = run("sweep", SEDAN, "--scheduler", spec)
    assert result.exit_code == 2
    assert "--scheduler" in result.output and ("tcp://HOST:PORT" in result.output or "local:N" in result.output)


# --------------------------------------------------------------- hostile paths and options (issue 10)
@pytest.fixture(scope="module")
def short_sedan(tmp_path_factory):
    """The sedan with one gear and one short scenario: a design in a second or two."""
    text = SEDAN.read_text()
    text = edited(text, "gear_ratios = [5.000, 3.200, 2.143, 1.720, 1.313, 1.000, 0.823, 0.640]",
                  "gear_ratios = [5.0]")
    text = text[: text.index("[[scenario]]")] + (
        '[[scenario]]\nname = "$\\\\foo$ tip-in"\nice_torque = [0.0, 150.0]\nstart = 0.05\nduration = 0.6\n')
    path = tmp_path_factory.mktemp("short") / "short.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("out", ["/dev/null", "/proc/ajcli", "x" * 300])
def test_design_into_an_unusable_folder(run, short_sedan, tmp_path, out):
    result = run("design", short_sedan, "--format", "json", "--out", tmp_path / out if out[0] == "x" else out)
    assert_clean_error(result)


def test_design_where_the_stem_folder_is_a_file(run, short_sedan, tmp_path):
    (tmp_path / "short").write_text("in the way")
    assert_clean_error(run("design", short_sedan, "--format", "json", "--out", tmp_path), "cannot write",
                       str(tmp_path / "short"))


def test_design_into_a_dangling_symlink(run, short_sedan, tmp_path):
    (tmp_path / "out").symlink_to(tmp_path / "nowhere" / "deeper")
    result = run("design", short_sedan, "--format", "json", "--out", tmp_path / "out")
    assert_clean_error(result)


def test_stem_dot_dot_does_not_write_outside_out(run, short_sedan, tmp_path):
    weird = tmp_path / "in" / "...toml"
    weird.parent.mkdir()
    weird.write_text(short_sedan.read_text())
    assert_clean_error(run("design", weird, "--format", "json", "--out", tmp_path / "out"), "no usable folder")
    assert not (tmp_path / "out").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_two_inputs_with_the_same_stem_are_refused_before_any_work(run, short_sedan, tmp_path):
    other = tmp_path / "b" / "short.toml"
    other.parent.mkdir()
    other.write_text(short_sedan.read_text())
    assert_clean_error(run("design", short_sedan, other, "--format", "json", "--out", tmp_path / "out"),
                       "would both write")
    assert not (tmp_path / "out").exists()


def test_a_design_error_names_the_file(run, short_sedan, tmp_path):
    slow = tmp_path / "slow.toml"
    slow.write_text(edited(short_sedan.read_text(), "ice_torque_rate_limit = 2000.0", "ice_torque_rate_limit = 5.0"))
    assert_clean_error(run("design", slow, "--format", "json", "--out", tmp_path), f"{slow}: gear 1, scenario")


@pytest.mark.parametrize("body, words", [
    ("{{ 1 / 0 }}", ["template report.html.j2 failed", "line 1", "ZeroDivisionError"]),
    ("{% macro f(n) %}{{ f(n + 1) }}{% endmacro %}{{ f(0) }}", ["RecursionError"]),
    ("{{ gears + 1 }}", ["TypeError"]),
    ("<p>\n{{ nothing.here }}", ["template report.html.j2 at report.html.j2 line 2", "'nothing' is undefined"]),
    ("{% if gears %}\n{% endfor %}", ["template report.html.j2 at report.html.j2 line 2", "unknown tag 'endfor'"]),
])
def test_runtime_errors_in_a_users_template(run, short_sedan, tmp_path, body, words):
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "report.html.j2").write_text(body + "\n")
    result = run("design", short_sedan, "--format", "html", "--out", tmp_path / "out", "--template-dir",
                 tmp_path / "t")
    assert_clean_error(result, *words)
    assert not (tmp_path / "out").exists()


def test_mathtext_in_a_scenario_name_is_plain_text_in_the_plots(run, short_sedan, tmp_path):
    result = run("design", short_sedan, "--format", "html", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    html = (tmp_path / "short" / "report.html").read_text()
    assert "$\\foo$ tip-in" in html


@pytest.mark.parametrize("spec", ["0:1e9:1e-9", "0:1000:0.01"])
def test_a_sweep_too_large_is_refused_before_it_starts(run, short_sedan, spec):
    result = run("sweep", short_sedan, "--tau-ms", spec)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "--max-cases" in result.output or "values" in result.output


def test_max_cases_can_be_raised(run, short_sedan):
    small = run("sweep", short_sedan, "--tau-ms", "0,5,10", "--max-cases", "5")
    assert small.exit_code == 2 and "more than --max-cases 5" in small.output
    assert run("sweep", short_sedan, "--tau-ms", "0,5,10", "--max-cases", "20", "--jobs", "1").exit_code == 0


def test_check_dev_zero(run):
    assert_clean_error(run("check", "/dev/zero"), "larger than")


@pytest.mark.parametrize("command", [["sweep", "--tau-ms", "5,10"], ["robust", "--samples", "2"],
                                     ["robust", "--samples", "2", "--sample", "1"]])
def test_sweep_and_robust_errors_name_the_file(run, tmp_path, command):
    """A scenario too short for its rate-limited transition: the message names the file and the keys to change,
    as ajcli design's does (it named neither the file nor where before)."""
    slow = tmp_path / "slow.toml"
    slow.write_text(edited(SEDAN.read_text(), "ice_torque_rate_limit = 2000.0", "ice_torque_rate_limit = 5.0"))
    result = run(command[0], slow, "--gear", "1", *command[1:], "--jobs", "1")
    assert_clean_error(result, f"Error: {slow}: the transition, lengthened", "controller.ice_torque_rate_limit")
    assert result.output.count(str(slow)) == 1
    gear = run(command[0], slow, "--gear", "9", *command[1:])
    assert_clean_error(gear, "gear 9 does not exist")
    assert gear.output.count(str(slow)) == 1                    # named once, not twice


def test_the_script_exits_with_its_status_without_the_interpreter_teardown(tmp_path):
    """python -m ajcli (the ``ajcli`` script's entry) ends a successful run through __main__._exit: the same
    statuses, messages and files, the atexit handlers run, buffered output flushed."""
    def script(*args):
        return subprocess.run([sys.executable, "-m", "ajcli", *map(str, args)], capture_output=True, text=True,
                              cwd=tmp_path)
    done = script("check", SEDAN)
    assert done.returncode == 0 and done.stdout.strip() and not done.stderr
    done = script("check", tmp_path / "missing.toml")
    assert done.returncode == 1 and "Error: " in done.stderr
    assert script("design", "--no-such-option").returncode == 2
    done = script("design", SEDAN, "--gear", "1", "--out", tmp_path, "--format", "json", "--robust-samples", "0",
                  "--jobs", "1")
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / SEDAN.stem / "results.json").read_text())["gears"][0]["gear"] == 1
    code = ("import atexit, sys\nfrom ajcli.__main__ import _exit\natexit.register(print, 'handler ran')\n"
            "sys.stdout.write('buffered ')\n_exit()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout == "buffered handler ran\n" and not done.stderr


def test_the_command_fixes_glibc_mallocs_thresholds_before_numpy_loads(monkeypatch):
    """The ajcli process (and its forked workers) keep a batch's arrays in malloc's heap: ``tune_malloc`` sets
    glibc's thresholds where there is glibc, does nothing elsewhere, and the entry calls it before numpy loads."""
    import platform

    import ajcli.__main__ as entry

    glibc = sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"
    assert entry.tune_malloc() is glibc
    monkeypatch.setattr(sys, "platform", "darwin")
    assert entry.tune_malloc() is False
    monkeypatch.undo()
    code = ("import atexit, sys\nimport ajcli.__main__ as entry\nseen = []\n"
            "entry.tune_malloc = lambda: seen.append('numpy' in sys.modules) or True\n"
            "atexit.register(lambda: print('tuned', seen))\nsys.argv = ['ajcli', '--version']\nentry.main()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.splitlines()[-1] == "tuned [False]", done.stdout + done.stderr
    # a library caller's process is not touched: importing ajcli and running a sweep never loads the entry
    code = ("import sys, ajcli\nfrom ajcli.sweeps import sweep\n"
            "sweep(ajcli.load_vehicle(ajcli.default_vehicle_path()), gears=[8], jobs=1)\n"
            "print('ajcli.__main__' in sys.modules)\n")
    # from "/": the installed package (in a checkout's root, ``import ajcli`` finds the sources, which do not hold
    # the bundled vehicles where a non-editable install puts them)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert done.returncode == 0 and done.stdout.strip() == "False", done.stdout + done.stderr


def test_the_command_sets_one_blas_thread_before_numpy_loads_and_knows_it():
    """``ajcli`` sets the BLAS variables to 1 before numpy loads (its forked workers then skip threadpoolctl,
    ``ajcli.blas_threads``); a variable the caller set otherwise is kept, and then the workers limit themselves."""
    from ajcli import blas_threads

    code = ("import atexit, os, sys\nimport ajcli.__main__ as entry\nfrom ajcli import blas_threads\n"
            "atexit.register(lambda: print('single', blas_threads.single_threaded(), os.environ['OMP_NUM_THREADS']))\n"
            "sys.argv = ['ajcli', '--version']\nentry.main()\n")
    env = {k: v for k, v in os.environ.items() if k not in blas_threads.VARIABLES}
    for extra, expected in (({}, "single True 1"), ({"OMP_NUM_THREADS": "2"}, "single False 2")):
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**env, **extra})
        assert done.returncode == 0 and done.stdout.splitlines()[-1] == expected, done.stdout + done.stderr


def test_a_closed_stdout_ends_quietly_with_sigpipes_status():
    """`ajcli modal car.toml | head -1`: once the reader has gone, no "Error: Broken pipe" and no traceback, exit
    128 + SIGPIPE like a command SIGPIPE ended (the pipe's read end is closed before the command writes)."""
    import os
    import signal

    read, write = os.pipe()
    os.close(read)
    try:
        done = subprocess.run([sys.executable, "-m", "ajcli", "modal", str(SEDAN)], stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write)
    assert done.returncode == 128 + signal.SIGPIPE and done.stderr == "", done.stderr


def _interrupt(*args, **kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("command, where", [
    (["design", SEDAN, "--gear", "1", "--robust-samples", "0", "--format", "pdf,json"], "ajcli.report.render.html_to_pdf"),
    (["sweep", SEDAN, "--gear", "1", "--tau-ms", "10"], "ajcli.report.build.sweep_report_html"),
    (["robust", ROOT / "tests" / "data" / "robust-coupe.toml", "--samples", "2", "--gear", "1",
      "--strategy", "p_feedback", "--jobs", "1"], "ajcli.report.render.html_to_pdf")])
def test_an_interrupted_run_leaves_nothing_new_in_out(run, tmp_path, monkeypatch, command, where):
    """Ctrl-C while the last result file is built: no output folder (robust's streamed csv included), and
    into an existing folder the previous files as they were and no temporary file."""
    monkeypatch.setattr(where, _interrupt)
    result = run(*command, "--out", tmp_path / "new" / "out")
    assert result.exit_code == 130, result.output
    assert list(tmp_path.iterdir()) == []
    previous = tmp_path / "old"
    previous.mkdir()
    (previous / "robust.csv").write_text("previous\n")
    result = run(*command, "--out", previous)
    assert result.exit_code == 130, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]
    assert [p.name for p in previous.iterdir()] == ["robust.csv"]
    assert (previous / "robust.csv").read_text() == "previous\n"


def test_the_design_s_process_loads_the_kernel_before_its_workers_fork():
    """In a fresh process as the command starts: load_compiled_code imports the simulation's kernel modules,
    so that the workers inherit them."""
    code = ("import sys\nfrom ajcli.cli import _start_up\nwith _start_up():\n    import ajcli.pipeline\n"
            "    ajcli.pipeline.load_compiled_code()\n"
            "assert 'ajcli.kernel' in sys.modules and 'ajcli.lash_control' in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")


def test_start_up_pauses_the_collector(monkeypatch):
    """cli._start_up: the cyclic collector off inside, on after with what was allocated frozen (also after an
    error), left off if it was."""
    import gc

    from ajcli.cli import _start_up

    assert gc.isenabled()
    try:
        with _start_up():
            assert not gc.isenabled()
        assert gc.isenabled() and gc.get_freeze_count() > 0
        with pytest.raises(KeyError), _start_up():
            raise KeyError("x")
        assert gc.isenabled()
        gc.disable()
        try:
            with _start_up():
                pass
            assert not gc.isenabled()
        finally:
            gc.enable()
    finally:
        gc.unfreeze()


def test_design_imports_without_the_collector_and_starts_its_workers_with_it(run, monkeypatch, tmp_path):
    """ajcli design imports and loads the compiler target with the collector paused (about 0.09 s of CPU
    less before a worker can start); the workers are forked with it on, and the design runs with it on."""
    import gc

    import ajcli.cli
    import ajcli.pipeline
    from ajcli.executor import SharedPool

    seen = {}
    monkeypatch.setattr(ajcli.pipeline, "load_compiled_code", lambda: seen.setdefault("target", gc.isenabled()))
    monkeypatch.setattr(SharedPool, "start", lambda self: seen.setdefault("fork", gc.isenabled()))
    monkeypatch.setattr(ajcli.cli, "_design_one", lambda *a, **k: seen.update(
        design=gc.isenabled(), version="__version__" in vars(ajcli)))   # looked up at the start, not at the end
    monkeypatch.delitem(vars(ajcli), "__version__", raising=False)
    try:
        result = run("design", SEDAN, "--jobs", 2, "--robust-samples", 2, "--format", "json", "--out", tmp_path)
    finally:
        gc.unfreeze()
    assert result.exit_code == 0, result.output
    assert seen == {"target": False, "fork": True, "design": True, "version": True}
    assert gc.isenabled()
