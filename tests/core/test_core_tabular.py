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
    GOAL_CHOICES_7x8,
    GridworldTask,
    WindyGridworldEnv,
    base_task,
    changed_size_goal_task,
    changed_wind_task,
    classic_task,
    goal_state_map,
    shortest_path_length,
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


def _walls(task: GridworldTask, cell: tuple[int, int]) -> set[str]:
    r, c = cell
    return {name for name, hit in (("N", r == 0), ("S", r == task.rows - 1), ("W", c == 0),
                                   ("E", c == task.cols - 1)) if hit}


def _side(cell: tuple[int, int], goal: tuple[int, int]) -> tuple[int, int]:
    return int(np.sign(cell[0] - goal[0])), int(np.sign(cell[1] - goal[1]))


@pytest.mark.parametrize("goal", GOAL_CHOICES_7x8)
def test_goal_state_map_sends_the_goal_to_the_goal_and_keeps_walls_wind_and_sides(goal) -> None:
    source = base_task()
    target = GridworldTask(7, 8, source.start, goal, source.wind)
    m = goal_state_map(target, source)
    g_s = source.index(source.goal)
    # the source goal (its row of Q' is 0, amid negative values) is the image of the target goal only
    assert [target.cell(s) for s in np.flatnonzero(m == g_s)] == [goal]
    windy_s = dict(source.wind)
    for s in range(target.n_states):
        cell, image = target.cell(s), source.cell(int(m[s]))
        # a move into a wall of the target is a move into the same wall of the source
        assert _walls(target, cell) <= _walls(source, image), (cell, image)
        # a cell on one side of the target goal maps to the same side of the source goal
        assert _side(cell, target.goal) == _side(image, source.goal), (cell, image)
        # the windy block both grids share maps onto itself, with the same wind
        if cell in dict(target.wind) and cell != goal:
            assert windy_s.get(image) == dict(target.wind)[cell], (cell, image)
    # cells away from the goal and the far walls keep their coordinates
    assert m[target.index((1, 2))] == source.index((1, 2))
    assert m[target.index(target.start)] in {source.index((2, 0)), source.index(source.start)}


def test_goal_state_map_refuses_a_source_goal_on_a_wall_the_target_goal_is_not_on() -> None:
    source = GridworldTask(5, 6, (3, 0), (0, 4))
    target = GridworldTask(7, 8, (3, 0), (4, 4))
    with pytest.raises(ValueError, match="goal_state_map.*rows"):
        goal_state_map(target, source)


def test_classic_task_is_sutton_and_bartos_with_strong_winds() -> None:
    task = classic_task()
    assert (task.rows, task.cols, task.start, task.goal) == (7, 10, (3, 0), (3, 7))
    assert shortest_path_length(task) == 15
    assert task.move((3, 6), 2) == (1, 7)  # strength 2: east, then two cells north
    assert task.move((1, 7), 0) == (0, 7)  # clipped at the top wall
    assert shortest_path_length(base_task()) == 6
    # a west wind in the first windy column pushes back every move out of it: no path at all
    walled = GridworldTask(7, 10, (3, 0), (3, 7), tuple((cell, "W" if cell[1] == 3 else d)
                                                        for cell, d in task.wind), 200)
    assert shortest_path_length(walled) is None
    with pytest.raises(ValueError, match="wind 'NS'"):
        GridworldTask(wind=(((1, 1), "NS"),))


def test_changed_wind_by_column_changes_whole_columns_and_keeps_strength() -> None:
    rng = np.random.default_rng(1)
    base = classic_task()
    seen = set()
    for _ in range(50):
        t = changed_wind_task(rng, base, by_column=True)
        by_col: dict[int, set[str]] = {}
        for (_, c), d in t.wind:
            by_col.setdefault(c, set()).add(d)
        assert all(len(v) == 1 for v in by_col.values())
        assert all(len(d) == (2 if c in (6, 7) else 1) for c, v in by_col.items() for d in v)
        assert all(sum(1 for (_, c2), _d in t.wind if c2 == c) == 7 for c in by_col)
        seen |= {d for v in by_col.values() for d in v}
    assert {"N", "S", "E", "W", "NN"} <= seen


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


def _pair(task: GridworldTask, table: np.ndarray, optimal_steps: int | None = None) -> dict:
    return {"target": task.describe(), "table": table.tolist(), "guard_reference": 0.0,
            "optimal_return": 10.0 - 0.1 * (shortest_path_length(task) - 1),
            "optimal_steps": optimal_steps or shortest_path_length(task)}


def test_evaluating_the_greedy_policy_does_not_change_what_the_agent_learns() -> None:
    task = changed_wind_task(np.random.default_rng(2))
    runs = []
    for evaluate in (False, True):
        env = WindyGridworldEnv(task)
        agent = TabularAgent(task.n_states, 4, TabularConfig(), np.random.default_rng(4))
        for _ in range(25):
            agent.run_episode(env)
            if evaluate:
                out = agent.evaluate(env)
                assert out["steps"] <= task.max_steps
        runs.append(agent.Q.copy())
    assert np.array_equal(runs[0], runs[1])


def test_near_optimal_test_needs_five_greedy_paths_within_the_factor_in_a_row() -> None:
    from dataclasses import asdict

    from rlks_ros.experiments.gridworld import GridworldConfig, run_one

    task = base_task()
    _, Q = _q_star(task)
    cfg = asdict(GridworldConfig(episodes=30))
    exact = run_one("model", None, "wind", 0, 1, cfg, _pair(task, Q))
    assert exact["success_near"] and exact["episodes_near"] == 5  # the floor: 5 evaluations
    assert exact["trace"]["greedy_steps"] == [6] * 30
    assert exact["success"] and exact["episodes"] == 10
    # the same 6-step path against a claimed optimum of 5: 6 > 1.1 x 5, the paper's test still passes
    strict = run_one("model", None, "wind", 0, 1, cfg, _pair(task, Q, optimal_steps=5))
    assert not strict["success_near"] and strict["episodes_near"] == 30
    assert strict["success"]
    with pytest.raises(ValueError, match="near_factor = 0.9"):
        GridworldConfig(near_factor=0.9)
    with pytest.raises(ValueError, match="check_tolerance = -1"):
        GridworldConfig(check_tolerance=-1)


def test_check_trusts_knowledge_whose_greedy_episode_reaches_the_goal_else_runs_naive() -> None:
    from dataclasses import asdict

    from rlks_ros.experiments.gridworld import GridworldConfig, moved_goal_task, run_one

    task = base_task()
    _, Q = _q_star(task)
    _, wrong = _q_star(moved_goal_task(task))
    cfg = asdict(GridworldConfig(episodes=40))
    good = run_one("ks-init+check", None, "wind", 0, 3, cfg, _pair(task, Q))
    assert good["check"]["passed"] and good["check"]["reached"] and good["check"]["steps"] == 6
    assert good["episodes_near"] == 5  # the check episode is counted, and Q' was used from the start
    bad = run_one("ks-init+check", None, "wind", 0, 3, cfg, _pair(task, wrong))
    naive = run_one("naive", None, "wind", 0, 3, cfg, _pair(task, wrong))
    assert not bad["check"]["passed"] and not bad["check"]["reached"]
    # rejected knowledge: one wasted episode, then exactly naive Q-learning on the same seed
    assert bad["trace"]["returns"][1:] == naive["trace"]["returns"][:-1]
    assert bad["trace"]["returns"][0] == pytest.approx(-0.1 * task.max_steps)
    unchecked = run_one("ks-init", None, "wind", 0, 3, cfg, _pair(task, wrong))
    assert unchecked["trace"]["returns"] != naive["trace"]["returns"]
    # a tolerance on the residual: even knowledge that reaches the goal is refused if it mispredicts
    tight = asdict(GridworldConfig(episodes=40, check_tolerance=0.0))
    off = run_one("ks-init+check", None, "wind", 0, 3, tight, _pair(task, Q * 1.5))
    assert off["check"]["reached"] and not off["check"]["passed"]


def test_select_pair_gives_every_sources_knowledge_on_the_chosen_target() -> None:
    from rlks_ros.experiments.gridworld import GridworldConfig, build_jobs, select_pair

    cfg = GridworldConfig(n_tasks=3, source_episodes=200, episodes=20)
    p = select_pair("size", cfg, 0.8, 4)
    i, j = p["pair"]
    assert len(p["sources"]) == 3 and len(p["D"]) == 3 and len(p["D"][0]) == 3
    assert sorted(s["D_rank"] for s in p["sources"]) == [1, 2, 3] and p["sources"][i]["D_rank"] == 1
    assert all(s["D"] == p["D"][k][j] for k, s in enumerate(p["sources"]))
    target = GridworldTask(**{k: tuple(v) if k in ("start", "goal") else v
                              for k, v in p["target"].items() if k != "wind"})
    assert all(np.shape(s["table"]) == (target.n_states, 4) for s in p["sources"])
    jobs = build_jobs(["naive", "ks-init"], [0.8], ["size"], 2, 0, cfg, {"size": p})
    assert [(j_["method"], j_["source"]) for j_ in jobs] == (
        [("naive", None)] * 2 + [("ks-init", k) for k in range(3) for _ in range(2)])
    assert [j_["paper_pair"] for j_ in jobs if j_["source"] is not None] == [k == i for k in range(3)
                                                                             for _ in range(2)]
