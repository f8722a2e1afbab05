"""The impedance-tuning task's rules, each defined once.

The Gymnasium environment (`rlks_ros/ProsthesisTuning-v0`), the tuning loop that the experiment,
the session, ``rlks replay --retune`` and the tuner node drive, and the reports all take these
rules from here:

- **state**: per phase x = [peak-angle error, duration error] / failure bound, clipped to [-1, 1];
- **failure**: a gait cycle fails when the plant reports a failed cycle (fall, buckle, missing
  phase, ...) or any |error| >= its failure bound (2 x [7, 5, 6, 4] deg, 0.2 s); the failed phases
  are those past a bound, or all four when the cycle failed without one (a fall);
- **in tolerance**: |peak error| < 1 deg and |duration error| < 0.02 s, in a cycle that did not fail;
- **success**: at least 7 of the last 10 gait cycles in tolerance in all four phases; the window
  restarts after a failure;
- **stage cost** per phase: c = w (x1^2 + x2^2 + r |u|^2), w = 25, r = 0.01 (the lab's quadratic);
- **impedance step**: p' = p + u x action_scale x |prescribed|, u in [-1, 1]^3 per phase;
- **restart** after a failure: back to the impedance of the last cycle that did not fail
  (``last_safe``), or to the trial's initial impedance (``trial_start``, the lab's rule);
- **safety envelope**: :mod:`rlks_ros.tuning.safety` (bounds and a rate limit on every command).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rlks_ros.contract import FEATURE_COLUMNS, N_PHASES, PHASE_NAMES, FeatureSpec

__all__ = ["TaskConfig", "Assessment", "assess", "normalised_state", "stage_cost", "errors_cost",
           "SuccessWindow", "adjust_impedance", "restart_impedance", "RESTARTS", "Restart"]

Restart = Literal["last_safe", "trial_start"]
RESTARTS: tuple[str, ...] = ("last_safe", "trial_start")


@dataclass(frozen=True)
class TaskConfig:
    """What the task is: cost, success rule, the size of one impedance step, the feature spec."""

    action_scale: float = 0.05
    """Impedance change per unit action, fraction of |prescribed value|."""
    cost_weight: float = 25.0
    """w of the stage cost c = w (x1^2 + x2^2 + r |u|^2)."""
    action_cost: float = 0.01
    """r of the stage cost."""
    success_window: int = 10
    """Gait cycles looked back on for success."""
    success_count: int = 7
    """Cycles with every phase in tolerance needed within the window."""
    spec: FeatureSpec = field(default_factory=FeatureSpec)
    """Targets, tolerances and failure bounds."""

    @property
    def success_rule(self) -> str:
        """The success rule in words (for messages and tables)."""
        return f"{self.success_count} of the last {self.success_window} cycles in tolerance in all phases"

    def __post_init__(self) -> None:
        for name in ("action_scale", "cost_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"TaskConfig.{name} = {v!r} is not allowed: it must be > 0")
        if not (np.isfinite(self.action_cost) and self.action_cost >= 0):
            raise ValueError(f"TaskConfig.action_cost = {self.action_cost!r} is not allowed: >= 0")
        if not 1 <= self.success_count <= self.success_window:
            raise ValueError(f"TaskConfig.success_count = {self.success_count!r} is not allowed: "
                             f"1 .. success_window ({self.success_window})")


def normalised_state(errors: ArrayLike, spec: FeatureSpec) -> NDArray[np.float64]:
    """(4, 2) errors [rad, s] -> the state x = error / failure bound, clipped to [-1, 1]."""
    e = np.asarray(errors, dtype=np.float64).reshape(N_PHASES, 2)
    return (e / spec.failure_bounds).clip(-1.0, 1.0)


@dataclass(frozen=True)
class Assessment:
    """One gait cycle judged by the task's rules."""

    x: NDArray[np.float64]
    """(4, 2) normalised state."""
    failed: bool
    """The cycle failed (the trial ends)."""
    failed_phases: NDArray[np.bool_]
    """(4,) phases past a failure bound (all four for a failure without one, e.g. a fall)."""
    reason: str
    """The plant's failure reason, or 'bound:SWF.peak,...'; empty when the cycle did not fail."""
    in_tolerance: NDArray[np.bool_]
    """(4,) phases within tolerance (all False in a failed cycle)."""

    @property
    def all_in_tolerance(self) -> bool:
        return bool(self.in_tolerance.all())


def assess(errors: ArrayLike, fell: bool, reason: str, spec: FeatureSpec) -> Assessment:
    """Apply the failure and tolerance rules to one cycle's errors (4, 2) [rad, s].

    ``fell``/``reason``: what the plant reported. The result depends on (errors, fell) only in a
    way that a plant that already folded its bound crossings into ``fell`` gets the same answer.
    """
    e = np.asarray(errors, dtype=np.float64).reshape(N_PHASES, 2)
    size = np.abs(e)
    past = size >= spec.failure_bounds
    bound_phases = past.any(axis=1)
    bound = bool(bound_phases.any())
    failed = bool(fell) or bound
    failed_phases = bound_phases if bound else np.full(N_PHASES, failed)
    if not failed:
        why = ""
    elif reason and not reason.startswith("bound:"):
        why = reason
    elif bound:
        why = "bound:" + ",".join(f"{PHASE_NAMES[i]}.{FEATURE_COLUMNS[j].split('_')[0]}"
                                  for i, j in np.argwhere(past))
    else:
        why = reason or "failed"
    in_tol = (size < spec.tolerances).all(axis=1) & (not failed)
    return Assessment(normalised_state(e, spec), failed, failed_phases, why, in_tol)


def stage_cost(x: ArrayLike, u: ArrayLike, cfg: TaskConfig) -> NDArray[np.float64]:
    """c per phase for the state reached x (4, 2) under the adjustment u (4, 3)."""
    x = np.asarray(x, dtype=np.float64).reshape(N_PHASES, -1)[:, :2]
    u = np.asarray(u, dtype=np.float64).reshape(N_PHASES, 3)
    return cfg.cost_weight * ((x**2).sum(axis=1) + cfg.action_cost * (u**2).sum(axis=1))


def errors_cost(errors: ArrayLike, cfg: TaskConfig) -> float:
    """The stage cost of a gait's errors (4, 2) [rad, s], all phases, no action: how far a gait is
    from the target in the task's own measure (a truth for the records, `stage_cost` with u = 0)."""
    x = normalised_state(errors, cfg.spec)
    return float(stage_cost(x, np.zeros((N_PHASES, 3)), cfg).sum())


class SuccessWindow:
    """The success rule: ``count`` of the last ``window`` cycles in tolerance in every phase."""

    def __init__(self, window: int = 10, count: int = 7) -> None:
        self.count = int(count)
        self._hist: deque[bool] = deque(maxlen=int(window))

    def add(self, assessment: Assessment) -> bool:
        """Record a cycle; returns whether the task counts as solved after it. A failed cycle
        is never a success and clears the window."""
        if assessment.failed:
            self._hist.clear()
            return False
        self._hist.append(assessment.all_in_tolerance)
        return self.success

    @property
    def success(self) -> bool:
        return sum(self._hist) >= self.count

    def clear(self) -> None:
        self._hist.clear()


def adjust_impedance(impedance: ArrayLike, u: ArrayLike, prescribed: ArrayLike,
                     scale: float | ArrayLike) -> NDArray[np.float64]:
    """The impedance after an adjustment u (4, 3): p + clip(u) x scale x |prescribed| (before the
    safety envelope). ``scale`` is a number or one value per phase (4,)."""
    s = np.asarray(scale, dtype=np.float64)
    s = s.reshape(N_PHASES, 1) if s.size == N_PHASES else s
    return (np.asarray(impedance, dtype=np.float64)
            + np.clip(np.asarray(u, dtype=np.float64).reshape(N_PHASES, 3), -1.0, 1.0)
            * s * np.abs(np.asarray(prescribed, dtype=np.float64)))


def restart_impedance(rule: str, trial_start: ArrayLike, last_safe: ArrayLike | None) -> NDArray[np.float64]:
    """Where a trial restarts after a failure (module docstring)."""
    if rule not in RESTARTS:
        raise ValueError(f"restart = {rule!r} is not allowed: one of {RESTARTS}")
    if rule == "last_safe" and last_safe is not None:
        return np.asarray(last_safe, dtype=np.float64).copy()
    return np.asarray(trial_start, dtype=np.float64).copy()
