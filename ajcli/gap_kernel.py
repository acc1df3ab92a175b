"""The switched (dead-zone) terms of ``lash_aware``'s gap-aware feedback, compiled (numba).

``lash_control._GapAwareBank`` runs the dead-time compensated feedback
(feedback.py) on the three-mass model with a dead zone in c2. The linear parts
stay the compensator's; per ECU sample k the dead zone adds, per case,

- to the observer's next state: ``w(xi) gamma_w + gamma_l``, the c2 torque that
  the dead zone changes against the linear spring-damper (:func:`dead_zone_torque`),
  held over the sample, and the road load;
- to the predicted state: the *prediction offset*, switched minus linear
  prediction from the observer's ``xi`` over the case's ``horizon`` samples (the
  dead times), with the inputs that act over them (the ICE torques applied and
  planned, the EM commands given). Where the observer and the quick prediction
  are both firmly beyond the gap (by CONTACT_MARGIN of its half width) the
  offset is the constant of that side of the gap (:func:`contact_offsets`).

This module is the one implementation of these terms: the numpy loop calls
:func:`gap_terms` for a batch, the simulation kernel :func:`ecu_terms` and
:func:`add_observer` in its ECU step (on the controller's tapped form, kernel.py).
Both read the inputs from the same rows: the ICE torque of every sample (``ice``,
``u_ice[j < 0] = u_ice[0]``) and the EM commands given so far (``em``).
The firm-contact test is made per case, so a case's commands do not depend on the
other cases of its batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .jit import KERNEL_COMPILE

__all__ = ["CONTACT_MARGIN", "GapForm", "dead_zone_torque", "contact_offsets", "gap_terms", "kernel_args",
           "ecu_terms", "add_observer"]

#: The prediction takes the constant contact offset when the observer's and the predicted gap
#: position are beyond the gap by this share of its half width (firm contact over the horizon).
CONTACT_MARGIN = 0.5
#: Compiled as the kernel is (jit.py).
_COMPILE = KERNEL_COMPILE


@dataclass(frozen=True)
class GapForm:
    """The switched model of some cases, leading axis = case (lash_control._GapAwareBank builds it).

    ``active`` (n,) whether the case has it (False: a plain tapped controller);
    ``feedforward`` (n, samples) the planned EM torque commanded with the feedback;
    the switched model sampled at T0, ``x+ = ad x + bd u + gamma_w w(x) + gamma_l``:
    ``ad`` (n, 4, 4), ``bd`` (n, 4, 2), ``gamma_w``, ``gamma_l`` (n, 4);
    ``half_gap``, ``c2``, ``d2`` (n,); ``n_ms`` whole samples of the design's
    measurement dead time and ``horizon`` samples of the prediction (n,);
    ``contact`` (n, 2, 4) the firm-contact offsets on the positive and negative side;
    the compensator's ``c`` (n, 4), ``e_horizon`` (n, 4, 4) and ``plan_matrix``
    (n, 4, P); ``known`` (n, samples): whether the ECU knows the plan at each sample.
    """

    active: np.ndarray
    feedforward: np.ndarray
    ad: np.ndarray
    bd: np.ndarray
    gamma_w: np.ndarray
    gamma_l: np.ndarray
    half_gap: np.ndarray
    c2: np.ndarray
    d2: np.ndarray
    n_ms: np.ndarray
    horizon: np.ndarray
    contact: np.ndarray
    c: np.ndarray
    e_horizon: np.ndarray
    plan_matrix: np.ndarray
    known: np.ndarray

    @property
    def size(self) -> int:
        return self.active.shape[0]

    @classmethod
    def absent(cls, size: int, samples: int, plan_length: int = 1) -> GapForm:
        """``size`` cases without a switched model (inactive, zeros)."""
        z = np.zeros
        return cls(z(size, bool), z((size, samples)), z((size, 4, 4)), z((size, 4, 2)), z((size, 4)), z((size, 4)),
                   z(size), z(size), z(size), z(size, np.int64), z(size, np.int64), z((size, 2, 4)), z((size, 4)),
                   z((size, 4, 4)), z((size, 4, plan_length)), z((size, samples), bool))

    @staticmethod
    def concatenate(parts: list[GapForm]) -> GapForm:
        """The cases of all ``parts`` in order (plan matrices zero-padded to the longest)."""
        length = max(p.plan_matrix.shape[-1] for p in parts)
        fields = {}
        for name in GapForm.__dataclass_fields__:
            arrays = [getattr(p, name) for p in parts]
            if name == "plan_matrix":
                arrays = [np.concatenate([a, np.zeros(a.shape[:-1] + (length - a.shape[-1],))], -1) for a in arrays]
            fields[name] = np.concatenate(arrays)
        return GapForm(**fields)

    def take(self, rows: np.ndarray) -> GapForm:
        """The cases ``rows``."""
        return GapForm(**{f: getattr(self, f)[rows] for f in self.__dataclass_fields__})

    def arrays(self) -> tuple:
        """The fields as the compiled functions take them (contiguous, fixed dtypes)."""
        c = np.ascontiguousarray
        out = []
        for name in GapForm.__dataclass_fields__:
            a = getattr(self, name)
            dtype = bool if name in ("active", "known") else (np.int64 if name in ("n_ms", "horizon") else float)
            out.append(c(a, dtype=dtype))
        return tuple(out)


def kernel_args(form: GapForm | None, lanes: int, samples: int) -> tuple:
    """The arrays :func:`ecu_terms` reads for the kernel's ``lanes`` (all inactive without ``form``).

    Parameters
    ----------
    form : GapForm or None
        The lanes' switched models, one case per lane; None: no lane has one.
    lanes, samples : int
        The kernel call's lanes and ECU samples (used without ``form``).

    Returns
    -------
    tuple of numpy.ndarray
        :meth:`GapForm.arrays`.
    """
    return (form if form is not None else GapForm.absent(lanes, samples)).arrays()


# ------------------------------------------------------------------------------------------- the terms
@njit(inline="always", **_COMPILE)
def dead_zone_torque(g: float, rate: float, half_gap: float, c2: float, d2: float) -> float:
    """What the dead zone changes in the c2 torque against the linear spring-damper (N m), at gap position
    ``g`` (rad, the model's dphi2) and its rate.

    Parameters
    ----------
    g : float
        Gap position (rad): the three-mass model's twist of c2.
    rate : float
        Its rate (rad/s).
    half_gap : float
        Half the lash (rad, reflected to the model's c2).
    c2, d2 : float
        The model's stiffness (N m/rad) and damping (N m s/rad) of c2.

    Returns
    -------
    float
        The torque of the dead zone's spring-damper minus the linear one's (N m): ``-c2 g - d2 rate``
        inside the gap, ``-c2 half_gap sign(g)`` beyond it.
    """
    contact = abs(g) > half_gap
    sign = 1.0 if g > 0 else (-1.0 if g < 0 else 0.0)
    spring = sign * max(abs(g) - half_gap, 0.0)
    return c2 * (spring - g) + d2 * ((1.0 if contact else 0.0) - 1.0) * rate


@njit(inline="always", **_COMPILE)
def _switched_into(x: np.ndarray, i: int, gamma_w: np.ndarray, gamma_l: np.ndarray, half_gap: np.ndarray, c2: np.ndarray, d2: np.ndarray,
                   out: np.ndarray) -> None:
    """out = w(x) gamma_w + gamma_l: what the dead zone and the road load add to one sample step of case i."""
    w = dead_zone_torque(x[1], x[3], half_gap[i], c2[i], d2[i])
    for r in range(4):
        out[r] = w * gamma_w[i, r] + gamma_l[i, r]


@njit(**_COMPILE)
def contact_offsets(ad: np.ndarray, gamma_w: np.ndarray, gamma_l: np.ndarray, half_gap: np.ndarray, c2: np.ndarray, d2: np.ndarray,
                    horizon: np.ndarray) -> np.ndarray:
    """The prediction offset in firm contact (n, 2, 4): positive side, negative side.

    In contact beyond the gap the dead zone only shifts the spring, so each sample adds the
    same switched term (taken at twice the half gap), propagated over the case's horizon.

    Parameters
    ----------
    ad, gamma_w, gamma_l, half_gap, c2, d2, horizon : numpy.ndarray
        The :class:`GapForm` fields of the same names, leading axis = case.

    Returns
    -------
    numpy.ndarray
        (n, 2, 4): per case the offset with the gap closed on the positive side, then the negative.
    """
    n = half_gap.shape[0]
    out = np.zeros((n, 2, 4))
    x = np.zeros(4)
    per_step = np.empty(4)
    total = np.empty(4)
    nxt = np.empty(4)
    for i in range(n):
        for s in range(2):
            x[1] = (2.0 if s == 0 else -2.0) * half_gap[i]
            _switched_into(x, i, gamma_w, gamma_l, half_gap, c2, d2, per_step)
            for r in range(4):
                total[r] = 0.0
            for _ in range(horizon[i]):
                for r in range(4):
                    v = 0.0
                    for m in range(4):
                        v += ad[i, r, m] * total[m]
                    nxt[r] = v + per_step[r]
                for r in range(4):
                    total[r] = nxt[r]
            for r in range(4):
                out[i, s, r] = total[r]
    return out


@njit(**_COMPILE)
def _case_terms(i: int, k: int, xi: np.ndarray, window: np.ndarray, ice: np.ndarray, em: np.ndarray, active: np.ndarray, feedforward: np.ndarray,
                ad: np.ndarray, bd: np.ndarray, gamma_w: np.ndarray, gamma_l: np.ndarray, half_gap: np.ndarray, c2: np.ndarray, d2: np.ndarray,
                n_ms: np.ndarray, horizon: np.ndarray, contact: np.ndarray, c: np.ndarray, e_horizon: np.ndarray, plan_matrix: np.ndarray,
                known: np.ndarray, offset: np.ndarray, observer: np.ndarray, x_s: np.ndarray, x_l: np.ndarray, step_s: np.ndarray) -> None:
    """Prediction offset and observer term of case i at sample k (module docstring), into ``offset`` and
    ``observer`` (4,). ``xi``, ``window``: the compensator's state; ``ice``, ``em``: the case's rows."""
    samples = ice.shape[0]
    plan_length = plan_matrix.shape[2]
    _switched_into(xi, i, gamma_w, gamma_l, half_gap, c2, d2, observer)
    # the quick test: observer and linear prediction + contact offset firmly on one side of the gap
    g = xi[1]
    side = 0 if g >= 0 else 1
    sign = 1.0 if g >= 0 else -1.0
    quick = 0.0
    for m in range(4):
        quick += e_horizon[i, 1, m] * xi[m]
    quick += window[1]
    planned = 0.0
    for p in range(plan_length):
        planned += plan_matrix[i, 1, p] * (ice[min(k + p, samples - 1)] if known[i, k] else ice[k])
    quick = quick + planned + contact[i, side, 1]
    margin = (1.0 + CONTACT_MARGIN) * half_gap[i]
    if sign * g > margin and sign * quick > margin:
        for r in range(4):
            offset[r] = contact[i, side, r]
        return
    for r in range(4):
        x_s[r] = xi[r]
        x_l[r] = xi[r]
    n_i = n_ms[i]
    for j in range(horizon[i]):
        s = k - n_i + j                         # the sample whose ICE torque acts over step j
        if s < k:
            u_ice = ice[max(s, 0)]
        else:
            p = min(s - k, plan_length - 1)
            u_ice = ice[min(k + p, samples - 1)] if known[i, k] else ice[k]
        e = k - horizon[i] + j                  # the EM command that acts over step j
        u_em = em[e] if e >= 0 else 0.0
        _switched_into(x_s, i, gamma_w, gamma_l, half_gap, c2, d2, step_s)
        for r in range(4):
            inputs = bd[i, r, 0] * u_ice + bd[i, r, 1] * u_em
            vs = 0.0
            vl = 0.0
            for m in range(4):
                vs += ad[i, r, m] * x_s[m]
                vl += ad[i, r, m] * x_l[m]
            step_s[r] = vs + inputs + step_s[r]
            offset[r] = vl + inputs              # the linear step, kept here until both are done
        for r in range(4):
            x_s[r] = step_s[r]
            x_l[r] = offset[r]
    for r in range(4):
        offset[r] = x_s[r] - x_l[r]


@njit(**_COMPILE)
def gap_terms(k: int, xi: np.ndarray, window: np.ndarray, ice: np.ndarray, em: np.ndarray, active: np.ndarray, feedforward: np.ndarray, ad: np.ndarray,
              bd: np.ndarray, gamma_w: np.ndarray, gamma_l: np.ndarray, half_gap: np.ndarray, c2: np.ndarray, d2: np.ndarray, n_ms: np.ndarray,
              horizon: np.ndarray, contact: np.ndarray, c: np.ndarray, e_horizon: np.ndarray, plan_matrix: np.ndarray,
              known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Prediction offsets and observer terms (n, 4) of a batch at sample k (the numpy loop's ECU step).

    Parameters
    ----------
    k : int
        The ECU sample.
    xi, window : numpy.ndarray
        (n, 4): the compensator's observer state and running window term per case.
    ice : numpy.ndarray
        (n, samples): the ICE torque of every sample per case.
    em : numpy.ndarray
        (n, samples): the EM commands given before ``k`` per case.
    active, feedforward, ad, bd, gamma_w, gamma_l, half_gap, c2, d2, n_ms, horizon, contact, c, \
e_horizon, plan_matrix, known : numpy.ndarray
        :meth:`GapForm.arrays`, in that order.

    Returns
    -------
    offset, observer : numpy.ndarray
        (n, 4) each: the prediction offset added to the predicted state, and the switched
        term added to the observer's next state.
    """
    n = xi.shape[0]
    offset = np.empty((n, 4))
    observer = np.empty((n, 4))
    x_s, x_l, step_s = np.empty(4), np.empty(4), np.empty(4)
    for i in range(n):
        _case_terms(i, k, xi[i], window[i], ice[i], em[i], active, feedforward, ad, bd, gamma_w, gamma_l, half_gap,
                    c2, d2, n_ms, horizon, contact, c, e_horizon, plan_matrix, known, offset[i], observer[i], x_s,
                    x_l, step_s)
    return offset, observer


@njit(**_COMPILE)
def ecu_terms(gap: tuple, k: int, q: np.ndarray, u_own: np.ndarray, u_ice: np.ndarray, output: np.ndarray, u_ff: np.ndarray,
              observer: np.ndarray) -> None:
    """The kernel's ECU step, lanes with a switched model (``gap``: :func:`kernel_args`): ``output[lane]``
    (C q) gains c . prediction offset, ``u_ff[lane]`` the planned EM torque, ``observer[:, lane]`` the
    observer term (:func:`add_observer`). ``q`` (states, lanes) holds [xi, window, ...] of each lane's
    compensator; ``u_own``, ``u_ice`` (samples, lanes) its commands and the ICE torques.

    Parameters
    ----------
    gap : tuple of numpy.ndarray
        :func:`kernel_args` of the kernel's lanes.
    k : int
        The ECU sample.
    q : numpy.ndarray
        (states, lanes): the controllers' states, read.
    u_own, u_ice : numpy.ndarray
        (samples, lanes): the lanes' EM commands so far and their ICE torques.
    output, u_ff : numpy.ndarray
        (lanes,): updated in place on the lanes with a switched model (see above).
    observer : numpy.ndarray
        (4, lanes): set in place on those lanes, for :func:`add_observer`.
    """
    active, feedforward, c = gap[0], gap[1], gap[12]
    work = np.empty((7, 4))
    xi, window, offset, terms, x_s, x_l, step_s = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    for lane in range(active.shape[0]):
        if not active[lane]:
            continue
        for r in range(4):
            xi[r] = q[r, lane]
            window[r] = q[4 + r, lane]
        _case_terms(lane, k, xi, window, u_ice[:, lane], u_own[:, lane], *gap, offset, terms, x_s, x_l, step_s)
        extra = 0.0
        for r in range(4):
            extra += c[lane, r] * offset[r]
            observer[r, lane] = terms[r]
        output[lane] += extra
        u_ff[lane] = feedforward[lane, k]


@njit(**_COMPILE)
def add_observer(gap: tuple, q: np.ndarray, observer: np.ndarray) -> None:
    """After the kernel's state update: ``q[0:4, lane] += observer[:, lane]`` on the lanes with a switched model.

    Parameters
    ----------
    gap : tuple of numpy.ndarray
        :func:`kernel_args` of the kernel's lanes (its first array says which are active).
    q : numpy.ndarray
        (states, lanes): the controllers' states, updated in place.
    observer : numpy.ndarray
        (4, lanes): :func:`ecu_terms`' observer terms.
    """
    active = gap[0]
    for lane in range(active.shape[0]):
        if active[lane]:
            for r in range(4):
                q[r, lane] += observer[r, lane]
