"""How fast the exported C step runs on this machine, per precision, against the Python step.

Run: python benchmarks/export_c_speed.py [--steps N] [--repeat R]
Exports the bundled 8-gear vehicle, compiles the C (-O2, the strict flags) with
the test driver, times N steps of gear 1 per precision (best of R) and the same
controller's CompensatedFeedback.step in Python (one case, so the ratio is per
step); prints ns per step, the ratio and the step's multiply-adds.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from ajcli import default_vehicle_path, load_vehicle
from ajcli.export import build_export, rebuild_controller
from ajcli.export.cost import target_costs
from ajcli.export.files import export_files
from ajcli.export.harness import build_library, compiler


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=2_000_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    if compiler() is None:
        raise SystemExit("no C compiler (cc or $CC): nothing to measure")
    vehicle = load_vehicle(default_vehicle_path())
    exp = build_export(vehicle, (1,))
    gear = exp.gears[0]

    ctrl = rebuild_controller(gear)
    plans, refs = gear.scenarios[0].sequence(2000, gear.plan_length)
    ctrl.reset(gear.scenarios[0].ice_torque_before)
    start = time.perf_counter()
    for k in range(2000):
        ctrl.step(1e-3 * (k & 7), plans[k], refs[k])
    python_ns = (time.perf_counter() - start) / 2000 * 1e9
    print(f"Python CompensatedFeedback.step, one case: {python_ns:,.0f} ns per step")

    for precision in ("double", "single"):
        with tempfile.TemporaryDirectory() as folder:
            lib = build_library(export_files(exp, ("c",), "ajc", precision), "ajc", Path(folder), "-O2")
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                lib.harness_spin(gear.gear, args.steps)
                times.append(time.perf_counter() - t0)
        ns = min(times) / args.steps * 1e9
        cost = target_costs(exp, precision)[0].step
        print(f"C step ({precision}, cc -O2): {ns:.1f} ns per step (best of {args.repeat} x {args.steps:,} steps), "
              f"{python_ns / ns:,.0f} x the Python step; {cost.multiply_adds} multiply-adds, "
              f"{cost.multiply_adds / ns:.2f} per ns; constants {cost.constant_bytes} B, state {cost.state_bytes} B")
    print(f"(numpy {np.__version__}; on a shared machine compare the figures of one run, absolute ones drift)")


if __name__ == "__main__":
    main()
