"""How long the command line takes: start-up, and `ajcli design` of the bundled 8-gear vehicle.

Run: python benchmarks/design_speed.py [--repeat N] [--reports]
Prints the wall time of whole commands (a fresh process each time, as a user or CI
runs them): `ajcli --help`, `ajcli check`, `ajcli design --format json` (and with
--reports the HTML and PDF report too, about 40 s more), then the stages of a
design inside one process (the analysis, the simulation, the report's robustness section).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time



def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--reports", action="store_true", help="also time --format html,pdf,json")
    args = parser.parse_args()
    for command in (["--help"], ["check", "vehicles/p2-sedan-8at.toml"]):
        times = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "ajcli", *command], check=True, stdout=subprocess.DEVNULL)
            times.append(time.perf_counter() - start)
        print(f"ajcli {' '.join(command)}: best {min(times):.2f} s over {len(times)} runs (fresh process each)")
    for formats in ("json", "html,pdf,json") if args.reports else ("json",):
        times = []
        with tempfile.TemporaryDirectory() as out:
            for _ in range(args.repeat):
                start = time.perf_counter()
                subprocess.run([sys.executable, "-m", "ajcli", "design", "--out", out, "--format", formats],
                               check=True, stdout=subprocess.DEVNULL)
                times.append(time.perf_counter() - start)
        print(f"ajcli design, bundled 8-gear vehicle, --format {formats}: best {min(times):.2f} s, "
              f"median {sorted(times)[len(times) // 2]:.2f} s over {len(times)} runs (fresh process each)")

    from ajcli import default_vehicle_path, load_vehicle
    from ajcli.cli import ROBUST_SAMPLES
    from ajcli.pipeline import design
    from ajcli.robust import robust
    vehicle = load_vehicle(default_vehicle_path())
    for jobs in (1, 2):
        stages = []
        start = time.perf_counter()
        result = design(vehicle, jobs=jobs, progress=lambda label: stages.append((label, time.perf_counter() - start)))
        gears = [t for label, t in stages if label.startswith("gear")][-1]
        total = stages[-1][1]
        started = time.perf_counter()
        robust(vehicle, ROBUST_SAMPLES, jobs=jobs)
        section = time.perf_counter() - started
        cases = len(result.traces[vehicle.scenarios[0].name][0])
        print(f"  in-process, jobs={jobs}: analysis of {len(vehicle.gears)} gears {gears:.2f} s, "
              f"simulation of {len(vehicle.scenarios)} scenarios x {cases} cases {total - gears:.2f} s, "
              f"robustness section ({ROBUST_SAMPLES} samples) {section:.2f} s, total {total + section:.2f} s")


if __name__ == "__main__":
    main()

