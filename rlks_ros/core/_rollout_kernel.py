"""Compiled eq. 23 for the common case: a linear F_s, the failure cost and a one-agent dHDP actor.

`ModelRolloutKnowledge.value` uses it when it applies and its own numpy loop otherwise; a test
checks that both give the same values. Each row is rolled out alone (a failed row adds nothing
after its failure, as in the batched loop), in the arithmetic order of
`LinearDynamics.predict_unchecked` (x Wx, plus u Wu, plus c) and of the actor kernel.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._dhdp_kernels import actor_forward

__all__ = ["failure_rollout"]


@njit(cache=True)
def failure_rollout(wx: np.ndarray, wu: np.ndarray, c: np.ndarray, bounds: np.ndarray,
                    X: np.ndarray, U: np.ndarray, Wa1: np.ndarray, Wa2: np.ndarray,
                    scale: np.ndarray, gamma: float, horizon: int) -> np.ndarray:
    """Q'(x, u) = sum_j gamma^j [x_{j+1} leaves the box], stopped at the failure (eq. 23), for
    rows X (K, n), U (K, m); u_j = pi(x_j / scale) for j >= 1."""
    K, n = X.shape
    m = U.shape[1]
    ha = Wa1.shape[0]
    out = np.zeros(K)
    x = np.empty(n)
    u = np.empty(m)
    xn = np.empty(n)
    xs = np.empty(n)
    g = np.empty(ha)
    for r in range(K):
        for i in range(n):
            x[i] = X[r, i]
        for k in range(m):
            u[k] = U[r, k]
        disc = 1.0
        total = 0.0
        for j in range(horizon):
            fail = False
            for k in range(n):
                a = 0.0
                for i in range(n):
                    a += x[i] * wx[i, k]
                b = 0.0
                for i in range(m):
                    b += u[i] * wu[i, k]
                xn[k] = a + b + c[k]
                if abs(xn[k]) > bounds[k]:
                    fail = True
            if fail:
                total += disc
                break
            if j == horizon - 1:
                break
            disc *= gamma
            for i in range(n):
                x[i] = xn[i]
                xs[i] = x[i] / scale[i]
            actor_forward(Wa1, Wa2, xs, g, u)
        out[r] = total
    return out
