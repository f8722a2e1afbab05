"""Compiled inner loops of dHDP (eqs. 75-77) for one agent; see `dhdp.py` for the algorithm.

Why compiled: the networks are tiny (5-6-1 and 4-6-1 for the cart-pole) and one time step may
run up to N_c + N_a = 150 sequential gradient cycles. In eager torch every cycle costs about
forty tensor operations of ~2 us overhead each, so a step took about 1 ms and the paper's
300-run sweeps hours. These kernels do the same arithmetic on the memory of the agent's torch
parameter tensors (no copies) in about a microsecond per cycle. `tests/core/test_dhdp.py` checks
every gradient step here against torch autograd on the torch modules of the same weights.

Shapes (one agent): Wc1 (hc, n+m), Wc2 (1, hc), Wa1 (ha, n), Wa2 (m, ha); x is the normalised
state (n,), u the action (m,). Hidden units are bipolar sigmoids f(v) = tanh(v / 2) with
f'(v) = (1 - f^2) / 2; the actor output is tanh.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["actor_forward", "critic_forward", "critic_cycles", "actor_cycles", "actor_cycles_guided",
           "act_batch", "q_batch", "critic_step", "replay_sweep", "all_finite"]


@njit(cache=True)
def _limit(w: np.ndarray, limit: float) -> None:
    """Keep a layer's largest |weight| at most |limit|. limit > 0: Si & Wang's normalisation,
    the layer is divided by its largest |weight| once that exceeds the limit (back to 1);
    limit < 0: the layer is scaled back to |limit| instead (its largest |weight| becomes |limit|),
    which keeps the network's range when the limit is above 1."""
    big = np.max(np.abs(w))
    lim = abs(limit)
    if big > lim:
        if limit > 0:
            w /= big
        else:
            w *= lim / big


@njit(cache=True)
def actor_forward(Wa1: np.ndarray, Wa2: np.ndarray, x: np.ndarray,
                  g: np.ndarray, u: np.ndarray) -> None:
    """u = tanh(Wa2 f(Wa1 x)); writes hidden g and output u."""
    ha, n = Wa1.shape
    m = Wa2.shape[0]
    for j in range(ha):
        s = 0.0
        for i in range(n):
            s += Wa1[j, i] * x[i]
        g[j] = np.tanh(0.5 * s)
    for k in range(m):
        s = 0.0
        for j in range(ha):
            s += Wa2[k, j] * g[j]
        u[k] = np.tanh(s)


@njit(cache=True)
def critic_forward(Wc1: np.ndarray, Wc2: np.ndarray, x: np.ndarray, u: np.ndarray,
                   h: np.ndarray) -> float:
    """Q_hat(x, u) = Wc2 f(Wc1 [x; u]); writes hidden h."""
    hc = Wc1.shape[0]
    n = x.shape[0]
    m = u.shape[0]
    q = 0.0
    for j in range(hc):
        s = 0.0
        for i in range(n):
            s += Wc1[j, i] * x[i]
        for k in range(m):
            s += Wc1[j, n + k] * u[k]
        h[j] = np.tanh(0.5 * s)
        q += Wc2[0, j] * h[j]
    return q


@njit(cache=True)
def critic_cycles(Wc1: np.ndarray, Wc2: np.ndarray, x: np.ndarray, u: np.ndarray, target: float,
                  lr: float, max_cycles: int, tol: float, limit: float) -> tuple[float, int]:
    """Gradient steps on E_c = e_c^2 / 2, e_c = target - Q_hat(x, u)  (eqs. 75-76).

    Stops before a step once E_c < tol; returns (last e_c, steps taken). The target (R' plus the
    discounted bootstrap) is held fixed, so the gradient of E_c is -e_c dQ_hat/dW.
    """
    hc = Wc1.shape[0]
    return _critic_cycles(Wc1, Wc2, x, u, target, lr, max_cycles, tol, limit, np.empty(hc), np.empty(hc))


@njit(cache=True)
def _critic_cycles(Wc1: np.ndarray, Wc2: np.ndarray, x: np.ndarray, u: np.ndarray, target: float,
                   lr: float, max_cycles: int, tol: float, limit: float, h: np.ndarray,
                   dv: np.ndarray) -> tuple[float, int]:
    """`critic_cycles` with its scratch arrays h, dv (hc,) given (the replay sweep's, once per sweep)."""
    hc = Wc1.shape[0]
    n = x.shape[0]
    m = u.shape[0]
    e = 0.0
    used = 0
    for _ in range(max_cycles):
        e = target - critic_forward(Wc1, Wc2, x, u, h)
        if 0.5 * e * e <= tol:
            break
        used += 1
        for j in range(hc):
            dv[j] = lr * e * Wc2[0, j] * 0.5 * (1.0 - h[j] * h[j])
        for j in range(hc):
            Wc2[0, j] += lr * e * h[j]
        _limit(Wc2, limit)
        for j in range(hc):
            for i in range(n):
                Wc1[j, i] += dv[j] * x[i]
            for k in range(m):
                Wc1[j, n + k] += dv[j] * u[k]
        _limit(Wc1, limit)
    return e, used


@njit(cache=True)
def actor_cycles(Wa1: np.ndarray, Wa2: np.ndarray, Wc1: np.ndarray, Wc2: np.ndarray,
                 x: np.ndarray, lr: float, max_cycles: int, tol: float, limit: float) -> int:
    """Gradient steps on E_a = Q_hat(x, pi(x))^2 / 2  (eq. 77), the critic held fixed.

    dE_a/du = Q dQ/du with dQ/du = sum_j Wc2_j f'_j Wc1[j, n:], back-propagated through the tanh
    output and the hidden layer of the actor. Stops before a step once E_a < tol.
    """
    m = Wa2.shape[0]
    return actor_cycles_guided(Wa1, Wa2, Wc1, Wc2, x, lr, max_cycles, tol, limit,
                               np.zeros((m, m)), np.zeros(m), 0.0, 0, 0.0)


@njit(cache=True)
def actor_cycles_guided(Wa1: np.ndarray, Wa2: np.ndarray, Wc1: np.ndarray, Wc2: np.ndarray,
                        x: np.ndarray, lr: float, max_cycles: int, tol: float, limit: float,
                        gH: np.ndarray, gh: np.ndarray, gw: float, objective: int, uc: float) -> int:
    """`actor_cycles` on E_a = (Q_hat - U_c)^2 / 2 + gw Q'(u), Q' a quadratic in u with gradient
    gH u + gh (the model-guided actor of mode ks-guided; gw = 0 and U_c = `uc` = 0 is eq. 77
    exactly). Potential-based shaping shifts the critic's zero to U_c = -Phi(x).

    objective 1 replaces Q_hat^2 / 2 by Q_hat itself (`DHDPConfig.actor_objective = 'value'`):
    the actor minimises the cost-to-go, which potential shaping can make negative, where
    eq. 77 would drive it up toward 0. Its cycles stop once |dQ_hat/du|^2 / 2 < tol.
    """
    ha = Wa1.shape[0]
    m = Wa2.shape[0]
    hc = Wc1.shape[0]
    return _actor_cycles_guided(Wa1, Wa2, Wc1, Wc2, x, lr, max_cycles, tol, limit, gH, gh, gw, objective,
                                uc, np.empty(ha), np.empty(m), np.empty(hc), np.empty(m), np.empty(m),
                                np.empty(ha))


@njit(cache=True)
def _actor_cycles_guided(Wa1: np.ndarray, Wa2: np.ndarray, Wc1: np.ndarray, Wc2: np.ndarray,
                         x: np.ndarray, lr: float, max_cycles: int, tol: float, limit: float,
                         gH: np.ndarray, gh: np.ndarray, gw: float, objective: int, uc: float,
                         g: np.ndarray, u: np.ndarray, h: np.ndarray, dq_du: np.ndarray, d_out: np.ndarray,
                         d_hid: np.ndarray) -> int:
    """`actor_cycles_guided` with its scratch arrays given: g, d_hid (ha,), u, dq_du, d_out (m,), h (hc,)."""
    ha, n = Wa1.shape
    m = Wa2.shape[0]
    hc = Wc1.shape[0]
    used = 0
    for _ in range(max_cycles):
        actor_forward(Wa1, Wa2, x, g, u)
        q = critic_forward(Wc1, Wc2, x, u, h) - uc
        if objective == 0 and 0.5 * q * q <= tol:
            break
        for k in range(m):
            s = 0.0
            for j in range(hc):
                s += Wc2[0, j] * 0.5 * (1.0 - h[j] * h[j]) * Wc1[j, n + k]
            dq_du[k] = s
        if objective == 1:
            s = 0.0
            for k in range(m):
                s += dq_du[k] * dq_du[k]
            if 0.5 * s <= tol:
                break
            q = 1.0  # dE_a/du = dQ/du: the chain below with the factor q set to 1
        used += 1
        for k in range(m):
            s = dq_du[k]
            if gw == 0.0:  # eq. 77 alone, in the exact arithmetic order of the unguided kernel
                d_out[k] = lr * q * s * (1.0 - u[k] * u[k])
            else:
                t = gh[k]
                for j in range(m):
                    t += gH[k, j] * u[j]
                d_out[k] = lr * (q * s + gw * t) * (1.0 - u[k] * u[k])
        for j in range(ha):
            s = 0.0
            for k in range(m):
                s += Wa2[k, j] * d_out[k]
            d_hid[j] = s * 0.5 * (1.0 - g[j] * g[j])
        for k in range(m):
            for j in range(ha):
                Wa2[k, j] -= d_out[k] * g[j]
        _limit(Wa2, limit)
        for j in range(ha):
            for i in range(n):
                Wa1[j, i] -= d_hid[j] * x[i]
        _limit(Wa1, limit)
    return used


@njit(cache=True)
def act_batch(Wa1: np.ndarray, Wa2: np.ndarray, X: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """pi(x / scale) for a batch of physical states X (K, n) -> (K, m)."""
    K, n = X.shape
    ha = Wa1.shape[0]
    m = Wa2.shape[0]
    out = np.empty((K, m))
    g = np.empty(ha)
    u = np.empty(m)
    xn = np.empty(n)
    for r in range(K):
        for i in range(n):
            xn[i] = X[r, i] / scale[i]
        actor_forward(Wa1, Wa2, xn, g, u)
        for k in range(m):
            out[r, k] = u[k]
    return out


@njit(cache=True)
def q_batch(Wc1: np.ndarray, Wc2: np.ndarray, X: np.ndarray, U: np.ndarray,
            scale: np.ndarray) -> np.ndarray:
    """Q_hat(x / scale, u) for batches X (K, n), U (K, m) -> (K,)."""
    K, n = X.shape
    hc = Wc1.shape[0]
    out = np.empty(K)
    h = np.empty(hc)
    xn = np.empty(n)
    for r in range(K):
        for i in range(n):
            xn[i] = X[r, i] / scale[i]
        out[r] = critic_forward(Wc1, Wc2, xn, U[r], h)
    return out


@njit(cache=True)
def critic_step(Wc1: np.ndarray, Wc2: np.ndarray, x: np.ndarray, u: np.ndarray, target: float,
                lr: float, limit: float, h: np.ndarray, dv: np.ndarray) -> float:
    """One gradient step of `critic_cycles` (eqs. 75-76) toward a fixed target, with its scratch
    arrays h, dv (hc,) given; returns e_c."""
    e, _ = _critic_cycles(Wc1, Wc2, x, u, target, lr, 1, -1.0, limit, h, dv)
    return e


@njit(cache=True)
def replay_sweep(Wc1: np.ndarray, Wc2: np.ndarray, Wa1: np.ndarray, Wa2: np.ndarray,
                 X: np.ndarray, U: np.ndarray, C: np.ndarray, X1: np.ndarray, T: np.ndarray,
                 order: np.ndarray, gamma: float, lr_c: float, lr_a: float, actor_tol: float,
                 limit: float, gH: np.ndarray, G: np.ndarray, gw: float, objective: int,
                 UC: np.ndarray) -> None:
    """One pass over stored transitions in `order`: for each, one critic step toward
    C + gamma Q_hat(x1, pi(x1)) (no bootstrap when T), then one actor step (eq. 77) at x1
    (at x when T). X, X1 normalised states (K, n); U (K, m); C, T (K,). With gw != 0 the actor
    step is guided (`actor_cycles_guided`) with gradient gH u + G[r] at row r's actor state;
    `objective` as in `actor_cycles_guided`, UC (K,) each row's U_c."""
    ha = Wa1.shape[0]
    m = Wa2.shape[0]
    hc = Wc1.shape[0]
    g = np.empty(ha)
    u1 = np.empty(m)
    h = np.empty(hc)
    dv = np.empty(hc)  # the scratch of the steps below, allocated once for the sweep
    ga, ua, dq_du, d_out, d_hid = np.empty(ha), np.empty(m), np.empty(m), np.empty(m), np.empty(ha)
    for r in order:
        target = C[r]
        if T[r] == 0.0:
            actor_forward(Wa1, Wa2, X1[r], g, u1)
            target += gamma * critic_forward(Wc1, Wc2, X1[r], u1, h)
        critic_step(Wc1, Wc2, X[r], U[r], target, lr_c, limit, h, dv)
        xa = X1[r] if T[r] == 0.0 else X[r]
        _actor_cycles_guided(Wa1, Wa2, Wc1, Wc2, xa, lr_a, 1, actor_tol, limit, gH, G[r], gw, objective,
                             UC[r], ga, ua, h, dq_du, d_out, d_hid)


@njit(cache=True)
def all_finite(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    """Every entry of the four arrays is finite (one call instead of eight numpy ones per step)."""
    for arr in (a.ravel(), b.ravel(), c.ravel(), d.ravel()):
        for v in arr:
            if not np.isfinite(v):
                return False
    return True
