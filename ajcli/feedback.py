"""Dead-time compensated P feedback on the EM (docs/method.md section 5).

The ECU task runs every T0. It measures ``y(t_k - tau_ms)`` and its EM command
acts from ``t_k + tau_act``. Both dead times may be fractions of a sample.

- *Augmented observer, in its robust form*: a 4-state Luenberger observer of the
  delayed state ``xi[k] = x(t_k - tau_ms)``, fed with the delayed measurement and
  the inputs that acted on the plant over ``[t_k - tau_ms, t_{k+1} - tau_ms]``
  (exact, modified z-transform: the controller knows its own past commands).
  This equals the augmented observer with its extra poles at the origin, without
  pole placement on the large augmented system (which fails numerically).
- *State predictor*: ``x(t_k + tau_act) = e^{A h} xi[k] + F[k] + W @ plan``,
  h = tau_ms + tau_act, where F is the effect of the inputs already applied over
  the window (kept as a running term: a few matrix-vector products per step) and
  W @ plan that of the planned ICE torque.
- *P law* on the predicted output: ``u_EM[k] = K (r(t_k + tau_act) - C x_pred)``.

With a perfect model the closed-loop eigenvalues are eig(Ad - Bd_EM K C) and the
observer's, whatever the dead times (the compensation's defining property).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import DesignError
from .discretize import DelayedInput, delayed_input, propagate, whole_and_fraction
from .reduction import ThreeMassModel
from .vehicle import Ecu

__all__ = ["OBSERVER_DAMPING", "DESIGN_CACHE", "observer_poles", "observer_gain", "MeasuredTimeModel",
           "CompensatorDesign", "CompensatedFeedback", "CompensatedFeedbackBatch"]

#: The observer damps each mode to at least this ratio.
OBSERVER_DAMPING = 0.7
#: ... and at most this one, so that an oscillatory pair stays two distinct poles.
OBSERVER_MAX_DAMPING = 0.95
#: Designs kept per process (:func:`_shared_design`): a sweep's cases share the design of their
#: gear and design dead times whatever their gain, and ``lash_aware`` is ``compensated`` where
#: nothing reverses. A design is a few KB (histories of up to ~100 samples).
DESIGN_CACHE = 1024


def observer_poles(model: ThreeMassModel, bandwidth: float, sample_time: float) -> np.ndarray:
    """Discrete observer poles: each model mode made at least ``bandwidth`` fast and 0.7 damped.

    An oscillatory mode (a complex pair, undamped ones included) becomes a pair
    of natural frequency ``max(|s|, f bandwidth)`` and damping ``max(zeta, 0.7)``
    (at most OBSERVER_MAX_DAMPING, so that the pair stays two distinct poles); an
    overdamped mode's two real roots each become a real pole at least
    ``f bandwidth`` fast. ``f`` is 1 for the slowest mode and grows by 1.5 per
    mode so that no pole repeats (repeated poles make the single-output gain
    ill-conditioned); real poles are also kept 5 % apart. Continuous magnitudes are capped
    at (2 + k/2) pi / T0 so that the discrete poles never underflow to a
    repeated zero (a mode far above the Nyquist frequency).

    Parameters
    ----------
    model : ThreeMassModel
        The gear's identified three-mass model.
    bandwidth : float
        The least speed of the observer's poles (rad/s, the file's ``observer_bandwidth``).
    sample_time : float
        The ECU's sample time T0 (s).

    Returns
    -------
    numpy.ndarray
        Four complex z-plane poles, e^(s T0) of the continuous ones.

    Raises
    ------
    DesignError
        If the model's eigenvalues are not finite.
    """
    s = np.linalg.eigvals(model.A)
    if not np.all(np.isfinite(s)) or s.size != 4:
        raise DesignError(f"the three-mass model's eigenvalues are not finite: {s}")
    slots = sorted([x for x in s if x.imag > 0] + [x for x in s if x.imag == 0], key=abs)
    poles: list[complex] = []
    last_real = 0.0
    for k, si in enumerate(slots):
        cap = (2.0 + 0.5 * k) * np.pi / sample_time
        wn = min(max(abs(si), bandwidth * 1.5 ** k), cap)
        if si.imag > 0:
            zeta = min(max(-si.real / abs(si), OBSERVER_DAMPING), OBSERVER_MAX_DAMPING)
            pc = wn * (-zeta + 1j * np.sqrt(1 - zeta ** 2))
            poles += [pc, np.conj(pc)]
        else:
            last_real = min(max(wn, 1.05 * last_real), cap)
            poles.append(complex(-last_real))
    return np.exp(np.array(poles) * sample_time)


def observer_gain(ad: np.ndarray, c: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """The single-output observer gain L with eig(ad - L c) = ``poles`` (Ackermann's formula).

    ``L = phi(M) O^-1 e_n`` with ``M = ad - I``, phi the characteristic polynomial
    of ``poles - 1`` and O the observability matrix of (M, c). The shift by I is
    the point: ``ad = e^{A T0}`` is close to I at fast sampling and the
    observability matrix of ``ad`` itself is about 20 x worse conditioned
    (5e4-9e4 against 3e3-5e3 on the bundled vehicles). The gain of a single-output
    placement is unique; this agrees with ``scipy.signal.place_poles`` to 5e-14
    there, and keeps scipy.signal (most of the import time) out of ajcli.

    Parameters
    ----------
    ad : numpy.ndarray
        The sampled state matrix (n x n).
    c : numpy.ndarray
        The output row (n,).
    poles : numpy.ndarray
        The n wanted eigenvalues of ``ad - L c`` (complex ones in conjugate pairs).

    Returns
    -------
    numpy.ndarray
        L, shape (n,).
    """

    n = ad.shape[0]
    m = ad - np.eye(n)
    coefficients = np.real(np.poly(np.asarray(poles) - 1.0))
    phi = np.eye(n)
    for coefficient in coefficients[1:]:                 # Horner: M^n + a_1 M^(n-1) + ... + a_n I
        phi = phi @ m + coefficient * np.eye(n)
    observability = np.empty((n, n))
    row = np.asarray(c, dtype=float)
    for i in range(n):
        observability[i] = row
        row = row @ m
    return phi @ np.linalg.solve(observability, np.eye(n)[-1])


@dataclass(frozen=True)
class MeasuredTimeModel:
    """A plant sampled at the measurement instants ``t_k - tau_ms``.

    ``xi[k+1] = ad xi[k] + ice.before u_ice[k-n-1] + ice.after u_ice[k-n]
    + em.before u_em[k-m-1] + em.after u_em[k-m]`` with n, m the whole samples of
    tau_ms and tau_ms + tau_act; ``y_meas[k] = c @ xi[k]``.
    """

    ad: np.ndarray
    c: np.ndarray
    ice: DelayedInput
    em: DelayedInput

    @classmethod
    def build(cls, a: np.ndarray, b: np.ndarray, c: np.ndarray, ecu: Ecu) -> MeasuredTimeModel:
        t = ecu.sample_time
        ice = delayed_input(a, b[:, 0], t, ecu.measurement_dead_time)
        em = delayed_input(a, b[:, 1], t, ecu.measurement_dead_time + ecu.actuator_dead_time)
        return cls(ice.ad, np.ravel(c), ice, em)

    def input_term(self, ice_hist: np.ndarray, em_hist: np.ndarray) -> np.ndarray:
        """The inputs' contribution over one step; histories hold newest first (index 0 = k)."""
        return (ice_hist[..., self.ice.n + 1, None] * self.ice.before
                + ice_hist[..., self.ice.n, None] * self.ice.after
                + em_hist[..., self.em.n + 1, None] * self.em.before
                + em_hist[..., self.em.n, None] * self.em.after)


@dataclass(frozen=True)
class CompensatorDesign:
    """Everything the compensated ECU task needs, as arrays.

    Fields may carry a leading case axis (see :meth:`stack`); histories and the
    plan matrix are then zero-padded to the longest case.
    """

    ad: np.ndarray            # (..., 4, 4) e^{A T0}
    c: np.ndarray             # (..., 4)
    observer_gain: np.ndarray  # (..., 4)
    e_horizon: np.ndarray     # (..., 4, 4) e^{A (tau_ms + tau_act)}
    plan_matrix: np.ndarray   # (..., 4, P) planned ICE over [t_k, t_k + tau_act]
    ice_step: np.ndarray      # (..., 4) u_ice[k] seen at t_k+1 + tau_act
    em_step: np.ndarray       # (..., 4) u_em[k] over its sample
    history_ice: np.ndarray   # (..., 4, Li) window effect of each stored ICE torque
    history_em: np.ndarray    # (..., 4, Le)
    ice_n: np.ndarray         # (...) whole samples of tau_ms
    em_n: np.ndarray          # (...) whole samples of tau_ms + tau_act
    ice_before: np.ndarray
    ice_after: np.ndarray
    em_before: np.ndarray
    em_after: np.ndarray
    gain: np.ndarray          # (...)
    em_limit: np.ndarray      # (...) inf when unlimited

    @staticmethod
    def stack(designs: list[CompensatorDesign], **given: np.ndarray) -> CompensatorDesign:
        """One design whose leading axis runs over ``designs`` (padded with zeros); ``given``: fields
        already stacked (e.g. ``gain``), which the designs' own values do not override."""
        fields = dict(given)
        for name in CompensatorDesign.__dataclass_fields__:
            if name in fields:
                continue
            values = [getattr(d, name) for d in designs]
            if name in ("plan_matrix", "history_ice", "history_em"):
                length = max(v.shape[-1] for v in values)
                out = np.zeros((len(values),) + values[0].shape[:-1] + (length,))
                for row, v in zip(out, values):
                    row[..., :v.shape[-1]] = v
                fields[name] = out
            else:
                fields[name] = np.stack(values)
        return CompensatorDesign(**fields)

    @property
    def plan_length(self) -> int:
        return self.plan_matrix.shape[-1]

    @property
    def ice_length(self) -> int:
        return self.history_ice.shape[-1]

    @property
    def em_length(self) -> int:
        return self.history_em.shape[-1]


def _mv(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Matrix-vector product over leading axes."""
    return np.matmul(m, v[..., None])[..., 0]


def _pick(hist: np.ndarray, index: np.ndarray) -> np.ndarray:
    """hist[..., index] with a per-case index."""
    idx = np.broadcast_to(np.asarray(index), hist.shape[:-1])
    return np.take_along_axis(hist, idx[..., None], axis=-1)[..., 0]


class CompensatedFeedbackBatch:
    """The compensated ECU task over one design or a batch of them: buffers, :meth:`step`.

    Steps like an ECU task: :meth:`step` takes the (delayed) measurement and the
    planned ICE torques and returns the EM command; the object keeps its own
    buffers. ``design`` may carry a leading case axis (:meth:`CompensatorDesign.stack`,
    or :meth:`of` a list of controllers): all cases then advance together with the
    same code. Without a case axis it steps a single controller.

    Parameters
    ----------
    design : CompensatorDesign
        The arrays of the task.
    unit_equilibrium : ndarray, shape (..., 4)
        The design model's state at rest per N m of ICE torque (:meth:`reset`).
    """

    def __init__(self, design: CompensatorDesign, unit_equilibrium: np.ndarray,
                 plan_lengths: np.ndarray | None = None):
        self.design = design
        self.unit_equilibrium = np.asarray(unit_equilibrium, dtype=float)
        #: Each case's own plan length (the batch pads shorter plans with zero columns).
        self.plan_lengths = (np.full(design.gain.shape, self.plan_length) if plan_lengths is None
                             else np.asarray(plan_lengths))
        self.reset(0.0)

    @classmethod
    def of(cls, controllers: Sequence[CompensatedFeedbackBatch]) -> CompensatedFeedbackBatch:
        """One batch that advances all ``controllers`` together (axis 0 = controller)."""
        return cls(CompensatorDesign.stack([c.design for c in controllers]),
                   np.stack([c.unit_equilibrium for c in controllers]),
                   np.concatenate([np.ravel(c.plan_lengths) for c in controllers]))

    @classmethod
    def designed(cls, models: Sequence[ThreeMassModel], ecus: Sequence[Ecu], gains: Sequence[float],
                 observer_bandwidth: float = 60.0, em_limit: float | None = None) -> CompensatedFeedbackBatch:
        """:meth:`of` the :class:`CompensatedFeedback` of each (model, ecu, gain), from the shared designs
        directly (the same arrays, without a controller per case)."""
        shared = [_shared_design(m, e, float(observer_bandwidth)) for m, e in zip(models, ecus)]
        limit = np.inf if em_limit is None else float(em_limit)
        design = CompensatorDesign.stack([s.design for s in shared], gain=np.array([float(g) for g in gains]),
                                         em_limit=np.full(len(shared), limit))
        return cls(design, np.stack([s.unit_equilibrium for s in shared]), [s.design.plan_length for s in shared])

    @property
    def gain(self) -> np.ndarray:
        """K of each case (N m per rad/s of y)."""
        return self.design.gain

    @property
    def plan_length(self) -> int:
        return self.design.plan_length

    @property
    def ice_length(self) -> int:
        return self.design.ice_length

    @property
    def em_length(self) -> int:
        return self.design.em_length

    # ------------------------------------------------------------------ state
    def reset(self, u_ice0: float | np.ndarray, batch: tuple[int, ...] = ()) -> None:
        """Start at rest: the model in equilibrium under ``u_ice0``, no EM torque."""
        d = self.design
        unit = self.unit_equilibrium
        batch = batch or d.gain.shape
        u0 = np.broadcast_to(np.asarray(u_ice0, dtype=float), batch)
        self.xi = u0[..., None] * unit
        self.ice_hist = np.repeat(u0[..., None], self.ice_length, axis=-1)
        self.em_hist = np.zeros(batch + (self.em_length,))
        self.window = self.window_from_history(self.ice_hist, self.em_hist)

    def window_from_history(self, ice_hist: np.ndarray, em_hist: np.ndarray) -> np.ndarray:
        """The window term computed afresh from input histories (newest first, index 0 = k-1)."""
        return _mv(self.design.history_ice, ice_hist) + _mv(self.design.history_em, em_hist)

    def predict(self, ice_plan: np.ndarray) -> np.ndarray:
        """Predicted state at ``t_k + tau_act`` given the ICE plan for samples k.. k + n_act."""
        d = self.design
        return _mv(d.e_horizon, self.xi) + self.window + _mv(d.plan_matrix, ice_plan)

    def step(self, y_measured: np.ndarray, ice_plan: np.ndarray, reference: np.ndarray | float = 0.0,
             feedforward: np.ndarray | float = 0.0, gain_scale: np.ndarray | float = 1.0,
             prediction_offset: np.ndarray | None = None, observer_offset: np.ndarray | None = None
             ) -> np.ndarray:
        """One ECU task: EM command from the delayed measurement.

        Parameters
        ----------
        y_measured : float or array (batch)
            ``y(t_k - tau_ms)``.
        ice_plan : array (..., plan_length)
            ICE torque applied now (index 0) and planned for the next n_act samples.
        reference : float or array
            r at ``t_k + tau_act``.
        feedforward, gain_scale : float or array, optional
            ``u_EM = feedforward + gain_scale K (r - y_pred)`` (a planned EM
            torque and a scheduled gain); the command, so clipped, is what the
            model's history holds.
        prediction_offset, observer_offset : array (batch, 4), optional
            Added to the predicted state and to the observer's next state: what
            a model beyond the linear one (lash.py's dead zone) adds.

        Returns
        -------
        u_em : float or array (batch)
        """
        d = self.design
        ice_plan = np.asarray(ice_plan, dtype=float)
        x_pred = self.predict(ice_plan)
        if prediction_offset is not None:
            x_pred = x_pred + prediction_offset
        u = np.clip(feedforward + gain_scale * d.gain * (reference - np.sum(x_pred * d.c, axis=-1)),
                    -d.em_limit, d.em_limit)
        self.ice_hist = np.concatenate([ice_plan[..., :1], self.ice_hist[..., :-1]], axis=-1)
        self.em_hist = np.concatenate([np.asarray(u)[..., None], self.em_hist[..., :-1]], axis=-1)
        g = (_pick(self.ice_hist, d.ice_n + 1)[..., None] * d.ice_before
             + _pick(self.ice_hist, d.ice_n)[..., None] * d.ice_after
             + _pick(self.em_hist, d.em_n + 1)[..., None] * d.em_before
             + _pick(self.em_hist, d.em_n)[..., None] * d.em_after)
        innovation = y_measured - np.sum(self.xi * d.c, axis=-1)
        self.xi = _mv(d.ad, self.xi) + g + innovation[..., None] * d.observer_gain
        if observer_offset is not None:
            self.xi = self.xi + observer_offset
        self.window = (_mv(d.ad, self.window) + ice_plan[..., :1] * d.ice_step
                       + np.asarray(u)[..., None] * d.em_step - _mv(d.e_horizon, g))
        return u

    def tapped_form(self, reference: np.ndarray, u_ice0: np.ndarray):
        """This batch (with a case axis) in the simulation kernel's tapped linear form (kernel.py).

        :meth:`step` rewritten with the state ``q = [xi, window]`` (8):
        ``u = clip(gain (rho - C q))`` with ``C q = c e_horizon xi + c window``, and
        ``q' = A q + By y + Bu u`` plus taps on the command history at the observer's
        two delays of the EM torque and on the ICE torque at its two delays and now.
        ``reference`` (cases, samples) is ``rho = r - c plan_matrix plan`` of each step's
        reference and ICE plan; ``u_ice0`` the torque :meth:`reset` starts from.

        A case's form does not depend on the batch it is in: the window's start ``q0`` is
        computed over the case's own ICE history, not the batch's padded one.
        """
        from .kernel import TappedController

        d = self.design
        n = d.gain.shape[0]
        c, eh = d.c, d.e_horizon

        def stacked(vector: np.ndarray) -> np.ndarray:
            """[vector; -e_horizon vector]: what an input term adds to xi and to the window."""
            return np.concatenate([vector, -_mv(eh, vector)], axis=-1)

        a = np.zeros((n, 8, 8))
        a[:, :4, :4] = d.ad - d.observer_gain[:, :, None] * c[:, None, :]
        a[:, 4:, 4:] = d.ad
        zero = np.zeros((n, 4))
        u0 = np.asarray(u_ice0, dtype=float)
        window0 = np.empty((n, 4))
        own = np.asarray(d.ice_n) + 2                   # each case's own ICE history (the rest is padding)
        for length in np.unique(own):
            rows = np.nonzero(own == length)[0]
            window0[rows] = _mv(d.history_ice[rows, :, :length], np.repeat(u0[rows, None], length, axis=1))
        return TappedController(
            gain=np.asarray(d.gain, float), reference=np.asarray(reference, float), dy=np.zeros(n),
            limit=np.asarray(d.em_limit, float), a=a, by=np.concatenate([d.observer_gain, zero], 1),
            bu=np.concatenate([zero, d.em_step], 1), c=np.concatenate([np.einsum("ni,nij->nj", c, eh), c], 1),
            q0=np.concatenate([u0[:, None] * self.unit_equilibrium, window0], 1),
            u_lags=np.stack([d.em_n + 1, d.em_n], 1).astype(np.int64),
            u_taps=np.stack([stacked(d.em_before), stacked(d.em_after)], 1),
            ice_lags=np.stack([d.ice_n + 1, d.ice_n, np.zeros(n, int)], 1).astype(np.int64),
            ice_taps=np.stack([stacked(d.ice_before), stacked(d.ice_after), np.concatenate([zero, d.ice_step], 1)],
                              1))



class CompensatedFeedback(CompensatedFeedbackBatch):
    """The EM feedback of the ICE ECU: observer, predictor and P law, designed for one case.

    A batch of one (no case axis) that also keeps its design model and offers the
    analysis of the loop; :meth:`CompensatedFeedbackBatch.of` steps many of them
    (gears, dead times, gains) together.

    Parameters
    ----------
    model : ThreeMassModel
        The design model.
    ecu : Ecu
        Sample time and dead times the compensation is designed for.
    gain : float
        K (N m per rad/s of y).
    observer_bandwidth : float
        rad/s, see :func:`observer_poles`.
    em_limit : float, optional
        The ECU clips its command to +-em_limit (and so knows what was applied).
    """

    def __init__(self, model: ThreeMassModel, ecu: Ecu, gain: float, observer_bandwidth: float = 60.0,
                 em_limit: float | None = None):
        self.model, self.ecu = model, ecu
        shared = _shared_design(model, ecu, float(observer_bandwidth))
        self.poles, self.bd = shared.poles, shared.bd
        design = dataclasses.replace(shared.design, gain=np.array(float(gain)),
                                     em_limit=np.array(np.inf if em_limit is None else float(em_limit)))
        super().__init__(design, shared.unit_equilibrium)

    def state_feedback_eigenvalues(self) -> np.ndarray:
        """eig(Ad - Bd_EM K C): the loop as if there were no dead time."""
        d = self.design
        return np.linalg.eigvals(d.ad - self.gain * np.outer(self.bd[:, 1], d.c))

    def expected_eigenvalues(self) -> np.ndarray:
        """What the nominal closed loop's non-zero eigenvalues must be: state feedback and observer."""
        return np.concatenate([self.state_feedback_eigenvalues(), self.poles])

    def closed_loop_matrix(self, a: np.ndarray | None = None, b: np.ndarray | None = None,
                           c: np.ndarray | None = None, plant_ecu: Ecu | None = None) -> np.ndarray:
        """The linear closed loop of this controller with a plant (default: its own model).

        Built by stepping plant and controller from each unit state (ICE torque
        and reference zero), so it is exactly what :meth:`step` does. State: the
        plant at its measurement instants, the observer, the EM command history
        (the window term follows from that history, the ICE history is zero).
        ``plant_ecu`` gives the plant other dead times than the design's (a
        wrong dead-time estimate); default the design's.
        """
        if a is None:
            a, b, c = self.model.A, self.model.B, self.model.C
        plant = MeasuredTimeModel.build(a, b, c, plant_ecu or self.ecu)
        n_p = plant.ad.shape[0]
        history = max(self.em_length, plant.em.n + 2)
        size = n_p + 4 + history
        phi = np.empty((size, size))
        zero_plan = np.zeros(self.plan_length)
        no_ice = np.zeros(max(self.ice_length, plant.ice.n + 2))
        saved = (self.xi, self.window, self.ice_hist, self.em_hist)
        for j in range(size):
            s = np.zeros(size)
            s[j] = 1.0
            xi_p, older = s[:n_p], s[n_p + 4:]
            self.xi, self.em_hist = s[n_p:n_p + 4].copy(), older[:self.em_length].copy()
            self.ice_hist = no_ice[:self.ice_length].copy()
            self.window = self.window_from_history(self.ice_hist, self.em_hist)
            u = self.step(plant.c @ xi_p, zero_plan, 0.0)
            em_hist = np.concatenate([[u], older[:-1]])
            xi_p_next = plant.ad @ xi_p + plant.input_term(no_ice, em_hist)
            phi[:, j] = np.concatenate([xi_p_next, self.xi, em_hist])
        self.xi, self.window, self.ice_hist, self.em_hist = saved
        return phi


@dataclass(frozen=True)
class _SharedDesign:
    """What a compensated design is for any gain and EM limit: its arrays (``gain`` and
    ``em_limit`` placeholders), the observer poles, ``Bd`` and the unit equilibrium. Read-only."""

    design: CompensatorDesign
    poles: np.ndarray
    bd: np.ndarray
    unit_equilibrium: np.ndarray


@functools.lru_cache(maxsize=DESIGN_CACHE)
def _shared_design(model: ThreeMassModel, ecu: Ecu, observer_bandwidth: float) -> _SharedDesign:
    """The gain-independent design of ``model`` for ``ecu``, computed once per process.

    Keyed by value (both are frozen dataclasses of floats), so equal models and
    dead times share the same arrays; they are made read-only because they are shared.
    """
    poles = _observer_poles(model, observer_bandwidth, ecu.sample_time)
    parts = _model_parts(model, ecu.sample_time)
    shared = _SharedDesign(_design(model, ecu, np.nan, poles, None), poles, parts.bd, parts.unit_equilibrium)
    for f in CompensatorDesign.__dataclass_fields__:
        getattr(shared.design, f).flags.writeable = False
    return shared


@dataclass(frozen=True)
class _ModelParts:
    """What every design of a model at one sample time shares (read-only): its matrices as
    :func:`ajcli.discretize.propagate` keys them, ``(Ad, Bd)`` and the unit equilibrium."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    ad: np.ndarray
    bd: np.ndarray
    unit_equilibrium: np.ndarray

    def propagate(self, which: int | None, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``propagate(a, b, t)`` (``which`` None) or ``propagate(a, b[:, which], t)``: the same cache."""
        return propagate(self.a, self.b if which is None else self.b[:, which], t)


@functools.lru_cache(maxsize=DESIGN_CACHE)
def _model_parts(model: ThreeMassModel, sample_time: float) -> _ModelParts:
    a, b = model.A, model.B
    ad, bd = propagate(a, b, sample_time)
    unit = model.equilibrium(1.0)
    for arr in (a, b, unit):
        arr.flags.writeable = False
    c = np.ravel(model.C)
    c.flags.writeable = False
    return _ModelParts(a, b, c, ad, bd, unit)


@dataclass(frozen=True)
class _ActuatorParts:
    """What every design of a model with one actuator dead time shares (read-only): the plan
    matrix, the ICE step and ``e^{A tau_act}``."""

    plan_matrix: np.ndarray
    ice_step: np.ndarray


@functools.lru_cache(maxsize=DESIGN_CACHE)
def _actuator_parts(model: ThreeMassModel, sample_time: float, tau_act: float) -> _ActuatorParts:
    parts, t = _model_parts(model, sample_time), sample_time
    ad, bd = parts.ad, parts.bd
    e_act, _ = parts.propagate(0, tau_act)
    n_act, mu_act = whole_and_fraction(tau_act, t)
    # planned ICE: whole samples j < n_act seen after tau_act - (j+1) T = (mu_act + n_act-1-j) T, then the part
    e_mu, g_mu = parts.propagate(0, mu_act * t)
    cols, seen = [], e_mu @ bd[:, 0]
    for _ in range(n_act):
        cols.append(seen)
        seen = ad @ seen
    cols = cols[::-1] + [g_mu]
    out = _ActuatorParts(np.column_stack(cols), e_act @ bd[:, 0])
    for arr in (out.plan_matrix, out.ice_step):
        arr.flags.writeable = False
    return out


@functools.lru_cache(maxsize=DESIGN_CACHE)
def _delayed(model: ThreeMassModel, which: int, sample_time: float, tau: float) -> DelayedInput:
    """:func:`ajcli.discretize.delayed_input` of input ``which`` of ``model`` (as MeasuredTimeModel.build), once."""
    parts = _model_parts(model, sample_time)
    return delayed_input(parts.a, parts.b[:, which], sample_time, tau)


class _SeenPowers:
    """``seen(i) = e^{A first} Ad^i`` and the columns ``seen(i) @ int_0^T e^{A v} dv b`` of one input of a
    model, multiplied out one power at a time (as a single design would) and kept for the longer windows."""

    def __init__(self, model: ThreeMassModel, which: int, sample_time: float, first: float):
        a, b = model.A, model.B
        self.ad = propagate(a, b, sample_time)[0]
        self.g_full = propagate(a, b[:, which], sample_time)[1]
        self._seen = [propagate(a, b[:, which], first)[0]]
        self._block = np.zeros((4, 0))
        self._count = 0

    def seen(self, i: int) -> np.ndarray:
        while len(self._seen) <= i:
            self._seen.append(self._seen[-1] @ self.ad)
        return self._seen[i]

    def full(self, count: int) -> np.ndarray:
        """Columns ``seen(i) @ g_full`` for i < ``count``, shape (4, count)."""
        if self._count < count:
            if self._block.shape[1] < count:           # grow by doubling: a sweep asks for ever longer windows
                block = np.zeros((4, max(count, 2 * self._block.shape[1])))
                block[:, :self._count] = self._block[:, :self._count]
                self._block = block
            for i in range(self._count, count):
                self._block[:, i] = self.seen(i) @ self.g_full
            self._count = count
        return self._block[:, :count]


@functools.lru_cache(maxsize=DESIGN_CACHE)
def _observer_poles(model: ThreeMassModel, bandwidth: float, sample_time: float) -> np.ndarray:
    """:func:`observer_poles`, once per model, bandwidth and sample time (read-only)."""
    poles = observer_poles(model, bandwidth, sample_time)
    poles.flags.writeable = False
    return poles


@functools.lru_cache(maxsize=DESIGN_CACHE)
def _seen_powers(model: ThreeMassModel, which: int, sample_time: float, first: float) -> _SeenPowers:
    return _SeenPowers(model, which, sample_time, first)


@functools.lru_cache(maxsize=DESIGN_CACHE)
def _observer(model: ThreeMassModel, sample_time: float, poles: bytes) -> np.ndarray:
    """The observer gain of ``model`` sampled at ``sample_time`` for ``poles`` (complex, as bytes)."""
    ad = propagate(model.A, model.B, sample_time)[0]
    try:
        gain_l = observer_gain(ad, np.ravel(model.C), np.frombuffer(poles, dtype=complex))
    except np.linalg.LinAlgError as err:
        raise DesignError("the observer cannot be designed: the measured output y does not observe "
                          f"every mode of the three-mass model ({err})") from err
    if not np.all(np.isfinite(gain_l)):
        raise DesignError("the observer gain is not finite (the measured output hardly sees a mode)")
    gain_l.flags.writeable = False
    return gain_l


def _design(model: ThreeMassModel, ecu: Ecu, gain: float, poles: np.ndarray,
            em_limit: float | None) -> CompensatorDesign:
    """The arrays of :class:`CompensatorDesign` for one model and one pair of dead times.

    What the designs of a model share (its sampled matrices, the plan matrix of an actuator
    dead time, the delayed inputs of a fraction, the powers of Ad) is computed once per
    process; each design's own work is e^{A (tau_ms + tau_act)} and its two history windows.
    """
    t, tau_ms, tau_act = ecu.sample_time, ecu.measurement_dead_time, ecu.actuator_dead_time
    parts = _model_parts(model, t)
    ice, em = _delayed(model, 0, t, tau_ms), _delayed(model, 1, t, tau_ms + tau_act)   # MeasuredTimeModel.build
    e_horizon, _ = parts.propagate(0, tau_ms + tau_act)
    act = _actuator_parts(model, t, tau_act)

    def history(which: int, length: int, offset: float) -> np.ndarray:
        """Column i: effect at t_k + tau_act of the input ``which`` of sample k-1-i inside the window.

        The input of sample k-1-i acts over [offset - (i+1) T, offset - i T) (relative
        to t_k) and is seen (tau_act - offset + i T) after its end: powers of Ad, shared
        by every design of the model with the same tau_act (:class:`_SeenPowers`).
        """
        out = np.zeros((4, length))
        powers = _seen_powers(model, which, t, tau_act - offset)
        full, part = _window(length, offset, t, tau_ms)
        out[:, :full] = powers.full(full)
        if part is not None:
            out[:, part[0]] = powers.seen(part[0]) @ parts.propagate(which, part[1] + tau_ms)[1]
        return out

    ice_length, em_length = ice.n + 2, em.n + 2
    gain_l = _observer(model, t, np.asarray(poles, dtype=complex).tobytes())
    return CompensatorDesign(
        ad=parts.ad, c=parts.c, observer_gain=gain_l,
        e_horizon=e_horizon, plan_matrix=act.plan_matrix, ice_step=act.ice_step, em_step=parts.bd[:, 1],
        history_ice=history(0, ice_length, 0.0), history_em=history(1, em_length, tau_act),
        ice_n=np.array(ice.n), em_n=np.array(em.n),
        ice_before=ice.before, ice_after=ice.after, em_before=em.before, em_after=em.after,
        gain=np.array(gain), em_limit=np.array(np.inf if em_limit is None else float(em_limit)),
    )


def _window(length: int, offset: float, t: float, tau_ms: float) -> tuple[int, tuple[int, float] | None]:
    """The samples of a history window: how many lie wholly inside ``[-tau_ms, offset)`` (the first
    ones), and (index, end) of the one the window's start cuts, if any."""
    full, part = 0, None              # whole samples inside the window, then the one it cuts
    for i in range(length):
        end = offset - i * t
        start = end - t
        if end <= -tau_ms + 1e-12 * t:
            break
        if start >= -tau_ms:
            full = i + 1
        else:
            part = (i, end)
    return full, part
