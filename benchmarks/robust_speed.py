"""Speed of ajcli robust: load changes per second, scaling with N, LocalCluster 1 vs 2 workers.

Run: python benchmarks/robust_speed.py [--samples 25,100] [--jobs N] [--cluster-samples 16]

The issue's reference run is 1000 samples of the bundled sedan, 8 gears, both scenarios,
p_feedback and compensated: 32,000 load changes. Each sample is its own batch (16 cases per
scenario) so that results do not depend on the grouping; the samples of a task share the
kernel's calls as lanes with their own plants (simulation.simulate_plants). The script times the
given sample counts on local processes and (unless --cluster-samples 0) the same work on a
LocalCluster of 1 and of 2 worker processes, and prints load changes per second, per core,
and the peak memory of this process and of its finished children.
"""

from __future__ import annotations

import argparse
import resource
import time

from ajcli import default_vehicle_path, load_vehicle  # first: it sets BLAS to one thread before numpy loads

from ajcli.executor import default_jobs  # noqa: E402
from ajcli.robust import DEFAULT_STRATEGIES, robust  # noqa: E402

REFERENCE_SAMPLES = 1000
TARGET_SECONDS = 45.0


def timed(vehicle, samples: int, **kwargs) -> float:
    start = time.perf_counter()
    robust(vehicle, samples, **kwargs)
    return time.perf_counter() - start


def peak_mb() -> tuple[float, float]:
    """Peak resident memory (MB) of this process and of the largest finished child."""
    return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", default="25,100", help="comma-separated sample counts")
    parser.add_argument("--jobs", type=int, default=default_jobs())
    parser.add_argument("--cluster-samples", type=int, default=16,
                        help="samples for the LocalCluster 1 vs 2 workers comparison (0: skip)")
    args = parser.parse_args()
    vehicle = load_vehicle(default_vehicle_path())
    per_sample = len(vehicle.gears) * len(vehicle.scenarios) * len(DEFAULT_STRATEGIES)
    robust(vehicle, 1, gears=[1], jobs=1)                                   # warm-up: imports, caches
    print(f"{vehicle.name}: {len(vehicle.gears)} gears x {len(vehicle.scenarios)} scenarios x "
          f"{len(DEFAULT_STRATEGIES)} strategies = {per_sample} load changes per sample")
    rate = None
    for n in (int(x) for x in args.samples.split(",")):
        wall = timed(vehicle, n, jobs=args.jobs)
        rate = n * per_sample / wall
        print(f"N = {n:5d}: {wall:7.1f} s wall with --jobs {args.jobs}: {rate:6.1f} load changes/s, "
              f"{rate / args.jobs:6.1f} per core")
    if rate:
        reference = REFERENCE_SAMPLES * per_sample
        print(f"reference run ({REFERENCE_SAMPLES} samples, {reference} load changes) at that rate: "
              f"{reference / rate:.0f} s (target {TARGET_SECONDS:g} s = {reference / TARGET_SECONDS:.0f}/s)")
    if args.cluster_samples:
        n = args.cluster_samples
        walls = {w: timed(vehicle, n, scheduler=f"local:{w}") for w in (1, 2)}
        for w, wall in walls.items():
            print(f"LocalCluster {w} worker{'s' * (w > 1)}: N = {n}: {wall:.1f} s wall, "
                  f"{n * per_sample / wall:.1f} load changes/s (includes starting the cluster)")
        print(f"throughput 2 vs 1 workers: {walls[1] / walls[2]:.2f} x")
    me, child = peak_mb()
    print(f"peak memory: {me:.0f} MB this process, {child:.0f} MB the largest finished worker")


if __name__ == "__main__":
    main()
