"""What the generated C costs on the target, per step and gear."""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

from ..feedback import CompensatorDesign
from .c import c_layout, ctypes_struct, gear_members, state_members, table_members
from .model import ControllerExport

__all__ = ["PRECISIONS", "StepCost", "TargetCost", "step_multiply_adds", "step_cost", "target_costs", "cost_table"]

PRECISIONS = ("double", "single")


@dataclass(frozen=True)
class StepCost:
    """One gear's controller in the generated C, without its scenario tables.

    ``multiply_adds``: products a*b (+c) of one step, each counted once;
    ``constant_bytes``: the gear's constant struct; ``state_bytes``: one
    instance's state struct. Sizes are those of this machine's ABI (int 4 bytes).
    """

    precision: str
    multiply_adds: int
    constant_bytes: int
    state_bytes: int

    def to_dict(self) -> dict:
        return {"multiply_adds_per_step": self.multiply_adds, "constant_bytes": self.constant_bytes,
                "state_bytes": self.state_bytes}


@dataclass(frozen=True)
class TargetCost:
    """:class:`StepCost` of one exported gear plus its scenario tables (``table_bytes``, with descriptors;
    a descriptor holds two pointers, 8 bytes each on 64-bit hosts, often 4 on an ECU)."""

    gear: int
    step: StepCost
    table_bytes: int


def step_multiply_adds(plan_used: int, ice_split: bool = True, em_split: bool = True) -> int:
    """Products in one call of the generated step, term by term in the order of the code.

    ``plan_used``: plan entries with an effect; ``*_split``: a fractional dead time
    (two delayed-input columns instead of one), see :func:`~ajcli.export.c.c_layout`.
    """
    n = 4
    return (n * n                 # e_horizon @ xi
            + n * plan_used       # plan_matrix @ plan
            + n                   # c . x_pred
            + 1                   # gain * (reference - y_pred)
            + n * (2 + int(ice_split) + int(em_split))   # g: the delayed inputs times their columns
            + n                   # c . xi (innovation)
            + 3 * n * n           # ad @ xi, ad @ window, e_horizon @ g
            + n                   # innovation * observer_gain
            + 2 * n)              # ice_step, em_step


def step_cost(design: CompensatorDesign, precision: str) -> StepCost:
    """The :class:`StepCost` of ``design`` in the generated C of ``precision``."""
    dims = c_layout(design)
    return StepCost(precision, step_multiply_adds(dims["plan_used"], bool(dims["ice_split"]), bool(dims["em_split"])),
                    ctypes.sizeof(ctypes_struct(gear_members(dims), precision)),
                    ctypes.sizeof(ctypes_struct(state_members(dims), precision)))


def target_costs(exp: ControllerExport, precision: str) -> list[TargetCost]:
    """The :class:`TargetCost` of every gear of ``exp``."""
    real = ctypes.sizeof(ctypes.c_double if precision == "double" else ctypes.c_float)
    descriptor = ctypes.sizeof(ctypes_struct(table_members(), precision))
    return [TargetCost(g.gear, step_cost(g.design, precision),
                       sum(real * (s.ice_torque.size + s.reference.size) + descriptor for s in g.scenarios))
            for g in exp.gears]


def cost_table(costs: list[TargetCost]) -> tuple[list[str], list[list[str]]]:
    """Headers and rows for printing."""
    headers = ["gear", "precision", "multiply-adds/step", "constants B", "tables B", "state B"]
    return headers, [[str(c.gear), c.step.precision, str(c.step.multiply_adds), str(c.step.constant_bytes),
                      str(c.table_bytes), str(c.step.state_bytes)] for c in costs]
