"""What the generated C costs on the target, per step and gear."""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

from .c import ctypes_struct, gear_members, state_members, table_members
from .model import ControllerExport

__all__ = ["TargetCost", "step_multiply_adds", "target_costs", "cost_table"]


@dataclass(frozen=True)
class TargetCost:
    """One gear's controller in the generated C.

    ``multiply_adds``: products a*b (+c) of one step, each counted once;
    ``constant_bytes``: the gear's constant struct; ``table_bytes``: its
    scenario tables with their descriptors; ``state_bytes``: one instance's
    state struct. Sizes are those of this machine's ABI (int 4 bytes; a
    pointer 8 bytes on 64-bit hosts, often 4 on an ECU).
    """

    gear: int
    precision: str
    multiply_adds: int
    constant_bytes: int
    table_bytes: int
    state_bytes: int

    def to_dict(self) -> dict:
        return {"gear": self.gear, "precision": self.precision, "multiply_adds_per_step": self.multiply_adds,
                "constant_bytes": self.constant_bytes, "table_bytes": self.table_bytes,
                "state_bytes": self.state_bytes}


def step_multiply_adds(plan_length: int) -> int:
    """Products in one call of the generated step, term by term in the order of the code."""
    n = 4
    return (n * n                 # e_horizon @ xi
            + n * plan_length     # plan_matrix @ plan
            + n                   # c . x_pred
            + 1                   # gain * (reference - y_pred)
            + 4 * n               # g: four delayed inputs times their columns
            + n                   # c . xi (innovation)
            + 3 * n * n           # ad @ xi, ad @ window, e_horizon @ g
            + n                   # innovation * observer_gain
            + 2 * n)              # ice_step, em_step


def target_costs(exp: ControllerExport, precision: str) -> list[TargetCost]:
    """The :class:`TargetCost` of every gear of ``exp``."""
    dims = exp.dimensions()
    real = ctypes.sizeof(ctypes.c_double if precision == "double" else ctypes.c_float)
    constants = ctypes.sizeof(ctypes_struct(gear_members(dims), precision))
    state = ctypes.sizeof(ctypes_struct(state_members(dims), precision))
    descriptor = ctypes.sizeof(ctypes_struct(table_members(), precision))
    return [TargetCost(g.gear, precision, step_multiply_adds(dims["plan_length"]), constants,
                       sum(real * (s.ice_torque.size + s.reference.size) + descriptor for s in g.scenarios), state)
            for g in exp.gears]


def cost_table(costs: list[TargetCost]) -> tuple[list[str], list[list[str]]]:
    """Headers and rows for printing."""
    headers = ["gear", "precision", "multiply-adds/step", "constants B", "tables B", "state B"]
    return headers, [[str(c.gear), c.precision, str(c.multiply_adds), str(c.constant_bytes), str(c.table_bytes),
                      str(c.state_bytes)] for c in costs]
