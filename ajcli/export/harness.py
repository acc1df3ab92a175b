"""The generated C built with a small driver into a shared library (ctypes), for checks and benchmarks.

The driver includes the generated source, so one compile per vehicle and
precision checks the code under the strict flags and gives the tests its
functions (tests/test_export.py, benchmarks/export_c_speed.py).
"""

from __future__ import annotations

import ctypes
import os
import shlex
import shutil
import subprocess
from pathlib import Path

import numpy as np

__all__ = ["STRICT_FLAGS", "compiler", "build_library", "replay", "CBatch"]

STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")

DRIVER = r"""
#include <stddef.h>
#include "{prefix}.c"

size_t harness_state_bytes(void) {{ return sizeof({prefix}_state); }}
size_t harness_gear_bytes(void) {{ return sizeof({prefix}_gear_data); }}
size_t harness_table_bytes(void) {{ return sizeof({prefix}_table); }}

/* Replay a recorded measurement sequence with the exported schedule of one scenario. */
int harness_replay(int gear, int scenario, long start_sample, long n, const double *y, double *u)
{{
    {prefix}_state s;
    {prefix}_real plan[{up}_PLAN_LENGTH], r;
    long k;
    if ({prefix}_schedule(gear, scenario, -1, plan, &r) != 0 || {prefix}_init_steady(&s, gear, plan[0]) != 0) {{
        return -1;
    }}
    for (k = 0; k < n; ++k) {{
        {prefix}_schedule(gear, scenario, k - start_sample, plan, &r);
        u[k] = (double){prefix}_step(&s, ({prefix}_real)y[k], plan, r);
    }}
    return 0;
}}

/* Controller instances for a closed loop driven from Python. */
static {prefix}_state harness_states[64];
static int harness_gears[64];

int harness_init(int slot, int gear, double ice_torque)
{{
    if (slot < 0 || slot >= 64) {{
        return -1;
    }}
    harness_gears[slot] = gear;
    return {prefix}_init_steady(&harness_states[slot], gear, ({prefix}_real)ice_torque);
}}

/* One step of an instance fed from the exported schedule of a scenario. */
double harness_scheduled_step(int slot, int scenario, long samples_since_start, double y)
{{
    {prefix}_real plan[{up}_PLAN_LENGTH], r;
    {prefix}_schedule(harness_gears[slot], scenario, samples_since_start, plan, &r);
    return (double){prefix}_step(&harness_states[slot], ({prefix}_real)y, plan, r);
}}

double harness_step(int slot, double y, const double *plan, double reference)
{{
    {prefix}_real p[{up}_PLAN_LENGTH];
    int i;
    for (i = 0; i < {up}_PLAN_LENGTH; ++i) {{
        p[i] = ({prefix}_real)plan[i];
    }}
    return (double){prefix}_step(&harness_states[slot], ({prefix}_real)y, p, ({prefix}_real)reference);
}}

/* Time many steps on a fixed input (benchmark); returns the last command so nothing is optimised away. */
double harness_spin(int gear, long n)
{{
    {prefix}_state s;
    {prefix}_real plan[{up}_PLAN_LENGTH], r, u = 0;
    long k;
    {prefix}_schedule(gear, 0, 0, plan, &r);
    {prefix}_init_steady(&s, gear, plan[0]);
    for (k = 0; k < n; ++k) {{
        u = {prefix}_step(&s, ({prefix}_real)(1e-3 * (double)(k & 7)), plan, r);
    }}
    return (double)u;
}}
"""


def compiler() -> str | None:
    """The C compiler to use: $CC or cc, None if there is none."""
    name = os.environ.get("CC", "cc")
    return shutil.which(shlex.split(name)[0]) if name else None


def build_library(files: dict[str, str | bytes], prefix: str, folder: Path, optimise: str = "-O1") -> ctypes.CDLL:
    """Write the generated files into ``folder``, compile them with the driver, load the library."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler")
    for name, data in files.items():
        if name.endswith((".c", ".h")):
            (folder / name).write_text(data)
    driver = folder / "harness.c"
    driver.write_text(DRIVER.format(prefix=prefix, up=prefix.upper()))
    lib = folder / f"lib{prefix}_harness.so"
    cmd = [cc, *STRICT_FLAGS, optimise, "-fPIC", "-shared", "-I", str(folder), str(driver), "-o", str(lib)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    c = ctypes.CDLL(str(lib))
    dbl, lng, ptr = ctypes.c_double, ctypes.c_long, ctypes.POINTER(ctypes.c_double)
    c.harness_replay.argtypes = [ctypes.c_int, ctypes.c_int, lng, lng, ptr, ptr]
    c.harness_init.argtypes = [ctypes.c_int, ctypes.c_int, dbl]
    c.harness_step.argtypes = [ctypes.c_int, dbl, ptr, dbl]
    c.harness_step.restype = dbl
    c.harness_scheduled_step.argtypes = [ctypes.c_int, ctypes.c_int, lng, dbl]
    c.harness_scheduled_step.restype = dbl
    c.harness_spin.argtypes = [ctypes.c_int, lng]
    c.harness_spin.restype = dbl
    for name in ("harness_state_bytes", "harness_gear_bytes", "harness_table_bytes"):
        getattr(c, name).restype = ctypes.c_size_t
    return c


def replay(lib: ctypes.CDLL, gear: int, scenario: int, start_sample: int, y: np.ndarray) -> np.ndarray:
    """The C controller's commands for the measurement sequence ``y``."""
    y = np.ascontiguousarray(y, dtype=float)
    u = np.empty_like(y)
    ptr = ctypes.POINTER(ctypes.c_double)
    rc = lib.harness_replay(gear, scenario, start_sample, y.size, y.ctypes.data_as(ptr), u.ctypes.data_as(ptr))
    if rc != 0:
        raise AssertionError(f"harness_replay({gear}, {scenario}) returned {rc}")
    return u


class CBatch:
    """The compiled controller as a strategy's EM controller (``ajcli.strategies.EmController``).

    Each case gets an instance of the C state, initialised at rest under the
    case's first ICE torque; every step feeds it from the library's own exported
    schedule of ``scenario``, counting samples from ``start_sample``.
    """

    def __init__(self, lib: ctypes.CDLL, gears: list[int], ice_torque0: np.ndarray, scenario: int,
                 start_sample: int):
        if len(gears) > 64:
            raise ValueError("the harness holds 64 instances")
        self.lib, self.scenario, self.start_sample, self.k = lib, scenario, start_sample, 0
        for slot, (gear, u0) in enumerate(zip(gears, ice_torque0)):
            if lib.harness_init(slot, gear, float(u0)) != 0:
                raise ValueError(f"gear {gear} is not in the library")
        self.cases = len(gears)

    def step(self, y_measured: np.ndarray) -> np.ndarray:
        since = self.k - self.start_sample
        self.k += 1
        return np.array([self.lib.harness_scheduled_step(slot, self.scenario, since, float(y))
                         for slot, y in enumerate(y_measured)])
