"""Tabular RL-KS: Q-learning on the knowledge-shaped cost (paper eq. 16, Section VI-A).

Two forms of the same update:
- `shaped_value_iteration`: the exact iteration Q_{i+1} = R'_i + gamma E[min_u' Q_i(x', u')]
  (eq. 16; eq. 8 when there is no knowledge) on a known finite MDP. Used to check the paper's
  theorems and to compute the similarity D of Definition 2 exactly.
- `TabularAgent`: the sampled form, epsilon-greedy Q-learning with learning rate a on R',
  Q(x,u) <- Q(x,u) + a [R'(x,u) + gamma min_u' Q(x',u') - Q(x,u)]. Without a shaper (R_f = 0) it
  is plain Q-learning (eq. 19), which is also how the source Q-table of eqs. 19-20 is learned.

Costs, not rewards: environments that report rewards are used with cost = -reward.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from .guard import NegativeTransferGuard
from .shaping import AlphaSchedule, KnowledgeLike, Shaper, shaping_term

__all__ = ["TabularMDP", "TabularConfig", "TabularAgent", "shaped_value_iteration", "greedy_policy",
           "greedy_episode", "episode_residual", "knowledge_q_table"]


@dataclass(frozen=True)
class TabularMDP:
    """A finite MDP in cost form: P[x, u, x'] transition probabilities, C[x, u] expected cost.

    Terminal states are absorbing with no future cost (their rows of Q stay 0).
    """

    P: np.ndarray
    C: np.ndarray
    terminal: np.ndarray

    def __post_init__(self) -> None:
        s, a, s2 = self.P.shape
        if s != s2 or self.C.shape != (s, a) or self.terminal.shape != (s,):
            raise ValueError(f"inconsistent MDP shapes P {self.P.shape}, C {self.C.shape}, "
                             f"terminal {self.terminal.shape}")
        if not np.allclose(self.P.sum(axis=2), 1.0):
            raise ValueError("each P[x, u, :] must sum to 1")

    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]


def greedy_policy(Q: np.ndarray) -> np.ndarray:
    """pi_i(x) = argmin_u Q_i(x, u)  (eq. 14); ties go to the lowest action index."""
    return np.argmin(Q, axis=1)


def shaped_value_iteration(
    mdp: TabularMDP,
    gamma: float,
    iterations: int,
    knowledge: np.ndarray | None = None,
    schedule: AlphaSchedule | None = None,
    Q0: np.ndarray | None = None,
) -> np.ndarray:
    """Exact RL-KS iteration (eq. 16), returning the stack Q_0, Q_1, ..., Q_iterations.

    R'_i(x, u) = C(x, u) + alpha_i [Q'(x, u) - gamma sum_x' P(x'|x,u) Q'(x', pi_i(x'))] with
    pi_i greedy in Q_i (eqs. 9, 10, 14). `knowledge` is the unweighted Q' table over the
    MDP's states and actions. With no knowledge this is eq. 8.
    """
    S, A = mdp.n_states, mdp.n_actions
    live = (~mdp.terminal).astype(np.float64)
    Q = np.zeros((S, A)) if Q0 is None else np.array(Q0, dtype=np.float64)
    out = np.empty((iterations + 1, S, A))
    out[0] = Q
    for i in range(iterations):
        v = Q.min(axis=1) * live
        R = mdp.C.copy()
        if knowledge is not None and schedule is not None:
            pi = greedy_policy(Q)
            q_next = knowledge[np.arange(S), pi] * live
            R = R + shaping_term(schedule(i), knowledge, mdp.P @ q_next, gamma)
        Q = R + gamma * (mdp.P @ v)
        Q[mdp.terminal] = 0.0
        out[i + 1] = Q
    return out


@dataclass(frozen=True)
class TabularConfig:
    """Settings of tabular Q-learning / RL-KS (defaults: the paper's windy gridworld)."""

    lr: float = 0.1
    """Learning rate a."""
    gamma: float = 0.9
    """Discount factor."""
    epsilon: float = 0.1
    """Exploration probability of the epsilon-greedy behaviour policy."""
    alpha_index: Literal["episode", "step"] = "episode"
    """What the iteration index i of alpha_i counts: episodes (default) or updates."""

    def __post_init__(self) -> None:
        for name in ("lr", "gamma"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"TabularConfig.{name} = {v!r} is not allowed: it must lie in (0, 1]")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"TabularConfig.epsilon = {self.epsilon!r} is not allowed: "
                             "it must lie in [0, 1]")
        if self.alpha_index not in ("episode", "step"):
            raise ValueError(f"alpha_index = {self.alpha_index!r}: choose 'episode' or 'step'")


class TabularAgent:
    """epsilon-greedy Q-learning on R' (eq. 16); plain Q-learning (eq. 19) without a shaper.

    Ways the source knowledge (a Q' table over the target's states) can enter, all optional:
    - `shaper`: R' = R + R_f (eqs. 9-10, RL-KS) or another shaping of the cost;
    - `q_init`: the table starts from a given array (Q_0 = alpha_0 Q', eq. 17 at i = 0, for
      `ks-init`; Q_0 = Q' for the `qinit` baseline);
    - `guide` with `guide_schedule`: the behaviour policy is epsilon-greedy in
      Q_i + alpha_i Q' (`ks-guided`). Only the choice of action changes; the update is plain
      off-policy Q-learning, so once alpha_i has decayed the learner ends at the target's own
      optimum;
    - `guard` with `guard_table`: a `NegativeTransferGuard` fed, after every episode, with how far
      the episode's discounted cost from its start state was from what Q' predicts for that state
      (`episode_residual`). A shadow table learns plain Q-learning from the same transitions; when
      the guard trips, the agent continues from the shadow table with the knowledge off (no
      shaping, no guide), as a naive learner that has seen the same data.
    """

    def __init__(self, n_states: int, n_actions: int, config: TabularConfig,
                 rng: np.random.Generator, shaper: Shaper | None = None,
                 q_init: np.ndarray | None = None, guide: np.ndarray | None = None,
                 guide_schedule: AlphaSchedule | None = None,
                 guard: NegativeTransferGuard | None = None,
                 guard_table: np.ndarray | None = None) -> None:
        self.config = config
        self.rng = rng
        self.shaper = shaper
        self.Q = np.zeros((n_states, n_actions)) if q_init is None else np.array(q_init, dtype=float)
        if self.Q.shape != (n_states, n_actions):
            raise ValueError(f"q_init has shape {self.Q.shape}, expected {(n_states, n_actions)}")
        for name, table in (("guide", guide), ("guard_table", guard_table)):
            if table is not None and np.shape(table) != (n_states, n_actions):
                raise ValueError(f"{name} has shape {np.shape(table)}, expected {(n_states, n_actions)}")
        if (guide is None) != (guide_schedule is None):
            raise ValueError("guide and guide_schedule go together: give both or neither")
        if (guard is None) != (guard_table is None):
            raise ValueError("guard and guard_table go together: give both or neither")
        self.guide = None if guide is None else np.asarray(guide, dtype=float)
        self.guide_schedule = guide_schedule
        self.guard = guard
        self.guard_table = None if guard_table is None else np.asarray(guard_table, dtype=float)
        self.shadow = np.zeros((n_states, n_actions)) if guard is not None else None
        self.episode = 0
        self.steps = 0

    @property
    def iteration(self) -> int:
        """The index i of alpha_i."""
        return self.episode if self.config.alpha_index == "episode" else self.steps

    @property
    def knowledge_on(self) -> bool:
        """False once a guard has judged the knowledge wrong."""
        return self.guard is None or not self.guard.tripped

    def _behaviour_row(self, s: int) -> np.ndarray:
        row = self.Q[s]
        if self.guide is not None and self.guide_schedule is not None and self.knowledge_on:
            w = self.guide_schedule(self.iteration)
            if w > 0.0:
                return row + w * self.guide[s]
        return row

    def greedy(self, s: int) -> int:
        """argmin_u of the behaviour values (Q, plus alpha_i Q' when guided), ties broken at
        random (all-zero rows are common early on)."""
        row = self._behaviour_row(s)
        best = np.flatnonzero(row == row.min())
        return int(best[0]) if best.size == 1 else int(self.rng.choice(best))

    def act(self, s: int) -> int:
        if self.rng.random() < self.config.epsilon:
            return int(self.rng.integers(self.Q.shape[1]))
        return self.greedy(s)

    def shaped(self, s: int, a: int, cost: float, s_next: int, terminal: bool) -> float:
        """R' for one transition, with u_{k+1} = pi_i(x_{k+1}) greedy in the current Q (eq. 14).

        When several actions tie for the minimum (an untrained row), pi_i picks among them at
        random, as `greedy` does; R' is linear in Q'(x_{k+1}, u_{k+1}), so its expectation over
        that choice is R' with the mean of Q' over the tied actions, which is what is used.
        """
        if self.shaper is None or not self.knowledge_on or not self.shaper.active(self.iteration):
            return cost
        row = self.Q[s_next]
        best = np.flatnonzero(row == row.min())
        n = best.size
        _, r_f = self.shaper(np.full(n, cost), np.full(n, s), np.full(n, a), np.full(n, s_next),
                             best, np.full(n, terminal), self.iteration)
        return cost + float(np.mean(r_f))

    def _shadow_update(self, s: int, a: int, cost: float, s_next: int, terminal: bool) -> None:
        if self.shadow is not None:
            target = cost if terminal else cost + self.config.gamma * self.shadow[s_next].min()
            self.shadow[s, a] += self.config.lr * (target - self.shadow[s, a])

    def watch_episode(self, s0: int, discounted_cost: float) -> None:
        """Feed the guard with one episode's residual; switch to the shadow once it trips."""
        if self.guard is None or self.guard.tripped:
            return
        assert self.guard_table is not None
        if not self.guard.update(episode_residual(self.guard_table, s0, discounted_cost)):
            assert self.shadow is not None
            self.Q, self.shadow = self.shadow, None

    def update(self, s: int, a: int, cost: float, s_next: int, terminal: bool) -> float:
        """One sampled update of eq. 16; returns the TD error."""
        self._shadow_update(s, a, cost, s_next, terminal)
        r = self.shaped(s, a, cost, s_next, terminal)
        target = r if terminal else r + self.config.gamma * self.Q[s_next].min()
        td = target - self.Q[s, a]
        self.Q[s, a] += self.config.lr * td
        self.steps += 1
        return float(td)

    def evaluate(self, env: gym.Env) -> dict[str, Any]:
        """One greedy episode of the current behaviour values (`greedy_episode`): no exploration,
        no learning, and none of the agent's random numbers, so evaluating does not change what it
        learns."""
        return greedy_episode(env, self._behaviour_row, self.config.gamma)

    def run_episode(self, env: gym.Env, seed: int | None = None, learn: bool = True) -> dict[str, Any]:
        """One episode on a Gymnasium env with discrete observations; cost = -reward."""
        s, _ = env.reset(seed=seed)
        s0 = int(s)
        total, n, disc, g = 0.0, 0, 1.0, 0.0
        while True:
            a = self.act(int(s))
            s_next, reward, terminated, truncated, _ = env.step(a)
            total += float(reward)
            g -= disc * float(reward)
            disc *= self.config.gamma
            n += 1
            if learn:
                self.update(int(s), a, -float(reward), int(s_next), bool(terminated))
            s = s_next
            if terminated or truncated:
                break
        if learn:
            self.watch_episode(s0, g)
        self.episode += 1
        return {"return": total, "steps": n, "reached": bool(terminated), "discounted_cost": g}


def greedy_episode(env: gym.Env, values: Callable[[int], np.ndarray], gamma: float) -> dict[str, Any]:
    """One episode of pi(x) = argmin_u values(x)[u] (eq. 14, ties to the lowest action index) on a
    Gymnasium env with discrete observations, cost = -reward: its return, steps, whether it
    reached the goal, and its discounted cost from the start (what `episode_residual` compares)."""
    s, _ = env.reset()
    total, n, disc, g = 0.0, 0, 1.0, 0.0
    while True:
        s, reward, terminated, truncated, _ = env.step(int(np.argmin(values(int(s)))))
        total += float(reward)
        g -= disc * float(reward)
        disc *= gamma
        n += 1
        if terminated or truncated:
            return {"return": total, "steps": n, "reached": bool(terminated), "discounted_cost": g}


def episode_residual(table: np.ndarray, s0: int, discounted_cost: float) -> float:
    """|G_0 - min_u Q'(x_0, u)|: how far an episode's discounted cost from its start state x_0 was
    from the Q' table's prediction for x_0; the negative-transfer guard's residual for tables.

    It is the discounted sum of the one-step residuals c + gamma V'(x') - Q'(x, u) along the episode
    (they telescope), so errors that cancel along the way (a wind that pushes one step the other
    way) do not count, and a prediction that fails at the end (a goal that is not there) counts in
    full."""
    return abs(float(discounted_cost) - float(np.min(table[s0])))


def knowledge_q_table(knowledge: KnowledgeLike, n_states: int, n_actions: int) -> np.ndarray:
    """Tabulate a tabular knowledge source over all (state, action) pairs."""
    s = np.repeat(np.arange(n_states), n_actions)
    a = np.tile(np.arange(n_actions), n_states)
    return np.asarray(knowledge.value(s, a)).reshape(n_states, n_actions)
