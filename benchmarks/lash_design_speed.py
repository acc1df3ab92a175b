"""What ``lash_aware`` costs: the SUV's design with and without it, in the same process.

Run: python benchmarks/lash_design_speed.py [--repeat N] [--jobs N]

The design of vehicles/p2-suv-7at-lash.toml (7 gears, two scenarios, one of which
reverses the drive-shaft torque) runs with every registered strategy and with
the registry less ``lash_aware`` (what the design was before it); the ratio of
the best times is the figure (issue 11: at most 1.5).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ajcli import load_vehicle, strategies
from ajcli.pipeline import design

SUV = Path(__file__).resolve().parents[1] / "vehicles" / "p2-suv-7at-lash.toml"


def _best(vehicle, repeat: int, jobs: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        design(vehicle, jobs=jobs)
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--jobs", type=int, default=1)
    args = parser.parse_args()
    vehicle = load_vehicle(SUV)
    with_lash = _best(vehicle, args.repeat, args.jobs)
    entry = strategies.REGISTRY.pop("lash_aware")
    try:
        without = _best(vehicle, args.repeat, args.jobs)
    finally:
        strategies.REGISTRY["lash_aware"] = entry
    print(f"ajcli design {SUV.name}, jobs={args.jobs}, best of {args.repeat}: without lash_aware {without:.2f} s, "
          f"with it {with_lash:.2f} s, ratio {with_lash / without:.2f} (target <= 1.5)")


if __name__ == "__main__":
    main()
