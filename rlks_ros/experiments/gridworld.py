"""Windy gridworld transfer (paper Section VII-A, Fig. 2).

For each task change ("wind": changed wind; "size": 7 x 8 grid with a new goal) ten source and ten
target tasks are drawn. Each source's knowledge is a Q-table learned by Q-learning on it (eqs.
19-20, `source_episodes` episodes). The similarity D (Definition 2) of every (source, target)
pair is computed exactly by value iteration on the target with and without the knowledge, and
the most similar pair (smallest max D over iterations, states and actions; ties broken by the
smallest mean |D|) is used; whether it meets D < tau is recorded. Then, per run, on that target
(`METHODS_GRIDWORLD`):
- naive:  epsilon-greedy Q-learning from Q = 0 (the paper's tabular baseline),
- rlks:   Q-learning on R' (eq. 16) with Q' = the source table (eq. 20), alpha_i = alpha_0^(i+1),
          i counting episodes,
- rlks-shuffled (control): rlks with the rows of Q' permuted over the states (knowledge with its
          information destroyed, its values kept),
- cost-scaled (control): R' = (1 + alpha_i) R, no knowledge (what rlks is with exact knowledge),
- pbrs:   potential-based shaping with Phi = V'(x) = min_u Q'(x, u), constant weight 1 (Ng et al.;
          policy-invariant, so it needs no decay),
- qinit:  Q-learning started from Q_0 = Q' (in the tabular case the same as a pretrained learner),
- ks-init: Q_0 = alpha_0 Q' (eq. 17 at i = 0), then Q-learning,
- ks-guided: behaviour epsilon-greedy in Q_i + alpha_i Q', alpha_i = alpha_0^(i+1), Q-learning,
- ks-init+guided: both,
- model:  greedy on Q', no learning (the baseline without RL),
and any knowledge method with the suffix `+guard`: the negative-transfer guard on
(`core.guard`, fed after each episode with how far its discounted cost was from Q''s prediction
for the start state, its reference level measured the same way on the source's own episodes).
The grid-size change maps target cells to source cells by relative position.
A run succeeds when the mean return of 10 consecutive episodes reaches `success_fraction` of
the target's optimal return; samples / episodes count steps / episodes up to that point.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from rlks_ros.core.guard import NegativeTransferGuard
from rlks_ros.core.knowledge import QTableKnowledge, q_learning_table
from rlks_ros.core.shaping import CostScaleShaper, KnowledgeShaper, PotentialShaper, PowerSchedule
from rlks_ros.core.tabular import (
    TabularAgent,
    TabularConfig,
    TabularMDP,
    episode_residual,
    knowledge_q_table,
    shaped_value_iteration,
)
from rlks_ros.core.transfer import exact_benefit, exact_similarity, time_to_threshold
from sim_nodes.gridworld import (
    GridworldTask,
    WindyGridworldEnv,
    changed_size_goal_task,
    changed_wind_task,
    proportional_state_map,
)

from .common import ALPHA_METHODS, expand_jobs, split_guard

__all__ = ["GridworldConfig", "select_pair", "run_one", "TASK_CHANGES", "build_jobs", "METHODS_GRIDWORLD",
           "moved_goal_task"]

TASK_CHANGES = ("wind", "size")
KNOWLEDGE_METHODS = ("rlks", "rlks-shuffled", "pbrs", "qinit", "ks-init", "ks-guided", "ks-init+guided")
"""The methods that learn with the knowledge (each also runs with `+guard`)."""
METHODS_GRIDWORLD = ("naive", *KNOWLEDGE_METHODS, "cost-scaled", "model",
                     *(m + "+guard" for m in KNOWLEDGE_METHODS))
DEFAULT_METHODS = ("naive", *KNOWLEDGE_METHODS, "cost-scaled", "model",
                   "ks-init+guard", "ks-guided+guard", "ks-init+guided+guard")
"""What `rlks experiment gridworld` runs by default (every guarded variant runs with `--wrong`)."""


@dataclass(frozen=True)
class GridworldConfig:
    """Settings of the gridworld experiment (defaults: the paper's where it gives them)."""

    episodes: int = 200
    """Episodes per run on the target."""
    n_tasks: int = 10
    """Source tasks and target tasks drawn per task change."""
    source_episodes: int = 2000
    """j_max of the source Q-learning (eqs. 19-20)."""
    tau: float = 10.0
    """Similarity threshold of Definition 2."""
    lr: float = 0.1
    """Learning rate a."""
    gamma: float = 0.9
    """Discount factor."""
    epsilon: float = 0.1
    """Exploration of the epsilon-greedy policy."""
    horizon: int = 20
    """N of the benefit C (Definition 3) computed exactly at iteration 0."""
    dp_iterations: int = 100
    """Value-iteration sweeps for D (Definition 2)."""
    ks_alpha0: float = 0.8
    """alpha_0 of the knowledge modes (ks-init's Q_0 = alpha_0 Q', ks-guided's alpha_i)."""
    guard_threshold: float = 3.0
    """The guard's h in units of max |Q'| (the goal reward's scale): the knowledge is judged wrong
    once its residual on the target exceeds its level on the source by that much in total."""
    reference_episodes: int = 20
    """Episodes of the source table on its own task (epsilon-greedy, no learning) that give the
    guard's reference level m."""
    success_fraction: float = 0.9
    """A run succeeds when 10 consecutive episodes average this share of the optimal return."""
    window: int = 10
    """Episodes averaged for the success test and the plotted curve."""

    def tabular(self) -> TabularConfig:
        return TabularConfig(lr=self.lr, gamma=self.gamma, epsilon=self.epsilon, alpha_index="episode")


def _draw(change: str, rng: np.random.Generator, n: int) -> tuple[list[GridworldTask], list[GridworldTask]]:
    """Sources are changed-wind variants of the base task; targets follow the task change."""
    sources = [changed_wind_task(rng) for _ in range(n)]
    if change == "wind":
        targets = [changed_wind_task(rng) for _ in range(n)]
    elif change == "size":
        targets = [changed_size_goal_task(rng) for _ in range(n)]
    else:
        raise ValueError(f"task change = {change!r} is not allowed: choose one of {TASK_CHANGES}")
    return sources, targets


def learn_source(task: GridworldTask, cfg: GridworldConfig, seed: int) -> QTableKnowledge:
    """eqs. 19-20: Q-learning on the source for j_max episodes."""
    env = WindyGridworldEnv(task)
    agent = TabularAgent(task.n_states, 4, cfg.tabular(), np.random.default_rng(seed))
    env.reset(seed=seed)

    def episode(Q: np.ndarray) -> None:
        agent.Q = Q
        agent.run_episode(env)

    return q_learning_table(episode, task.n_states, 4, cfg.source_episodes,
                            meta={"task": task.describe()})


def residual_level(task: GridworldTask, table: np.ndarray, cfg: GridworldConfig, seed: int) -> float:
    """The guard's reference m, from the source alone: mean + one standard deviation of the episode
    residual (`episode_residual`) of a source table over epsilon-greedy episodes of that table on
    its own task, without learning. (A reference at the mean alone lets the CUSUM of knowledge that
    fits random-walk up to any threshold; one standard deviation above it, it stays near 0.)"""
    env = WindyGridworldEnv(task)
    agent = TabularAgent(task.n_states, 4, cfg.tabular(), np.random.default_rng(seed), q_init=table)
    env.reset(seed=seed)
    res = []
    for _ in range(cfg.reference_episodes):
        out = agent.run_episode(env, learn=False)
        res.append(episode_residual(table, task.index(task.start), out["discounted_cost"]))
    return float(np.mean(res) + np.std(res))


def moved_goal_task(task: GridworldTask) -> GridworldTask:
    """The same task with its goal reflected through the grid's centre (deliberately wrong
    knowledge for the guard: a source whose goal is elsewhere)."""
    r, c = task.rows - 1 - task.goal[0], task.cols - 1 - task.goal[1]
    if (r, c) == task.start or (r, c) == task.goal:
        r = (r + 1) % task.rows
    return GridworldTask(task.rows, task.cols, task.start, (r, c), task.wind, task.max_steps,
                         task.step_reward, task.goal_reward)


def mapped(kn: QTableKnowledge, source: GridworldTask, target: GridworldTask) -> QTableKnowledge:
    if (source.rows, source.cols) == (target.rows, target.cols):
        return kn
    return kn.with_state_map(proportional_state_map(target, source))


def target_mdp(task: GridworldTask) -> TabularMDP:
    return TabularMDP(*task.model())


def select_pair(change: str, cfg: GridworldConfig, alpha0: float, seed: int) -> dict[str, Any]:
    """Draw tasks, learn each source, compute D for all pairs, pick the most similar pair."""
    rng = np.random.default_rng(seed)
    sources, targets = _draw(change, rng, cfg.n_tasks)
    kns = [learn_source(s, cfg, int(rng.integers(2**31))) for s in sources]
    sched = PowerSchedule(alpha0)
    D = np.empty((len(sources), len(targets)))
    D_abs = np.empty_like(D)
    for j, t in enumerate(targets):
        mdp = target_mdp(t)
        for i, (s, kn) in enumerate(zip(sources, kns, strict=True)):
            table = knowledge_q_table(mapped(kn, s, t), t.n_states, 4)
            d = exact_similarity(mdp, table, sched, cfg.gamma, cfg.dp_iterations)
            D[i, j], D_abs[i, j] = d.max(), np.abs(d).mean()
    # most similar: smallest max D (Definition 2); many pairs tie at alpha_0 x the goal reward
    # (the goal step dominates D), so ties are broken by the smallest mean |D|
    i, j = min(np.ndindex(D.shape), key=lambda ij: (round(float(D[ij]), 9), float(D_abs[ij])))
    src, tgt = sources[i], targets[j]
    kn = mapped(kns[i], src, tgt)
    mdp = target_mdp(tgt)
    table = knowledge_q_table(kn, tgt.n_states, 4)
    C = exact_benefit(mdp, table, sched, cfg.gamma, 0, cfg.horizon)
    reference = residual_level(src, kns[i].table, cfg, int(rng.integers(2**31)))
    wrong_src = moved_goal_task(src)
    wrong_kn = learn_source(wrong_src, cfg, int(rng.integers(2**31)))
    wrong_reference = residual_level(wrong_src, wrong_kn.table, cfg, int(rng.integers(2**31)))
    wrong_table = knowledge_q_table(mapped(wrong_kn, wrong_src, tgt), tgt.n_states, 4)
    s0 = tgt.index(tgt.start)
    optimal_value = shaped_value_iteration(mdp, cfg.gamma, cfg.dp_iterations)[-1][s0].min()
    return {"source": src.describe(), "target": tgt.describe(), "D": D.tolist(),
            "D_mean_abs": D_abs.tolist(),
            "pair": [int(i), int(j)], "D_min": float(D[i, j]), "similar": bool(D[i, j] < cfg.tau),
            "benefit_C": float(C[s0].max()), "table": table.tolist(), "guard_reference": reference,
            "wrong": {"source": wrong_src.describe(), "table": wrong_table.tolist(),
                      "guard_reference": wrong_reference},
            "alpha0": alpha0, "optimal_value": float(optimal_value),
            "optimal_return": _optimal_return(tgt, mdp, cfg)}


def _optimal_return(task: GridworldTask, mdp: TabularMDP, cfg: GridworldConfig) -> float:
    """Undiscounted episode return of the optimal (shortest-path) policy from the start."""
    Q = shaped_value_iteration(mdp, cfg.gamma, cfg.dp_iterations)[-1]
    s, total = task.index(task.start), 0.0
    for _ in range(task.max_steps):
        a = int(np.argmin(Q[s]))
        s2 = int(np.argmax(mdp.P[s, a]))
        total -= mdp.C[s, a]
        s = s2
        if mdp.terminal[s]:
            break
    return float(total)


def run_one(method: str, alpha0: float | None, target: str, run: int, seed: int,
            config: dict[str, Any], pair: dict[str, Any]) -> dict[str, Any]:
    """One learning run on the selected target task; `target` names the task change."""
    cfg = GridworldConfig(**config)
    t0 = time.perf_counter()
    task = _task_from(pair["target"])
    table = np.asarray(pair["table"])
    base, guarded = split_guard(method)
    if base not in METHODS_GRIDWORLD or (guarded and base not in KNOWLEDGE_METHODS):
        raise ValueError(f"method = {method!r} is not allowed for the gridworld: choose one of "
                         f"{list(METHODS_GRIDWORLD)}")
    tab = cfg.tabular()
    rng = np.random.default_rng(seed)
    kw: dict[str, Any] = {}
    ks = PowerSchedule(cfg.ks_alpha0)
    if base == "rlks":
        kw["shaper"] = KnowledgeShaper(QTableKnowledge(table), PowerSchedule(alpha0), cfg.gamma)
    elif base == "rlks-shuffled":
        perm = np.random.default_rng([seed, 1]).permutation(table.shape[0])
        kw["shaper"] = KnowledgeShaper(QTableKnowledge(table[perm]), PowerSchedule(alpha0), cfg.gamma)
    elif base == "cost-scaled":
        kw["shaper"] = CostScaleShaper(PowerSchedule(alpha0), cfg.gamma)
    elif base == "pbrs":
        kw["shaper"] = PotentialShaper(QTableKnowledge(table), cfg.gamma)
    elif base == "qinit":
        kw["q_init"] = table
    elif base in ("ks-init", "ks-init+guided"):
        kw["q_init"] = cfg.ks_alpha0 * table
    if base in ("ks-guided", "ks-init+guided"):
        kw["guide"], kw["guide_schedule"] = table, ks
    if base == "model":
        kw["q_init"] = table
        tab = replace(tab, epsilon=0.0)
    if guarded:
        kw["guard"] = NegativeTransferGuard(float(pair["guard_reference"]),
                                            cfg.guard_threshold * float(np.abs(table).max()))
        kw["guard_table"] = table
    agent = TabularAgent(task.n_states, 4, tab, rng, **kw)
    env = WindyGridworldEnv(task)
    env.reset(seed=seed)
    returns, steps = [], []
    for _ in range(cfg.episodes):
        out = agent.run_episode(env, learn=base != "model")
        returns.append(out["return"])
        steps.append(out["steps"])
    threshold = cfg.success_fraction * pair["optimal_return"]
    hit = time_to_threshold(returns, threshold, cfg.window)
    guard = agent.guard
    return {
        "experiment": "gridworld", "method": method,
        "alpha0": alpha0 if base in ALPHA_METHODS else None, "target": target,
        "run": run, "seed": seed, "success": hit is not None,
        "samples": int(np.sum(steps[: hit + 1])) if hit is not None else int(np.sum(steps)),
        "episodes": hit + 1 if hit is not None else cfg.episodes,
        "curve": returns, "threshold": threshold, "wall_time": time.perf_counter() - t0,
        "guard_tripped_at": None if guard is None else guard.tripped_at,
    }


def _task_from(d: dict[str, Any]) -> GridworldTask:
    return GridworldTask(d["rows"], d["cols"], tuple(d["start"]), tuple(d["goal"]),
                         tuple((tuple(c), w) for c, w in d["wind"]))


def build_jobs(methods: list[str], alphas: list[float], changes: list[str], runs: int, seed: int,
               cfg: GridworldConfig, pairs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    return [{**job, "pair": _pair_for_job(pairs[job["target"]])}
            for job in expand_jobs(methods, alphas, changes, runs, seed, config=asdict(cfg))]


def _pair_for_job(pair: dict[str, Any]) -> dict[str, Any]:
    """What a run needs of the selected pair (not the D matrices or the wrong knowledge)."""
    return {k: pair[k] for k in ("target", "table", "guard_reference", "optimal_return")}


def run_one_job(**job: Any) -> dict[str, Any]:
    rec = run_one(**{k: v for k, v in job.items() if k != "knowledge"})
    rec["knowledge"] = job.get("knowledge", "source")
    return rec


def oracle_jobs(methods: list[str], alphas: list[float], changes: list[str], runs: int, seed: int,
                cfg: GridworldConfig, pairs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Ablation: the same runs with the target's own optimal Q* as the knowledge table."""
    out = []
    for change in changes:
        p = _pair_for_job(pairs[change])
        mdp = target_mdp(_task_from(p["target"]))
        q_star = shaped_value_iteration(mdp, cfg.gamma, cfg.dp_iterations)[-1]
        p["table"] = q_star.tolist()
        # the oracle's "source" is the target itself: its residual level under exploration there
        p["guard_reference"] = residual_level(_task_from(p["target"]), q_star, cfg,
                                              int(np.random.SeedSequence([seed, 7]).generate_state(1)[0]))
        for job in build_jobs([m for m in methods if m not in ("naive", "cost-scaled")], alphas, [change],
                              runs, seed, cfg, {change: p}):
            out.append({**job, "knowledge": "oracle"})
    return out


WRONG_METHODS = ("naive", *KNOWLEDGE_METHODS, "model", *(m + "+guard" for m in KNOWLEDGE_METHODS))
"""What the wrong-knowledge ablation runs: every knowledge method with and without the guard."""


def wrong_jobs(alphas: list[float], changes: list[str], runs: int, seed: int, cfg: GridworldConfig,
               pairs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Ablation: knowledge learned on the source with its goal moved (`moved_goal_task`)."""
    out = []
    for change in changes:
        p = _pair_for_job(pairs[change])
        p["table"] = pairs[change]["wrong"]["table"]
        p["guard_reference"] = pairs[change]["wrong"]["guard_reference"]
        for job in build_jobs([m for m in WRONG_METHODS if m != "naive"], alphas, [change], runs, seed, cfg,
                              {change: p}):
            out.append({**job, "knowledge": "wrong"})
    return out
