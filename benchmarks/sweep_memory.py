"""Peak memory of a sweep: 656 and 6,416 load changes, each in a fresh process.

Run: python benchmarks/sweep_memory.py [--jobs N]

The sedan, 8 gears, dead times x gains as below, the file's scenario. Traces live
per chunk of the kernel (simulation.CHUNK_CASES cases) and only metrics come back,
so the peak should hardly grow with the number of cases. Prints the peak resident
memory of the process that ran the sweep (with --jobs 2 the workers' own peaks too).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

CODE = """
import resource, sys, time
from ajcli.__main__ import tune_malloc
tune_malloc()                         # as the ajcli command does
import ajcli
from ajcli.sweeps import sweep, sweep_cases
v = ajcli.load_vehicle(ajcli.default_vehicle_path())
taus, gains, jobs = [i * 0.001 for i in range({n_taus})], [10.0 * (i + 1) for i in range({n_gains})], {jobs}
t = time.perf_counter()
rows = len(sweep(v, measurement_dead_times=taus, gains=gains, jobs=jobs).rows)
own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
print(len(sweep_cases(v, taus, gains=gains)), rows, own, workers, time.perf_counter() - t)
"""


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    for n_taus, n_gains in ((4, 10), (20, 20)):
        out = subprocess.run([sys.executable, "-c", CODE.format(n_taus=n_taus, n_gains=n_gains, jobs=args.jobs)],
                             check=True, capture_output=True, text=True).stdout.split()
        cases, rows, own, workers, wall = int(out[0]), int(out[1]), float(out[2]), float(out[3]), float(out[4])
        extra = f", largest worker {workers:.0f} MB" if args.jobs > 1 else ""
        print(f"{cases} load changes ({rows} rows), jobs={args.jobs}: peak {own:.0f} MB{extra}, {wall:.1f} s")


if __name__ == "__main__":
    main()
