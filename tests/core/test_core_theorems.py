"""The paper's convergence results (Section V-A) checked by exact value iteration on small MDPs.

Theorem 3 (Q_i -> J* as alpha_i -> 0) holds. Theorem 1 (Q_i nondecreasing from Q_0 = 0 when
Q' > 0) does not hold as stated: its proof uses R' >= 0 (eq. 34) and a shaped cost that does not
change with i. These tests show the counterexamples and the conditions under which it does hold.
"""

from __future__ import annotations

import numpy as np
import pytest

from rlks_ros.core.shaping import ConstantSchedule, PowerSchedule
from rlks_ros.core.tabular import TabularMDP, greedy_policy, shaped_value_iteration

GAMMA = 0.9


def random_mdp(seed: int, S: int = 7, A: int = 3, terminal: bool = True) -> TabularMDP:
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S) * 0.5, size=(S, A))
    C = rng.uniform(0.1, 1.0, size=(S, A))
    term = np.zeros(S, dtype=bool)
    if terminal:
        term[-1] = True
        P[-1] = 0.0
        P[-1, :, -1] = 1.0
        C[-1] = 0.0
    return TabularMDP(P, C, term)


def optimal_q(mdp: TabularMDP, iters: int = 2000) -> np.ndarray:
    return shaped_value_iteration(mdp, GAMMA, iters)[-1]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("alpha0", [0.5, 0.8])
def test_theorem3_shaped_iteration_converges_to_unshaped_optimum(seed: int, alpha0: float) -> None:
    mdp = random_mdp(seed)
    rng = np.random.default_rng(100 + seed)
    # knowledge from a *different* task: the optimal Q of a perturbed MDP, plus noise
    other = TabularMDP(mdp.P, mdp.C * rng.uniform(0.5, 1.5, mdp.C.shape), mdp.terminal)
    knowledge = optimal_q(other) + rng.uniform(0, 2, mdp.C.shape)
    J_star = optimal_q(mdp)
    Q = shaped_value_iteration(mdp, GAMMA, 400, knowledge, PowerSchedule(alpha0))
    assert np.max(np.abs(Q[-1] - J_star)) < 1e-8
    assert np.array_equal(greedy_policy(Q[-1]), greedy_policy(J_star))
    # and early on the knowledge really changed the iterates
    J = shaped_value_iteration(mdp, GAMMA, 3)
    assert np.max(np.abs(Q[1] - J[1])) > 1e-2


def test_theorem3_needs_alpha_to_vanish() -> None:
    """With a constant alpha the limit is the fixed point of the *shaped* cost, not J*."""
    mdp = random_mdp(3)
    knowledge = np.random.default_rng(0).uniform(0, 3, mdp.C.shape)
    Q = shaped_value_iteration(mdp, GAMMA, 600, knowledge, ConstantSchedule(0.5))
    assert np.max(np.abs(Q[-1] - optimal_q(mdp))) > 1e-2


def test_theorem1_fails_as_stated_when_shaped_cost_is_negative() -> None:
    """Q' > 0 everywhere, yet Q_1 < Q_0 = 0: R' = R + alpha (Q'(x,u) - gamma Q'(x', pi(x'))) < 0
    wherever the successor's knowledge exceeds the current one by more than R / (alpha gamma)."""
    S, A = 2, 1
    P = np.zeros((S, A, S))
    P[0, 0, 1] = 1.0
    P[1, 0, 1] = 1.0
    C = np.array([[0.1], [0.1]])
    mdp = TabularMDP(P, C, np.zeros(S, dtype=bool))
    knowledge = np.array([[0.1], [5.0]])  # strictly positive
    Q = shaped_value_iteration(mdp, GAMMA, 5, knowledge, PowerSchedule(0.8))
    assert Q[1][0, 0] < Q[0][0, 0]


def test_theorem1_fails_with_decaying_alpha_even_when_shaped_cost_is_positive() -> None:
    """R'_i >= 0 for all i, but it shrinks with alpha_i, so Q_{i+1} < Q_i can happen."""
    S, A = 1, 1
    P = np.ones((S, A, S))
    mdp = TabularMDP(P, np.array([[0.01]]), np.zeros(S, dtype=bool))
    knowledge = np.array([[10.0]])  # R_f = alpha (1 - gamma) 10 > 0
    Q = shaped_value_iteration(mdp, GAMMA, 30, knowledge, PowerSchedule(0.5))
    diffs = np.diff(Q[:, 0, 0])
    assert np.all(Q[1:] >= 0)
    assert diffs.min() < 0


@pytest.mark.parametrize("seed", range(5))
def test_theorem1_holds_for_a_fixed_nonnegative_shaped_cost(seed: int) -> None:
    """What does hold: constant alpha and a knowledge term that does not change with pi_i
    (Q' independent of u, as a state potential), with R' >= 0 everywhere: then eq. 16 is value
    iteration on a fixed nonnegative cost and Q_0 = 0 <= Q_1 <= Q_2 <= ... (eqs. 33-38)."""
    mdp = random_mdp(seed, terminal=False)
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, 0.2, size=mdp.n_states)
    knowledge = np.repeat(phi[:, None], mdp.n_actions, axis=1)
    alpha = 0.5
    shaped = mdp.C + alpha * (knowledge - GAMMA * (mdp.P @ phi))
    assert shaped.min() >= 0  # the premise of eq. 34
    Q = shaped_value_iteration(mdp, GAMMA, 200, knowledge, ConstantSchedule(alpha))
    assert np.all(np.diff(Q, axis=0) >= -1e-12)
    # the limit is the optimal value of the shaped cost (Theorem 2): check the fixed point
    fixed = shaped + GAMMA * (mdp.P @ Q[-1].min(axis=1))
    assert np.max(np.abs(fixed - Q[-1])) < 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shaping_with_the_targets_own_q_star_is_a_cost_scaling(seed: int) -> None:
    """For a deterministic task with Q' = Q*: R_f = alpha [Q*(x, u) - gamma Q*(x', u')]
    = alpha [R(x, u) - gamma A*(x', u')], A* = Q* - V* >= 0, so with the greedy successor u'
    R_f = alpha R: the shaping rescales the cost and carries no knowledge (README, knowledge modes)."""
    rng = np.random.default_rng(seed)
    n, m, gamma, alpha = 7, 3, 0.9, 0.8
    nxt = rng.integers(0, n, size=(n, m))  # deterministic successor
    R = rng.uniform(0.1, 1.0, size=(n, m))
    Q = np.zeros((n, m))
    for _ in range(2000):
        Q = R + gamma * Q.min(axis=1)[nxt]
    V = Q.min(axis=1)
    A = Q - V[:, None]
    assert np.all(A >= -1e-12)
    for x in range(n):
        for u in range(m):
            x1 = nxt[x, u]
            for u1 in range(m):
                rf = alpha * (Q[x, u] - gamma * Q[x1, u1])
                assert rf == pytest.approx(alpha * (R[x, u] - gamma * A[x1, u1]), abs=1e-9)
            greedy = int(np.argmin(Q[x1]))
            assert alpha * (Q[x, u] - gamma * Q[x1, greedy]) == pytest.approx(alpha * R[x, u], abs=1e-9)
