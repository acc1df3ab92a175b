"""Load changes per second: the sweep in one process, against baselines measured in the same run.

Run: python benchmarks/sweep_speed.py [--loop-cases N] [--no-scaling | --scaling-only] [--scaling-runs N] [--scaling-gains K1,K2,...]
     [--vehicle FILE]

Prints, each with wall time and CPU time of this process (on a machine shared with
other work the CPU time is the steadier per-core figure; ratios are taken in the
same run):

1. the first run after an install: the kernel's compile into an empty numba cache,
   then the same run with the cache warm (fresh processes);
2. the reference sweeps in one process (jobs=1): the sedan (8 gears) and the SUV
   (7 gears), --tau-ms 0:100:5, the file's scenario, every strategy: load changes
   per second = simulated cases / time, all of sweep() included (designs,
   simulation, metrics, the sampled-loop analysis of every row);
3. the compiled kernel against the same loop in numpy (simulate(compiled=False))
   on the sedan's reference cases of two gears;
4. the per-case loop the obvious way (the ECU in Python, solve_ivp between samples,
   one p_feedback case at a time) against the sweep's time per case;
5. a 1,504-case sweep with 1 and 2 processes, alternately, from the same state (below), with the CPU
   of this process and its workers (their ratio bounds what 2 cores can give).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

# one BLAS thread, as the ajcli command sets it (ajcli/__main__.py): the matrices are small; and so, as in
# the command, the forked workers skip their own limit
from ajcli.blas_threads import limit_before_numpy  # noqa: E402

limit_before_numpy()

from ajcli.__main__ import tune_malloc  # noqa: E402

tune_malloc()                         # and glibc malloc's thresholds, as the ajcli command sets them

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from ajcli import default_vehicle_path, load_vehicle  # noqa: E402
from ajcli.plant import Plant  # noqa: E402
from ajcli.simulation import INITIAL_SPEED, simulate  # noqa: E402
from ajcli.structure import gear_structure  # noqa: E402
from ajcli.sweeps import sweep, sweep_cases  # noqa: E402

SUV = os.path.join(os.path.dirname(__file__), "..", "vehicles", "p2-suv-7at-lash.toml")
REFERENCE_TAUS = [i * 0.005 for i in range(21)]          # --tau-ms 0:100:5


class Clock:
    """Wall and CPU seconds of a block."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu


def per_case_loop(vehicle, gear: int, tau_ms: float, tau_act: float, gain: float) -> float:
    """One p_feedback load change, sample by sample with solve_ivp; returns the wall time."""
    start = time.perf_counter()
    t0, scenario = vehicle.ecu.sample_time, vehicle.scenarios[0]
    plant = Plant.build(vehicle, [gear])
    u0, u1 = scenario.ice_torque
    x = plant.quasi_steady_state(u0, INITIAL_SPEED)[0]
    n_ms, n_act = round(tau_ms / t0), round(tau_act / t0)
    y_hist, u_hist = [plant.y(x[None])[0]] * (n_ms + 1), [0.0] * (n_act + 1)
    friction = np.zeros((1, 7))
    for k in range(int(round(scenario.duration / t0))):
        y_hist.append(plant.y(x[None])[0])
        y_meas = y_hist[-1 - n_ms]
        u_hist.append(-gain * y_meas)
        u = np.array([[u1 if k * t0 >= scenario.start else u0, u_hist[-1 - n_act]]])
        sol = solve_ivp(lambda t, s: plant.derivative(s[None], friction, u)[0], (0.0, t0), x, rtol=1e-6, atol=1e-9)
        x = sol.y[:, -1]
    return time.perf_counter() - start


def first_run() -> None:
    """A small design-sized simulation in a fresh process: empty numba cache, then warm."""
    code = ("import time; t = time.perf_counter(); import ajcli; from ajcli.simulation import Case, simulate; "
            "from ajcli.structure import gear_structure; v = ajcli.load_vehicle(ajcli.default_vehicle_path()); "
            "simulate(v, [Case(1, s, 0.01, 0.008, 30.0) for s in ('none', 'p_feedback', 'compensated')], "
            "v.scenarios[0], {1: gear_structure(v, 1).three_mass}); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold, warm = (float(subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True,
                                           text=True).stdout) for _ in range(2))
    print(f"1. first run after an install (3 cases, fresh process): {cold:.1f} s with an empty numba cache "
          f"(the kernel compiles once), {warm:.1f} s warm")


def reference_sweep(path, label: str) -> float:
    vehicle = load_vehicle(path)
    sweep(vehicle, measurement_dead_times=REFERENCE_TAUS[:2], gears=[vehicle.gears[0]], jobs=1)     # warm-up
    n = len(sweep_cases(vehicle, REFERENCE_TAUS))
    with Clock() as c:
        sweep(vehicle, measurement_dead_times=REFERENCE_TAUS, jobs=1)
    print(f"2. {label}: {len(vehicle.gears)} gears x 21 dead times, {n} load changes in one process: "
          f"{c.wall:.2f} s wall ({n / c.wall:.0f}/s), {c.cpu:.2f} s CPU ({n / c.cpu:.0f}/s per core)")
    return c.cpu / n


def kernel_against_numpy() -> None:
    vehicle = load_vehicle(default_vehicle_path())
    cases = [c for c in sweep_cases(vehicle, REFERENCE_TAUS) if c.gear in (3, 6)]
    models = {g: gear_structure(vehicle, g).three_mass for g in (3, 6)}
    scenario = vehicle.scenarios[0]
    simulate(vehicle, cases[:2], scenario, models)                                             # warm-up
    with Clock() as compiled:
        simulate(vehicle, cases, scenario, models)
    with Clock() as python:
        simulate(vehicle, cases, scenario, models, compiled=False)
    print(f"3. simulate() of {len(cases)} reference cases: compiled {1e3 * compiled.cpu / len(cases):.2f} ms, "
          f"numpy loop {1e3 * python.cpu / len(cases):.2f} ms CPU per case: {python.cpu / compiled.cpu:.1f} x")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--loop-cases", type=int, default=2, help="solve_ivp cases for the baseline")
    parser.add_argument("--no-scaling", action="store_true", help="skip the 1 vs 2 processes comparison")
    parser.add_argument("--scaling-runs", type=int, default=3, help="runs of each in the 1 vs 2 comparison")
    parser.add_argument("--vehicle", help="the vehicle of the 1 vs 2 comparison (default the sedan)")
    parser.add_argument("--scaling-only", action="store_true", help="only the 1 vs 2 processes comparison")
    parser.add_argument("--scaling-gains", default="30,100",
                        help="the gains of the 1 vs 2 comparison, comma-separated (default 30,100: 1,504 sedan cases)")
    args = parser.parse_args()
    gains = [float(k) for k in args.scaling_gains.split(",")]
    if args.scaling_only:
        scaling(load_vehicle(args.vehicle or default_vehicle_path()), args.scaling_runs, gains)
        return
    first_run()
    per_case = reference_sweep(default_vehicle_path(), "sedan reference sweep")
    reference_sweep(SUV, "SUV reference sweep (lash, friction, table)")
    kernel_against_numpy()
    vehicle = load_vehicle(default_vehicle_path())
    loop = []
    for i in range(args.loop_cases):
        with Clock() as c:
            per_case_loop(vehicle, 1 + 3 * i % 8, REFERENCE_TAUS[2 + i], vehicle.ecu.actuator_dead_time,
                          vehicle.controller.feedback_gain)
        loop.append(c.cpu)
    if loop:
        print(f"4. per-case loop (solve_ivp between samples): {np.mean(loop):.2f} s CPU per case; the sedan "
              f"sweep takes {1e3 * per_case:.2f} ms per case: {np.mean(loop) / per_case:.0f} x")
    if not args.no_scaling:
        scaling(vehicle, args.scaling_runs, gains)


def clear_caches() -> None:
    """Empty ajcli's per-process caches (the functools caches of its modules), as in a fresh `ajcli sweep`."""
    for name, module in list(sys.modules.items()):
        if name == "ajcli" or name.startswith("ajcli."):
            for value in vars(module).values():
                if callable(getattr(value, "cache_clear", None)) and hasattr(value, "cache_info"):
                    value.cache_clear()


def scaling(vehicle, runs: int, gains: list[float]) -> None:
    """1 against 2 processes on a sweep of 31 dead times x ``gains`` (with the default 2 gains 1,504 cases in the
    sedan, 1,316 in the SUV), each from the same state, alternately.

    "fresh": every per-process cache (designs, feedforward plans, propagators) emptied before each
    run, as in a new `ajcli sweep` process: each worker computes the designs of the gears it sees.
    "filled": the caches kept from the runs before (the workers inherit them through fork).
    (Before, 1 process ran once with part of the designs to compute and 2 processes once after it,
    with every design inherited: not the same work.)
    """
    taus = [i * 0.001 for i in range(31)]
    n = len(sweep_cases(vehicle, taus, gains=gains))
    sweep(vehicle, measurement_dead_times=taus[:2], gears=[vehicle.gears[0]], jobs=1)        # the kernel loaded
    for state in ("fresh", "filled"):
        walls: dict[int, list[float]] = {1: [], 2: []}
        cpus: dict[int, list[float]] = {1: [], 2: []}
        if state == "filled":
            sweep(vehicle, measurement_dead_times=taus, gains=gains, jobs=1)          # fills them
        for _ in range(runs):
            for jobs in (1, 2):
                if state == "fresh":
                    clear_caches()
                before = processes_cpu()
                with Clock() as c:
                    sweep(vehicle, measurement_dead_times=taus, gains=gains, jobs=jobs)
                walls[jobs].append(c.wall)
                cpus[jobs].append(processes_cpu() - before)
        ratios = sorted(one / two for one, two in zip(walls[1], walls[2]))
        print(f"5. {n}-case sweep, caches {state}: {min(walls[1]):.2f} s with 1 process, {min(walls[2]):.2f} s "
              f"with 2 (best of {runs}): {min(walls[1]) / min(walls[2]):.2f} x; per run "
              f"{', '.join(f'{r:.2f}' for r in ratios)} x (meaningful on a quiet machine only); CPU "
              f"{min(cpus[1]):.3f} s with 1 process, {min(cpus[2]):.3f} s with 2 (this process and its workers): "
              f"{min(cpus[2]) / min(cpus[1]):.3f}, so at most {2 * min(cpus[1]) / min(cpus[2]):.2f} x on 2 cores")


def processes_cpu() -> float:
    """CPU seconds of this process and of its children that have ended (the workers of a finished sweep)."""
    import resource

    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


if __name__ == "__main__":
    main()
