"""Exact minimisation of a strictly convex quadratic over a box, for the small problems a decision
solves every gait cycle:

    min_u  1/2 u^T H u + q^T u   subject to   lower <= u <= upper,

H symmetric positive definite (the model tuner's damped Gauss-Newton step, H = J_W^T J_W + lambda I,
always is). The problem then has one minimiser, which `box_qp` finds exactly (up to rounding) with
the primal active-set method for bound constraints (Nocedal & Wright, *Numerical Optimization*,
2nd ed., sec. 16.5, Algorithm 16.3):

1. start from the projection of the unconstrained minimiser, holding the bounds it was clipped to;
2. minimise over the free variables with the held ones fixed at their bounds (a Cholesky solve of
   at most n x n);
3. if that point is inside the box, move there; when every held bound's multiplier has the sign of
   a minimum (the gradient points out of the box there) it is the minimiser, else release the
   bound with the most negative multiplier;
4. if it is not, step toward it until the first bound is met, and hold that bound.

Each step lowers the objective or holds one more bound, so the method ends (a few steps for the
tuner's 12 variables; `MAX_STEPS` bounds it). It is compiled (numba), because in numpy each step
costs about 0.1 ms of per-call overhead and scipy's `lsq_linear` about 0.5-1 ms per problem, the
whole of a real-time decision's budget. `lsq_linear(method="bvls")` also stops after n iterations by
default: on random problems of the tuner's size (12 actions, 8 errors, a box around 0) it fell
short of the minimiser on about 1 in 40 (tests compare both); on the tuner's own steps in three
product runs (115 steps) the two agreed to 4e-15.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["MAX_STEPS", "box_qp"]

MAX_STEPS = 500
"""Active-set steps before `box_qp` gives up (RuntimeError); each holds or releases one bound."""

_OK, _NOT_FINITE, _EMPTY_BOX, _NOT_PD, _NO_END = 0, 1, 2, 3, 4


@njit(cache=True)
def _solve_free(h: np.ndarray, rhs: np.ndarray, free: np.ndarray, out: np.ndarray, work: np.ndarray) -> bool:
    """out[free] = H_FF^-1 rhs[free] by Cholesky; False when H_FF is not positive definite."""
    n = h.shape[0]
    idx = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if free[i]:
            idx[m] = i
            m += 1
    for i in range(m):  # work[:m, :m] = L with L L^T = H_FF
        for j in range(i + 1):
            s = h[idx[i], idx[j]]
            for k in range(j):
                s -= work[i, k] * work[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                work[i, i] = np.sqrt(s)
            else:
                work[i, j] = s / work[j, j]
    y = np.empty(m)
    for i in range(m):  # L y = rhs_F
        s = rhs[idx[i]]
        for k in range(i):
            s -= work[i, k] * y[k]
        y[i] = s / work[i, i]
    for i in range(m - 1, -1, -1):  # L^T z = y
        s = y[i]
        for k in range(i + 1, m):
            s -= work[k, i] * y[k]
        y[i] = s / work[i, i]
    for i in range(m):
        out[idx[i]] = y[i]
    return True


@njit(cache=True)
def _box_qp(h: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, u: np.ndarray,
            max_steps: int) -> int:
    """The method of the module docstring, into ``u``; a status code (0: the minimiser found)."""
    n = h.shape[0]
    for i in range(n):
        if not (np.isfinite(q[i]) and np.isfinite(lo[i]) and np.isfinite(hi[i])):
            return _NOT_FINITE
        if lo[i] > hi[i]:
            return _EMPTY_BOX
        for j in range(n):
            if not np.isfinite(h[i, j]):
                return _NOT_FINITE
    work = np.empty((n, n))
    rhs = np.empty(n)
    target = np.empty(n)
    free = np.ones(n, dtype=np.bool_)
    held = np.zeros(n, dtype=np.int64)  # -1 at the lower bound, +1 at the upper, 0 free
    for i in range(n):
        rhs[i] = -q[i]
    if not _solve_free(h, rhs, free, target, work):
        return _NOT_PD
    for i in range(n):
        if lo[i] == hi[i] or target[i] <= lo[i]:
            held[i], u[i] = -1, lo[i]
        elif target[i] >= hi[i]:
            held[i], u[i] = 1, hi[i]
        else:
            u[i] = target[i]
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(q[i]))
    for _ in range(max_steps):
        for i in range(n):
            free[i] = held[i] == 0
            target[i] = u[i]
        for i in range(n):  # rhs_F = -q_F - H_FW u_W
            if free[i]:
                s = -q[i]
                for j in range(n):
                    if not free[j]:
                        s -= h[i, j] * u[j]
                rhs[i] = s
        if not _solve_free(h, rhs, free, target, work):
            return _NOT_PD
        t_min, k_min = np.inf, -1
        for i in range(n):
            if free[i] and (target[i] < lo[i] or target[i] > hi[i]):
                bound = lo[i] if target[i] < lo[i] else hi[i]
                t = (bound - u[i]) / (target[i] - u[i])
                if t < t_min:
                    t_min, k_min = t, i
        if k_min < 0:  # the free minimum is inside the box: the held bounds' multipliers
            worst, i_worst = -1e-12 * scale, -1
            for i in range(n):
                u[i] = target[i]
            for i in range(n):
                if held[i] != 0 and lo[i] < hi[i]:
                    g = q[i]
                    for j in range(n):
                        g += h[i, j] * u[j]
                    mult = g if held[i] < 0 else -g
                    if mult < worst:
                        worst, i_worst = mult, i
            if i_worst < 0:
                return _OK
            held[i_worst] = 0
            continue
        t_min = max(0.0, t_min)
        for i in range(n):
            if free[i]:
                u[i] = min(hi[i], max(lo[i], u[i] + t_min * (target[i] - u[i])))
        if target[k_min] < lo[k_min]:
            held[k_min], u[k_min] = -1, lo[k_min]
        else:
            held[k_min], u[k_min] = 1, hi[k_min]
    return _NO_END


def box_qp(h: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The minimiser of 1/2 u^T h u + q^T u over lower <= u <= upper (module docstring); ``h`` (n, n)
    symmetric positive definite, ``q``, ``lower``, ``upper`` (n,). ValueError names what is wrong
    with the problem (non-finite values, an empty box, ``h`` not positive definite)."""
    h = np.ascontiguousarray(h, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1)
    lo = np.ascontiguousarray(lower, dtype=np.float64).reshape(-1)
    hi = np.ascontiguousarray(upper, dtype=np.float64).reshape(-1)
    n = q.size
    if h.shape != (n, n) or lo.size != n or hi.size != n:
        raise ValueError(f"box_qp: h is {h.shape}, q has {n} values and the bounds {lo.size} and "
                         f"{hi.size}: expected h of ({n}, {n}) and bounds of {n}")
    u = np.empty(n)
    status = _box_qp(h, q, lo, hi, u, MAX_STEPS)
    if status == _OK:
        return u
    if status == _NOT_FINITE:
        raise ValueError("box_qp: h, q or the bounds contain non-finite values")
    if status == _EMPTY_BOX:
        raise ValueError(f"box_qp: the box is empty: lower {lo.tolist()} must be <= upper {hi.tolist()}")
    if status == _NOT_PD:
        raise ValueError("box_qp: h is not positive definite (the minimiser is not unique)")
    raise RuntimeError(f"box_qp did not end in {MAX_STEPS} steps")  # pragma: no cover

