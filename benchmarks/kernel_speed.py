"""CPU time of the compiled kernel alone (kernel.run_group), per case, on the reference sweeps' groups.

Run: python benchmarks/kernel_speed.py [--repeat N]

For the bundled sedan and SUV, the reference cases of the sweep (--tau-ms 0:100:5, the
file's scenario, every strategy) of two gears are simulated once to capture the kernel's
inputs (one group per gear and sub-step schedule); each group is then run again
``--repeat`` times (the chunks of a sweep, simulation.kernel_chunks) and the CPU time per
case printed, with the lanes per group, as the
kernel's own figure (a sweep also spends time outside it: designs, metrics). A second
table runs the sedan's largest group at several lane counts (the first n lanes). A third
runs the per-lane-plant groups of ``ajcli robust`` (the sedan's Monte Carlo samples simulated
together, robust.run_samples: every lane its own plant) at several lane counts, beside the
same lanes given the plant of their first lane (shared matrices): what a lane's own plant costs.
"""

from __future__ import annotations

import argparse
import os
import time

for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import dataclasses  # noqa: E402

import numpy as np  # noqa: E402

from ajcli import default_vehicle_path, kernel, load_vehicle, strategies  # noqa: E402
from ajcli.robust import make_plan, run_samples  # noqa: E402
from ajcli.simulation import Case, kernel_chunks, simulate  # noqa: E402
from ajcli.uncertainty import DEFAULT_UNCERTAINTY, draw  # noqa: E402
from ajcli.structure import gear_structure  # noqa: E402

SUV = os.path.join(os.path.dirname(__file__), "..", "vehicles", "p2-suv-7at-lash.toml")
REFERENCE_TAUS = [i * 0.005 for i in range(21)]          # --tau-ms 0:100:5


def captured_groups(vehicle, gears) -> list[kernel.GroupInputs]:
    """The kernel's inputs of the reference cases of ``gears`` (one simulate() per gear, run_group intercepted)."""
    groups, original = [], kernel.run_group

    def capture(g, *args, **kwargs):
        groups.append(g)
        return original(g, *args, **kwargs)

    kernel.run_group = capture
    try:
        for gear in gears:
            cases = [Case(gear, s, tau, vehicle.ecu.actuator_dead_time, vehicle.controller.feedback_gain)
                     for s in strategies.names() for tau in REFERENCE_TAUS]
            models = {gear: gear_structure(vehicle, gear).three_mass}
            for chunk in kernel_chunks(cases, vehicle.ecu.sample_time):      # as a sweep cuts them
                simulate(vehicle, list(chunk), vehicle.scenarios[0], models, compiled=None)
    finally:
        kernel.run_group = original
    return groups


def cpu_per_case(groups, repeat: int) -> tuple[float, int]:
    """CPU seconds per case of running every group ``repeat`` times, and the cases per round."""
    cases = sum(g.u_ice.shape[0] for g in groups)
    start = time.process_time()
    for _ in range(repeat):
        for g in groups:
            kernel.run_group(g)
    return (time.process_time() - start) / (repeat * cases), cases


PER_PLANT = ("propagators", "step_lengths", "inertias", "ratios", "stiffness", "damping", "total_ratio", "em_limit")


def lanes(g: kernel.GroupInputs, n: int) -> kernel.GroupInputs:
    """The first ``n`` lanes of group ``g``."""
    per_lane = {"after_switch", "record", "n_ms", "n_act", "fractional_act", "u_ice", "x0", "lane_steps",
                "step_starts"} | (set(PER_PLANT) if g.per_lane else set())
    fields = {f: (getattr(g, f)[:n] if f in per_lane and getattr(g, f) is not None else getattr(g, f))
              for f in g.__dataclass_fields__}
    fields["controller"] = g.controller.take(np.arange(n))
    if g.per_lane:
        fields["laws"] = dataclasses.replace(g.laws, **{f: getattr(g.laws, f)[:n]
                                                        for f in g.laws.__dataclass_fields__})
    return kernel.GroupInputs(**fields)


def shared(g: kernel.GroupInputs) -> kernel.GroupInputs:
    """Per-lane group ``g`` with every lane given the plant of its first lane (shared layout)."""
    fields = {f: getattr(g, f)[0] for f in PER_PLANT}
    fields["laws"] = dataclasses.replace(g.laws, **{f: getattr(g.laws, f)[0] for f in g.laws.__dataclass_fields__})
    return dataclasses.replace(g, **fields)


def robust_groups(vehicle, samples: int) -> list[kernel.GroupInputs]:
    """The kernel's inputs of ``samples`` Monte Carlo samples of ``vehicle`` simulated together (ajcli robust)."""
    groups, original = [], kernel.run_group

    def capture(g, *args, **kwargs):
        groups.append(g)
        return original(g, *args, **kwargs)

    plan = make_plan(vehicle)
    draws = draw(vehicle, vehicle.uncertainty or DEFAULT_UNCERTAINTY, samples, 1)
    kernel.run_group = capture
    try:
        run_samples(plan, [draws.row(i) for i in range(samples)])
    finally:
        kernel.run_group = original
    return groups


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    sedan, suv = load_vehicle(default_vehicle_path()), load_vehicle(SUV)
    print("kernel.run_group, CPU per case (ms), the reference cases of two gears, groups of the sweep's cases")
    for name, vehicle, gears in (("sedan", sedan, (1, 5)), ("SUV", suv, (1, 5))):
        groups = captured_groups(vehicle, gears)
        cpu_per_case(groups[:1], 1)                    # compile / load the cache outside the timing
        per_case, cases = cpu_per_case(groups, args.repeat)
        sizes = [g.u_ice.shape[0] for g in groups]
        print(f"  {name:6s} {per_case * 1e3:7.3f} ms/case   {1 / per_case:7.0f} cases/s   "
              f"{cases} cases in {len(groups)} groups (lanes {min(sizes)}-{max(sizes)}), "
              f"{groups[0].u_ice.shape[1]} samples, {groups[0].step_lengths.size} sub-steps")
    groups = captured_groups(sedan, (3,))
    biggest = max(groups, key=lambda g: g.u_ice.shape[0])
    print("sedan, gear 3, largest group, CPU per case by lanes per call")
    for n in sorted({1, 2, 4, 8, 16, 32, biggest.u_ice.shape[0]}):
        if n > biggest.u_ice.shape[0]:
            continue
        per_case, _ = cpu_per_case([lanes(biggest, n)], max(1, args.repeat * 32 // n))
        print(f"  {n:3d} lanes  {per_case * 1e3:7.3f} ms/case")
    groups = [g for g in robust_groups(sedan, 8) if g.per_lane]
    biggest = max(groups, key=lambda g: g.u_ice.shape[0])
    print(f"sedan, ajcli robust's per-lane-plant groups (8 samples together, {biggest.step_lengths.shape[1]} "
          f"sub-steps), CPU per case by lanes per call: each lane its own plant / every lane the first lane's")
    for n in sorted({2, 8, 16, 32, 64, biggest.u_ice.shape[0]}):
        if n > biggest.u_ice.shape[0]:
            continue
        part = lanes(biggest, n)
        cpu_per_case([part], 1)
        own, _ = cpu_per_case([part], max(1, args.repeat * 32 // n))
        one, _ = cpu_per_case([shared(part)], max(1, args.repeat * 32 // n))
        print(f"  {n:3d} lanes  {own * 1e3:7.3f} ms/case   {one * 1e3:7.3f} ms/case shared   ({own / one:.2f} x)")


if __name__ == "__main__":
    main()
