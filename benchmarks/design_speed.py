"""How long the command line takes: start-up, and `ajcli design` of the bundled 8-gear vehicle.

Run: python benchmarks/design_speed.py [--repeat N] [--reports] [--baseline DIR] [--bytecode]
Prints the wall and CPU time (user + sys of the command and its worker processes) of whole
commands, a fresh process each time as a user or CI runs them: `ajcli --help`, `ajcli check`,
`ajcli design --format json` with and without the report's robustness section (and with
--reports the HTML and PDF report too, about 40 s more); then the stages of a design inside
one process as the command runs them (the analysis, the simulation, the robustness section).
``--baseline DIR``: also time the same commands of another checkout (DIR holds its ``ajcli``
package, e.g. ``git worktree add DIR main``), alternating with this one's, and print the ratios.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = str(ROOT / "vehicles" / "p2-sedan-8at.toml")


def _timed(command: list[str], source: Path) -> tuple[float, float]:
    """(wall, CPU) seconds of ``python -m ajcli COMMAND`` run from ``source``'s package."""
    env = dict(os.environ, PYTHONPATH=str(source))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ajcli", *command], check=True, stdout=subprocess.DEVNULL,
                   cwd=source, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)   # the command and its (waited-for) workers
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _line(label: str, runs: list[tuple[float, float]]) -> str:
    walls, cpus = sorted(w for w, _ in runs), sorted(c for _, c in runs)
    return (f"{label}: wall best {walls[0]:.2f} s, median {walls[len(walls) // 2]:.2f} s; "
            f"CPU median {cpus[len(cpus) // 2]:.2f} s ({len(runs)} runs)")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--reports", action="store_true", help="also time --format html,pdf,json")
    parser.add_argument("--baseline", type=Path, default=None, help="another checkout to compare with")
    parser.add_argument("--bytecode", action="store_true",
                        help="first compile each checkout's ajcli to bytecode (python -m compileall), as a wheel "
                             "install has it; otherwise an editable install run with PYTHONDONTWRITEBYTECODE=1 "
                             "compiles ajcli's sources in every command")
    args = parser.parse_args()
    sources = {"this": ROOT} | ({"baseline": args.baseline.resolve()} if args.baseline else {})
    if args.bytecode:
        for source in sources.values():
            subprocess.run([sys.executable, "-m", "compileall", "-q", str(source / "ajcli")], check=True)
    with tempfile.TemporaryDirectory() as out:
        commands = {"ajcli --help": ["--help"], "ajcli check": ["check", VEHICLE],
                    "ajcli design --format json": ["design", VEHICLE, "--out", out, "--format", "json"],
                    "ajcli design --format json --robust-samples 0": ["design", VEHICLE, "--out", out, "--format",
                                                                      "json", "--robust-samples", "0"]}
        if args.reports:
            commands["ajcli design --format html,pdf,json"] = ["design", VEHICLE, "--out", out, "--format",
                                                               "html,pdf,json"]
        for source in sources.values():                       # untimed: a checkout's first run compiles numba's cache
            _timed(commands["ajcli design --format json"], source)
        for label, command in commands.items():
            runs: dict[str, list[tuple[float, float]]] = {name: [] for name in sources}
            for _ in range(args.repeat):
                for name, source in sources.items():            # alternating: the same load for both
                    runs[name].append(_timed(command, source))
            for name in sources:
                print(_line(f"{label} [{name}]" if args.baseline else label, runs[name]))
            if args.baseline:
                mine, base = (sorted(w for w, _ in runs[n])[len(runs[n]) // 2] for n in ("this", "baseline"))
                cpu_mine, cpu_base = (sorted(c for _, c in runs[n])[len(runs[n]) // 2] for n in ("this", "baseline"))
                print(f"  this / baseline: wall {mine / base:.2f}, CPU {cpu_mine / cpu_base:.2f} (medians)")

    from ajcli import default_vehicle_path, load_vehicle
    from ajcli.cli import ROBUST_SAMPLES
    from ajcli.executor import shared_pool
    from ajcli.pipeline import design
    from ajcli.robust import robust
    vehicle = load_vehicle(default_vehicle_path())
    for jobs in (1, 2):
        stages = []
        start = time.perf_counter()
        with shared_pool(jobs) as executor:                 # as `ajcli design` runs it
            executor.start()
            started = time.perf_counter()
            result = design(vehicle, progress=lambda label: stages.append((label, time.perf_counter() - started)),
                            executor=executor)
            gears = [t for label, t in stages if label.startswith("gear")][-1]
            total = stages[-1][1]
            section_start = time.perf_counter()
            robust(vehicle, ROBUST_SAMPLES, executor=executor, design=result)
            section = time.perf_counter() - section_start
        cases = len(result.traces[vehicle.scenarios[0].name][0])
        print(f"  in-process, jobs={jobs}: analysis of {len(vehicle.gears)} gears {gears:.2f} s, "
              f"simulation of {len(vehicle.scenarios)} scenarios x {cases} cases {total - gears:.2f} s, "
              f"robustness section ({ROBUST_SAMPLES} samples) {section:.2f} s, "
              f"total with the workers' start {time.perf_counter() - start:.2f} s")


if __name__ == "__main__":
    main()
