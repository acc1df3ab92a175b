"""The time loop of the load-change simulation, compiled (numba): ECU, ETD2 sub-steps, plant laws.

This is the loop of :func:`ajcli.simulation.simulate` with the same operations in the same order,
for a *group* of cases that share a gear and a sub-step schedule (so they share
the matrix exponentials). The cases of a group are the lanes of every inner
loop (``array[..., lane]``), which the compiler turns into SIMD instructions
(AVX2 ``ymm`` arithmetic in the generated code; the 15-term sums of e^{Ah} x are
unrolled and kept in registers). The products with h phi1, h phi2 skip the speed
rows on which the explicit forces are exactly zero, and the coupling laws take
their parameters as scalars fetched outside the loops over lanes. Every sum keeps
the order of terms it had before them. The one liberty the compiler is given is to
contract a product and a sum into one fused multiply-add (``fastmath={"contract"}``:
no reassociation, no approximations; measured 8-10 % faster per case), so the
results differ from numpy's in the last bits (tested to 1e-9 against the numpy loop).
The loop works on borrowed views of its arrays (``_borrowed``: no reference
counts; the atomic increments of numba's views and inlined helpers' array
arguments had been 35-40 % of the SUV's time). The traces, the command and measurement
histories and the inputs read by sample (ICE torque, reference) are laid out (samples,
lanes): an ECU sample reads and writes one row of every lane, where the (lanes, samples)
layout put each lane's value in a row of its own (with 64 lanes, 64 rows 16 KB apart per
array and sample); about 6 % less CPU per Monte Carlo task of the sedan, the same on the
sweeps' groups. The traces are turned into a row per lane after the loop (``_transpose``, in
blocks that stay in the L1 cache: numpy's copies of the transposed views cost a Monte Carlo
task more than the transposition saved). Compiled once per install:
``cache=True`` keeps the machine code next to this file, or in numba's user-wide cache (or ``NUMBA_CACHE_DIR``) where that is not
writable.

Everything a case needs arrives as plain arrays (:class:`GroupInputs`): the
propagators, the chain's parameters, the coupling laws, the road load, the ICE
torques and each case's EM controller in the *tapped linear form*

    u[k]   = clip(G (rho[k] - (C q[k] + Dy y_meas[k])), -limit, limit)
    q[k+1] = A q[k] + By y_meas[k] + Bu u[k]
             + sum_i U_i u[k - lag_i] + sum_j I_j u_ice[k - lag_j]

with ``u[j < 0] = 0`` and ``u_ice[j < 0] = u_ice[0]``. P feedback (no state,
Dy = 1, rho = r), the dead-time compensated feedback (observer and running
window, 8 states, taps on its own command history and the ICE torque) and no EM
torque (G = 0) are of this form (:class:`TappedController`).

Per-lane plants. The lanes of a group may each have their own plant (the Monte
Carlo samples of robust.py, simulation.simulate_plants): their own matrix
exponentials for their own sub-step lengths, inertias, ratios, stiffness,
damping, total ratio, EM torque limit, coupling-law values and road load, laid
out with the lanes innermost ((steps, 3, 15, 15, lanes) etc.) so that the lane
loops stay vectorised; measured against a plant index with contiguous lane
segments sharing matrices, the e^{Ah} x product costs 40-47 ns per lane at 8-128
lanes against 160 ns for segments of 2 lanes (a sample's cases of one gear), and
30 ns when every lane shares one matrix. Whether the plant is shared or per lane
is in the arrays' types (``_lane``, ``_exp_times``, ``_add_times``), so numba
compiles one loop per layout and the shared one, which a sweep runs, is the
loop it was. A lane's arithmetic is the same in both layouts, so its results are
bit for bit those of its plant run alone. What a group's lanes must share: the
number of sub-steps and samples, the sample times, the EM's place in the chain,
the controller's state count, the coupling with the recorded lash (or none), and
the law structure: which couplings are nonlinear, have a table, a lash and
friction (the laws branch on it outside the lane loops; a group that mixes them
is a ValueError). Tables may have different lengths per lane (zero-padded to the
longest, ``table_size`` per lane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic, overload

from .gap_kernel import GapForm, add_observer, ecu_terms, kernel_args
from .jit import KERNEL_COMPILE

__all__ = ["TappedController", "ChainLaws", "GroupInputs", "GroupOutputs", "run_group", "load_compiled", "U_TAPS",
           "ICE_TAPS",
           "ENERGY_TERMS", "EVENT_CAPACITY"]

N_TWIST, N_STATE = 7, 15
#: Taps of the tapped linear form on the controller's own commands and on the ICE torque.
U_TAPS, ICE_TAPS = 2, 3
#: How every function of the kernel is compiled (jit.py; the module docstring says why).
_COMPILE = KERNEL_COMPILE
_OVERLOAD = {k: v for k, v in _COMPILE.items() if k != "cache"}     # the layout helpers compile into their callers
#: Energy balance terms accumulated per case (J), in this order.
ENERGY_TERMS = ("work_ice", "work_em", "damping", "road", "friction")
#: Lash contact events each lane holds at first; a lane with more makes :func:`run_group` run
#: the group again with room for the most any lane recorded (the count is kept past the end).
EVENT_CAPACITY = 64


@dataclass(frozen=True)
class TappedController:
    """EM controllers of some cases in the tapped linear form (module docstring); leading axis = case.

    ``gain``, ``dy``, ``limit`` (n,); ``reference`` rho (n, samples); ``a`` (n, q, q);
    ``by``, ``bu``, ``c``, ``q0`` (n, q); ``u_lags`` (n, U_TAPS) and ``u_taps``
    (n, U_TAPS, q); ``ice_lags`` (n, ICE_TAPS) and ``ice_taps`` (n, ICE_TAPS, q).
    Unused taps are zero. ``own_states`` (n,): each case's own number of states, where the
    batch pads some (:meth:`concatenate`); None: every case has :attr:`states`. The kernel
    skips the state work of the lanes without states that follow the last lane with states
    (callers put them last), so a stateless case's arithmetic does not depend on the states
    of its neighbours' controllers.
    """

    gain: np.ndarray
    reference: np.ndarray
    dy: np.ndarray
    limit: np.ndarray
    a: np.ndarray
    by: np.ndarray
    bu: np.ndarray
    c: np.ndarray
    q0: np.ndarray
    u_lags: np.ndarray
    u_taps: np.ndarray
    ice_lags: np.ndarray
    ice_taps: np.ndarray
    #: lash_aware's switched terms on some cases (gap_kernel.py), None: none.
    gap: GapForm | None = None
    own_states: np.ndarray | None = None

    @property
    def size(self) -> int:
        return self.gain.shape[0]

    @property
    def states(self) -> int:
        return self.a.shape[-1]

    @property
    def case_states(self) -> np.ndarray:
        """Each case's own number of states (:attr:`own_states`, or :attr:`states` for all)."""
        return np.full(self.size, self.states, np.int64) if self.own_states is None else self.own_states

    @classmethod
    def static(cls, gain: np.ndarray, reference: np.ndarray, dy: float = 1.0) -> TappedController:
        """``u = G (rho[k] - dy y_meas)`` without state or limit: P feedback; G = 0: no EM torque."""
        gain = np.asarray(gain, dtype=float)
        n = gain.shape[0]
        return cls(gain, np.asarray(reference, dtype=float), np.full(n, float(dy)), np.full(n, np.inf),
                   np.zeros((n, 0, 0)), np.zeros((n, 0)), np.zeros((n, 0)), np.zeros((n, 0)), np.zeros((n, 0)),
                   np.zeros((n, U_TAPS), np.int64), np.zeros((n, U_TAPS, 0)),
                   np.zeros((n, ICE_TAPS), np.int64), np.zeros((n, ICE_TAPS, 0)), own_states=np.zeros(n, np.int64))

    @staticmethod
    def concatenate(parts: list[TappedController]) -> TappedController:
        """The controllers of all ``parts`` in order, states zero-padded to the largest."""
        q = max(p.states for p in parts)
        padded = {"a": (1, 2), "by": (1,), "bu": (1,), "c": (1,), "q0": (1,), "u_taps": (2,), "ice_taps": (2,)}
        ends = np.cumsum([p.size for p in parts])
        fields = {}
        if any(p.gap is not None for p in parts):
            samples = parts[0].reference.shape[1]
            fields["gap"] = GapForm.concatenate([p.gap or GapForm.absent(p.size, samples) for p in parts])
        if any(p.own_states is not None or p.states != q for p in parts):
            fields["own_states"] = np.concatenate([p.case_states for p in parts])
        for name in TappedController.__dataclass_fields__:
            if name in ("gap", "own_states"):
                continue
            arrays = [getattr(p, name) for p in parts]
            if all(arr.shape[1:] == arrays[0].shape[1:] for arr in arrays):    # nothing to pad
                fields[name] = np.concatenate(arrays)
                continue
            shape = list(arrays[0].shape)
            shape[0] = int(ends[-1])
            for ax in padded.get(name, ()):
                shape[ax] = q
            # one zero-filled array, each part copied into its corner (np.pad per part cost more
            # than the copy); the other axes must agree, as np.concatenate requires
            out = np.zeros(shape, dtype=np.result_type(*arrays))
            for arr, stop in zip(arrays, ends):
                if any(arr.shape[ax] != shape[ax] for ax in range(1, arr.ndim) if ax not in padded.get(name, ())):
                    raise ValueError(f"TappedController.concatenate: {name} of shape {arr.shape} does not fit {shape}")
                out[(slice(stop - arr.shape[0], stop),) + tuple(slice(0, n) for n in arr.shape[1:])] = arr
            fields[name] = out
        return TappedController(**fields)

    def take(self, rows: np.ndarray) -> TappedController:
        """The controllers of cases ``rows``."""
        return TappedController(**{f: getattr(self, f)[rows] for f in self.__dataclass_fields__
                                   if f not in ("gap", "own_states")},
                                gap=None if self.gap is None else self.gap.take(rows),
                                own_states=None if self.own_states is None else self.own_states[rows])


@dataclass(frozen=True)
class ChainLaws:
    """The coupling laws and the road load of a vehicle as arrays (couplings.py, driveline.py).

    Per coupling (7): ``nonlinear`` (the law differs from the nominal spring-damper),
    ``law_stiffness``, ``law_damping``, ``table_size`` (0: the spring is
    ``law_stiffness * e``), ``table_twist``/``table_torque`` (7, longest table),
    ``hysteresis`` (0: none), ``stick_stiffness``, ``half_lash`` and ``rounding``
    (width of the rounded corners; lash 0: none). ``road`` = [rolling coefficient
    m g f_r cos(grade), climbing m g sin(grade), drag rho/2 c_w A, standstill speed,
    wheel radius].

    Per-lane laws (a group of several plants, :class:`GroupInputs`): every field
    with a leading lane axis, tables (lanes, 7, longest table) zero-padded; use
    :meth:`stack`.
    """

    nonlinear: np.ndarray
    law_stiffness: np.ndarray
    law_damping: np.ndarray
    table_size: np.ndarray
    table_twist: np.ndarray
    table_torque: np.ndarray
    hysteresis: np.ndarray
    stick_stiffness: np.ndarray
    half_lash: np.ndarray
    rounding: np.ndarray
    road: np.ndarray

    @property
    def per_lane(self) -> bool:
        return self.road.ndim == 2

    def take(self, lanes: np.ndarray) -> ChainLaws:
        """The per-lane laws of ``lanes`` (indices into the lane axis, repeats allowed)."""
        return ChainLaws(**{f: getattr(self, f)[lanes] for f in self.__dataclass_fields__})

    @staticmethod
    def stack(laws: list[ChainLaws]) -> ChainLaws:
        """One lane per entry of ``laws`` (each of one plant), tables zero-padded to the longest."""
        knots = max(law.table_twist.shape[-1] for law in laws)

        def table(name):
            out = np.zeros((len(laws), N_TWIST, knots))
            for i, law in enumerate(laws):
                value = getattr(law, name)
                out[i, :, :value.shape[-1]] = value
            return out

        fields = {f: np.stack([getattr(law, f) for law in laws]) for f in ChainLaws.__dataclass_fields__
                  if f not in ("table_twist", "table_torque")}
        return ChainLaws(**fields, table_twist=table("table_twist"), table_torque=table("table_torque"))


@dataclass(frozen=True)
class GroupInputs:
    """Everything :func:`run_group` reads for one group of cases (lanes = cases of the group).

    The plant: ``propagators`` (steps, 3, 15, 15): e^{A h}, h phi1(A h), h phi2(A h)
    of each sub-step, ``step_lengths`` (steps,) their h; chain parameters
    ``inertias`` (8), ``ratios``, ``stiffness``, ``damping`` (7), ``total_ratio``,
    ``em_limit``, and ``laws``, shared by every lane (the cases of one gear and
    sub-step schedule of one vehicle). Or each lane its own plant: the same fields
    with a leading lane axis ((lanes, steps, 3, 15, 15), (lanes, steps), (lanes, 8),
    (lanes,), a per-lane :class:`ChainLaws`), with the same number of sub-steps and
    the same law structure (module docstring, "Per-lane plants").

    Per case: ``after_switch``/``record`` (lanes, steps); ``n_ms``, ``n_act`` whole
    samples of the dead times and ``fractional_act`` whether tau_act has a fraction;
    ``u_ice`` (lanes, samples); ``x0`` (lanes, 15); ``em_index`` is common.

    The lash's contact events (reversal.LashRecorder) are recorded on coupling
    ``lash_coupling`` (-1: none), with each lane's own sub-step lengths
    ``lane_steps`` and their starts ``step_starts`` after t_k (lanes, steps), and
    ``sample_times`` t_k (samples).
    """

    propagators: np.ndarray
    step_lengths: np.ndarray
    after_switch: np.ndarray
    record: np.ndarray
    n_ms: np.ndarray
    n_act: np.ndarray
    fractional_act: np.ndarray
    inertias: np.ndarray
    ratios: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    total_ratio: float | np.ndarray
    em_index: int
    u_ice: np.ndarray
    x0: np.ndarray
    em_limit: float | np.ndarray
    laws: ChainLaws
    controller: TappedController
    lash_coupling: int = -1
    sample_times: np.ndarray | None = None
    lane_steps: np.ndarray | None = None
    step_starts: np.ndarray | None = None

    @property
    def per_lane(self) -> bool:
        """Whether each lane has its own plant (propagators with a lane axis)."""
        return self.propagators.ndim == 5


@dataclass(frozen=True)
class GroupOutputs:
    """Per lane: traces (lanes, samples) and the final state, friction and energy terms.

    With a lash: its coupling's twist and torque per sample, and the contact events
    ``event_time``, ``event_speed``, ``event_made`` (lanes, capacity), of which the
    first ``event_count`` of each lane are filled.
    """

    acceleration: np.ndarray
    y: np.ndarray
    u_em: np.ndarray
    y_measured: np.ndarray
    em_command: np.ndarray
    x: np.ndarray
    friction: np.ndarray
    energy: np.ndarray | None
    lash_twist: np.ndarray | None = None
    lash_torque: np.ndarray | None = None
    event_time: np.ndarray | None = None
    event_speed: np.ndarray | None = None
    event_made: np.ndarray | None = None
    event_count: np.ndarray | None = None


def run_group(g: GroupInputs, track_energy: bool = False, event_capacity: int | None = None) -> GroupOutputs:
    """Simulate one group of cases (see :class:`GroupInputs`).

    ``event_capacity``: lash contact events per lane to make room for (default
    EVENT_CAPACITY). If a lane records more, the group runs again with room for
    them all, so no event is ever dropped.
    """
    capacity = EVENT_CAPACITY if event_capacity is None else int(event_capacity)
    while True:
        result = _run_group_once(g, track_energy, max(capacity, 1))
        if result.event_count is None or int(result.event_count.max(initial=0)) <= capacity:
            return result
        capacity = int(result.event_count.max())


def load_compiled(per_lane: bool = True) -> None:
    """Load the kernel's machine code for both plant layouts (shared: a sweep's and a design's scenarios;
    per lane: the Monte Carlo samples; ``per_lane=False``: the shared one only) and the traces'
    transposition, from numba's cache, by running a group of one lane over two samples in each
    (microseconds): the same argument types as every simulation's calls.

    Loading one layout of the loop costs about 0.03 s of CPU (numba parses the cached LLVM bitcode that goes
    with the machine code); a process that forks workers calls this first, and each worker inherits them.
    """
    z = np.zeros
    laws = ChainLaws(z(N_TWIST, bool), z(N_TWIST), z(N_TWIST), z(N_TWIST, np.int64), z((N_TWIST, 2)),
                     z((N_TWIST, 2)), z(N_TWIST), z(N_TWIST), z(N_TWIST), np.ones(N_TWIST), np.array([0, 0, 0, 1.0, 1.0]))
    shared = GroupInputs(z((1, 3, N_STATE, N_STATE)), np.array([1e-3]), np.ones((1, 1), bool), np.ones((1, 1), bool),
                         z(1, np.int64), z(1, np.int64), z(1, bool), np.ones(N_TWIST + 1), np.ones(N_TWIST),
                         np.ones(N_TWIST), np.ones(N_TWIST), 1.0, 2, z((1, 2)), z((1, N_STATE)), np.inf, laws,
                         TappedController.static(z(1), z((1, 2))))
    run_group(shared)
    if not per_lane:
        return
    per_plant = ("propagators", "step_lengths", "inertias", "ratios", "stiffness", "damping", "total_ratio", "em_limit")
    run_group(GroupInputs(**{**{f: getattr(shared, f) for f in GroupInputs.__dataclass_fields__},
                             **{f: np.asarray(getattr(shared, f), dtype=float)[None] for f in per_plant},
                             "laws": ChainLaws.stack([laws])}))


def _plant_field(value, lanes: int, shared_ndim: int, per_lane: bool) -> np.ndarray:
    """A plant field as the kernel reads it: shared as it is (contiguous floats), per lane with the lanes
    innermost (..., lanes)."""
    a = np.asarray(value, dtype=float)
    if not per_lane:
        return np.ascontiguousarray(a.reshape(a.shape if shared_ndim else (1,)))
    if a.ndim != shared_ndim + 1 or a.shape[0] != lanes:
        raise ValueError(f"a per-lane plant field of shape {a.shape} for {lanes} lanes")
    a = a.reshape((lanes,) + (a.shape[1:] if shared_ndim else (1,)))
    return np.ascontiguousarray(a.transpose(tuple(range(1, a.ndim)) + (0,)))


def _law_arrays(laws: ChainLaws, lanes: int, per_lane: bool) -> tuple:
    """The laws in the kernel's layout: the group's structure per coupling (4, 7: nonlinear, table, lash,
    friction), the values shared (7,) or lanes innermost (7, lanes), tables (7, knots) or (7, lanes, knots).
    ValueError if the lanes' structures differ or the laws' layout is not the group's."""
    if laws.per_lane != per_lane:
        raise ValueError("per-lane laws go with per-lane propagators, shared laws with shared ones")
    flags = np.stack([np.asarray(laws.nonlinear, dtype=bool), np.asarray(laws.table_size) > 0,
                      np.asarray(laws.half_lash) > 0.0, np.asarray(laws.hysteresis) > 0.0])
    if per_lane:                     # (4, lanes, 7)
        for row, what in zip(flags, ("nonlinear couplings", "tables", "lash", "friction")):
            if (row != row[0]).any():
                raise ValueError(f"the lanes of a kernel group differ in their {what}: one group, one law structure")
        structure = np.ascontiguousarray(flags[:, 0])
        size = np.ascontiguousarray(np.asarray(laws.table_size, dtype=np.int64).T)
        twist = np.ascontiguousarray(np.swapaxes(laws.table_twist, 0, 1), dtype=float)
        torque = np.ascontiguousarray(np.swapaxes(laws.table_torque, 0, 1), dtype=float)
    else:
        structure, size = flags, np.ascontiguousarray(laws.table_size, dtype=np.int64)
        twist, torque = np.ascontiguousarray(laws.table_twist, float), np.ascontiguousarray(laws.table_torque, float)
    values = (laws.law_stiffness, laws.law_damping, size, twist, torque, laws.hysteresis, laws.stick_stiffness,
              laws.half_lash, laws.rounding, laws.road)
    return (structure,) + tuple(v if v is size or v is twist or v is torque else _plant_field(v, lanes, 1, per_lane)
                                for v in values)


def _run_group_once(g: GroupInputs, track_energy: bool, capacity: int) -> GroupOutputs:
    lanes, samples = g.u_ice.shape
    c = g.controller
    lash = g.lash_coupling >= 0
    work = np.empty((7 if lash else 5, samples, lanes))    # samples x lanes: a sample's values of all lanes together
    x = np.array(g.x0.T, dtype=float, order="C")      # a copy: the loop integrates x and q in place
    friction = np.zeros((N_TWIST, lanes))
    energy = np.zeros((len(ENERGY_TERMS), lanes))
    if lash:
        times, starts, widths = g.sample_times, g.step_starts, g.lane_steps
        events = np.empty((2, lanes, capacity)), np.zeros((lanes, capacity), np.bool_)
    else:
        times, starts, widths = np.zeros(samples), np.zeros((lanes, 1)), np.zeros((lanes, 1))
        events = np.empty((2, lanes, 1)), np.zeros((lanes, 1), np.bool_)
    count = np.zeros(lanes, np.int64)
    t = np.ascontiguousarray
    per = g.per_lane
    # the lanes whose controllers have states: up to the last of them (the state work skips the rest)
    with_states = np.nonzero(c.case_states > 0)[0]
    stateful = int(with_states[-1]) + 1 if with_states.size else 0

    def plant(value, shared_ndim):
        return _plant_field(value, lanes, shared_ndim, per)

    # shared: matrices (steps, 3, 15, 15) and parameters as they are; per lane: lanes innermost; the traces and
    # the inputs read per sample (ICE torque, reference) samples x lanes (the traces transposed after the loop)
    _loop(plant(g.propagators, 4), plant(g.step_lengths, 1), t(g.after_switch.T), t(g.record.T),
          g.n_ms.astype(np.int64), g.n_act.astype(np.int64), g.fractional_act.astype(np.bool_),
          plant(g.inertias, 1), plant(g.ratios, 1), plant(g.stiffness, 1), plant(g.damping, 1),
          plant(g.total_ratio, 0), int(g.em_index), *_law_arrays(g.laws, lanes, per), t(g.u_ice.T),
          plant(g.em_limit, 0),
          t(c.gain), t(c.reference.T), t(c.dy), t(c.limit), t(np.transpose(c.a, (1, 2, 0))), t(c.by.T), t(c.bu.T),
          t(c.c.T), np.array(c.q0.T, dtype=float, order="C"), t(c.u_lags.T.astype(np.int64)), t(np.transpose(c.u_taps, (1, 2, 0))),
          t(c.ice_lags.T.astype(np.int64)), t(np.transpose(c.ice_taps, (1, 2, 0))),
          x, friction, work, bool(track_energy), energy,
          int(g.lash_coupling), t(times, dtype=float), t(starts.T, dtype=float), t(widths.T, dtype=float),
          events[0], events[1], count, kernel_args(c.gap, lanes, samples), stateful)
    out = np.empty((work.shape[0], lanes, samples))       # the traces as the callers read them, a row per lane
    _transpose(work, out)
    traces = (out[0], out[1], out[2], out[3], out[4], x.T.copy(), friction.T.copy(), energy if track_energy else None)
    if not lash:
        return GroupOutputs(*traces)
    return GroupOutputs(*traces, out[5], out[6], events[0][0], events[0][1], events[1], count)


@njit(**_COMPILE)
def _transpose(work: np.ndarray, out: np.ndarray) -> None:
    """``out[i] = work[i].T`` ((n, samples, lanes) into (n, lanes, samples)), in blocks of samples that stay in
    the L1 cache (numpy's copy of the transposed view read and wrote with strides of a row)."""
    n, samples, lanes = work.shape
    for i in range(n):
        for first in range(0, samples, 64):
            last = min(first + 64, samples)
            for lane in range(lanes):
                for k in range(first, last):
                    out[i, lane, k] = work[i, k, lane]


# ------------------------------------------------------------------------------------ the laws
#: Beyond this |argument| numpy's tanh is exactly +-1 and logaddexp(0, v) exactly max(v, 0) (or e^v,
#: whose log1p is itself) in double precision: the branches below skip the transcendentals there.
_SATURATED = 40.0


# ---------------------------------------------------------------- the two plant layouts
# A group's plant is shared by every lane (the sweep: scalars and matrices broadcast to the lanes) or
# each lane's own (several plants: the same fields with the lanes innermost). The layout is in the
# arrays' types, so numba compiles one _loop per layout and neither branches on it: a row of a
# parameter (``p[k]``) is a scalar when shared, a vector over lanes when per lane, and
# ``_lane(row, lane)`` takes the lane's value of it.
def _lane(value, lane):
    """``value`` (shared: a scalar) or ``value[lane]`` (per lane: a vector over lanes)."""


def _table_row(table, lane):
    """A coupling's table: ``table`` (shared: (knots,)) or ``table[lane]`` (per lane: (lanes, knots))."""


def _exp_times(e, x, out):
    """out = e^{Ah} x; the sum over m in registers (a fixed 15 terms, unrolled), lanes vectorised."""


def _add_times(p, cols, f, out, i):
    """out[i] += sum over the active speed rows m (ascending) of p[i, 7 + m] f[m]."""


@overload(_lane)
def _lane_layout(value, lane):
    if isinstance(value, types.Array):
        return lambda value, lane: value[lane]
    return lambda value, lane: value


@overload(_table_row)
def _table_row_layout(table, lane):
    if table.ndim == 2:
        return lambda table, lane: table[lane]
    return lambda table, lane: table


@overload(_exp_times, jit_options=_OVERLOAD, inline="always")
def _exp_times_layout(e, x, out):
    if e.ndim == 2:
        def shared(e, x, out):
            for i in range(N_STATE):
                for lane in range(x.shape[1]):
                    v = 0.0
                    for m in range(N_STATE):
                        v += e[i, m] * x[m, lane]
                    out[i, lane] = v
        return shared

    def own(e, x, out):
        for i in range(N_STATE):
            for lane in range(x.shape[1]):
                v = 0.0
                for m in range(N_STATE):
                    v += e[i, m, lane] * x[m, lane]
                out[i, lane] = v
    return own


@overload(_add_times, jit_options=_OVERLOAD, inline="always")
def _add_times_layout(p, cols, f, out, i):
    if p.ndim == 2:
        def shared(p, cols, f, out, i):
            for m in cols:
                b_im = p[i, N_TWIST + m]
                for lane in range(f.shape[1]):
                    out[i, lane] += b_im * f[m, lane]
        return shared

    def own(p, cols, f, out, i):
        for m in cols:
            for lane in range(f.shape[1]):
                out[i, lane] += p[i, N_TWIST + m, lane] * f[m, lane]
    return own


# ---------------------------------------------------------------- reference counts
# numba counts the references of every array with an atomic add (NRT_incref/decref): each view taken and
# each array handed to an inlined helper in the loops adds a pair, and on the SUV those atomics were 35-40 %
# of the kernel's time (measured with perf: 80 pairs per sub-step of a group). The loop therefore works on
# borrowed views of its arrays (a null meminfo, which NRT_incref/decref skip after one test), while the
# caller's references and ``owned`` keep the memory alive.
@intrinsic
def _borrowed(typingctx, a):
    """Array ``a`` without its reference count (meminfo and parent null): valid while its owner lives."""
    def codegen(context, builder, signature, args):
        source = context.make_array(a)(context, builder, value=args[0])
        view = context.make_array(a)(context, builder)
        for name in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(view, name, getattr(source, name))
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()
    return a(a), codegen


@njit(**_COMPILE)
def _keep(owned) -> None:
    """Nothing: a use of ``owned`` that keeps it (and the memory of its borrowed views) alive until here."""


@njit(**_COMPILE, inline="always")
def _tanh(v: float) -> float:
    if v >= 0.5 * _SATURATED:
        return 1.0
    if v <= -0.5 * _SATURATED:
        return -1.0
    return math.tanh(v)


@njit(**_COMPILE, inline="always")
def _softplus(v: float) -> float:
    """log(1 + e^v) as numpy's logaddexp(0, v)."""
    if v == 0.0:
        return math.log(2.0)
    if v >= _SATURATED:
        return v
    if v < 0.0:
        t = math.exp(v)
        return t if v <= -_SATURATED else math.log1p(t)
    return v + math.log1p(math.exp(-v))


@njit(**_COMPILE, inline="always")
def _lash_twist(delta: float, half: float, width: float) -> float:
    """The twist behind a rounded lash (couplings.CouplingLaw.lash_twist)."""
    gap = (abs(delta) - half) / width
    s = 1.0 if delta > 0 else (-1.0 if delta < 0 else 0.0)
    return s * width * _softplus(gap)


@njit(**_COMPILE, inline="always")
def _contact(delta: float, half: float, width: float) -> float:
    """d(lash twist)/d(twist) (couplings.CouplingLaw.contact)."""
    gap = (abs(delta) - half) / width
    return 0.5 * (1.0 + _tanh(0.5 * gap))


# The laws take their coupling's parameters as scalars and its table as 1-D rows, fetched outside the
# loops over lanes where they are shared (indexing the per-coupling arrays inside them cost ~40x more),
# and branch on the group's law structure (the same in every lane).
@njit(**_COMPILE, inline="always")
def _spring(e: float, stiffness: float, tabled: bool, n: int, tx: np.ndarray, ty: np.ndarray) -> float:
    """S(e): the piecewise-linear characteristic (``n`` knots, outer segments extended) or the nominal spring."""
    if not tabled:
        return stiffness * e
    if e < tx[0]:
        return ty[0] + (e - tx[0]) * (ty[1] - ty[0]) / (tx[1] - tx[0])
    if e > tx[n - 1]:
        return ty[n - 1] + (e - tx[n - 1]) * (ty[n - 1] - ty[n - 2]) / (tx[n - 1] - tx[n - 2])
    if e == tx[n - 1]:
        return ty[n - 1]
    i = 0
    while i < n - 2 and tx[i + 1] <= e:
        i += 1
    slope = (ty[i + 1] - ty[i]) / (tx[i + 1] - tx[i])
    return slope * (e - tx[i]) + ty[i]


@njit(**_COMPILE, inline="always")
def _law_torque(delta: float, rate: float, friction: float, stiffness: float, damping: float, n: int,
                tx: np.ndarray, ty: np.ndarray, half: float, width: float, tabled: bool, lashed: bool,
                rubbing: bool) -> float:
    """Torque of a coupling's law: S(e) + g (d rate + F) (couplings.py)."""
    if not lashed:
        torque = _spring(delta, stiffness, tabled, n, tx, ty) + damping * rate
        return torque + friction if rubbing else torque
    g = _contact(delta, half, width)
    torque = _spring(_lash_twist(delta, half, width), stiffness, tabled, n, tx, ty) + damping * g * rate
    return torque + g * friction if rubbing else torque


@njit(**_COMPILE, inline="always")
def _coupling_torque(delta, rate, friction, k, lane, structure, law_k, law_d, size, tx, ty, half, width):
    """_law_torque of coupling k in ``lane`` (for use outside the hot loops)."""
    return _law_torque(delta, rate, friction, _lane(law_k[k], lane), _lane(law_d[k], lane), _lane(size[k], lane),
                       _table_row(tx[k], lane), _table_row(ty[k], lane), _lane(half[k], lane),
                       _lane(width[k], lane), structure[1, k], structure[2, k], structure[3, k])


@njit(**_COMPILE, inline="always")
def _road_torque(omega: float, road0: float, road1: float, road2: float, road3: float, road4: float) -> float:
    """Road load torque at the wheel: road0..4 are ChainLaws.road."""
    speed = omega * road4
    force = road0 * _tanh(speed / road3) + road1 + road2 * speed * abs(speed)
    return force * road4


@njit(**_COMPILE, inline="always")
def _lane_road(omega, road, lane):
    return _road_torque(omega, _lane(road[0], lane), _lane(road[1], lane), _lane(road[2], lane),
                        _lane(road[3], lane), _lane(road[4], lane))


@njit(**_COMPILE, inline="always")
def _nonlinear_speeds(x, friction, out, inertias, ratios, stiffness, damping, structure, law_k, law_d, size,
                      tx, ty, half, width, road):
    """What the nonlinear parts add to the speed rows of A x (8, lanes): laws and road load."""
    lanes = x.shape[1]
    r0, r1, r2, r3, r4, j_last = road[0], road[1], road[2], road[3], road[4], inertias[7]
    for i in range(8):
        for lane in range(lanes):
            out[i, lane] = 0.0
    for lane in range(lanes):
        out[7, lane] = -_road_torque(x[14, lane], _lane(r0, lane), _lane(r1, lane), _lane(r2, lane),
                                     _lane(r3, lane), _lane(r4, lane)) / _lane(j_last, lane)
    for k in range(N_TWIST):
        if not structure[0, k]:
            continue
        c, d, n, txk, tyk, hk, wk = law_k[k], law_d[k], size[k], tx[k], ty[k], half[k], width[k]
        tabled, lashed, rubbing = structure[1, k], structure[2, k], structure[3, k]
        ratio, c_nominal, d_nominal, j_in, j_out = ratios[k], stiffness[k], damping[k], inertias[k], inertias[k + 1]
        for lane in range(lanes):
            delta = x[k, lane]
            r = _lane(ratio, lane)
            rate = x[N_TWIST + k, lane] / r - x[N_TWIST + k + 1, lane]
            extra = (_law_torque(delta, rate, friction[k, lane], _lane(c, lane), _lane(d, lane), _lane(n, lane),
                                 _table_row(txk, lane), _table_row(tyk, lane), _lane(hk, lane), _lane(wk, lane),
                                 tabled, lashed, rubbing)
                     - (_lane(c_nominal, lane) * delta + _lane(d_nominal, lane) * rate))
            out[k, lane] -= extra / (r * _lane(j_in, lane))
            out[k + 1, lane] += extra / _lane(j_out, lane)


@njit(**_COMPILE, inline="always")
def _forces(x, friction, out, bu_ice, bu_em, em_index, inertias, ratios, stiffness, damping, structure, law_k,
            law_d, size, tx, ty, half, width, road):
    """B u + the nonlinear parts, on the speed rows (8, lanes): the explicit part of an ETD2 stage."""
    _nonlinear_speeds(x, friction, out, inertias, ratios, stiffness, damping, structure, law_k, law_d, size, tx, ty,
                      half, width, road)
    for lane in range(x.shape[1]):
        out[0, lane] += bu_ice[lane]
        out[em_index, lane] += bu_em[lane]


@njit(**_COMPILE)
def _powers(x, u_ice, u_em, acc, sign, ratios, damping, em_index, law_d, half, width, road):
    """Add ``sign`` x (ICE power, EM power, damping power, road power) at state x to acc (4, lanes)."""
    lanes = x.shape[1]
    for lane in range(lanes):
        acc[0, lane] += sign * u_ice[lane] * x[N_TWIST, lane]
        acc[1, lane] += sign * u_em[lane] * x[N_TWIST + em_index, lane]
        power = 0.0
        for k in range(N_TWIST):
            rate = x[N_TWIST + k, lane] / _lane(ratios[k], lane) - x[N_TWIST + k + 1, lane]
            hk = _lane(half[k], lane)
            if hk > 0.0:
                p = _lane(law_d[k], lane) * rate ** 2 * _contact(x[k, lane], hk, _lane(width[k], lane))
            else:
                p = _lane(damping[k], lane) * rate ** 2
            power += p
        acc[2, lane] += sign * power
        acc[3, lane] += sign * _lane_road(x[14, lane], road, lane) * x[14, lane]


@njit(**_COMPILE, inline="always")
def _contacts(x0, x1, k, half, ratios, t_k, starts, widths, events, made, count):
    """reversal.LashRecorder.step: the edge crossings of coupling k over one step, interpolated."""
    capacity = made.shape[1]
    hk, ratio = half[k], ratios[k]
    for lane in range(x0.shape[1]):
        s0 = abs(x0[k, lane]) - _lane(hk, lane)
        s1 = abs(x1[k, lane]) - _lane(hk, lane)
        if (s0 > 0) == (s1 > 0):
            continue
        n = count[lane]
        count[lane] = n + 1
        if n >= capacity:              # counted, not stored: run_group runs the group again
            continue
        f = s0 / (s0 - s1)
        r = _lane(ratio, lane)
        r0 = x0[N_TWIST + k, lane] / r - x0[N_TWIST + k + 1, lane]
        r1 = x1[N_TWIST + k, lane] / r - x1[N_TWIST + k + 1, lane]
        events[0, lane, n] = (t_k + starts[lane]) + f * widths[lane]
        events[1, lane, n] = r0 + f * (r1 - r0)
        made[lane, n] = s1 > 0


@njit(**_COMPILE)
def _loop(mats, h, after_switch, record, n_ms, n_act, fractional_act, inertias, ratios,
          stiffness, damping, total_ratio, em_index, structure, law_k, law_d, size, tx, ty, hysteresis, stick, half,
          width, road, u_ice, em_limit, cgain, cref, cdy, climit, ca, cby, cbu, cc, q, u_lags, u_taps, ice_lags, ice_taps,
          x, friction, out, track_energy, energy, lash_k, times, starts, widths, events, made, count, gap, stateful):
    samples, lanes = u_ice.shape
    steps = mats.shape[0]
    nq = q.shape[0]
    y_rec = np.zeros((samples, lanes))
    u_own = np.zeros((samples, lanes))
    y0 = np.empty(lanes)
    for lane in range(lanes):
        y0[lane] = x[N_TWIST + em_index, lane] / _lane(total_ratio[0], lane) - x[14, lane]
    q_new = np.empty((nq, lanes))
    mid = np.empty((N_STATE, lanes))
    new = np.empty((N_STATE, lanes))
    f0 = np.empty((8, lanes))
    f1 = np.empty((8, lanes))
    bu_ice = np.empty(lanes)
    bu_em = np.empty(lanes)
    em_before = np.empty(lanes)
    em_after = np.empty(lanes)
    u_step = np.empty(lanes)
    y_meas = np.empty(lanes)
    output = np.empty(lanes)
    u_k = np.empty(lanes)
    u_ff = np.zeros(lanes)                 # lash_aware's planned EM torque (gap_kernel.ecu_terms), else 0
    observer = np.zeros((4, lanes))
    switched = gap[0].any()                # lanes with lash_aware's switched terms
    p0 = np.zeros((4, lanes))
    # the speed rows on which the explicit forces can be nonzero (ICE, EM, road load, both inertias of each
    # nonlinear coupling), ascending: the products with h phi1, h phi2 skip the others' exact zeros
    active = np.zeros(8, np.bool_)
    active[0] = active[em_index] = active[7] = True
    for kk in range(N_TWIST):
        if structure[0, kk]:
            active[kk] = active[kk + 1] = True
    cols = np.nonzero(active)[0]
    # every array of the loop as a borrowed view (_borrowed: no reference count, so neither the views taken
    # in the loops nor the inlined helpers' array arguments touch one); the caller owns the arguments, and
    # ``owned`` keeps this function's own arrays alive to the end (_keep)
    owned = (y_rec, u_own, y0, q_new, mid, new, f0, f1, bu_ice, bu_em, em_before,
             em_after, u_step, y_meas, output, u_k, u_ff, observer, p0, cols)
    (mats, h, after_switch, record, n_ms, n_act, fractional_act, inertias, ratios, stiffness, damping, total_ratio,
     structure, law_k, law_d, size, tx, ty, hysteresis, stick, half, width, road, u_ice, em_limit, cgain, cref, cdy,
     climit, ca, cby, cbu, cc, q, u_lags, u_taps, ice_lags, ice_taps, x, friction, out, energy, times, starts, widths,
     events, made, count, y_rec, u_own, y0, q_new, mid, new, f0, f1, bu_ice, bu_em, em_before, em_after, u_step,
     y_meas, output, u_k, u_ff, observer, p0, cols) = (
        _borrowed(mats), _borrowed(h), _borrowed(after_switch), _borrowed(record), _borrowed(n_ms), _borrowed(n_act),
        _borrowed(fractional_act), _borrowed(inertias), _borrowed(ratios), _borrowed(stiffness), _borrowed(damping),
        _borrowed(total_ratio), _borrowed(structure), _borrowed(law_k), _borrowed(law_d), _borrowed(size),
        _borrowed(tx), _borrowed(ty), _borrowed(hysteresis), _borrowed(stick), _borrowed(half), _borrowed(width),
        _borrowed(road), _borrowed(u_ice), _borrowed(em_limit), _borrowed(cgain), _borrowed(cref), _borrowed(cdy),
        _borrowed(climit), _borrowed(ca), _borrowed(cby), _borrowed(cbu), _borrowed(cc), _borrowed(q),
        _borrowed(u_lags), _borrowed(u_taps), _borrowed(ice_lags), _borrowed(ice_taps), _borrowed(x),
        _borrowed(friction), _borrowed(out), _borrowed(energy), _borrowed(times), _borrowed(starts),
        _borrowed(widths), _borrowed(events), _borrowed(made), _borrowed(count), _borrowed(y_rec), _borrowed(u_own),
        _borrowed(y0), _borrowed(q_new), _borrowed(mid), _borrowed(new), _borrowed(f0), _borrowed(f1),
        _borrowed(bu_ice), _borrowed(bu_em), _borrowed(em_before), _borrowed(em_after), _borrowed(u_step),
        _borrowed(y_meas), _borrowed(output), _borrowed(u_k), _borrowed(u_ff), _borrowed(observer), _borrowed(p0),
        _borrowed(cols))
    acc, y_out, uem_out, yseen_out, cmd_out = out[0], out[1], out[2], out[3], out[4]
    for k in range(samples):
        # ---------------------------------------------------------------- the ECU task
        # lanes innermost, as in the plant's products; each sum in the order of the tapped form
        for lane in range(lanes):
            i = k - n_ms[lane] - 1
            ym = y_rec[i, lane] if i >= 0 else y0[lane]
            yseen_out[k, lane] = ym
            y_meas[lane] = ym
            output[lane] = 0.0
        for m in range(nq):
            for lane in range(stateful):
                output[lane] += cc[m, lane] * q[m, lane]
        if switched:
            ecu_terms(gap, k, q, u_own, u_ice, output, u_ff, observer)
        for lane in range(lanes):
            u = cgain[lane] * (cref[k, lane] - (output[lane] + cdy[lane] * y_meas[lane])) + u_ff[lane]
            u = min(max(u, -climit[lane]), climit[lane])
            u_k[lane] = u
            u_own[k, lane] = u
            cmd_out[k, lane] = min(max(u, -_lane(em_limit[0], lane)), _lane(em_limit[0], lane))
        for r in range(nq):
            for lane in range(stateful):
                q_new[r, lane] = cby[r, lane] * y_meas[lane] + cbu[r, lane] * u_k[lane]
            for m in range(nq):
                for lane in range(stateful):
                    q_new[r, lane] += ca[r, m, lane] * q[m, lane]
            for tap in range(u_lags.shape[0]):
                for lane in range(stateful):
                    j = k - u_lags[tap, lane]
                    if j >= 0:
                        q_new[r, lane] += u_taps[tap, r, lane] * u_own[j, lane]
            for tap in range(ice_lags.shape[0]):
                for lane in range(stateful):
                    j = max(k - ice_lags[tap, lane], 0)
                    q_new[r, lane] += ice_taps[tap, r, lane] * u_ice[j, lane]
        for r in range(nq):
            for lane in range(stateful):
                q[r, lane] = q_new[r, lane]
        if switched:
            add_observer(gap, q, observer)
        for lane in range(lanes):
            i = k - n_act[lane] - 1
            em_before[lane] = cmd_out[i, lane] if i >= 0 else 0.0
            em_after[lane] = cmd_out[i + 1, lane] if i + 1 >= 0 else 0.0
            uem_out[k, lane] = em_before[lane] if fractional_act[lane] else em_after[lane]
            # ------------------------------------------------------------ outputs at t_k
            delta = x[6, lane]
            rate = x[13, lane] / _lane(ratios[6], lane) - x[14, lane]
            if structure[0, 6]:
                shaft = _coupling_torque(delta, rate, friction[6, lane], 6, lane, structure, law_k, law_d, size, tx,
                                         ty, half, width)
            else:
                shaft = _lane(stiffness[6], lane) * delta + _lane(damping[6], lane) * rate
            acc_k = (shaft - _lane_road(x[14, lane], road, lane)) / _lane(inertias[7], lane) * _lane(road[4], lane)
            acc[k, lane] = acc_k
            y_out[k, lane] = x[N_TWIST + em_index, lane] / _lane(total_ratio[0], lane) - x[14, lane]
            if lash_k >= 0:            # reversal.LashRecorder.sample
                delta = x[lash_k, lane]
                rate = x[N_TWIST + lash_k, lane] / _lane(ratios[lash_k], lane) - x[N_TWIST + lash_k + 1, lane]
                out[5, k, lane] = delta
                out[6, k, lane] = _coupling_torque(delta, rate, friction[lash_k, lane], lash_k, lane, structure,
                                                   law_k, law_d, size, tx, ty, half, width)
        if k == samples - 1:
            break
        # ---------------------------------------------------------------- the plant over [t_k, t_k+1]
        for lane in range(lanes):
            bu_ice[lane] = u_ice[k, lane] / _lane(inertias[0], lane)
        for j in range(steps):
            e_mat, p1, p2 = mats[j, 0], mats[j, 1], mats[j, 2]
            for lane in range(lanes):
                u_step[lane] = em_after[lane] if after_switch[j, lane] else em_before[lane]
                bu_em[lane] = u_step[lane] / _lane(inertias[em_index], lane)
            _forces(x, friction, f0, bu_ice, bu_em, em_index, inertias, ratios, stiffness, damping, structure, law_k,
                    law_d, size, tx, ty, half, width, road)
            # mid = e^{Ah} x + h phi1 f0 (f0 acts on the speed rows only)
            _exp_times(e_mat, x, mid)
            for i in range(N_STATE):
                _add_times(p1, cols, f0, mid, i)
            _forces(mid, friction, f1, bu_ice, bu_em, em_index, inertias, ratios, stiffness, damping, structure,
                    law_k, law_d, size, tx, ty, half, width, road)
            # new = mid + h phi2 (f1 - f0)
            for i in cols:
                for lane in range(lanes):
                    f1[i, lane] -= f0[i, lane]
            for i in range(N_STATE):
                for lane in range(lanes):
                    new[i, lane] = mid[i, lane]
                _add_times(p2, cols, f1, new, i)
            if track_energy:
                for r in range(4):
                    for lane in range(lanes):
                        p0[r, lane] = 0.0
                _powers(x, u_ice[k], u_step, p0, 1.0, ratios, damping, em_index, law_d, half, width, road)
                _powers(new, u_ice[k], u_step, p0, 1.0, ratios, damping, em_index, law_d, half, width, road)
            for kk in range(N_TWIST):
                if not structure[3, kk]:
                    continue
                lashed, hk, wk, limit_k, stick_k = structure[2, kk], half[kk], width[kk], hysteresis[kk], stick[kk]
                for lane in range(lanes):
                    if lashed:
                        travel = (_lash_twist(new[kk, lane], _lane(hk, lane), _lane(wk, lane))
                                  - _lash_twist(x[kk, lane], _lane(hk, lane), _lane(wk, lane)))
                    else:
                        travel = new[kk, lane] - x[kk, lane]
                    if track_energy:
                        energy[4, lane] += friction[kk, lane] * travel
                    limit = _lane(limit_k, lane)
                    friction[kk, lane] = min(max(friction[kk, lane] + _lane(stick_k, lane) * travel, -limit), limit)
            if lash_k >= 0:
                _contacts(x, new, lash_k, half, ratios, times[k], starts[j], widths[j], events, made, count)
            for i in range(N_STATE):
                for lane in range(lanes):
                    x[i, lane] = new[i, lane]
            for lane in range(lanes):
                if record[j, lane]:
                    y_rec[k, lane] = x[N_TWIST + em_index, lane] / _lane(total_ratio[0], lane) - x[14, lane]
            if track_energy:
                for r in range(4):
                    for lane in range(lanes):
                        energy[r, lane] += 0.5 * _lane(h[j], lane) * p0[r, lane]
    _keep(owned)
