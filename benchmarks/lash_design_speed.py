"""What ``lash_aware`` costs: the SUV's design with and without it, in the same process.

Run: python benchmarks/lash_design_speed.py [--repeat N] [--jobs N]

The design of vehicles/p2-suv-7at-lash.toml (7 gears, two scenarios, one of which
reverses the drive-shaft torque) runs with every registered strategy and with
the registry less ``lash_aware`` (what the design was before it); the ratio of
the best times is the figure (issue 11: at most 1.5). With ``--jobs 1`` (the
default) everything runs in this process, and its CPU time is printed too (steadier
than wall time on a shared machine). ``design()`` is the pipeline without the CLI's
robustness section.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

# BLAS on one thread, as the ajcli command runs it: the matrices are small, and threads that
# contend for a shared machine's cores tripled the planner's time (its matrix exponentials)
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

from ajcli import load_vehicle, strategies  # noqa: E402
from ajcli.pipeline import design  # noqa: E402

SUV = Path(__file__).resolve().parents[1] / "vehicles" / "p2-suv-7at-lash.toml"


def _best(vehicle, repeat: int, jobs: int) -> tuple[float, float]:
    """Best wall and best CPU time (s) of ``repeat`` designs."""
    wall, cpu = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        design(vehicle, jobs=jobs)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return min(wall), min(cpu)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    vehicle = load_vehicle(SUV)
    design(vehicle, jobs=args.jobs)                       # compile and warm the caches first
    with_lash = _best(vehicle, args.repeat, args.jobs)
    entry = strategies.REGISTRY.pop("lash_aware")
    try:
        without = _best(vehicle, args.repeat, args.jobs)
    finally:
        strategies.REGISTRY["lash_aware"] = entry
    for what, i in (("wall", 0), ("CPU", 1)):
        print(f"ajcli design {SUV.name}, jobs={args.jobs}, best of {args.repeat}, {what}: without lash_aware "
              f"{without[i]:.2f} s, with it {with_lash[i]:.2f} s, ratio {with_lash[i] / without[i]:.2f} (target <= 1.5)")


if __name__ == "__main__":
    main()
