"""Transfer measures: the paper's similarity D (Definition 2) and benefit C (eq. 69), and the
usual transfer-learning measures of Taylor & Stone (2009): jump-start, time to threshold,
total reward (area under the learning curve) and the transfer ratio.

Sign conventions follow the paper's cost view: J is the naive iteration's cost-to-go (eqs. 6-7),
Q the knowledge-shaped one (eqs. 14-15). D = J - Q and C = J^N - Q^N; C > 0 is read by the paper as
positive transfer. Learning curves passed to the Taylor & Stone measures are "higher is better"
(rewards or success); pass negated costs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .shaping import AlphaSchedule, shaping_term
from .tabular import TabularMDP, greedy_policy, shaped_value_iteration

__all__ = [
    "similarity",
    "is_similar",
    "n_step_return",
    "benefit",
    "exact_similarity",
    "exact_benefit",
    "jump_start",
    "time_to_threshold",
    "total_reward",
    "transfer_ratio",
]


def similarity(J: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """D_{Ts,Tt}(x, u) = J_{i+1}(x, u) - Q_{i+1}(x, u)  (Definition 2), elementwise."""
    J = np.asarray(J, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    if J.shape != Q.shape:
        raise ValueError(f"J has shape {J.shape} and Q {Q.shape}: they must match")
    return J - Q


def is_similar(D: np.ndarray, tau: float) -> bool:
    """Definition 2: the tasks are similar when D < tau for every (x, u) and every iteration i."""
    if not tau > 0:
        raise ValueError(f"tau = {tau!r} is not allowed: the threshold must be > 0")
    return bool(np.all(np.asarray(D) < tau))


def n_step_return(costs: Sequence[float] | np.ndarray, gamma: float, N: int) -> float:
    """Definition 3: sum_{j=1}^{N-1} gamma^j R_j of a cost sequence R_0, R_1, ... (R_0 excluded).

    A sequence shorter than N (an episode that ended) contributes only its own terms.
    """
    c = np.asarray(costs, dtype=np.float64)[1:N]
    return float(np.sum(c * gamma ** np.arange(1, c.size + 1)))


def benefit(J_N: float | np.ndarray, Q_N: float | np.ndarray) -> float | np.ndarray:
    """C(Ts, Tt) = J_i^N - Q_i^N  (eq. 69); C > 0 indicates positive transfer."""
    return np.asarray(J_N, dtype=np.float64) - np.asarray(Q_N, dtype=np.float64)


def exact_similarity(mdp: TabularMDP, knowledge: np.ndarray, schedule: AlphaSchedule, gamma: float,
                     iterations: int) -> np.ndarray:
    """D_i = J_i - Q_i for i = 1..iterations by exact value iteration on the target MDP.

    J_i iterates eq. 8 (no knowledge), Q_i eq. 16 with the knowledge table and schedule.
    Returns an array (iterations, S, A); terminal rows are 0.
    """
    J = shaped_value_iteration(mdp, gamma, iterations)
    Q = shaped_value_iteration(mdp, gamma, iterations, knowledge, schedule)
    return similarity(J[1:], Q[1:])


def _policy_n_step(mdp: TabularMDP, pi: np.ndarray, stage: np.ndarray, gamma: float, N: int) -> np.ndarray:
    """E[sum_{j=1}^{N-1} gamma^j stage(x_j)] from every (x_0, u_0), then following pi."""
    S = mdp.n_states
    live = ~mdp.terminal
    P_pi = mdp.P[np.arange(S), pi] * live[:, None]  # terminal states absorb: no further cost
    d = mdp.P.reshape(S * mdp.n_actions, S) * 1.0
    out = np.zeros(S * mdp.n_actions)
    disc = 1.0
    for _ in range(1, N):
        disc *= gamma
        out += disc * (d @ (stage * live))
        d = d @ P_pi
    return out.reshape(S, mdp.n_actions)


def exact_benefit(mdp: TabularMDP, knowledge: np.ndarray, schedule: AlphaSchedule, gamma: float,
                  iteration: int, N: int) -> np.ndarray:
    """C_i(x, u) = J_i^N(x, u) - Q_i^N(x, u)  (eq. 69, Definition 3) on a known MDP.

    J_i^N follows the naive greedy policy xi_i with the true cost R; Q_i^N follows the RL-KS greedy
    policy pi_i with the shaped cost R'_i; both from the successor of (x, u), for N - 1 steps.
    """
    J = shaped_value_iteration(mdp, gamma, iteration)[-1]
    Q = shaped_value_iteration(mdp, gamma, iteration, knowledge, schedule)[-1]
    xi, pi = greedy_policy(J), greedy_policy(Q)
    S = mdp.n_states
    cost_xi = mdp.C[np.arange(S), xi]
    live = (~mdp.terminal).astype(np.float64)
    q_next = knowledge[np.arange(S), pi] * live
    r_f = shaping_term(schedule(iteration), knowledge, mdp.P @ q_next, gamma)
    cost_pi = mdp.C[np.arange(S), pi] + r_f[np.arange(S), pi]
    return benefit(_policy_n_step(mdp, xi, cost_xi, gamma, N), _policy_n_step(mdp, pi, cost_pi, gamma, N))


# ------------------------------------------------------------------ Taylor & Stone measures
def jump_start(curve: Sequence[float], baseline: Sequence[float], k: int = 10) -> float:
    """Mean of the first k points of `curve` minus that of `baseline` (higher is better)."""
    a = np.asarray(curve, dtype=np.float64)[:k]
    b = np.asarray(baseline, dtype=np.float64)[:k]
    if a.size == 0 or b.size == 0:
        return float("nan")
    return float(a.mean() - b.mean())


def time_to_threshold(curve: Sequence[float], threshold: float, window: int = 1) -> int | None:
    """First index at which the mean of the last `window` points reaches `threshold`; None if never."""
    c = np.asarray(curve, dtype=np.float64)
    if window < 1:
        raise ValueError(f"window = {window!r} must be >= 1")
    if c.size < window:
        return None
    means = np.convolve(c, np.ones(window) / window, mode="valid")
    hit = np.flatnonzero(means >= threshold)
    return int(hit[0] + window - 1) if hit.size else None


def total_reward(curve: Sequence[float]) -> float:
    """Area under the learning curve (sum of its points)."""
    return float(np.sum(np.asarray(curve, dtype=np.float64)))


def transfer_ratio(curve: Sequence[float], baseline: Sequence[float]) -> float:
    """(area(curve) - area(baseline)) / |area(baseline)| (Taylor & Stone's transfer ratio)."""
    base = total_reward(baseline)
    if base == 0:
        return float("nan")
    return (total_reward(curve) - base) / abs(base)
