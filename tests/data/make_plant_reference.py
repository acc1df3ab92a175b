"""Write plant_reference.json: short load changes of the bundled vehicles, as a reference.

Run once with the ajcli to be pinned on the path (it was main at bbf7139, before the
coupling laws of couplings.py replaced the plant's hard-coded damper and drive shaft):

    PYTHONPATH=<that checkout> python tests/data/make_plant_reference.py "main at bbf7139"

test_couplings.py checks that today's plant reproduces these values to 1e-12.
"""

import json
import sys
from pathlib import Path

from ajcli.simulation import Case, simulate
from ajcli.structure import gear_structure
from ajcli.vehicle import Scenario, load_vehicle

HERE = Path(__file__).resolve().parent
VEHICLES = {"p2-sedan-8at.toml": (1, 4, 8), "p2-suv-7at-lash.toml": (1, 4, 7)}
SCENARIOS = (Scenario("tip-in", (20.0, 220.0), 0.05, 0.45), Scenario("tip-out", (220.0, -40.0), 0.05, 0.45))
# the plant with a trivial controller: the reference must not move when a controller design does
STRATEGIES = ("none", "p_feedback")
EVERY = 15          # keep every 15th sample


def main() -> None:
    out = {"made_with": sys.argv[1] if len(sys.argv) > 1 else "unknown", "every": EVERY, "cases": []}
    for name, gears in VEHICLES.items():
        v = load_vehicle(HERE.parents[1] / "vehicles" / name)
        models = {g: gear_structure(v, g).three_mass for g in gears}
        cases = [Case(g, s, v.ecu.measurement_dead_time, v.ecu.actuator_dead_time, v.controller.feedback_gain)
                 for g in gears for s in STRATEGIES]
        for sc in SCENARIOS:
            tr = simulate(v, cases, sc, models, track_energy=True)
            for i, c in enumerate(cases):
                out["cases"].append({
                    "vehicle": name, "scenario": sc.name, "ice_torque": list(sc.ice_torque), "start": sc.start,
                    "duration": sc.duration, "gear": c.gear, "strategy": c.strategy,
                    "acceleration": tr.acceleration[i, ::EVERY].tolist(), "y": tr.y[i, ::EVERY].tolist(),
                    "u_em": tr.u_em[i, ::EVERY].tolist(),
                    "energy": {k: float(e[i]) for k, e in tr.energy.items()}})
    (HERE / "plant_reference.json").write_text(json.dumps(out, indent=None) + "\n")


if __name__ == "__main__":
    main()
