"""Speed of the reference sweep against a straightforward per-case loop.

Run: python benchmarks/sweep_speed.py [--jobs N] [--loop-cases N]

The reference sweep: the bundled 8-gear vehicle, --tau-ms 0:100:5 (21 dead times,
168 dead-time cases per strategy, 2 s of simulated time each, detailed plant).
The per-case loop simulates one p_feedback case at a time the obvious way: the
ECU in Python, scipy's solve_ivp between samples on the same plant equations.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp

from ajcli import default_vehicle_path, load_vehicle
from ajcli.executor import default_jobs
from ajcli.plant import Plant
from ajcli.simulation import INITIAL_SPEED
from ajcli.sweeps import sweep, sweep_cases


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


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--jobs", type=int, default=default_jobs())
    parser.add_argument("--loop-cases", type=int, default=3)
    args = parser.parse_args()
    vehicle = load_vehicle(default_vehicle_path())
    taus = [i * 0.005 for i in range(21)]
    sweep(vehicle, measurement_dead_times=taus[:2], gears=[1], jobs=1)            # warm-up (imports, caches)
    start = time.perf_counter()
    result = sweep(vehicle, measurement_dead_times=taus, jobs=args.jobs)
    wall = time.perf_counter() - start
    simulated = len(sweep_cases(vehicle, measurement_dead_times=taus))
    per_case = wall / simulated
    print(f"reference sweep: {len(vehicle.gears)} gears x {len(taus)} dead times = {len(result.rows)} rows, "
          f"{simulated} simulated cases, {wall:.2f} s wall with --jobs {args.jobs} "
          f"({simulated / wall:.0f} cases/s, {1e3 * per_case:.1f} ms per case)")
    loop = [per_case_loop(vehicle, 1 + 3 * i % 8, taus[2 + i], vehicle.ecu.actuator_dead_time,
                          vehicle.controller.feedback_gain) for i in range(args.loop_cases)]
    if not loop:
        return
    mean = float(np.mean(loop))
    print(f"per-case loop (solve_ivp between samples): {mean:.2f} s per case over {len(loop)} cases")
    print(f"speed-up: {mean / per_case:.0f}x per case")


if __name__ == "__main__":
    main()
