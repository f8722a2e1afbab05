"""Windy gridworld transfer (paper Section VII-A, Fig. 2), over many source/target pairs.

For each task change ("wind": changed wind; "size": 7 x 8 grid with a new goal; "classic": the
paper's wind change, drawn per windy column, on Sutton & Barto's 7 x 10 grid, whose 15-step path
leaves naive Q-learning far above the floor of any success test) ten source tasks and ten target
tasks are drawn (the classic change has one target, the classic task itself). Each source's
knowledge is a Q-table learned by Q-learning on it (eqs. 19-20, `source_episodes` episodes). The
similarity D (Definition 2) of every (source, target) pair is computed exactly by value iteration
on the target with and without the knowledge, and the paper's pair is the most similar one
(smallest max D over iterations, states and actions; ties broken by the smallest mean |D|).
Every method then runs on that pair's target with the knowledge of *each* of the ten sources,
so that the study measures what D predicts (the paper's pair is one of the ten). Per run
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
for the start state, its reference level measured the same way on the source's own episodes), or
`+check`: the knowledge is checked before it is trusted, by one greedy episode of Q' on the target
(counted as the run's first episode); only if it reaches the goal (`knowledge_passes`) does the
method start from Q', else the run is naive Q-learning.
The grid-size change maps target cells to source cells anchored at the goals (`goal_state_map`).
Two success tests, both recorded: the paper's (the mean return of 10 consecutive episodes reaches
`success_fraction` of the target's optimal return; `success`, `episodes`, `samples`) and a
near-optimality test (after every episode one greedy evaluation episode, no exploration, no
learning; success once `near_evaluations` evaluations in a row reach the goal in at most
`near_factor` times the optimal number of steps; `success_near`, `episodes_near`, `samples_near`).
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
    greedy_episode,
    knowledge_q_table,
    shaped_value_iteration,
)
from rlks_ros.core.transfer import exact_benefit, exact_similarity, is_similar, time_to_threshold
from rlks_ros.modes import CHECK_SUFFIX, GUARD_SUFFIX, names, resolve, spec
from sim_nodes.gridworld import (
    GridworldTask,
    WindyGridworldEnv,
    changed_size_goal_task,
    changed_wind_task,
    classic_task,
    goal_state_map,
    shortest_path_length,
)

from .common import ALPHA_METHODS, expand_jobs

__all__ = ["GridworldConfig", "select_pair", "run_one", "TASK_CHANGES", "build_jobs", "METHODS_GRIDWORLD",
           "moved_goal_task", "split_method", "knowledge_passes", "SOURCE_FREE_METHODS"]

TASK_CHANGES = ("wind", "size", "classic")
KNOWLEDGE_METHODS = tuple(n for n in names("gridworld") if "gridworld" in spec(n).guard)
"""The methods that learn with the knowledge (each also runs with `+guard` or `+check`)."""
METHODS_GRIDWORLD = tuple(names("gridworld", guarded=True, checked=True))
KS_MODES = tuple(n for n in names("gridworld") if spec(n).coupled and spec(n).has_learner)
DEFAULT_METHODS = ("naive", *KNOWLEDGE_METHODS, "cost-scaled", "model",
                   *(m + GUARD_SUFFIX for m in KS_MODES), *(m + CHECK_SUFFIX for m in KS_MODES))
"""What `rlks experiment gridworld` runs by default (every guarded variant runs with `--wrong`)."""
SOURCE_FREE_METHODS = tuple(n for n in names("gridworld") if not spec(n).uses_knowledge)
"""Methods that use no knowledge: run once per target, paired with the runs of every source."""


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
    """The paper's test: 10 consecutive episodes average this share of the optimal return."""
    window: int = 10
    """Episodes averaged for the paper's success test and the plotted curve."""
    near_factor: float = 1.1
    """The near-optimality test: a greedy evaluation passes when it reaches the goal in at most
    this many times the optimal number of steps."""
    near_evaluations: int = 5
    """... and the test is passed once this many evaluations in a row pass."""
    check_tolerance: float | None = 0.1
    """`+check` trusts Q' when its greedy episode on the target reaches the goal and, unless this
    is None, its discounted cost lies within this many max |Q'| of Q''s prediction for the start.
    Chosen on the validation draw (seed 100) from None, 0.2, 0.1, 0.05 and 0.02, as the one with
    the smallest geometric-mean ratio to naive of `ks-guided+check` over all 20 validation sources
    under the near-optimality test (0.63, 0.63, 0.47, 0.52, 0.52): knowledge whose greedy path
    reaches the goal on a detour leads the learner to that detour, not to the optimal path."""

    def __post_init__(self) -> None:
        for name in ("episodes", "n_tasks", "source_episodes", "window", "near_evaluations"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"GridworldConfig.{name} = {v!r} is not allowed: it must be an integer >= 1")
        if not self.near_factor >= 1.0:
            raise ValueError(f"GridworldConfig.near_factor = {self.near_factor!r} is not allowed: it must "
                             "be >= 1 (a path shorter than the optimal one does not exist)")
        if self.check_tolerance is not None and not self.check_tolerance >= 0.0:
            raise ValueError(f"GridworldConfig.check_tolerance = {self.check_tolerance!r} is not allowed: "
                             "it must be None or >= 0")

    def tabular(self) -> TabularConfig:
        return TabularConfig(lr=self.lr, gamma=self.gamma, epsilon=self.epsilon, alpha_index="episode")


def split_method(method: str) -> tuple[str, bool, bool]:
    """'ks-init+check' -> ('ks-init', False, True); 'ks-init+guard' -> ('ks-init', True, False)."""
    m = resolve(method, "gridworld")
    return m.spec.name, m.guard, m.check


def _reachable_wind_task(rng: np.random.Generator, base: GridworldTask, by_column: bool) -> GridworldTask:
    """A changed-wind task whose goal can be reached (a west wind in the classic grid's first windy
    column walls the goal off; the paper's grid is always reachable, so its draws are unchanged)."""
    while True:
        task = changed_wind_task(rng, base, by_column=by_column)
        if shortest_path_length(task) is not None:
            return task


def _draw(change: str, rng: np.random.Generator, n: int) -> tuple[list[GridworldTask], list[GridworldTask]]:
    """Sources are changed-wind variants of the base task; targets follow the task change."""
    if change == "classic":
        base = classic_task()
        return [_reachable_wind_task(rng, base, True) for _ in range(n)], [base]
    if change not in ("wind", "size"):
        raise ValueError(f"task change = {change!r} is not allowed: choose one of {TASK_CHANGES}")
    sources = [changed_wind_task(rng) for _ in range(n)]
    if change == "wind":
        return sources, [changed_wind_task(rng) for _ in range(n)]
    return sources, [changed_size_goal_task(rng) for _ in range(n)]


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
    return replace(task, goal=(r, c))


def mapped(kn: QTableKnowledge, source: GridworldTask, target: GridworldTask) -> QTableKnowledge:
    """The knowledge over the target's cells; `source` is the task the knowledge is taken to come
    from (for the wrong knowledge, the true source: its map does not know the goal was moved)."""
    if (source.rows, source.cols) == (target.rows, target.cols):
        return kn
    return kn.with_state_map(goal_state_map(target, source))


def target_mdp(task: GridworldTask) -> TabularMDP:
    return TabularMDP(*task.model())


def greedy_check(task: GridworldTask, table: np.ndarray, gamma: float) -> dict[str, Any]:
    """One greedy episode of Q' on the target (what `+check` sees before it trusts Q'): return,
    steps, whether it reached the goal, and its residual against Q''s prediction for the start."""
    out = greedy_episode(WindyGridworldEnv(task), lambda s: table[s], gamma)
    out["residual"] = episode_residual(table, task.index(task.start), out["discounted_cost"])
    return out


def knowledge_passes(check: dict[str, Any], table: np.ndarray, tolerance: float | None) -> bool:
    """The `+check` decision: Q''s greedy episode reached the goal, and (with a tolerance) its cost
    from the start was within `tolerance` max |Q'| of Q''s own prediction."""
    if not check["reached"]:
        return False
    return tolerance is None or check["residual"] <= tolerance * float(np.abs(table).max())


def select_pair(change: str, cfg: GridworldConfig, alpha0: float, seed: int) -> dict[str, Any]:
    """Draw tasks, learn each source, compute D for all pairs, pick the most similar pair; then,
    on that pair's target, every source's knowledge with its D, its benefit C at i = 0 from the
    start and what Q''s greedy episode does there (`sources`)."""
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
    def key(ij: tuple[int, int]) -> tuple[float, float]:
        return round(float(D[ij]), 9), float(D_abs[ij])

    i, j = min(np.ndindex(D.shape), key=key)
    src, tgt = sources[i], targets[j]
    mdp = target_mdp(tgt)
    s0 = tgt.index(tgt.start)
    order = sorted(range(len(sources)), key=lambda k: key((k, j)))
    per_source = []
    for k, (s, kn) in enumerate(zip(sources, kns, strict=True)):
        table = knowledge_q_table(mapped(kn, s, tgt), tgt.n_states, 4)
        C = exact_benefit(mdp, table, sched, cfg.gamma, 0, cfg.horizon)
        rollout = greedy_check(tgt, table, cfg.gamma)
        per_source.append({
            "source": s.describe(), "table": table.tolist(), "D": float(D[k, j]),
            "D_mean_abs": float(D_abs[k, j]), "D_rank": order.index(k) + 1, "benefit_C": float(C[s0].max()),
            "greedy": {key_: rollout[key_] for key_ in ("reached", "steps", "residual")},
            "guard_reference": residual_level(s, kn.table, cfg, int(rng.integers(2**31)))})
    wrong_src = moved_goal_task(src)
    wrong_kn = learn_source(wrong_src, cfg, int(rng.integers(2**31)))
    wrong_reference = residual_level(wrong_src, wrong_kn.table, cfg, int(rng.integers(2**31)))
    wrong_table = knowledge_q_table(mapped(wrong_kn, src, tgt), tgt.n_states, 4)
    optimal_value = shaped_value_iteration(mdp, cfg.gamma, cfg.dp_iterations)[-1][s0].min()
    return {"source": src.describe(), "target": tgt.describe(), "D": D.tolist(),
            "D_mean_abs": D_abs.tolist(),
            "pair": [int(i), int(j)], "D_min": float(D[i, j]), "similar": is_similar(D[i, j], cfg.tau),
            "benefit_C": per_source[i]["benefit_C"], "sources": per_source,
            "wrong": {"source": wrong_src.describe(), "table": wrong_table.tolist(),
                      "guard_reference": wrong_reference},
            "alpha0": alpha0, "optimal_value": float(optimal_value),
            "optimal_return": _optimal_return(tgt, mdp, cfg), "optimal_steps": shortest_path_length(tgt)}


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


def _knowledge_kwargs(base: str, alpha0: float | None, table: np.ndarray, cfg: GridworldConfig,
                      seed: int) -> dict[str, Any]:
    """How the knowledge enters the agent for each method (`TabularAgent`'s options)."""
    kw: dict[str, Any] = {}
    if base == "rlks":
        kw["shaper"] = KnowledgeShaper(QTableKnowledge(table), PowerSchedule(alpha0), cfg.gamma)
    elif base == "rlks-shuffled":
        perm = np.random.default_rng([seed, 1]).permutation(table.shape[0])
        kw["shaper"] = KnowledgeShaper(QTableKnowledge(table[perm]), PowerSchedule(alpha0), cfg.gamma)
    elif base == "cost-scaled":
        kw["shaper"] = CostScaleShaper(PowerSchedule(alpha0), cfg.gamma)
    elif base == "pbrs":
        kw["shaper"] = PotentialShaper(QTableKnowledge(table), cfg.gamma)
    elif base in ("qinit", "model"):
        kw["q_init"] = table
    elif base in ("ks-init", "ks-init+guided"):
        kw["q_init"] = cfg.ks_alpha0 * table
    if base in ("ks-guided", "ks-init+guided"):
        kw["guide"], kw["guide_schedule"] = table, PowerSchedule(cfg.ks_alpha0)
    return kw


def run_one(method: str, alpha0: float | None, target: str, run: int, seed: int,
            config: dict[str, Any], pair: dict[str, Any], source: int | None = None,
            paper_pair: bool | None = None) -> dict[str, Any]:
    """One learning run on the selected target task (Q-learning, eq. 19, with the method's use of
    the knowledge: eq. 16 for `rlks`, eq. 17 at i = 0 for `ks-init`); `target` names the task
    change, `source` the source whose knowledge `pair` carries (None for the methods that use none).
    Both success tests are scored from the same run."""
    cfg = GridworldConfig(**config)
    t0 = time.perf_counter()
    task = _task_from(pair["target"])
    table = np.asarray(pair["table"])
    base, guarded, checked = split_method(method)
    if method not in METHODS_GRIDWORLD:
        raise ValueError(f"method = {method!r} is not allowed for the gridworld: choose one of "
                         f"{list(METHODS_GRIDWORLD)}")
    tab = cfg.tabular()
    env = WindyGridworldEnv(task)
    env.reset(seed=seed)
    returns, steps = [], []
    check = None
    if checked:
        # the check is an episode on the target like any other: it is counted
        rollout = greedy_check(task, table, cfg.gamma)
        returns.append(rollout["return"])
        steps.append(rollout["steps"])
        check = {"passed": knowledge_passes(rollout, table, cfg.check_tolerance),
                 **{k: rollout[k] for k in ("reached", "steps", "residual")}}
    use_knowledge = check is None or check["passed"]
    kw = _knowledge_kwargs(base, alpha0, table, cfg, seed) if use_knowledge else {}
    if base == "model":
        tab = replace(tab, epsilon=0.0)
    if guarded:
        kw["guard"] = NegativeTransferGuard(float(pair["guard_reference"]),
                                            cfg.guard_threshold * float(np.abs(table).max()))
        kw["guard_table"] = table
    agent = TabularAgent(task.n_states, 4, tab, np.random.default_rng(seed), **kw)
    greedy = [agent.evaluate(env)] if checked else []
    while len(returns) < cfg.episodes:
        out = agent.run_episode(env, learn=base != "model")
        returns.append(out["return"])
        steps.append(out["steps"])
        greedy.append(agent.evaluate(env))
    threshold = cfg.success_fraction * pair["optimal_return"]
    hit = time_to_threshold(returns, threshold, cfg.window)
    limit = cfg.near_factor * pair["optimal_steps"]
    passes = [float(g["reached"] and g["steps"] <= limit) for g in greedy]
    hit_near = time_to_threshold(passes, 1.0, cfg.near_evaluations)
    guard = agent.guard

    def cost(h: int | None) -> tuple[bool, int, int]:
        return (h is not None, h + 1 if h is not None else cfg.episodes,
                int(np.sum(steps[: h + 1])) if h is not None else int(np.sum(steps)))

    success, episodes, samples = cost(hit)
    success_near, episodes_near, samples_near = cost(hit_near)
    rec = {
        "experiment": "gridworld", "method": method,
        "alpha0": alpha0 if base in ALPHA_METHODS else None, "target": target, "source": source,
        "paper_pair": paper_pair, "run": run, "seed": seed,
        "success": success, "samples": samples, "episodes": episodes,
        "success_near": success_near, "samples_near": samples_near, "episodes_near": episodes_near,
        "threshold": threshold, "wall_time": round(time.perf_counter() - t0, 4),
        "guard_tripped_at": None if guard is None else guard.tripped_at,
        # returns are sums of multiples of 0.1: rounding drops only float noise (and file size)
        "trace": {"returns": [round(r, 9) for r in returns],
                  "greedy_steps": [g["steps"] if g["reached"] else -g["steps"] for g in greedy]},
    }
    if check is not None:
        rec["check"] = check
    return rec


def _task_from(d: dict[str, Any]) -> GridworldTask:
    return GridworldTask(d["rows"], d["cols"], tuple(d["start"]), tuple(d["goal"]),
                         tuple((tuple(c), w) for c, w in d["wind"]), d.get("max_steps", 30))


def _pair_for_job(pair: dict[str, Any], source: int | None = None) -> dict[str, Any]:
    """What a run needs: the target and one source's knowledge table and guard reference (the
    paper's pair's source when `source` is None)."""
    k = pair["pair"][0] if source is None else source
    s = pair["sources"][k]
    return {"target": pair["target"], "table": s["table"], "guard_reference": s["guard_reference"],
            "optimal_return": pair["optimal_return"], "optimal_steps": pair["optimal_steps"]}


def build_jobs(methods: list[str], alphas: list[float], changes: list[str], runs: int, seed: int,
               cfg: GridworldConfig, pairs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The runs of every method with every source's knowledge; the methods that use no knowledge
    run once per target (their runs pair with each source's, as they share the seeds)."""
    jobs = []
    for change in changes:
        p = pairs[change]
        free = [m for m in methods if m in SOURCE_FREE_METHODS]
        using = [m for m in methods if m not in SOURCE_FREE_METHODS]
        for job in expand_jobs(free, alphas, [change], runs, seed, config=asdict(cfg)):
            jobs.append({**job, "pair": _pair_for_job(p), "source": None, "paper_pair": None})
        for k in range(len(p["sources"])):
            for job in expand_jobs(using, alphas, [change], runs, seed, config=asdict(cfg)):
                jobs.append({**job, "pair": _pair_for_job(p, k), "source": k,
                             "paper_pair": k == p["pair"][0]})
    return jobs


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
        target = _task_from(p["target"])
        q_star = shaped_value_iteration(target_mdp(target), cfg.gamma, cfg.dp_iterations)[-1]
        p["table"] = q_star.tolist()
        # the oracle's "source" is the target itself: its residual level under exploration there
        p["guard_reference"] = residual_level(target, q_star, cfg,
                                              int(np.random.SeedSequence([seed, 7]).generate_state(1)[0]))
        for job in expand_jobs([m for m in methods if m not in SOURCE_FREE_METHODS], alphas, [change],
                               runs, seed, config=asdict(cfg)):
            out.append({**job, "pair": p, "source": None, "paper_pair": None, "knowledge": "oracle"})
    return out


WRONG_METHODS = ("naive", *KNOWLEDGE_METHODS, "model", *(m + GUARD_SUFFIX for m in KNOWLEDGE_METHODS),
                 *(m + CHECK_SUFFIX for m in KS_MODES))
"""What the wrong-knowledge ablation runs: every knowledge method with and without the guard, and
the knowledge modes with the check."""


def wrong_jobs(alphas: list[float], changes: list[str], runs: int, seed: int, cfg: GridworldConfig,
               pairs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Ablation: knowledge learned on the paper's pair's source with its goal moved
    (`moved_goal_task`)."""
    out = []
    for change in changes:
        p = _pair_for_job(pairs[change])
        p["table"] = pairs[change]["wrong"]["table"]
        p["guard_reference"] = pairs[change]["wrong"]["guard_reference"]
        for job in expand_jobs([m for m in WRONG_METHODS if m != "naive"], alphas, [change], runs, seed,
                               config=asdict(cfg)):
            out.append({**job, "pair": p, "source": pairs[change]["pair"][0], "paper_pair": True,
                        "knowledge": "wrong"})
    return out
