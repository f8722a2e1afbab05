"""Tabular RL-KS (eq. 16) and the windy gridworld."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim_nodes  # noqa: F401  (registers the environments)
from rlks_ros.core.knowledge import QTableKnowledge
from rlks_ros.core.shaping import KnowledgeShaper, PotentialShaper, PowerSchedule, ZeroSchedule
from rlks_ros.core.tabular import TabularAgent, TabularConfig, TabularMDP, shaped_value_iteration
from sim_nodes.gridworld import (
    GridworldTask,
    WindyGridworldEnv,
    base_task,
    changed_size_goal_task,
    changed_wind_task,
    proportional_state_map,
)


def reference_q_learning(env: gym.Env, episodes: int, seed: int, cfg: TabularConfig) -> np.ndarray:
    """Textbook epsilon-greedy Q-learning in cost form, same random draws as TabularAgent."""
    rng = np.random.default_rng(seed)
    Q = np.zeros((env.observation_space.n, env.action_space.n))
    for ep in range(episodes):
        s, _ = env.reset(seed=ep)
        done = False
        while not done:
            if rng.random() < cfg.epsilon:
                a = int(rng.integers(Q.shape[1]))
            else:
                best = np.flatnonzero(Q[s] == Q[s].min())
                a = int(best[0]) if best.size == 1 else int(rng.choice(best))
            s2, r, term, trunc, _ = env.step(a)
            target = -r if term else -r + cfg.gamma * Q[s2].min()
            Q[s, a] += cfg.lr * (target - Q[s, a])
            s, done = s2, term or trunc
    return Q


def run_agent(agent: TabularAgent, env: gym.Env, episodes: int) -> np.ndarray:
    for ep in range(episodes):
        agent.run_episode(env, seed=ep)
    return agent.Q


def test_rlks_with_zero_shaping_is_plain_q_learning_bit_for_bit() -> None:
    cfg = TabularConfig()
    env = WindyGridworldEnv()
    ref = reference_q_learning(env, 40, seed=7, cfg=cfg)
    plain = run_agent(TabularAgent(30, 4, cfg, np.random.default_rng(7)), env, 40)
    zero_alpha = KnowledgeShaper(QTableKnowledge(np.ones((30, 4))), ZeroSchedule(), cfg.gamma)
    zero_knowledge = KnowledgeShaper(QTableKnowledge(np.zeros((30, 4))), PowerSchedule(0.8), cfg.gamma)
    a = run_agent(TabularAgent(30, 4, cfg, np.random.default_rng(7), zero_alpha), env, 40)
    b = run_agent(TabularAgent(30, 4, cfg, np.random.default_rng(7), zero_knowledge), env, 40)
    assert np.array_equal(ref, plain)
    assert np.array_equal(ref, a)
    assert np.array_equal(ref, b)
    assert np.any(ref != 0)


def test_knowledge_changes_the_update_by_the_shaping_term() -> None:
    cfg = TabularConfig(epsilon=0.0)
    table = np.arange(120, dtype=float).reshape(30, 4) / 10
    shaper = KnowledgeShaper(QTableKnowledge(table), PowerSchedule(0.5), cfg.gamma)
    agent = TabularAgent(30, 4, cfg, np.random.default_rng(0), shaper)
    agent.Q[5] = [3.0, 1.0, 2.0, 4.0]  # greedy action at s'=5 is 1
    td = agent.update(0, 2, 0.1, 5, False)
    r_shaped = 0.1 + 0.5 * (table[0, 2] - cfg.gamma * table[5, 1])
    assert td == pytest.approx(r_shaped + cfg.gamma * 1.0)
    assert agent.Q[0, 2] == pytest.approx(cfg.lr * td)


def test_alpha_index_counts_episodes_or_steps() -> None:
    env = WindyGridworldEnv()
    for index, expect in (("episode", 3), ("step", None)):
        agent = TabularAgent(30, 4, TabularConfig(alpha_index=index), np.random.default_rng(0))
        for ep in range(3):
            agent.run_episode(env, seed=ep)
        assert agent.iteration == (expect if expect is not None else agent.steps)
    assert agent.steps > 3


def test_potential_shaping_keeps_the_optimal_policy() -> None:
    """Ng et al.: exact iteration of the shaped cost gives Q - V'(x) and the same greedy policy."""
    task = base_task()
    P, C, term = task.model()
    mdp = TabularMDP(P, C, term)
    gamma = 0.9
    Q = shaped_value_iteration(mdp, gamma, 300)[-1]
    phi = np.random.default_rng(1).uniform(-5, 5, task.n_states)
    phi[term] = 0.0
    shaped_C = C + gamma * (P @ phi) - phi[:, None]
    Qs = shaped_value_iteration(TabularMDP(P, shaped_C, term), gamma, 300)[-1]
    live = ~term
    assert np.allclose(Qs[live], Q[live] - phi[live, None], atol=1e-8)
    # every greedy action of the shaped problem is optimal for the original one
    rows = np.flatnonzero(live)
    assert np.allclose(Q[rows, Qs[rows].argmin(1)], Q[rows].min(1), atol=1e-8)
    # and the sampled shaper produces that same cost
    shaper = PotentialShaper(QTableKnowledge(np.repeat(phi[:, None], 4, axis=1)), gamma)
    out, _ = shaper(np.array([0.1]), np.array([3]), np.array([0]), np.array([4]), np.array([0]),
                    np.array([False]), 0)
    assert out[0] == pytest.approx(0.1 + gamma * phi[4] - phi[3])


def test_gridworld_passes_check_env_and_registers() -> None:
    check_env(WindyGridworldEnv(), skip_render_check=True)
    env = gym.make("sim_nodes/WindyGridworld-v0")
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_wind_pushes_after_the_move_like_the_paper_example() -> None:
    task = base_task()
    # (2, 2) is windy (north); moving east ends one cell right and one up: a diagonal move
    assert task.move((2, 2), 2) == (1, 3)
    # off-grid moves stay in place; wind clipped at the border
    assert task.move((0, 0), 0) == (0, 0)
    assert task.move((1, 2), 0) == (0, 2)
    # calm cell: plain move
    assert task.move((4, 0), 2) == (4, 1)


def test_gridworld_episode_rewards_and_limits() -> None:
    task = GridworldTask(rows=2, cols=3, start=(0, 0), goal=(0, 2), wind=(), max_steps=30)
    env = WindyGridworldEnv(task)
    env.reset(seed=0)
    _, r, term, trunc, _ = env.step(2)
    assert (r, term, trunc) == (-0.1, False, False)
    _, r, term, trunc, _ = env.step(2)
    assert (r, term, trunc) == (10.0, True, False)
    env.reset()
    for _t in range(30):
        _, _, term, trunc, _ = env.step(3)
    assert trunc and not term


def test_task_generators_follow_the_paper_and_are_seeded() -> None:
    rng = np.random.default_rng(0)
    calm = turned = 0
    n = 400
    for _ in range(n):
        t = changed_wind_task(rng)
        winds = dict(t.wind)
        calm += 9 - len(winds)
        turned += sum(d != "N" for d in winds.values())
    assert calm / (9 * n) == pytest.approx(0.2, abs=0.02)
    assert turned / (9 * n) == pytest.approx(0.2, abs=0.02)
    a = changed_wind_task(np.random.default_rng(5))
    b = changed_wind_task(np.random.default_rng(5))
    assert a == b
    goals = {changed_size_goal_task(np.random.default_rng(s)).goal for s in range(40)}
    assert goals == {(4, 4), (4, 5), (5, 4), (5, 5)}
    big = changed_size_goal_task(np.random.default_rng(0))
    assert (big.rows, big.cols) == (7, 8)


def test_proportional_state_map_keeps_corners_and_order() -> None:
    small, big = base_task(), changed_size_goal_task(np.random.default_rng(0))
    m = proportional_state_map(big, small)
    assert m[big.index((0, 0))] == small.index((0, 0))
    assert m[big.index((6, 7))] == small.index((4, 5))
    assert m.min() >= 0 and m.max() < small.n_states


def test_model_matches_the_environment() -> None:
    task = changed_wind_task(np.random.default_rng(3))
    P, C, term = task.model()
    env = WindyGridworldEnv(task)
    for s in range(task.n_states):
        if term[s]:
            continue
        for a in range(4):
            env.reset()
            env._cell = task.cell(s)
            s2, r, *_ = env.step(a)
            assert P[s, a, s2] == 1.0
            assert C[s, a] == pytest.approx(-r)


def test_rlks_tabular_is_learning_from_minus_alpha_knowledge() -> None:
    """Why tabular RL-KS gives no jump-start (see README): with a constant alpha and Q_0 = 0,
    Q_rlks - alpha Q' evolves exactly like an unshaped learner started from -alpha Q' that
    bootstraps on the greedy action of Q_rlks (Wiewiora 2003's argument, for the paper's
    state-action form and sign). So Q_rlks starts flat: the knowledge shows up in the greedy
    choice only after an action was tried, and its unshaped part starts pessimistic exactly
    where Q' says an action is good."""
    from rlks_ros.core.shaping import ConstantSchedule

    cfg = TabularConfig()
    env = WindyGridworldEnv()
    knowledge = np.random.default_rng(3).uniform(-10, 2, size=(30, 4))
    alpha = 0.6
    agent = TabularAgent(30, 4, cfg, np.random.default_rng(4),
                         KnowledgeShaper(QTableKnowledge(knowledge), ConstantSchedule(alpha), cfg.gamma))
    Qu = -alpha * knowledge
    for ep in range(30):
        s, _ = env.reset(seed=ep)
        done = False
        while not done:
            a = agent.act(int(s))
            s2, r, term, trunc, _ = env.step(a)
            row = agent.Q[s2]
            tied = np.flatnonzero(row == row.min())
            target = -r + (0.0 if term else cfg.gamma * Qu[s2, tied].mean())
            Qu[s, a] += cfg.lr * (target - Qu[s, a])
            agent.update(int(s), a, -r, int(s2), bool(term))
            assert np.allclose(agent.Q - alpha * knowledge, Qu, atol=1e-10)
            s, done = s2, term or trunc
