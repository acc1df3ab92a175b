"""The C99 writer: a header and a source file with the controller of every exported gear.

The generated code needs no heap, no recursion and no library (not even
<math.h>: the EM limit is a plain comparison); every loop runs to a
compile-time bound. Constants are ``static const`` arrays, one struct per gear;
the state is a struct the caller owns, so several instances can run. Numbers
are printed so that they read back bit for bit (shortest round-trip repr).
"""

from __future__ import annotations

import ctypes
import math
import re

import numpy as np

from ..errors import DesignError
from ..feedback import CompensatorDesign
from .schedule import STRATEGY
from .model import GEAR_FIELDS, ControllerExport, GearExport, design_dimensions

__all__ = ["C_KEYWORDS", "check_prefix", "c_files", "c_layout", "state_members", "gear_members",
           "table_members", "ctypes_struct", "gear_constants", "gear_layout", "comment_text",
           "string_literal"]

C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int long "
    "register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary".split())
#: Longest prefix: the longest generated external name must stay within C99's 31 significant characters.
PREFIX_MAX = 19
_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


def check_prefix(prefix: str) -> str:
    """``prefix`` if it can start every generated C name, else a :class:`DesignError` saying why."""
    if not _IDENTIFIER.match(prefix) or prefix in C_KEYWORDS or len(prefix) > PREFIX_MAX:
        raise DesignError(f"--prefix {prefix!r} is not usable as a C identifier prefix: letters, digits and "
                          f"underscores, starting with a letter, at most {PREFIX_MAX} characters, not a C keyword")
    return prefix


# ---------------------------------------------------------------------------- struct layouts
# One list per struct: (kind, name, shape, comment); kind is "int", "long", "real" or "pointer".
# The C declarations and the ctypes mirrors used for the byte counts both come from these.

def state_members(dims: dict[str, int]) -> list[tuple[str, str, tuple[int, ...], str]]:
    return [("int", "gear_index", (), "into the constant tables; set by init"),
            ("int", "ice_head", (), "newest entry of ice_history"),
            ("int", "em_head", (), "newest entry of em_history"),
            ("real", "xi", (4,), "observer: model state at t_k - tau_ms"),
            ("real", "window", (4,), "effect at t_k + tau_act of the inputs already applied"),
            ("real", "ice_history", (dims["ice_history"],), "ICE torques applied (ring buffer, N m)"),
            ("real", "em_history", (dims["em_history"],), "EM commands (ring buffer, N m)")]


def c_layout(design: CompensatorDesign) -> dict[str, int]:
    """The sizes of one design's C code: :func:`~ajcli.export.model.design_dimensions` and what it can drop.

    ``plan_used``: plan entries with an effect (the last column of the plan
    matrix is zero when tau_act is whole samples); ``ice_split``, ``em_split``:
    whether a dead time has a fractional part, i.e. the "before" columns are
    not zero. Dropped terms are exact zeros, so the results do not change.
    """
    dims = design_dimensions(design)
    plan = dims["plan_length"]
    dims["plan_used"] = plan - 1 if plan > 1 and not np.any(design.plan_matrix[..., -1]) else plan
    dims["ice_split"] = int(np.any(design.ice_before))
    dims["em_split"] = int(np.any(design.em_before))
    return dims


def gear_members(dims: dict[str, int]) -> list[tuple[str, str, tuple[int, ...], str]]:
    shapes = {"ad": (4, 4), "e_horizon": (4, 4), "plan_matrix": (4, dims["plan_used"]), "gain": ()}
    names = ["ad", "c", "observer_gain", "e_horizon", "plan_matrix", "ice_step", "em_step"]
    names += ["ice_before"] * dims["ice_split"] + ["ice_after"] + ["em_before"] * dims["em_split"] + ["em_after"]
    names += ["gain", "equilibrium"]
    doc = {f.name: f for f in GEAR_FIELDS}
    return ([("int", "gear", (), "gear number")]
            + [("real", n, shapes.get(n, (4,)), f"{doc[n].unit}: {doc[n].meaning}") for n in names]
            + [("real", "window_per_ice_torque", (4,), "state/N m: the window term at rest per N m of ICE torque "
                                                         "(rows of history_ice summed)")])


def gear_constants(g: GearExport, name: str) -> np.ndarray:
    """The values of the gear struct's member ``name``."""
    if name == "window_per_ice_torque":
        return g.design.history_ice.sum(axis=1)
    if name == "plan_matrix":
        return g.design.plan_matrix[:, :gear_layout(g)["plan_used"]]
    return g.array(name)


def gear_layout(g: GearExport) -> dict[str, int]:
    return c_layout(g.design)


def table_members() -> list[tuple[str, str, tuple[int, ...], str]]:
    return [("pointer", "ice_torque", (), "N m"), ("pointer", "reference", (), "rad/s at t_k + tau_act"),
            ("long", "length", (), ""), ("real", "ice_torque_before", (), ""),
            ("real", "reference_before", (), "")]


def ctypes_struct(members, precision: str) -> type[ctypes.Structure]:
    """A ctypes struct laid out as the generated C one (this machine's ABI)."""
    real = ctypes.c_double if precision == "double" else ctypes.c_float
    kinds = {"int": ctypes.c_int, "long": ctypes.c_long, "real": real, "pointer": ctypes.POINTER(real)}
    fields = []
    for kind, name, shape, _ in members:
        t = kinds[kind]
        for n in reversed(shape):
            t = t * n
        fields.append((name, t))
    return type("Mirror", (ctypes.Structure,), {"_fields_": fields})


# ---------------------------------------------------------------------------- formatting

def _number(value: float, precision: str) -> str:
    """A C literal that reads back as exactly ``value`` (rounded to float in single precision)."""
    if precision == "single":
        v = np.float32(value)
        if not np.isfinite(v):
            raise DesignError(f"{value!r} does not fit a single-precision float")
        text = str(v)
        suffix = "f"
    else:
        v = float(value)
        if not math.isfinite(v):
            raise DesignError(f"{value!r} is not a finite number")
        text, suffix = repr(v), ""
    if not any(ch in text for ch in ".e"):
        text += ".0"
    return text + suffix


def _initializer(values: np.ndarray, precision: str, indent: str, per_line: int = 4) -> str:
    """A brace initializer of a 0-, 1- or 2-d array."""
    values = np.asarray(values, dtype=float)
    if values.ndim == 0:
        return _number(values, precision)
    if values.ndim == 2:
        rows = [_initializer(r, precision, indent + "    ", per_line) for r in values]
        return "{\n" + "".join(f"{indent}    {r},\n" for r in rows) + indent + "}"
    items = [_number(v, precision) for v in values]
    if len(items) <= per_line:
        return "{" + ", ".join(items) + "}"
    lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n" + ",\n".join(f"{indent}    {line}" for line in lines) + "\n" + indent + "}"


def comment_text(text: str) -> str:
    """``text`` made safe inside a C block comment: printable ASCII, no comment end, no trigraph."""
    out = []
    for ch in text:
        if ch == "\n" or ch == "\t" or ch == "\r":
            out.append(" ")
        elif " " <= ch <= "~":
            out.append(ch)
        else:
            out.append(f"\\u{ord(ch):04x}" if ord(ch) < 0x10000 else f"\\U{ord(ch):08x}")
    return "".join(out).replace("*/", "* /").replace("??", "?\\?")


def string_literal(text: str) -> str:
    """``text`` as a C string literal (UTF-8 bytes; non-ASCII and specials as octal escapes)."""
    out = []
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 0x20 <= byte < 0x7f:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _declare(members, prefix: str, indent: str = "    ") -> str:
    names = {"int": "int", "long": "long", "real": f"{prefix}_real", "pointer": f"const {prefix}_real *"}
    lines = []
    for kind, name, shape, comment in members:
        dims = "".join(f"[{n}]" for n in shape)
        typ = names[kind]
        sep = "" if typ.endswith("*") else " "
        note = f" /* {comment} */" if comment else ""
        lines.append(f"{indent}{typ}{sep}{name}{dims};{note}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- files

def _header_comment(exp: ControllerExport, precision: str, file_role: str) -> str:
    gears = " ".join(str(g.gear) for g in exp.gears)
    lines = [f"{file_role}: dead-time compensated anti-jerk EM feedback, generated by ajcli {exp.ajcli_version}.",
             "Do not edit: regenerate with `ajcli export` from the vehicle file below.",
             "",
             f"vehicle: {exp.vehicle_name}",
             f"vehicle file: {exp.vehicle_file}",
             f"vehicle file SHA-256: {exp.vehicle_sha256}",
             f"gears: {gears}",
             f"scenarios: {', '.join(exp.scenario_names)}",
             f"strategy: {STRATEGY} (the registry entry whose EM controller this is)",
             f"precision: {precision}",
             "design parameters:"]
    lines += [f"  {name} = {value}" for name, value in exp.parameters()]
    for g in exp.gears:
        poles = ", ".join(f"{z.real:.6g}{z.imag:+.6g}i" for z in g.observer_poles)
        lines.append(f"  gear {g.gear}: observer poles (z) {poles}")
    body = "".join(f" * {comment_text(line)}".rstrip() + "\n" for line in lines)
    return "/*\n" + body + " */\n"


def _layout(exp: ControllerExport) -> dict[str, int]:
    """The C layout shared by every gear (one ECU, so one layout)."""
    layouts = [gear_layout(g) for g in exp.gears]
    if any(lay != layouts[0] for lay in layouts):
        raise DesignError("the exported gears do not share one controller layout")
    return layouts[0]


def _header(exp: ControllerExport, prefix: str, precision: str) -> str:
    dims = _layout(exp)
    up = prefix.upper()
    real = "double" if precision == "double" else "float"
    return f"""{_header_comment(exp, precision, prefix + ".h")}
#ifndef {up}_H
#define {up}_H

#ifdef __cplusplus
extern "C" {{
#endif

typedef {real} {prefix}_real;

#define {up}_GEAR_COUNT {len(exp.gears)}
#define {up}_SCENARIO_COUNT {len(exp.scenario_names)}
/* ICE torques per step: the one applied now and the planned ones of the next samples */
#define {up}_PLAN_LENGTH {dims["plan_length"]}
#define {up}_ICE_HISTORY {dims["ice_history"]}
#define {up}_EM_HISTORY {dims["em_history"]}
/* the task's period (s) */
#define {up}_SAMPLE_TIME {exp.ecu.sample_time!r}

/* One controller instance; owned by the caller, set up by {prefix}_init. */
typedef struct {{
{_declare(state_members(dims), prefix)}
}} {prefix}_state;

/* Start at rest with no ICE torque. Returns 0, or -1 (state untouched) if the gear was not exported. */
int {prefix}_init({prefix}_state *state, int gear);

/* Start at rest under a constant ICE torque (N m), no EM torque. Returns 0 or -1 as {prefix}_init. */
int {prefix}_init_steady({prefix}_state *state, int gear, {prefix}_real ice_torque);

/*
 * One ECU task, every {up}_SAMPLE_TIME: the EM torque command (N m) from
 *   y_measured  the measured y = omega_EM / i_g - omega_wheel (rad/s) as received,
 *               i.e. taken tau_ms ago;
 *   ice_plan    the ICE torque applied now (index 0) and planned for the next
 *               {up}_PLAN_LENGTH - 1 samples (N m);
 *   reference   the feedforward's y at tau_act from now (rad/s).
 * The command is meant to act tau_act from now.
 */
{prefix}_real {prefix}_step({prefix}_state *state, {prefix}_real y_measured,
    const {prefix}_real ice_plan[{up}_PLAN_LENGTH], {prefix}_real reference);

/*
 * The exported feedforward of a scenario: the ICE plan and reference of the
 * sample samples_since_start after the load change started (negative: before
 * it). Returns 0, or -1 for an unknown gear or scenario.
 */
int {prefix}_schedule(int gear, int scenario, long samples_since_start,
    {prefix}_real ice_plan[{up}_PLAN_LENGTH], {prefix}_real *reference);

/* Scenario names, in the order of the scenario argument. */
extern const char *const {prefix}_scenario_names[{up}_SCENARIO_COUNT];

#ifdef __cplusplus
}}
#endif

#endif
"""


def _gear_initializer(g: GearExport, dims: dict[str, int], precision: str) -> str:
    parts = []
    for kind, name, _, _ in gear_members(dims):
        value = str(g.gear) if kind == "int" else _initializer(gear_constants(g, name), precision, "        ")
        parts.append(f"        /* {name} */ {value}")
    return "    {\n" + ",\n".join(parts) + "\n    }"


def _tables(exp: ControllerExport, prefix: str, precision: str) -> str:
    out, rows = [], []
    for gi, g in enumerate(exp.gears):
        row = []
        for si, s in enumerate(g.scenarios):
            for name, values in (("ice", s.ice_torque), ("ref", s.reference)):
                out.append(f"/* gear {g.gear}, {comment_text(s.name)}: "
                           + ("ICE torque (N m)" if name == "ice" else "reference (rad/s)")
                           + f", sample {s.start_sample} of the scenario on */\n"
                           f"static const {prefix}_real {prefix}_{name}_{gi}_{si}[{values.size}] = "
                           f"{_initializer(values, precision, '')};\n")
            row.append(f"{{{prefix}_ice_{gi}_{si}, {prefix}_ref_{gi}_{si}, {s.ice_torque.size}L, "
                       f"{_number(s.ice_torque_before, precision)}, {_number(s.reference_before, precision)}}}")
        rows.append("    {" + ", ".join(row) + "}")
    return ("\n".join(out) + f"\nstatic const {prefix}_table {prefix}_tables[{prefix.upper()}_GEAR_COUNT]"
            f"[{prefix.upper()}_SCENARIO_COUNT] = {{\n" + ",\n".join(rows) + "\n};\n")


def _source(exp: ControllerExport, prefix: str, precision: str) -> str:
    dims = _layout(exp)
    for g in exp.gears:
        if any(len(s.ice_torque) != len(s.reference) for s in g.scenarios):
            raise DesignError("scenario tables of unequal length")
    up = prefix.upper()
    r = f"{prefix}_real"
    limit = exp.controller.em_torque_limit
    clip = "" if limit is None else (
        f"    if (u > {_number(limit, precision)}) {{\n        u = {_number(limit, precision)};\n"
        f"    }} else if (u < {_number(-limit, precision)}) {{\n        u = {_number(-limit, precision)};\n    }}\n")
    gears = ",\n".join(_gear_initializer(g, dims, precision) for g in exp.gears)
    delayed, delayed_names = _delayed_inputs(prefix, dims)
    plan_note = ("" if dims["plan_used"] == dims["plan_length"] else
                 "        /* the last planned torque acts only after t_k + tau_act (tau_act is whole samples) */\n")
    names = ", ".join(string_literal(n) for n in exp.scenario_names)
    zero = _number(0.0, precision)
    return f"""{_header_comment(exp, precision, prefix + ".c")}
#include "{prefix}.h"

/* The constants of one gear (names, shapes and units: the JSON export's "fields"). */
typedef struct {{
{_declare(gear_members(dims), prefix)}
}} {prefix}_gear_data;

typedef struct {{
{_declare(table_members(), prefix)}
}} {prefix}_table;

static const {prefix}_gear_data {prefix}_gears[{up}_GEAR_COUNT] = {{
{gears}
}};

{_tables(exp, prefix, precision)}
const char *const {prefix}_scenario_names[{up}_SCENARIO_COUNT] = {{{names}}};

/* whole samples of tau_ms and of tau_ms + tau_act */
#define {up}_ICE_N {dims["ice_n"]}
#define {up}_EM_N {dims["em_n"]}

static int {prefix}_gear_index(int gear)
{{
    int i;
    for (i = 0; i < {up}_GEAR_COUNT; ++i) {{
        if ({prefix}_gears[i].gear == gear) {{
            return i;
        }}
    }}
    return -1;
}}

/* entry i (0 = newest) of a ring buffer whose newest entry is at head */
static int {prefix}_ring(int head, int i, int length)
{{
    int k = head + i;
    return k >= length ? k - length : k;
}}

int {prefix}_init_steady({prefix}_state *state, int gear, {r} ice_torque)
{{
    const {prefix}_gear_data *d;
    int i, j, index = {prefix}_gear_index(gear);
    if (index < 0) {{
        return -1;
    }}
    d = &{prefix}_gears[index];
    state->gear_index = index;
    state->ice_head = 0;
    state->em_head = 0;
    for (j = 0; j < {up}_ICE_HISTORY; ++j) {{
        state->ice_history[j] = ice_torque;
    }}
    for (j = 0; j < {up}_EM_HISTORY; ++j) {{
        state->em_history[j] = {zero};
    }}
    for (i = 0; i < 4; ++i) {{
        state->xi[i] = ice_torque * d->equilibrium[i];
        state->window[i] = ice_torque * d->window_per_ice_torque[i];
    }}
    return 0;
}}

int {prefix}_init({prefix}_state *state, int gear)
{{
    return {prefix}_init_steady(state, gear, {zero});
}}

{r} {prefix}_step({prefix}_state *state, {r} y_measured, const {r} ice_plan[{up}_PLAN_LENGTH], {r} reference)
{{
    const {prefix}_gear_data *d;
    {r} x_pred[4], g[4], xi_next[4], window_next[4];
    {r} y_pred = {zero}, y_observed = {zero}, u, innovation, {delayed_names};
    int i, j;
    if (state->gear_index < 0 || state->gear_index >= {up}_GEAR_COUNT) {{
        return {zero};
    }}
    d = &{prefix}_gears[state->gear_index];
    /* predicted state at t_k + tau_act: free response, inputs already applied, planned ICE torque */
    for (i = 0; i < 4; ++i) {{
        {r} free_response = {zero}, planned = {zero};
        for (j = 0; j < 4; ++j) {{
            free_response += d->e_horizon[i][j] * state->xi[j];
        }}
{plan_note}        for (j = 0; j < {dims["plan_used"]}; ++j) {{
            planned += d->plan_matrix[i][j] * ice_plan[j];
        }}
        x_pred[i] = (free_response + state->window[i]) + planned;
    }}
    for (i = 0; i < 4; ++i) {{
        y_pred += x_pred[i] * d->c[i];
    }}
    /* P law on the predicted output, clipped to the EM limit */
    u = d->gain * (reference - y_pred);
{clip}    /* the inputs that acted on the plant over the last measurement interval */
    state->ice_head = state->ice_head == 0 ? {up}_ICE_HISTORY - 1 : state->ice_head - 1;
    state->ice_history[state->ice_head] = ice_plan[0];
    state->em_head = state->em_head == 0 ? {up}_EM_HISTORY - 1 : state->em_head - 1;
    state->em_history[state->em_head] = u;
{delayed}
    /* observer of the delayed state */
    for (i = 0; i < 4; ++i) {{
        y_observed += state->xi[i] * d->c[i];
    }}
    innovation = y_measured - y_observed;
    for (i = 0; i < 4; ++i) {{
        {r} free_xi = {zero}, free_window = {zero}, seen = {zero};
        for (j = 0; j < 4; ++j) {{
            free_xi += d->ad[i][j] * state->xi[j];
            free_window += d->ad[i][j] * state->window[j];
            seen += d->e_horizon[i][j] * g[j];
        }}
        xi_next[i] = (free_xi + g[i]) + innovation * d->observer_gain[i];
        /* running window term: this sample's inputs enter, the measured interval's leave */
        window_next[i] = ((free_window + ice_plan[0] * d->ice_step[i]) + u * d->em_step[i]) - seen;
    }}
    for (i = 0; i < 4; ++i) {{
        state->xi[i] = xi_next[i];
        state->window[i] = window_next[i];
    }}
    return u;
}}

int {prefix}_schedule(int gear, int scenario, long samples_since_start, {r} ice_plan[{up}_PLAN_LENGTH],
    {r} *reference)
{{
    const {prefix}_table *t;
    long k, last;
    int p, index = {prefix}_gear_index(gear);
    if (index < 0 || scenario < 0 || scenario >= {up}_SCENARIO_COUNT) {{
        return -1;
    }}
    t = &{prefix}_tables[index][scenario];
    if (samples_since_start < 0) {{
        for (p = 0; p < {up}_PLAN_LENGTH; ++p) {{
            ice_plan[p] = t->ice_torque_before;
        }}
        *reference = t->reference_before;
        return 0;
    }}
    last = t->length - 1;
    k = samples_since_start < last ? samples_since_start : last;
    for (p = 0; p < {up}_PLAN_LENGTH; ++p) {{
        ice_plan[p] = t->ice_torque[k + p < last ? k + p : last];
    }}
    *reference = t->reference[k];
    return 0;
}}
"""


def _delayed_inputs(prefix: str, dims: dict[str, int]) -> tuple[str, str]:
    """The step's code for g, the inputs of the measured interval, and its variables.

    A "before" term exists only for a fractional dead time; without it the sum
    is the same number (the dropped product is an exact zero).
    """
    up = prefix.upper()
    lines, names, terms = [], [], []
    for kind, history, split in (("ice", "ice_history", dims["ice_split"]), ("em", "em_history", dims["em_split"])):
        parts = (("old", " + 1", "before"),) * split + (("new", "", "after"),)
        for age, offset, column in parts:
            names.append(f"{kind}_{age}")
            lines.append(f"    {kind}_{age} = state->{history}[{prefix}_ring(state->{kind}_head, "
                         f"{up}_{kind.upper()}_N{offset}, {up}_{history.upper()})];")
            terms.append(f"{kind}_{age} * d->{kind}_{column}[i]")
    body = "\n".join(lines) + (f"\n    for (i = 0; i < 4; ++i) {{\n        g[i] = " + " + ".join(terms)
                                + ";\n    }")
    return body, ", ".join(names)


def c_files(exp: ControllerExport, prefix: str, precision: str) -> dict[str, str]:
    """``{PREFIX.h: text, PREFIX.c: text}`` for ``exp``."""
    check_prefix(prefix)
    return {f"{prefix}.h": _header(exp, prefix, precision), f"{prefix}.c": _source(exp, prefix, precision)}
