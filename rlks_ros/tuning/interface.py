"""What the tuning loop asks of a learner, written down once.

`rlks_ros.tuning.loop.TuningLoop` drives any `Learner`: the per-phase dHDP agents with their
knowledge modes (`learner.ImpedanceTuner`) and the model-based tuner without learning
(`model.ModelTuner`) both implement it. Per trial: `start` on the trial's first cycle, then per
cycle `query` (which knowledge values the update needs, if any) and `complete` (the update with
them); each returns the next adjustment u (4, 3) in [-1, 1], which `adjust` turns into a proposed
impedance for the safety envelope. After `complete`, `result` tells what the update did. A learner
that acts first, then learns, leaves the update's work for `learn`, which the loop's driver calls once
the command has left (and `start`, `query` and `complete` call first, should nobody have).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Learner", "UpdateResult", "Query"]

Query = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(states (8, 2), actions (8, 3), phases (8,)): the knowledge values an update needs."""


@dataclass(frozen=True)
class UpdateResult:
    """What one update did."""

    cost: np.ndarray
    """(4,) the task's stage cost per phase of the cycle just observed."""
    shaped_cost: np.ndarray
    """(4,) the cost the learner learned from (R' with knowledge shaping; else the cost)."""
    alpha: float
    """The knowledge weight alpha_i of the update (0: none)."""
    knowledge_used: bool
    """The update used the source knowledge (shaping values, or the guide through F_s)."""


@runtime_checkable
class Learner(Protocol):
    """A tuner the loop can drive (module docstring)."""

    @property
    def restart(self) -> str:
        """Where a trial restarts after a failure (`task.restart_impedance`)."""
        ...

    @property
    def query_kind(self) -> str:
        """What `query` asks for: 'value' (Q'(x, u)) or 'state_value' (V'(x))."""
        ...

    @property
    def iteration(self) -> int:
        """Updates so far (the i of alpha_i)."""
        ...

    @property
    def uses_knowledge(self) -> bool:
        """Updates ask for knowledge values (`query`)."""
        ...

    @property
    def result(self) -> UpdateResult | None:
        """What the last `complete` did (None before the first)."""
        ...

    def stage_cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def adjust(self, impedance: np.ndarray, u: np.ndarray,
               in_tolerance: np.ndarray | None = None) -> np.ndarray: ...

    def start(self, x0: np.ndarray, impedance: np.ndarray | None = None,
              in_tolerance: np.ndarray | None = None) -> np.ndarray: ...

    def query(self, x_next: np.ndarray, impedance: np.ndarray | None = None,
              in_tolerance: np.ndarray | None = None) -> Query | None: ...

    def complete(self, x_next: np.ndarray, failed: bool, knowledge_values: np.ndarray | None,
                 failed_phases: np.ndarray | None = None, in_tolerance: np.ndarray | None = None,
                 impedance: np.ndarray | None = None) -> np.ndarray: ...

    def learn(self) -> None:
        """Run what `complete` left for after the command (nothing, for a learner that learns first)."""
        ...
