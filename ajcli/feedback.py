"""Dead-time compensated P feedback on the EM (method.md section 5).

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

from dataclasses import dataclass

import numpy as np
from scipy.signal import place_poles

from .discretize import DelayedInput, delayed_input, propagate, whole_and_fraction, zoh
from .reduction import ThreeMassModel
from .vehicle import Ecu

#: The observer damps each mode to at least this ratio.
OBSERVER_DAMPING = 0.7


def observer_poles(model: ThreeMassModel, bandwidth: float, sample_time: float) -> np.ndarray:
    """Discrete observer poles: each model mode made at least ``bandwidth`` fast and 0.7 damped.

    The second pair is kept at least 1.5 x the bandwidth so that no pole repeats
    (a single-output observer cannot place repeated poles).
    """
    s = np.linalg.eigvals(model.A)
    s = sorted(s[s.imag > 0], key=abs)
    if len(s) != 2:
        raise ValueError("observer_poles expects two oscillatory modes")
    poles = []
    for i, si in enumerate(s):
        wn = max(abs(si), bandwidth * (1.0, 1.5)[i])
        zeta = max(-si.real / abs(si), OBSERVER_DAMPING)
        pc = wn * (-zeta + 1j * np.sqrt(1 - zeta ** 2))
        poles += [pc, np.conj(pc)]
    return np.exp(np.array(poles) * sample_time)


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


class CompensatedFeedback:
    """The EM feedback of the ICE ECU: observer, predictor and P law.

    Steps like an ECU task: :meth:`step` takes the (delayed) measurement and the
    planned ICE torques and returns the EM command; it keeps its own buffers.
    States carry an optional leading batch shape, so many cases with the same
    dead times advance together.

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
        self.model, self.ecu, self.gain, self.em_limit = model, ecu, float(gain), em_limit
        a, b, c = model.A, model.B, model.C
        t = ecu.sample_time
        self.plant = MeasuredTimeModel.build(a, b, c, ecu)
        self.c = np.ravel(c)
        self.ad, self.bd = zoh(a, b, t)
        self.poles = observer_poles(model, observer_bandwidth, t)
        self.observer_gain = place_poles(self.ad.T, self.c[:, None], self.poles).gain_matrix.ravel()
        horizon = ecu.measurement_dead_time + ecu.actuator_dead_time
        self.e_horizon, _ = propagate(a, b[:, 0], horizon)
        e_act, _ = propagate(a, b[:, 0], ecu.actuator_dead_time)
        self.ice_step = e_act @ self.bd[:, 0]          # u_ice[k] over [t_k, t_k+1], seen at t_k+1 + tau_act
        self.em_step = self.bd[:, 1]                   # u_em[k] over its own sample
        n_act, mu_act = whole_and_fraction(ecu.actuator_dead_time, t)
        cols = [propagate(a, b[:, 0], ecu.actuator_dead_time - (j + 1) * t)[0] @ self.bd[:, 0]
                for j in range(n_act)]
        cols.append(propagate(a, b[:, 0], mu_act * t)[1])
        self.plan_matrix = np.column_stack(cols)       # W: planned ICE over [t_k, t_k + tau_act]
        self.plan_length = n_act + 1
        self.ice_length = self.plant.ice.n + 2
        self.em_length = self.plant.em.n + 2
        self._history_ice, self._history_em = self._history_matrices(a, b)

    def _history_matrices(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Effect at t_k + tau_act of each stored input over the window [t_k - tau_ms, t_k + tau_act).

        Column i belongs to sample k-1-i. Used to start consistently and for
        analysis; the running window term must always equal their sum.
        """
        t, tau_ms, tau_act = self.ecu.sample_time, self.ecu.measurement_dead_time, self.ecu.actuator_dead_time

        def columns(column: np.ndarray, length: int, offset: float) -> np.ndarray:
            out = np.zeros((4, length))
            for i in range(length):
                start = -(i + 1) * t + offset
                end = start + t
                if end <= -tau_ms + 1e-12 * t:
                    continue
                e, _ = propagate(a, column, tau_act - end)
                _, g = propagate(a, column, end - max(start, -tau_ms))
                out[:, i] = e @ g
            return out

        return columns(b[:, 0], self.ice_length, 0.0), columns(b[:, 1], self.em_length, tau_act)

    def window_from_history(self, ice_hist: np.ndarray, em_hist: np.ndarray) -> np.ndarray:
        """The window term computed afresh from input histories (newest first, index 0 = k-1)."""
        return ice_hist @ self._history_ice.T + em_hist @ self._history_em.T

    # ------------------------------------------------------------------ state
    def reset(self, u_ice0: float | np.ndarray, batch: tuple[int, ...] = ()) -> None:
        """Start at rest: the model in equilibrium under ``u_ice0``, no EM torque."""
        u0 = np.broadcast_to(np.asarray(u_ice0, dtype=float), batch)
        x_eq = u0[..., None] * self.model.equilibrium(1.0)
        self.xi = x_eq.copy()
        self.ice_hist = np.repeat(u0[..., None], self.ice_length, axis=-1)
        self.em_hist = np.zeros(batch + (self.em_length,))
        self.window = self.window_from_history(self.ice_hist, self.em_hist)

    def predict(self, ice_plan: np.ndarray) -> np.ndarray:
        """Predicted state at ``t_k + tau_act`` given the ICE plan for samples k.. k + n_act."""
        return self.xi @ self.e_horizon.T + self.window + ice_plan @ self.plan_matrix.T

    def step(self, y_measured: np.ndarray, ice_plan: np.ndarray, reference: np.ndarray | float = 0.0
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

        Returns
        -------
        u_em : float or array (batch)
        """
        ice_plan = np.asarray(ice_plan, dtype=float)
        x_pred = self.predict(ice_plan)
        u = self.gain * (reference - x_pred @ self.c)
        if self.em_limit is not None:
            u = np.clip(u, -self.em_limit, self.em_limit)
        # shift the input histories (index 0 = sample k)
        self.ice_hist = np.concatenate([ice_plan[..., :1], self.ice_hist[..., :-1]], axis=-1)
        self.em_hist = np.concatenate([np.asarray(u, dtype=float)[..., None], self.em_hist[..., :-1]], axis=-1)
        g = self.plant.input_term(self.ice_hist, self.em_hist)
        innovation = y_measured - self.xi @ self.c
        self.xi = self.xi @ self.ad.T + g + innovation[..., None] * self.observer_gain
        self.window = (self.window @ self.ad.T + ice_plan[..., :1] * self.ice_step
                       + np.asarray(u)[..., None] * self.em_step - g @ self.e_horizon.T)
        return u

    # ------------------------------------------------------------------ analysis
    def state_feedback_eigenvalues(self) -> np.ndarray:
        """eig(Ad - Bd_EM K C): the loop as if there were no dead time."""
        return np.linalg.eigvals(self.ad - self.gain * np.outer(self.bd[:, 1], self.c))

    def expected_eigenvalues(self) -> np.ndarray:
        """What the nominal closed loop's non-zero eigenvalues must be: state feedback and observer."""
        return np.concatenate([self.state_feedback_eigenvalues(), self.poles])

    def closed_loop_matrix(self, a: np.ndarray | None = None, b: np.ndarray | None = None,
                           c: np.ndarray | None = None) -> np.ndarray:
        """The linear closed loop of this controller with a plant (default: its own model).

        Built by stepping plant and controller from each unit state (ICE torque
        and reference zero), so it is exactly what :meth:`step` does. State: the
        plant at the measurement instants, the observer, the EM command history
        (the window term follows from that history, the ICE history is zero).
        """
        if a is None:
            a, b, c = self.model.A, self.model.B, self.model.C
        plant = MeasuredTimeModel.build(a, b, c, self.ecu)
        n_p = plant.ad.shape[0]
        size = n_p + 4 + self.em_length
        phi = np.empty((size, size))
        zero_plan = np.zeros(self.plan_length)
        no_ice = np.zeros(self.ice_length)
        saved = (self.xi, self.window, self.ice_hist, self.em_hist) if hasattr(self, "xi") else None
        for j in range(size):
            s = np.zeros(size)
            s[j] = 1.0
            xi_p = s[:n_p]
            self.xi, self.em_hist, self.ice_hist = s[n_p:n_p + 4].copy(), s[n_p + 4:].copy(), no_ice.copy()
            self.window = self.window_from_history(self.ice_hist, self.em_hist)
            self.step(plant.c @ xi_p, zero_plan, 0.0)
            xi_p_next = plant.ad @ xi_p + plant.input_term(self.ice_hist, self.em_hist)
            phi[:, j] = np.concatenate([xi_p_next, self.xi, self.em_hist])
        if saved is not None:
            self.xi, self.window, self.ice_hist, self.em_hist = saved
        return phi
