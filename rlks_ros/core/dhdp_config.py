"""The dHDP learner's settings (`DHDPConfig`), apart from the torch learner (`core.dhdp`).

A process that only configures a learner, or plans with a model and never builds one (the product's
`model` tuner, the knowledge server, the reports), reads the settings without loading torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = ["DHDPConfig", "OBJECTIVES"]

OBJECTIVES = {"squared": 0, "value": 1}
"""`DHDPConfig.actor_objective` -> the kernels' objective code."""


@dataclass(frozen=True)
class DHDPConfig:
    """dHDP settings; defaults are Si & Wang's cart-pole values (reference-facts note)."""

    state_dim: int = 4
    """Dimension n of the state x."""
    action_dim: int = 1
    """Dimension m of the action u (each component in (-1, 1))."""
    critic_hidden: int = 6
    """Hidden units of the critic (input n + m, output 1)."""
    actor_hidden: int = 6
    """Hidden units of the actor (input n, output m)."""
    gamma: float = 0.9
    """Discount factor gamma of eq. 75."""
    lr_critic: float = 0.3
    """Initial critic learning rate l_c (restarts every trial)."""
    lr_actor: float = 0.3
    """Initial actor learning rate l_a (restarts every trial)."""
    lr_decay: float = 0.05
    """Amount subtracted from both learning rates every `lr_decay_every` steps of a trial."""
    lr_decay_every: int = 5
    """Steps between learning-rate decrements."""
    lr_floor: float = 0.005
    """Lowest learning rate."""
    critic_cycles: int = 50
    """N_c: most critic gradient steps per time step."""
    actor_cycles: int = 100
    """N_a: most actor gradient steps per time step."""
    critic_tol: float = 0.05
    """T_c: critic cycles stop once E_c = e_c^2 / 2 falls below it."""
    actor_tol: float = 0.005
    """T_a: actor cycles stop once E_a = Q_hat^2 / 2 falls below it."""
    init_range: float = 0.1
    """Initial weights are drawn from U(-init_range, init_range)."""
    weight_limit: float = 1.5
    """A layer whose largest |weight| exceeds this is rescaled (see `weight_limit_mode`)."""
    weight_limit_mode: Literal["unit", "limit"] = "unit"
    """'unit': Si & Wang's rule, the layer is divided by its largest |weight| (back to 1);
    'limit': it is scaled back to the limit (its largest |weight| becomes `weight_limit`)."""
    state_scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    """Network inputs are x / state_scale (the physical units of the state stay outside)."""
    actor_at_failure: bool = False
    """At a terminal step, also run the actor cycles at x_k, where the failing action was taken,
    with the critic that has just learned the failure (dHDP skips the actor there, so an actor
    that repeats a failing action after a restart never learns it)."""
    alpha_index: Literal["trial", "step"] = "trial"
    """What the iteration index i of alpha_i counts: trials (default) or time steps."""
    replay_passes: int = 0
    """After each online iteration, this many passes (in random order) over every transition
    seen so far, each a single critic step toward R' + gamma Q_hat(x', pi(x')) and a single actor
    step (eq. 77). 0 = dHDP as Si & Wang (learns from the latest transition only)."""
    replay_capacity: int = 1000
    """Most transitions kept for replay (oldest dropped)."""
    actor_objective: Literal["squared", "value"] = "squared"
    """What the actor minimises: 'squared' is eq. 77, E_a = Q_hat^2 / 2 (U_c = 0, for costs >= 0);
    'value' is Q_hat itself, for a cost that shaping can make negative (potential-based shaping
    shifts Q by -Phi(x), and eq. 77 would then push Q_hat up toward 0); its cycles stop once
    |dQ_hat/du|^2 / 2 < actor_tol."""
    replay_budget: int = 0
    """When > 0, at most this many replayed transitions per agent and iteration: the passes drop
    to max(1, replay_budget // stored) as the memory fills (bounds the time of an update)."""

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DHDPConfig:
        """Inverse of `dataclasses.asdict` (JSON turns the state_scale tuple into a list)."""
        d = dict(d)
        d["state_scale"] = tuple(d["state_scale"])
        return cls(**d)

    def __post_init__(self) -> None:
        if len(self.state_scale) != self.state_dim:
            raise ValueError(f"state_scale has {len(self.state_scale)} entries, expected "
                             f"state_dim = {self.state_dim}")
        if any(not (s > 0 and np.isfinite(s)) for s in self.state_scale):
            raise ValueError(f"state_scale = {self.state_scale!r}: every entry must be > 0")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma = {self.gamma!r} is not allowed: it must lie in (0, 1)")
        if self.weight_limit_mode not in ("unit", "limit"):
            raise ValueError(f"weight_limit_mode = {self.weight_limit_mode!r}: choose 'unit' or 'limit'")
        if not (np.isfinite(self.weight_limit) and self.weight_limit > 0):
            raise ValueError(f"weight_limit = {self.weight_limit!r} must be > 0")
        if self.actor_objective not in OBJECTIVES:
            raise ValueError(f"actor_objective = {self.actor_objective!r}: choose 'squared' or 'value'")
        if self.alpha_index not in ("trial", "step"):
            raise ValueError(f"alpha_index = {self.alpha_index!r}: choose 'trial' or 'step'")
        if self.replay_passes < 0 or self.replay_capacity < 1 or self.replay_budget < 0:
            raise ValueError(f"replay_passes = {self.replay_passes!r} must be >= 0 and replay_capacity = "
                             f"{self.replay_capacity!r} >= 1")
        for name in ("critic_hidden", "actor_hidden", "state_dim", "action_dim", "lr_decay_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be >= 1")
