"""The linear-quadratic regulator of a fitted linear F_s: the cart-pole's model-based baseline and
the policy u'(x) = argmin_u Q'(x, u) its knowledge-initialised learner is fitted to.

For x' = A x + B u (+ c) and the cost sum_k gamma^k (x_k' Q x_k + u_k' R u_k), the discounted
Riccati equation is the undiscounted one for (sqrt(gamma) A, sqrt(gamma) B), solved by
`scipy.linalg.solve_discrete_are`; the gain is K = gamma (R + gamma B' P B)^-1 B' P A and the
policy u = clip(-K x, low, high), box-constrained to the action space. The offset c of an affine
fit is left out: the regulator acts on deviations from the origin, the cart-pole's upright rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

__all__ = ["LQRPolicy", "lqr"]


@dataclass(frozen=True)
class LQRPolicy:
    """u = clip(-K x, low, high) with the Riccati solution P (the quadratic cost-to-go x' P x) of the
    weights Q (state) and R (action) it was solved for."""

    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    low: float = -1.0
    high: float = 1.0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return np.clip(-(x @ self.K.T), self.low, self.high)


def lqr(A: np.ndarray, B: np.ndarray, state_weight: np.ndarray, action_weight: np.ndarray,
        gamma: float = 1.0, low: float = -1.0, high: float = 1.0) -> LQRPolicy:
    """The discounted LQR of (A, B) for the weights Q = `state_weight`, R = `action_weight`."""
    A = np.atleast_2d(np.asarray(A, dtype=np.float64))
    B = np.asarray(B, dtype=np.float64).reshape(A.shape[0], -1)
    Q = np.atleast_2d(np.asarray(state_weight, dtype=np.float64))
    R = np.atleast_2d(np.asarray(action_weight, dtype=np.float64))
    n, m = B.shape
    if A.shape != (n, n) or Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"shapes A {A.shape}, B {B.shape}, Q {Q.shape}, R {R.shape} do not fit together")
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} contains non-finite values")
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma = {gamma!r} is not allowed: it must lie in (0, 1]")
    if np.any(np.linalg.eigvalsh((R + R.T) / 2) <= 0):
        raise ValueError("action_weight R must be positive definite")
    if not low < high:
        raise ValueError(f"low = {low!r} must be below high = {high!r}")
    g = np.sqrt(gamma)
    P = scipy.linalg.solve_discrete_are(g * A, g * B, Q, R)
    K = gamma * np.linalg.solve(R + gamma * B.T @ P @ B, B.T @ P @ A)
    return LQRPolicy(K=K, P=P, Q=Q, R=R, low=float(low), high=float(high))
