"""Frequency responses of SISO state-space systems, evaluated fast and safely."""

from __future__ import annotations

import numpy as np

__all__ = ["MODAL_CONDITION_LIMIT", "TransferFunction", "siso_response"]

#: Above this condition number of the eigenvector matrix the modal form is not trusted
#: (e.g. the Jordan blocks of delay chains) and every frequency is solved directly.
MODAL_CONDITION_LIMIT = 1e6


class TransferFunction:
    """``c (sI - A)^-1 b + d`` at any complex ``s``, from poles and residues when A is safely
    diagonalisable, else by batched linear solves. The decomposition is computed once."""

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float = 0.0):
        self.a = np.asarray(a, dtype=float)
        self.b = np.ravel(b).astype(float)
        self.c = np.ravel(c).astype(float)
        self.d = float(d)
        self.modal = None
        if self.a.size:
            lam, vec = np.linalg.eig(self.a)
            if np.linalg.cond(vec) <= MODAL_CONDITION_LIMIT:
                self.modal = (lam, (self.c @ vec) * np.linalg.solve(vec, self.b))

    def at(self, s: complex) -> complex:
        """The response at one complex frequency, without the array set-up (root finders call this)."""
        if self.modal is not None:
            lam, residues = self.modal
            return complex((residues / (s - lam)).sum() + self.d)
        return complex(self(np.array([s]))[0])

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        if self.a.size == 0:
            return np.full(s.shape, self.d, dtype=complex)
        if self.modal is not None:
            lam, residues = self.modal
            return (residues[None, :] / (s[:, None] - lam[None, :])).sum(axis=1) + self.d
        n = self.a.shape[0]
        out = np.empty(s.shape, dtype=complex)
        chunk = max(1, 2_000_000 // (n * n))
        for i in range(0, s.size, chunk):
            part = s[i:i + chunk]
            lhs = part[:, None, None] * np.eye(n)[None] - self.a[None]
            rhs = np.broadcast_to(self.b, (part.size, n))[..., None]
            out[i:i + chunk] = np.linalg.solve(lhs, rhs)[..., 0] @ self.c
        return out + self.d


def siso_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``c (sI - A)^-1 b`` at each complex frequency in ``s``."""
    return TransferFunction(a, b, c)(s)
