"""The ``ajcli`` command line: parse options, call the pipeline, print, set exit codes.

Domain errors become ``Error: ...`` with exit code 1 (click.ClickException);
usage errors exit with 2 (click's own). The numerical stack (numpy, scipy, the
pipeline, the compiled kernel) is imported inside the commands that use it, so
that ``ajcli --help`` and ``ajcli check`` start in a fraction of a second
(tests/test_cli.py checks that they import none of it).
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from functools import wraps
from importlib import import_module
from pathlib import Path
from typing import TYPE_CHECKING

import click

from . import interrupts
from .bounds import MAX_DELAY_SAMPLES, bound_for
from .errors import AjcliError, DesignError
from .output import output_folders, staged_file, write_folder_atomic
from .tables import render_table
from .vehicle import Vehicle, default_vehicle_path, load_vehicle

if TYPE_CHECKING:
    from .executor import SharedPool
    from .pipeline import GearControl, GearStructure

__all__ = ["main", "run"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
#: Default of ``sweep --max-cases``: about two minutes of a 2-core machine (160-230 rows/s).
MAX_SWEEP_ROWS = 20_000
#: Default of ``robust --max-cases``: load changes (samples x gear x strategy x scenario), about ten minutes
#: of a 2-core machine (1,300 a second) and 0.2 GB of results and draws.
MAX_ROBUST_ROWS = 1_000_000


def _interrupted(err: KeyboardInterrupt) -> None:
    """One line and exit 128 + the signal (130 for Ctrl-C, 143 for SIGTERM)."""
    click.echo(f"Error: {err if isinstance(err, interrupts.Interrupted) else 'interrupted'}", err=True)
    sys.exit(getattr(err, "exit_code", interrupts.EXIT_CODES[signal.SIGINT]))


def _stdout_gone() -> None:
    """The reader of stdout has gone (``ajcli modal car.toml | head -1``): end without a message, with
    128 + SIGPIPE as a shell reports a command that SIGPIPE ended; stdout is pointed at /dev/null so
    that the interpreter's last flush does not fail on the closed pipe again."""
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    sys.exit(128 + signal.SIGPIPE)


def _domain_errors(func: Callable) -> Callable:
    """Turn ajcli's errors into ``Error: ...`` and exit 1, never a traceback.

    An OSError (a file that cannot be read or written) names its path; an
    interrupt (Ctrl-C, SIGTERM) prints one line and exits 128 + the signal; a closed
    stdout (``| head``) ends quietly (:func:`_stdout_gone`).
    """
    @wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except AjcliError as err:
            raise click.ClickException(str(err)) from err
        except BrokenPipeError:
            _stdout_gone()
        except MemoryError as err:                  # e.g. --max-cases raised beyond this machine's memory
            raise click.ClickException(f"out of memory ({_first_words(err)}); ask for less (fewer samples, "
                                       "gears or values)") from err
        except OSError as err:
            where = f"{err.filename}: " if err.filename else ""
            raise click.ClickException(f"{where}{err.strerror or err}") from err
        except KeyboardInterrupt as err:
            _interrupted(err)
        except RuntimeError as err:                 # BrokenProcessPool is one; imported only when raised
            from concurrent.futures.process import BrokenProcessPool

            if not isinstance(err, BrokenProcessPool):
                raise
            # a worker killed (out of memory, a signal) or unable to start (an incomplete install)
            raise click.ClickException(f"a worker process ended abruptly ({err}); rerun with --jobs 1 "
                                       "to see the cause in this process") from err
    return wrapper


def _first_words(err: BaseException) -> str:
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    return text[:120]


def _write_folder(folder: Path, outputs: dict[str, str | bytes | Path]) -> list[Path]:
    """All files of a run into ``folder`` or none (the previous ones kept); an OSError names ``folder``."""
    interrupts.check()                             # an interrupt a library swallowed writes nothing
    try:
        return write_folder_atomic(folder, outputs)
    except OSError as err:
        raise click.ClickException(f"cannot write {folder}: {err.strerror or err}") from err


def run() -> None:
    """The ``ajcli`` command: Ctrl-C and SIGTERM end any phase with one line, never a traceback."""
    interrupts.install()
    try:                                          # not standalone: click would turn Ctrl-C into "Aborted!", exit 1
        interrupts.check()                        # one the imports before swallowed
        code = main.main(standalone_mode=False)
    except click.Abort as err:
        if isinstance(err.__cause__, KeyboardInterrupt):
            _interrupted(err.__cause__)
        click.echo("Aborted!", err=True)
        sys.exit(1)
    except click.ClickException as err:
        err.show()
        sys.exit(err.exit_code)
    except KeyboardInterrupt as err:
        _interrupted(err)
    sys.exit(code if isinstance(code, int) else 0)


class _StrategiesHelp(click.Command):
    """A command whose help names the registered strategies (``{strategies}``), filled in when shown."""

    def format_help_text(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        if self.help and "{strategies}" in self.help:
            from . import strategies
            self.help = self.help.replace("{strategies}", ", ".join(strategies.names()))
        super().format_help_text(ctx, formatter)


class _LazyChoice(click.Choice):
    """click.Choice of a constant read from a module when first needed (not at start-up)."""

    def __init__(self, module: str, name: str):
        self._source = (module, name)
        self.case_sensitive = True

    @property
    def choices(self) -> Sequence[str]:
        module, name = self._source
        return getattr(import_module(module, __package__), name)


def _print_version(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    """--version, with the version looked up only when asked for."""
    if value and not ctx.resilient_parsing:
        from . import __version__
        click.echo(f"ajcli, version {__version__}")
        ctx.exit()


def _jobs() -> int:
    from .executor import default_jobs
    return default_jobs()


def _vehicle(path: str | None) -> Vehicle:
    return load_vehicle(path if path else default_vehicle_path())


file_argument = click.argument("file", required=False, type=click.Path(dir_okay=False))
gear_option = click.option("--gear", "gears", type=int, multiple=True, metavar="N",
                           help="Only this gear (repeatable); default all.")
def _scheduler(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """A malformed --scheduler is a usage error (exit 2); an unreachable one is found when used."""
    if value is not None:
        from .executor import SchedulerError, parse_scheduler
        try:
            parse_scheduler(value)
        except SchedulerError as err:
            raise click.BadParameter(str(err)) from err
    return value


scheduler_option = click.option(
    "--scheduler", metavar="ADDRESS", default=None, callback=_scheduler,
    help="Run on Dask: tcp://HOST:PORT of a running scheduler, or local[:N] for a LocalCluster of N "
         "worker processes (needs ajcli[dask]); the results are the same as without.")


@click.group(context_settings=CONTEXT)
@click.option("--version", is_flag=True, expose_value=False, is_eager=True, callback=_print_version,
              help="Show the version and exit.")
def main() -> None:
    """Anti-jerk control design for parallel hybrid (P2) drivelines with dead time.

    \b
    Example:
      ajcli modal vehicles/p2-sedan-8at.toml
    """


@main.command(context_settings=CONTEXT)
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@_domain_errors
def check(files: tuple[str, ...]) -> None:
    """Validate vehicle files without computing anything.

    \b
    Example:
      ajcli check vehicles/*.toml
    """
    failed = []
    for path in files:
        try:
            vehicle = load_vehicle(path)
        except AjcliError as err:
            failed.append(str(err))
            continue
        click.echo(f"{path}: ok ({vehicle.name}, {len(vehicle.gears)} gears)")
        for warning in vehicle.warnings():
            click.echo(f"{path}: warning: {warning}", err=True)
    if failed:
        raise click.ClickException("\n".join(failed))


@main.command(context_settings=CONTEXT)
@file_argument
@click.option("--format", "fmt", type=click.Choice(["table", "json"]), default="table",
              show_default=True, help="Output format.")
@gear_option
@_domain_errors
def modal(file: str | None, fmt: str, gears: tuple[int, ...]) -> None:
    """Modal analysis and three-mass identification of every gear.

    FILE defaults to the bundled reference vehicle.

    \b
    Example:
      ajcli modal vehicles/p2-suv-7at-lash.toml --format json
    """
    from .jsonout import dumps, envelope
    from .pipeline import gear_structure, select_gears

    vehicle = _vehicle(file)
    results = [gear_structure(vehicle, g) for g in select_gears(vehicle, gears)]
    if fmt == "json":
        click.echo(dumps(envelope(vehicle, gears=[r.to_dict() for r in results])))
    else:
        click.echo(f"{vehicle.name} ({vehicle.source})")
        click.echo(_modal_table(results))


def _modal_table(results: list[GearStructure]) -> str:
    headers = ["gear", "ratio", "i_g", "f1 Hz", "zeta1", "f2 Hz", "zeta2", "J1", "J2", "J3",
               "c1", "d1", "c2", "d2", "paper df1", "paper df2", "FRF err"]
    rows = []
    for r in results:
        m, idn = r.three_mass, r.identification
        f, z = r.modal.frequencies_hz, r.modal.damping_ratios
        rows.append([str(r.gear), f"{r.gear_ratio:.3f}", f"{r.total_ratio:.3f}", f"{f[0]:.3f}",
                     f"{z[0]:.3f}", f"{f[1]:.2f}", f"{z[1]:.3f}", f"{m.J1:.4g}", f"{m.J2:.4g}",
                     f"{m.J3:.4g}", f"{m.c1:.4g}", f"{m.d1:.3g}", f"{m.c2:.4g}", f"{m.d2:.3g}",
                     f"{100 * idn.shortcut_frequency_error[0]:+.1f} %",
                     f"{100 * idn.shortcut_frequency_error[1]:+.1f} %", f"{100 * idn.frf_error:.1f} %"])
    note = ("J in kg m^2, c in N m/rad, d in N m s/rad (c2, d2 at the wheel); paper df = frequency error of "
            "the paper's model J1=J_ICE, J2=J_EM, J3=m r^2, c1=c_td, c2=c_ds; FRF err = max|G3-G8|/max|G8| of "
            "u_EM->y up to 50 Hz")
    return render_table(headers, rows) + "\n" + note


def _spec_option(unit: str | None, positive: bool) -> Callable:
    """A click callback that parses a SPEC, turning mistakes into usage errors (exit 2)."""
    def callback(ctx: click.Context, param: click.Parameter, value: str | None) -> list[float] | None:
        if value is None:
            return None
        from .specs import SpecError, parse_spec
        try:
            return parse_spec(value, unit, positive=positive)
        except SpecError as err:
            raise click.BadParameter(str(err)) from err
    return callback


@main.command(context_settings=CONTEXT)
@file_argument
@click.option("--gain", "gains", metavar="SPEC", callback=_spec_option(None, positive=True),
              help="Also analyse these gains (N m s/rad): start:stop:step or a,b,c.")
@click.option("--safety", type=click.FloatRange(min=1.0), default=1.5, show_default=True,
              help="Affordable gain: detailed delay margin >= safety x total dead time.")
@click.option("--format", "fmt", type=click.Choice(["table", "json"]), default="table",
              show_default=True, help="Output format.")
@gear_option
@_domain_errors
def margin(file: str | None, gains: list[float] | None, safety: float, fmt: str,
           gears: tuple[int, ...]) -> None:
    """Delay margins of plain P feedback on the EM, per gear.

    For the file's gain K (and any --gain): the continuous delay margin on the
    three-mass model and on the detailed chain, the sampled detailed loop's
    stability at the file's dead times, the total dead times for which it is
    stable, and the largest gain that keeps the detailed margin above --safety
    times the total dead time. FILE defaults to the bundled reference vehicle.

    \b
    Example:
      ajcli margin vehicles/p2-sedan-8at.toml --gain 30,300,600 --format json
    """
    from .jsonout import dumps, envelope
    from .pipeline import ecu_header, gear_control, gear_structure, select_gears

    vehicle = _vehicle(file)
    _check_swept(vehicle, None, None, gains)
    gains = list(dict.fromkeys(gains or ()))         # a gain listed twice is analysed (and shown) once
    results = [gear_control(vehicle, gear_structure(vehicle, g), gains, safety)
               for g in select_gears(vehicle, gears)]
    if fmt == "json":
        click.echo(dumps(envelope(vehicle, ecu=ecu_header(vehicle), gears=[r.to_dict() for r in results])))
        return
    click.echo(f"{vehicle.name} ({vehicle.source})")
    click.echo(f"total dead time tau_ms + tau_act + T0/2 = {1e3 * vehicle.ecu.total_dead_time:.2f} ms")
    click.echo(_margin_table(results, bool(gains)))


def _ms(value: float) -> str:
    return "inf" if value == float("inf") else f"{1e3 * value:.2f}"


def _margin_table(results: list[GearControl], with_gains: bool) -> str:
    headers = ["gear", "K", "DM 3-mass ms", "wc rad/s", "DM detailed ms", "wc rad/s",
               "sampled at dead time", "stable total dead times ms", "K affordable"]
    rows = []
    for r in results:
        # the file's K is the first row; listed again in --gain it is not repeated (json keeps it in by_gain)
        for p in (r.p_control, *(q for q in r.by_gain if q.gain != r.p_control.gain)):
            intervals = ", ".join(f"{1e3 * lo:.1f}-{1e3 * hi:.1f}" for lo, hi in p.sampled.stable_delay_intervals)
            rows.append([str(r.structure.gear), f"{p.gain:.4g}", _ms(p.three_mass.delay_margin),
                         f"{p.three_mass.frequency:.1f}", _ms(p.detailed.delay_margin),
                         f"{p.detailed.frequency:.1f}",
                         ("stable" if p.sampled.stable else "UNSTABLE") + f" (rho {p.sampled.spectral_radius:.4f})",
                         intervals or "none", f"{r.affordable_gain:.4g}" if p is r.p_control else ""])
    note = (f"DM = continuous delay margin over all crossovers; sampled = ZOH loop of the detailed chain; "
            f"intervals scanned up to {1e3 * results[0].p_control.sampled.scan_limit:.1f} ms; "
            f"K affordable at safety {results[0].safety_factor:g}") if results else ""
    return render_table(headers, rows) + "\n" + note


FORMATS = ("html", "pdf", "json")
#: Samples of the design report's robustness section: a modest count that keeps CI fast.
ROBUST_SAMPLES = 16


def _format_list(allowed: tuple[str, ...]) -> Callable:
    """A click callback reading a comma-separated list of formats out of ``allowed``."""
    def callback(ctx: click.Context, param: click.Parameter, value: str) -> tuple[str, ...]:
        chosen = tuple(dict.fromkeys(v.strip().lower() for v in value.split(",") if v.strip()))
        unknown = [v for v in chosen if v not in allowed]
        if unknown or not chosen:
            raise click.BadParameter(f"{', '.join(unknown) or 'nothing'}: choose from {', '.join(allowed)}")
        return chosen
    return callback


_formats = _format_list(FORMATS)


class _Silent:
    """Stands in for a progress bar where nobody watches."""

    def update(self, steps: int) -> None:
        pass


def _progress(total: int, label: str):
    """A progress bar on a terminal (stderr); nothing in pipes and CI."""
    if sys.stderr.isatty() and not os.environ.get("CI"):
        return click.progressbar(length=total, label=label, file=sys.stderr, show_pos=True)
    return contextlib.nullcontext(_Silent())


@main.command(cls=_StrategiesHelp, context_settings=CONTEXT)
@click.argument("files", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="reports", show_default=True,
              help="Results go to OUT/<file stem>/.")
@click.option("--format", "formats", default="html,pdf,json", show_default=True, callback=_formats,
              help="Comma-separated: html, pdf, json.")
@gear_option
@click.option("--template-dir", type=click.Path(file_okay=False, exists=True), default=None,
              help="Your own report templates (report.html.j2, report.css) instead of the shipped ones.")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Processes (default: all cores).")
@click.option("--robust-samples", type=click.IntRange(min=0), default=ROBUST_SAMPLES, show_default=True,
              help="Samples of the robustness section (ajcli robust with the file's uncertainty); 0: none.")
@_domain_errors
def design(files: tuple[str, ...], out_dir: str, formats: tuple[str, ...], gears: tuple[int, ...],
           template_dir: str | None, jobs: int | None, robust_samples: int) -> None:
    """The whole anti-jerk design of every gear, into results files.

    Modal analysis, three-mass identification, delay margins of P feedback,
    flatness feedforward and dead-time compensated feedback, and load changes of
    every scenario with every strategy ({strategies}) on the detailed
    nonlinear plant. With no FILE: the bundled reference vehicle.

    \b
    Example:
      ajcli design vehicles/p2-suv-7at-lash.toml --out reports --format json
    """
    from .executor import Prefetch

    paths = list(files) or [str(default_vehicle_path())]
    targets = output_folders(out_dir, paths)              # no stem that leaves OUT, no two files in one folder
    vehicles = [load_vehicle(p) for p in paths]          # every file is checked before any work
    jobs = jobs or _jobs()
    with contextlib.ExitStack() as stack:
        with _start_up():
            draws = None
            if robust_samples and jobs > 1:
                # the robustness sections' samples are drawn on the second core, before any worker runs, while
                # this process imports the rest of the numerical stack (numba, about 0.4 s with its compiler
                # target): forked after what scipy.stats shares with the design, the child imports only the
                # rest of scipy.stats (about 0.3 s) and draws
                import scipy.linalg  # noqa: F401
                import scipy.optimize  # noqa: F401
                draws = Prefetch(_robust_draws, vehicles, robust_samples, gears)
                stack.callback(draws.close)
            from .executor import shared_pool
            from .pipeline import load_compiled_code, select_gears

            for vehicle in vehicles:
                select_gears(vehicle, gears)
            executor = stack.enter_context(shared_pool(jobs))   # one set of workers for every stage and file
            # a batch of several scenarios, and the robustness section, start processes anyway
            # (executor.worth_processes); started before the gear analyses, they analyse the first gear too
            early = jobs > 1 and (bool(robust_samples) or any(len(v.scenarios) > 1 for v in vehicles))
            if early:
                load_compiled_code()
                # results.json's ajcli_version (importlib.metadata: about 0.01 s with the email package it
                # imports), looked up here, where the draws' child is still at work, and not at the end,
                # where the workers wait for this process to write the results
                from . import __version__  # noqa: F401
                if robust_samples:
                    # the section's module, which the workers import to run its tasks (about 0.01 s each) and
                    # this process while they analyse the gears (competing with them for the cores)
                    from . import robust  # noqa: F401
        if early:
            executor.start()                              # the workers start with the collector on
        for i, (path, vehicle, target) in enumerate(zip(paths, vehicles, targets)):
            _design_one(path, vehicle, target, formats, gears, template_dir, jobs, robust_samples, executor,
                        None if draws is None else (draws, i), last=i == len(paths) - 1)


@contextlib.contextmanager
def _start_up() -> Iterator[None]:
    """A command's imports of the numerical stack and the load of numba's compiler target, with less
    work: Python's cyclic garbage collector paused (then resumed, if it was on).

    The imports allocate some 200,000 objects that all stay alive (modules, functions, types), and
    the collector traversed them again and again while they were created: measured, importing what
    ``ajcli design`` needs took 0.53 s of CPU instead of 0.58 s without it and loading the compiler
    target 0.14 s instead of 0.18 s, both before any worker can start. Those objects are then
    frozen (``gc.freeze``: out of every later collection, as :func:`ajcli.executor.open_executor` has
    them when it forks), with the thousand or so objects of import-time garbage among them. A child forked meanwhile
    (:class:`~ajcli.executor.Prefetch`) keeps all of this for its short life.
    """
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.freeze()       # else its first run would traverse all of them at once, 0.04 s serial
            gc.enable()


def _robust_draws(vehicles: list[Vehicle], samples: int, gears: tuple[int, ...] = ()) -> tuple[list, list]:
    """The samples of each vehicle's robustness section (robust.robust's own draws, its default seed) and each
    vehicle's gear structures (modal analysis and three-mass identification of the chosen gears: ~0.03 s for the
    sedan, which the gear analyses and the section's plan would compute again); in the Prefetch child, on the
    core the command leaves idle while it imports numba, with no more than uncertainty.draw and
    structure.gear_structure need (not numba, the pipeline or ajcli.robust)."""
    from .structure import gear_structure, select_gears
    from .uncertainty import DEFAULT_SEED, DEFAULT_UNCERTAINTY, draw

    draws = [draw(v, v.uncertainty or DEFAULT_UNCERTAINTY, samples, DEFAULT_SEED) for v in vehicles]
    # the command has checked the gears (select_gears) before any work
    return draws, [{g: gear_structure(v, g) for g in select_gears(v, gears)} for v in vehicles]


def _design_one(path: str, vehicle: Vehicle, target: Path, formats: tuple[str, ...], gears: tuple[int, ...],
                template_dir: str | None, jobs: int, robust_samples: int, executor: SharedPool,
                prefetched: tuple | None = None, last: bool = False) -> None:
    """``ajcli design`` of one file into its folder; ``prefetched``: (a Prefetch of every file's draws, this
    file's index); ``last``: no file after it (its workers stop once its tasks are done, unless a report's
    plots need them)."""
    from .jsonout import dumps
    from .pipeline import design as run_design, select_gears

    chosen = select_gears(vehicle, gears)
    queued = []

    def queue_robustness() -> None:
        """The robustness section's samples, handed to the workers behind the gear analyses and before the
        scenarios (robust.queue): no worker waits for the design's last gear or scenario to start them."""
        from .robust import queue
        queued.append(queue(vehicle, robust_samples, executor, gears=chosen, draws=prefetched[0].result()[0][prefetched[1]],
                            structures=structures))

    early = bool(robust_samples) and prefetched is not None and executor.started
    structures = prefetched[0].result()[1][prefetched[1]] if early else None
    with _progress(len(chosen) + len(vehicle.scenarios), Path(path).name) as bar:
        try:
            result = run_design(vehicle, chosen, progress=lambda _label: bar.update(1), executor=executor,
                                while_gears=queue_robustness if early else None,
                                traces="html" in formats or "pdf" in formats,      # only the reports plot them
                                structures=structures)
        except DesignError as err:
            raise DesignError(f"{path}: {err}") from err
    robustness = None
    if queued:
        robustness = queued[0](result)
    elif robust_samples:
        from .robust import robust
        draws = None if prefetched is None else prefetched[0].result()[0][prefetched[1]]
        robustness = robust(vehicle, robust_samples, gears=chosen, executor=executor, design=result, draws=draws)
    if last and "html" not in formats and "pdf" not in formats:
        executor.finish()                          # every task is done: the workers stop while this writes
    outputs = {}                                   # everything is built before anything is written
    if "json" in formats:
        data = result.to_dict()
        if robustness is not None:
            data["robustness"] = {k: v for k, v in robustness.to_dict().items()
                                  if k not in ("format", "ajcli_version", "vehicle")}
        outputs["results.json"] = dumps(data) + "\n"
    if "html" in formats or "pdf" in formats:
        from .report.build import design_report_html
        html = design_report_html(result, template_dir, jobs, robustness, executor)
        if "html" in formats:
            outputs["report.html"] = html
        if "pdf" in formats:
            from .report.render import html_to_pdf
            outputs["report.pdf"] = html_to_pdf(html)
    written = _write_folder(target, outputs)
    click.echo(f"{path}: wrote {', '.join(str(p) for p in written)}")


def _check_swept(vehicle: Vehicle, tau_ms: list[float] | None, tau_act: list[float] | None,
                 gains: list[float] | None) -> None:
    """Swept values bypass ``check``: hold them to the vehicle file's bounds (usage errors)."""
    for option, values, key in (("--tau-ms", tau_ms, "ecu.measurement_dead_time"),
                                ("--tau-act", tau_act, "ecu.actuator_dead_time"),
                                ("--gain", gains, "controller.feedback_gain")):
        bound = bound_for(key)
        bad = [v for v in values or () if not bound.admits(v)]
        if bad:
            raise click.BadParameter(f"{bad[0]:g} is implausible: must lie between {bound.describe()}",
                                     param_hint=option)
    ecu = vehicle.ecu
    worst = (max(tau_ms or [ecu.measurement_dead_time]) + max(tau_act or [ecu.actuator_dead_time])) / ecu.sample_time
    if worst > MAX_DELAY_SAMPLES:
        raise click.UsageError(f"a dead time of {worst:.4g} samples of {ecu.sample_time:g} s; at most "
                               f"{MAX_DELAY_SAMPLES} (each sample of dead time is a state of the sampled loop)")


@main.command("sweep", cls=_StrategiesHelp, context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--tau-ms", "measurement_dead_times", metavar="SPEC", callback=_spec_option("ms", positive=False),
              help="Measurement dead times in ms: start:stop:step (stop included) or a,b,c; "
                   "'ms'/'s' suffixes read. Default: the file's.")
@click.option("--tau-act", "actuator_dead_times", metavar="SPEC", callback=_spec_option("ms", positive=False),
              help="Actuator dead times, as --tau-ms. Default: the file's.")
@click.option("--gain", "gains", metavar="SPEC", callback=_spec_option(None, positive=True),
              help="Feedback gains (N m s/rad). Default: the file's.")
@gear_option
@click.option("--mode", type=_LazyChoice(".sweeps", "MODES"), default="matched", show_default=True,
              help="matched: compensator redesigned for every dead time; fixed: designed for the file's.")
@click.option("--scenario", default=None, help="Scenario name, or 'all' (default: the file's first).")
@click.option("--format", "fmt", type=click.Choice(["table", "json", "csv"]), default="table",
              show_default=True, help="What to print.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Also write sweep.json, sweep.csv and sweep.html into this folder.")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Processes (default: all cores).")
@click.option("--max-cases", type=click.IntRange(min=1), default=MAX_SWEEP_ROWS, show_default=True,
              help="Refuse a sweep of more rows (gear x scenario x dead times x gain x strategy) than this.")
@scheduler_option
@_domain_errors
def sweep_command(file: str, measurement_dead_times: list[float] | None, actuator_dead_times: list[float] | None,
                  gains: list[float] | None, gears: tuple[int, ...], mode: str, scenario: str | None, fmt: str,
                  out_dir: str | None, jobs: int | None, max_cases: int, scheduler: str | None) -> None:
    """How stability and comfort change with the dead times and the gain.

    Every gear, every combination of the swept values, every strategy
    ({strategies}) on the detailed nonlinear plant; the P-loop strategy's rows
    also carry the exact verdict of the sampled detailed loop.

    \b
    Example:
      ajcli sweep vehicles/p2-sedan-8at.toml --tau-ms 0:100:5 --format json
      ajcli sweep vehicles/p2-suv-7at-lash.toml --tau-ms 10 --tau-act 0:40:4 --mode fixed
    """
    with _start_up():
        from .jsonout import dumps
        from .pipeline import load_compiled_code, select_gears
        from .sweep_table import stability_map, to_csv
        from . import strategies
        from .sweeps import scenarios_to_sweep, sweep as run_sweep, sweep_cases

        load_compiled_code()          # numba's compiler target: here with the collector paused, as design has it

    vehicle = load_vehicle(file)
    chosen = select_gears(vehicle, gears)
    # the options are given in ms; from here on the dead times are in s
    swept_scenarios = len(scenarios_to_sweep(vehicle, scenario))
    rows = (len(chosen) * len(strategies.names()) * swept_scenarios
            * math.prod(len(v or [0]) for v in (measurement_dead_times, actuator_dead_times, gains)))
    if rows > max_cases:                               # bounded before anything is built
        raise click.UsageError(f"the sweep has {rows:,} rows (gear x scenario x dead times x gain x strategy), "
                               f"more than --max-cases {max_cases:,}; a row takes a few ms: raise --max-cases or "
                               "sweep fewer values")
    _check_swept(vehicle, measurement_dead_times, actuator_dead_times, gains)
    total = len(sweep_cases(vehicle, measurement_dead_times, actuator_dead_times, gains, chosen, mode)) * \
        swept_scenarios
    with _progress(total, Path(file).name) as bar:
        try:
            result = run_sweep(vehicle, measurement_dead_times=measurement_dead_times,
                               actuator_dead_times=actuator_dead_times, gains=gains,
                               gears=chosen, mode=mode, scenario=scenario, jobs=jobs or _jobs(),
                               progress=bar.update, scheduler=scheduler)
        except DesignError as err:                     # e.g. a scenario too short for its transition
            raise DesignError(f"{file}: {err}") from err
    if out_dir:
        from .report.build import sweep_report_html
        outputs = {"sweep.json": dumps(result.to_dict()) + "\n", "sweep.csv": to_csv(result),
                   "sweep.html": sweep_report_html(result)}
        _write_folder(Path(out_dir), outputs)
    if fmt == "json":
        click.echo(dumps(result.to_dict()))
    elif fmt == "csv":
        click.echo(to_csv(result), nl=False)
    else:
        click.echo(stability_map(result), nl=False)


@main.command("export", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@gear_option
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="export", show_default=True,
              help="Folder to write PREFIX.h, PREFIX.c, PREFIX.json and PREFIX.mat into.")
@click.option("--format", "formats", default="c,json,mat", show_default=True,
              callback=_format_list(("c", "json", "mat")), help="Comma-separated: c, json, mat.")
@click.option("--precision", type=click.Choice(["double", "single"]), default="double", show_default=True,
              help="Number type of the C code (JSON and MAT always hold doubles).")
@click.option("--prefix", default="ajc", show_default=True,
              help="Start of every generated C name (a C identifier) and of the file names.")
@_domain_errors
def export_command(file: str, gears: tuple[int, ...], out_dir: str, formats: tuple[str, ...], precision: str,
                   prefix: str) -> None:
    """The compensated controller of every gear, ready for an ECU: C99 code, JSON and MAT data.

    The controller of the compensated strategy (lash_aware's reversal plan and
    switched observer are not exported). Per gear: the discretised observer, the input histories with their weights
    (fractional dead times included), the predictor's window terms, the P gain,
    the EM torque limit, and per scenario the ICE plan and reference sampled at
    the ECU rate. Prints what a step costs on the target. Same input, same bytes.

    \b
    Example:
      ajcli export vehicles/p2-sedan-8at.toml --out build
      ajcli export vehicles/p2-suv-7at-lash.toml --gear 2 --format c --precision single --prefix suv
    """
    from .export import build_export
    from .export.c import check_prefix
    from .export.cost import cost_table, target_costs
    from .export.files import export_files
    from .pipeline import select_gears

    check_prefix(prefix)
    vehicle = load_vehicle(file)
    exp = build_export(vehicle, select_gears(vehicle, gears))
    outputs = export_files(exp, formats, prefix, precision)
    written = _write_folder(Path(out_dir), outputs)
    click.echo(f"{file}: wrote {', '.join(str(p) for p in written)}")
    headers, rows = cost_table(target_costs(exp, precision))
    click.echo(f"cost of the C step on the target ({precision}; sizes for this machine's ABI):")
    click.echo(render_table(headers, rows))


@main.command("robust", context_settings=CONTEXT)
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--samples", type=click.IntRange(min=1), required=True, metavar="N",
              help="Number of Monte Carlo samples of the uncertain plant.")
@click.option("--seed", type=click.IntRange(min=0), default=1, show_default=True,
              help="Seed of the scrambled Sobol sequence / Latin hypercube.")
@gear_option
@click.option("--strategy", "strategies", multiple=True, metavar="NAME",
              help="Strategy to assess (repeatable); default p_feedback and compensated.")
@click.option("--scenario", "scenarios", multiple=True, metavar="NAME",
              help="Scenario (repeatable); default every scenario of the file.")
@click.option("--sample", "sample", type=click.IntRange(min=0), default=None, metavar="I",
              help="Re-run sample I of this --samples/--seed run alone: its parameters and metrics.")
@click.option("--format", "fmt", type=click.Choice(["table", "json", "csv"]), default="table",
              show_default=True, help="What to print (csv: one row per sample, gear, strategy, scenario).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Also write robust.json, robust.csv, robust.html and robust.pdf into this folder.")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Processes (default: all cores).")
@click.option("--max-cases", type=click.IntRange(min=1), default=MAX_ROBUST_ROWS, show_default=True,
              help="Refuse a run of more load changes (samples x gear x strategy x scenario) than this.")
@scheduler_option
@_domain_errors
def robust_command(file: str, samples: int, seed: int, gears: tuple[int, ...], strategies: tuple[str, ...],
                   scenarios: tuple[str, ...], sample: int | None, fmt: str, out_dir: str | None,
                   jobs: int | None, max_cases: int, scheduler: str | None) -> None:
    """Monte Carlo over the uncertain plant: will the design hold on the real car?

    The feedforward and the controllers are designed once per gear on the
    nominal file; each sample perturbs only the simulated plant (inertias,
    stiffnesses, damping, damper table, friction, lash, mass, road load, dead
    times) as the file's [uncertainty] table says (defaults without it). Per
    gear, strategy and scenario: the probability of instability with its 95 %
    interval, percentiles of the metrics, the worst sample and which parameters
    drive the oscillation and the instability. The same --seed gives the same
    results for any --jobs and --scheduler.

    \b
    Example:
      ajcli robust vehicles/p2-sedan-8at.toml --samples 256 --out robust
      ajcli robust vehicles/p2-sedan-8at.toml --samples 256 --sample 17
      ajcli robust car.toml --samples 10000 --scheduler tcp://10.0.0.5:8786 --format csv > rows.csv
    """
    from .jsonout import dumps, envelope
    from .pipeline import select_gears
    from .robust import DEFAULT_STRATEGIES, one_sample, robust
    from .robust_table import sample_table, summary_table

    vehicle = load_vehicle(file)
    chosen = select_gears(vehicle, gears)              # its error names the file already
    rows = (samples * len(chosen) * len(dict.fromkeys(strategies) or DEFAULT_STRATEGIES)
            * len(dict.fromkeys(scenarios) or vehicle.scenarios))
    if rows > max_cases:                               # bounded before anything is drawn (--sample I draws them all)
        raise click.UsageError(f"the run has {rows:,} load changes (samples x gear x strategy x scenario), more "
                               f"than --max-cases {max_cases:,}: raise --max-cases or take fewer samples")
    if sample is not None:
        try:
            values, rows = one_sample(vehicle, samples, sample, seed, gears, strategies, scenarios)
        except DesignError as err:
            raise DesignError(f"{file}: {err}") from err
        if fmt == "table":
            click.echo(sample_table(sample, values, rows), nl=False)
        else:
            click.echo(dumps(envelope(vehicle, sample=sample, seed=seed, samples=samples, parameters=values,
                                      results=rows)))
        return
    sinks = []
    if fmt == "csv":
        sinks.append(sys.stdout)
    with contextlib.ExitStack() as stack:
        if out_dir:                                    # streamed beside OUT, placed with the other files or deleted
            csv_file = stack.enter_context(staged_file(Path(out_dir), "robust.csv"))
            sinks.append(csv_file)
        with _progress(samples, Path(file).name) as bar:
            try:
                result = robust(vehicle, samples, seed, gears, strategies, scenarios, jobs, scheduler,
                                csv_out=_Tee(sinks) if sinks else None, progress=bar.update)
            except DesignError as err:                 # e.g. a scenario too short for its transition
                raise DesignError(f"{file}: {err}") from err
        if out_dir:                                    # everything is built before anything is written
            from .report.build import robust_report_html
            from .report.render import html_to_pdf
            html = robust_report_html(result)
            pdf = html_to_pdf(html)
            csv_file.close()
            outputs = {"robust.json": dumps(result.to_dict()) + "\n", "robust.csv": Path(csv_file.name),
                       "robust.html": html, "robust.pdf": pdf}
            _write_folder(Path(out_dir), outputs)
    if fmt == "json":
        click.echo(dumps(result.to_dict()))
    elif fmt == "table":
        click.echo(summary_table(result), nl=False)


class _Tee:
    """Writes to several text streams."""

    def __init__(self, streams: list):
        self.streams = streams

    def write(self, text: str) -> None:
        for stream in self.streams:
            stream.write(text)

