"""The paper's windy gridworld (Section VII-A, after Sutton & Barto) and its task generators.

Cells are (row, col), 0-indexed from the top-left corner in code; the paper's 1-indexed
"(a, b)" is (a - 1, b - 1) here. Four actions: 0 north, 1 south, 2 east, 3 west. A move off the
grid leaves the agent in place. In a windy cell the agent is pushed one extra cell in the wind's
direction after its own move (the wind of the cell it starts the step in), clipped to the grid; a
wind written with its letter twice ("NN") pushes two cells (Sutton & Barto's strong columns).
Reward -0.1 per step, +10 on reaching the goal (terminal); episodes last at most 30 steps.

The base task (the paper's Fig. 1a, whose exact start, goal and wind directions are not given
in the text, so these are this project's choice, after Sutton & Barto's windy gridworld): 5 x 6
grid, start (3, 0), goal (3, 4) (the paper's (4, 1) and (4, 5)), the nine windy cells rows 1-3 x
columns 2-4 (the paper's (2, 3)..(4, 5)) all blowing north, so the wind pushes the agent away
from a goal that lies in a windy column. The 7 x 8 task's goals (the paper's (5, 5)..(6, 6))
then lie just beyond the base goal, as a "changed size and goal" suggests.

A third task, not the paper's, has room for transfer to show: Sutton & Barto's 7 x 10 windy
gridworld (Example 6.5), `classic_task`, whose optimal path takes 15 steps, against 3-5 in the
paper's tasks, so that naive Q-learning needs many more episodes than the floor of a success test.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "GridworldTask",
    "WindyGridworldEnv",
    "base_task",
    "changed_wind_task",
    "changed_size_goal_task",
    "classic_task",
    "goal_state_map",
    "shortest_path_length",
    "MOVES",
    "WIND_DIRECTIONS",
]

MOVES = ((-1, 0), (1, 0), (0, 1), (0, -1))
"""Action index -> (d_row, d_col): north, south, east, west."""
WIND_DIRECTIONS = {"N": (-1, 0), "S": (1, 0), "E": (0, 1), "W": (0, -1)}
BASE_WINDY_CELLS = tuple((r, c) for r in range(1, 4) for c in range(2, 5))
"""The paper's nine windy cells (2, 3)..(4, 5), 0-indexed."""
GOAL_CHOICES_7x8 = ((4, 4), (4, 5), (5, 4), (5, 5))
"""The paper's goals (5, 5), (5, 6), (6, 5), (6, 6) of the 7 x 8 task, 0-indexed."""
CLASSIC_WIND_COLUMNS = {3: "N", 4: "N", 5: "N", 6: "NN", 7: "NN", 8: "N"}
"""Sutton & Barto's 7 x 10 windy gridworld: the wind of each windy column (strength 1 or 2)."""


@dataclass(frozen=True)
class GridworldTask:
    """One gridworld task: size, start, goal and the wind of each windy cell."""

    rows: int = 5
    cols: int = 6
    start: tuple[int, int] = (3, 0)
    goal: tuple[int, int] = (3, 4)
    wind: tuple[tuple[tuple[int, int], str], ...] = field(
        default_factory=lambda: tuple((cell, "N") for cell in BASE_WINDY_CELLS))
    max_steps: int = 30
    step_reward: float = -0.1
    goal_reward: float = 10.0

    def __post_init__(self) -> None:
        if self.rows < 2 or self.cols < 2:
            raise ValueError(f"grid size {self.rows} x {self.cols} is not allowed: both must be >= 2")
        for name in ("start", "goal"):
            r, c = getattr(self, name)
            if not (0 <= r < self.rows and 0 <= c < self.cols):
                raise ValueError(f"{name} = {(r, c)} lies outside the {self.rows} x {self.cols} grid")
        if self.start == self.goal:
            raise ValueError("start and goal must differ")
        if self.max_steps < 1:
            raise ValueError(f"max_steps = {self.max_steps!r} is not allowed: it must be >= 1")
        for cell, d in self.wind:
            if not d or d[0] not in WIND_DIRECTIONS or d != d[0] * len(d):
                raise ValueError(f"wind {d!r} at {cell} is not allowed: one of N, S, E, W, repeated "
                                 "for a stronger wind (NN pushes two cells)")

    @property
    def n_states(self) -> int:
        return self.rows * self.cols

    def index(self, cell: tuple[int, int]) -> int:
        return cell[0] * self.cols + cell[1]

    def cell(self, index: int) -> tuple[int, int]:
        return divmod(int(index), self.cols)

    def move(self, cell: tuple[int, int], action: int) -> tuple[int, int]:
        """Deterministic transition: the agent's move, then the push of the start cell's wind."""
        winds = dict(self.wind)
        r, c = cell
        dr, dc = MOVES[action]
        r = min(self.rows - 1, max(0, r + dr))
        c = min(self.cols - 1, max(0, c + dc))
        for d in winds.get(cell, ""):
            wr, wc = WIND_DIRECTIONS[d]
            r = min(self.rows - 1, max(0, r + wr))
            c = min(self.cols - 1, max(0, c + wc))
        return r, c

    def model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P[s, a, s'], C[s, a] expected cost = -reward, terminal[s]) for exact dynamic programming."""
        S, A = self.n_states, len(MOVES)
        P = np.zeros((S, A, S))
        C = np.zeros((S, A))
        term = np.zeros(S, dtype=bool)
        g = self.index(self.goal)
        term[g] = True
        for s in range(S):
            for a in range(A):
                if s == g:
                    P[s, a, s] = 1.0
                    continue
                s2 = self.index(self.move(self.cell(s), a))
                P[s, a, s2] = 1.0
                C[s, a] = -(self.goal_reward if s2 == g else self.step_reward)
        return P, C, term

    def describe(self) -> dict[str, Any]:
        return {"rows": self.rows, "cols": self.cols, "start": list(self.start),
                "goal": list(self.goal), "wind": [[list(c), d] for c, d in self.wind],
                "max_steps": self.max_steps}


def base_task() -> GridworldTask:
    """The 5 x 6 task with nine north-blowing cells (see the module docstring)."""
    return GridworldTask()


CLASSIC_MAX_STEPS = 200
"""Episode limit of the classic task. Sutton & Barto's episodes have none; with the paper's 30
steps (twice the optimal path) naive Q-learning with the paper's settings did not once learn the
task's near-optimal path within 300 episodes, with 200 it does (about 150 episodes)."""


def classic_task() -> GridworldTask:
    """Sutton & Barto's windy gridworld (Example 6.5): 7 x 10, start (3, 0), goal (3, 7), wind
    blowing north in columns 3-8 with strengths 1, 1, 1, 2, 2, 1; the paper's rewards, episodes of
    at most `CLASSIC_MAX_STEPS`. Its optimal path takes 15 steps."""
    wind = tuple(((r, c), d) for c, d in CLASSIC_WIND_COLUMNS.items() for r in range(7))
    return GridworldTask(7, 10, (3, 0), (3, 7), wind, CLASSIC_MAX_STEPS)


def changed_wind_task(rng: np.random.Generator, base: GridworldTask | None = None,
                      p_calm: float = 0.2, p_turn: float = 0.2, by_column: bool = False) -> GridworldTask:
    """Task change 1: each windy cell is calm with p = 0.2, or turns to one of the other three
    directions (uniformly, keeping its strength) with p = 0.2, else keeps its wind. With
    `by_column` the draw is made once per windy column and applies to the whole column (the
    classic task's wind is a property of its columns)."""
    base = base or base_task()
    draws: dict[Any, str | None] = {}
    wind = []
    for cell, d in base.wind:
        key = cell[1] if by_column else cell
        if key not in draws:
            x = rng.random()
            new: str | None = d
            if x < p_calm:
                new = None
            elif x < p_calm + p_turn:
                others = [k for k in WIND_DIRECTIONS if k != d[0]]
                new = others[int(rng.integers(len(others)))] * len(d)
            draws[key] = new
        if draws[key] is not None:
            wind.append((cell, draws[key]))
    return GridworldTask(base.rows, base.cols, base.start, base.goal, tuple(wind), base.max_steps,
                         base.step_reward, base.goal_reward)


def changed_size_goal_task(rng: np.random.Generator, base: GridworldTask | None = None) -> GridworldTask:
    """Task change 2: the grid grows to 7 x 8 and the goal is drawn from the paper's four cells."""
    base = base or base_task()
    goal = GOAL_CHOICES_7x8[int(rng.integers(len(GOAL_CHOICES_7x8)))]
    return GridworldTask(7, 8, base.start, goal, base.wind, base.max_steps)


def _goal_anchored_axis(t: int, goal_t: int, n_t: int, goal_s: int, n_s: int) -> int:
    """One axis of `goal_state_map`: counted from the near wall, up to one short of the goal."""
    if t == goal_t:
        return goal_s
    if t < goal_t:
        return min(t, goal_s - 1)
    return max(n_s - 1 - (n_t - 1 - t), goal_s + 1)


def goal_state_map(target: GridworldTask, source: GridworldTask) -> np.ndarray:
    """Inter-task mapping for grids of different size, anchored at the goals: target cell (r, c)
    maps to source cell (m_r(r), m_c(c)), where each axis keeps its distance to the wall on the
    goal's side it lies on, clipped to stop one cell short of the source goal, and the goal maps
    to the goal.

    What that guarantees (tested): only the target goal maps to the source goal (a proportional
    map puts the source goal's zero-valued row on ordinary target cells, a fake goal); a cell
    next to a wall maps to a cell next to the same wall (moves into a wall stay moves into a
    wall); a cell north / south / east / west of the goal maps to one on the same side of the
    source goal (greedy moves still point at the goal); and cells counted from the top-left wall
    keep their coordinates up to the goal, so the windy block that both grids share there maps
    onto itself. What cannot hold for grids of different size: the cells the larger grid has in
    excess share source cells."""
    for name, t, s in (("rows", target.goal[0], source.goal[0]), ("cols", target.goal[1], source.goal[1])):
        n_t = target.rows if name == "rows" else target.cols
        n_s = source.rows if name == "rows" else source.cols
        if (t > 0 and s == 0) or (t < n_t - 1 and s == n_s - 1):
            raise ValueError(f"goal_state_map: the source goal {source.goal} lies on a wall the target "
                             f"goal {target.goal} does not ({name}): cells beside the target goal would "
                             "have no source cell beside the source goal")
    out = np.empty(target.n_states, dtype=np.int64)
    for s in range(target.n_states):
        r, c = target.cell(s)
        rs = _goal_anchored_axis(r, target.goal[0], target.rows, source.goal[0], source.rows)
        cs = _goal_anchored_axis(c, target.goal[1], target.cols, source.goal[1], source.cols)
        out[s] = source.index((rs, cs))
    return out


def shortest_path_length(task: GridworldTask) -> int | None:
    """Fewest steps from the start to the goal (breadth-first over the deterministic moves);
    None if the goal cannot be reached."""
    seen = {task.start}
    frontier = [task.start]
    for n in range(1, task.n_states + 1):
        nxt = []
        for cell in frontier:
            for a in range(len(MOVES)):
                c2 = task.move(cell, a)
                if c2 == task.goal:
                    return n
                if c2 not in seen:
                    seen.add(c2)
                    nxt.append(c2)
        if not nxt:
            return None
        frontier = nxt
    return None


class WindyGridworldEnv(gym.Env[np.int64, np.int64]):
    """Gymnasium windy gridworld; observation = cell index row * cols + col."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(self, task: GridworldTask | None = None, render_mode: str | None = None) -> None:
        self.task = task or base_task()
        self.render_mode = render_mode
        self.observation_space = spaces.Discrete(self.task.n_states)
        self.action_space = spaces.Discrete(len(MOVES))
        self._cell = self.task.start
        self._t = 0
        # successor table: the task's deterministic move, precomputed once
        t = self.task
        self._next = np.array([[t.index(t.move(t.cell(s), a)) for a in range(len(MOVES))]
                               for s in range(t.n_states)])

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.int64, dict[str, Any]]:
        super().reset(seed=seed)
        self._cell = self.task.start
        self._t = 0
        return np.int64(self.task.index(self._cell)), {}

    def step(self, action: np.int64 | int) -> tuple[np.int64, float, bool, bool, dict[str, Any]]:
        a = int(action)
        if not 0 <= a < len(MOVES):
            raise ValueError(f"action = {action!r} is not allowed: it must be 0..3 (N, S, E, W)")
        self._cell = self.task.cell(self._next[self.task.index(self._cell), a])
        self._t += 1
        reached = self._cell == self.task.goal
        reward = self.task.goal_reward if reached else self.task.step_reward
        truncated = (not reached) and self._t >= self.task.max_steps
        return np.int64(self.task.index(self._cell)), float(reward), reached, truncated, {}

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        winds = dict(self.task.wind)
        arrow = {"N": "^", "S": "v", "E": ">", "W": "<"}
        lines = []
        for r in range(self.task.rows):
            row = ""
            for c in range(self.task.cols):
                cell = (r, c)
                ch = "A" if cell == self._cell else "G" if cell == self.task.goal else \
                    "S" if cell == self.task.start else arrow.get(winds.get(cell, ""), ".")
                row += ch
            lines.append(row)
        return "\n".join(lines)
