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


# --------------------------------------------------------------------------- knowledge modes and guard
def test_guard_is_a_one_sided_cusum_that_trips_once_and_stays_tripped() -> None:
    from rlks_ros.core.guard import NegativeTransferGuard

    g = NegativeTransferGuard(reference=1.0, threshold=5.0)
    assert all(g.update(r) for r in (0.5, 1.0, 0.0, 1.0))  # at or below the reference: S stays 0
    assert g.statistic == 0.0 and not g.tripped
    # an excess of 2 per step: S = 2, 4, 6 -> trips at the third
    assert g.update(3.0) and g.update(3.0)
    assert not g.update(3.0)
    assert g.tripped and g.tripped_at == 7
    assert not g.update(0.0) and g.tripped_at == 7  # stays tripped
    nan = NegativeTransferGuard(reference=0.0, threshold=100.0)
    assert not nan.update(float("nan"))  # a failed prediction counts as wrong knowledge
    with pytest.raises(ValueError, match="threshold"):
        NegativeTransferGuard(reference=0.0, threshold=0.0)
    with pytest.raises(ValueError, match="reference"):
        NegativeTransferGuard(reference=-1.0, threshold=1.0)
    with pytest.raises(ValueError, match="residual"):
        NegativeTransferGuard(reference=0.0, threshold=1.0).update(-0.5)


def _q_star(task: GridworldTask, gamma: float = 0.9) -> tuple[TabularMDP, np.ndarray]:
    mdp = TabularMDP(*task.model())
    return mdp, shaped_value_iteration(mdp, gamma, 100)[-1]


def test_episode_residual_is_zero_for_the_targets_own_q_star_and_large_for_a_moved_goal() -> None:
    from rlks_ros.core.tabular import episode_residual
    from rlks_ros.experiments.gridworld import moved_goal_task

    task = base_task()
    _, Q = _q_star(task)
    cfg = TabularConfig(epsilon=0.0)
    agent = TabularAgent(task.n_states, 4, cfg, np.random.default_rng(0), q_init=Q)
    out = agent.run_episode(WindyGridworldEnv(task), seed=0, learn=False)
    s0 = task.index(task.start)
    assert out["reached"]
    assert episode_residual(Q, s0, out["discounted_cost"]) == pytest.approx(0.0, abs=1e-9)
    _, Q_wrong = _q_star(moved_goal_task(task))
    lured = TabularAgent(task.n_states, 4, cfg, np.random.default_rng(0), q_init=Q_wrong)
    out = lured.run_episode(WindyGridworldEnv(task), seed=0, learn=False)
    assert episode_residual(Q_wrong, s0, out["discounted_cost"]) > 3.0


def test_guided_behaviour_is_greedy_in_q_plus_alpha_knowledge_and_the_update_is_plain() -> None:
    cfg = TabularConfig(epsilon=0.0)
    guide = np.zeros((30, 4))
    guide[0] = [0.0, 0.0, -5.0, 0.0]  # the knowledge prefers action 2 in state 0
    q = np.zeros((30, 4))
    q[0] = [-1.0, 0.0, 0.0, 0.0]  # the table prefers action 0
    agent = TabularAgent(30, 4, cfg, np.random.default_rng(0), q_init=q, guide=guide,
                         guide_schedule=PowerSchedule(0.5))
    assert agent.greedy(0) == 2  # -1 vs 0.5 * -5
    agent.episode = 5  # alpha_5 = 0.5^6 = 0.016: the knowledge has decayed
    assert agent.greedy(0) == 0
    plain = TabularAgent(30, 4, cfg, np.random.default_rng(0), q_init=q)
    for ag in (agent, plain):
        ag.update(0, 2, 0.1, 1, False)
    assert np.array_equal(agent.Q, plain.Q)
    with pytest.raises(ValueError, match="guide_schedule"):
        TabularAgent(30, 4, cfg, np.random.default_rng(0), guide=guide)


def test_a_tripped_guard_leaves_the_agent_with_plain_q_learning_on_the_same_transitions() -> None:
    from rlks_ros.core.guard import NegativeTransferGuard

    cfg = TabularConfig()
    rng = np.random.default_rng(3)
    wrong = rng.normal(-5.0, 2.0, size=(30, 4))
    agent = TabularAgent(30, 4, cfg, np.random.default_rng(0), q_init=wrong,
                         guard=NegativeTransferGuard(0.0, 1.0), guard_table=wrong)
    plain = TabularAgent(30, 4, cfg, np.random.default_rng(0))
    transitions = [(int(rng.integers(30)), int(rng.integers(4)), 0.1, int(rng.integers(30)), False)
                   for _ in range(200)]
    for t in transitions:
        agent.update(*t)
        plain.update(*t)
    assert not np.allclose(agent.Q, plain.Q)  # learning from the wrong initial table so far
    agent.watch_episode(0, 100.0)  # an episode far from what the table predicted
    assert agent.guard is not None and agent.guard.tripped and not agent.knowledge_on
    assert np.array_equal(agent.Q, plain.Q)
    agent.update(*transitions[0])
    plain.update(*transitions[0])
    assert np.array_equal(agent.Q, plain.Q)


def test_cost_scale_control_multiplies_the_cost_by_one_plus_alpha() -> None:
    from rlks_ros.core.shaping import CostScaleShaper

    sh = CostScaleShaper(PowerSchedule(0.5), 0.9)
    shaped, diff = sh(np.array([0.1, -10.0]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2),
                      np.zeros(2, dtype=bool), 0)
    assert np.allclose(shaped, [0.15, -15.0]) and np.allclose(diff, [0.05, -5.0])


def test_a_capped_guard_needs_several_bad_steps() -> None:
    from rlks_ros.core.guard import NegativeTransferGuard, unexplained_share

    g = NegativeTransferGuard(reference=0.5, threshold=5.0, cap=2.5)
    assert g.update(100.0)  # one outlier counts 2.0
    assert all(g.update(0.1) for _ in range(5))  # and drains away
    assert g.update(3.0) and g.update(3.0) and not g.update(3.0)  # three bad steps in a row trip it
    with pytest.raises(ValueError, match="cap"):
        NegativeTransferGuard(reference=0.5, threshold=5.0, cap=0.5)
    # a model that predicts no change misses a typical step; the right model misses nothing
    m = np.array([0.04, 0.01])
    assert unexplained_share(np.sqrt(m), m, np.ones(2)) == pytest.approx(1.0)
    assert unexplained_share(np.zeros(2), m, np.ones(2)) == 0.0
    with pytest.raises(ValueError, match="change_moment"):
        unexplained_share(np.zeros(2), np.zeros(2), np.ones(2))
