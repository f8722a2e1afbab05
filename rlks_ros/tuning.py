"""Per-phase knee-impedance tuning with RL-KS (paper Section VII-C), ROS-free.

One dHDP agent per gait phase (STF, STE, SWF, SWE), batched in one `DHDP` with B = 4: state
x = [peak-angle error, duration error] of the phase divided by its failure bounds, action
u in [-1, 1]^3 = adjustment of (K, B, theta_e) by u x `action_scale` x |prescribed value|.
Stage cost per phase R = w (x1^2 + x2^2 + r |u|^2). With knowledge, R' = R + alpha_i
[Q'(x_k, u_k) - gamma Q'(x_{k+1}, u_{k+1})] (eqs. 9-10) with Q' = ||F_s(x, u)||^2 of the phase
(a `PerAgentKnowledge` of four `SquaredNextStateKnowledge`); i counts gait cycles.

The same object runs in the prosthesis experiment (on the Gymnasium environment) and inside the
ROS tuner node, where the knowledge values come from a server: `query` says what to ask,
`complete` finishes the update with the answer, or without knowledge if there is none.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rlks_ros.core.dhdp import DHDP, DHDPConfig
from rlks_ros.core.knowledge import KnowledgeSource
from rlks_ros.core.shaping import AlphaSchedule, make_schedule, potential_shaped_cost, shaped_cost

__all__ = ["N_PHASES", "PHASES", "TunerConfig", "ImpedanceTuner", "adjust_impedance"]

PHASES = ("STF", "STE", "SWF", "SWE")
N_PHASES = 4


def _prosthesis_dhdp() -> DHDPConfig:
    """The paper's 5-8-1 / 2-8-3 networks and gamma 0.95; three settings differ from the
    cart-pole's, each for a reason of scale (chosen on the source subject, body weight 0.10,
    from eleven candidates of 4 runs each, before any target was run; see the README):
    - weight_limit 10: with 1.5 the critic's output is bounded by 8 x 1.5 = 12, below the
      cost-to-go of the quadratic cost (25 x error^2 / (1 - 0.95) reaches tens);
    - constant learning rates 0.1 (critic) and 0.02 (actor): Si & Wang's schedule restarts at
      every trial and reaches its floor of 0.005 after 30 steps, but a tuning trial restarts
      only after a failure, so it would learn at the floor almost throughout.
    """
    return DHDPConfig(state_dim=2, action_dim=3, critic_hidden=8, actor_hidden=8, gamma=0.95,
                      state_scale=(1.0, 1.0), alpha_index="step", weight_limit=10.0,
                      lr_critic=0.1, lr_actor=0.02, lr_decay=0.0)


@dataclass(frozen=True)
class TunerConfig:
    """Settings of the per-phase tuner (defaults: the paper's 5-8-1 critic, 2-8-3 actor, gamma 0.95)."""

    dhdp: DHDPConfig = field(default_factory=_prosthesis_dhdp)
    """The four agents' actor-critic; `alpha_index` = 'step' counts gait cycles."""
    alpha0: float | None = 0.8
    """alpha_0 of the knowledge weight; None = no knowledge (the naive tuner)."""
    schedule: str = "power"
    """Name of the alpha schedule (`shaping.SCHEDULES`)."""
    schedule_param: float | None = None
    """The schedule's second parameter when it has one (half_life, scale or horizon), else its default."""
    action_scale: float = 0.05
    """Impedance change per unit action, as a fraction of |prescribed value|."""
    cost_weight: float = 25.0
    """w of the stage cost w (x1^2 + x2^2 + r |u|^2)."""
    action_cost: float = 0.01
    """r of the stage cost."""
    shaping: str = "rlks"
    """'rlks' (eqs. 9-10 with Q'(x, u)) or 'pbrs' (Ng's potential shaping with V'(x) = min_u Q'(x, u))."""
    exploration: float = 0.3
    """Std of Gaussian noise added to each actor output before it is applied (clipped to [-1, 1]).
    Without it a phase whose actor starts near u = 0 never varies u, so its critic never learns
    how the adjustment changes the cost and the actor never moves (seen in tuning traces)."""
    exploration_decay: float = 0.02
    """The noise std is exploration / (1 + exploration_decay x cycle): halved after 50 cycles."""

    def __post_init__(self) -> None:
        if self.shaping not in ("rlks", "pbrs"):
            raise ValueError(f"TunerConfig.shaping = {self.shaping!r} is not allowed: 'rlks' or 'pbrs'")
        if self.alpha0 is not None and not 0.0 <= self.alpha0 < 1.0:
            raise ValueError(f"TunerConfig.alpha0 = {self.alpha0!r} is not allowed: None or in [0, 1)")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TunerConfig:
        d = dict(d)
        return cls(dhdp=DHDPConfig.from_dict(d.pop("dhdp")), **d)


def _schedule_kwargs(name: str, param: float | None) -> dict[str, float]:
    if param is None:
        return {}
    key = {"exponential": "half_life", "harmonic": "scale", "linear": "horizon"}.get(name)
    if key is None:
        raise ValueError(f"schedule {name!r} takes no parameter (schedule_param = {param!r})")
    return {key: int(param) if key == "horizon" else float(param)}


def adjust_impedance(impedance: np.ndarray, u: np.ndarray, prescribed: np.ndarray,
                     scale: float) -> np.ndarray:
    """The impedance after an adjustment u (4, 3): p + u x scale x |prescribed| (before safety)."""
    return np.asarray(impedance, dtype=np.float64) + np.clip(u, -1.0, 1.0) * scale * np.abs(prescribed)


class ImpedanceTuner:
    """Four dHDP agents, one per phase, with optional RL-KS knowledge (module docstring)."""

    def __init__(self, prescribed: np.ndarray, config: TunerConfig | None = None,
                 knowledge: KnowledgeSource | None = None, seed: int = 0) -> None:
        self.config = config or TunerConfig()
        self.prescribed = np.asarray(prescribed, dtype=np.float64).reshape(N_PHASES, 3)
        if not np.all(np.isfinite(self.prescribed)):
            raise ValueError("prescribed impedance contains non-finite values")
        self.knowledge = knowledge if self.config.alpha0 else None
        self.schedule: AlphaSchedule | None = None
        if self.knowledge is not None:
            extra = _schedule_kwargs(self.config.schedule, self.config.schedule_param)
            self.schedule = make_schedule(self.config.schedule, self.config.alpha0, **extra)
        self.agent = DHDP(self.config.dhdp, n_agents=N_PHASES, seed=seed)
        self._noise = np.random.default_rng(np.random.SeedSequence([seed, 7]))
        self._x: np.ndarray | None = None
        self._u: np.ndarray | None = None
        self._u_pre: np.ndarray | None = None
        self.last: dict[str, Any] = {}

    # ------------------------------------------------------------------ pieces
    @property
    def iteration(self) -> int:
        return int(self.agent.iteration().min())

    def alpha(self) -> float:
        return 0.0 if self.schedule is None else float(self.schedule(self.iteration))

    def stage_cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """R per phase for the state reached x (4, 2) under the adjustment u (4, 3)."""
        c = self.config
        x, u = np.asarray(x), np.asarray(u)
        return c.cost_weight * (np.sum(x**2, axis=1) + c.action_cost * np.sum(u**2, axis=1))

    def adjust(self, impedance: np.ndarray, u: np.ndarray) -> np.ndarray:
        return adjust_impedance(impedance, u, self.prescribed, self.config.action_scale)

    # ------------------------------------------------------------------ online use
    def start(self, x0: np.ndarray) -> np.ndarray:
        """Begin a trial at the normalised errors x0 (4, 2) of the first cycle; returns u_0 (4, 3)."""
        x0 = self._state(x0)
        self._x = x0
        self._u = self._explore(self.agent.start(x0))
        return self._u.copy()

    def _explore(self, u: np.ndarray) -> np.ndarray:
        """The applied adjustment: the actor's output plus exploration noise, in [-1, 1]."""
        c = self.config
        if c.exploration <= 0.0:
            return u
        std = c.exploration / (1.0 + c.exploration_decay * int(self.agent.steps.min()))
        return np.clip(u + std * self._noise.standard_normal(u.shape), -1.0, 1.0)

    def query(self, x_next: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The knowledge this update needs: (states (8, 2), actions (8, 3), phases (8,)) for
        Q'(x_k, u_k) and Q'(x_{k+1}, pi_i(x_{k+1})) of every phase; None when no knowledge is used
        (or alpha_i = 0). Must be followed by `complete` with the same x_next."""
        if self._x is None:
            raise RuntimeError("ImpedanceTuner.start() was not called")
        x_next = self._state(x_next)
        self._u_pre = self.agent.act(x_next)
        if self.knowledge is None or self.alpha() <= 0.0:
            return None
        phases = np.tile(np.arange(N_PHASES), 2)
        return np.vstack([self._x, x_next]), np.vstack([self._u, self._u_pre]), phases

    def complete(self, x_next: np.ndarray, failed: bool, knowledge_values: np.ndarray | None) -> np.ndarray:
        """Finish the update for the cycle that produced x_next (4, 2); returns u_{k+1} (4, 3).

        `knowledge_values` (8,) answers `query` (unweighted Q', first the four (x_k, u_k), then
        the four (x_{k+1}, u_{k+1})); None runs the update without knowledge (alpha treated as 0).
        A failed cycle ends the trial (terminal for every phase); call `start` for the next one.
        """
        if self._x is None or self._u is None:
            raise RuntimeError("ImpedanceTuner.start() was not called")
        x_next = self._state(x_next)
        if self._u_pre is None:
            self._u_pre = self.agent.act(x_next)
        cost = self.stage_cost(x_next, self._u)
        terminal = np.full(N_PHASES, bool(failed))
        alpha = self.alpha() if knowledge_values is not None else 0.0
        shaped = cost
        if knowledge_values is not None and alpha > 0.0:
            q = np.asarray(knowledge_values, dtype=np.float64).reshape(2 * N_PHASES)
            if not np.all(np.isfinite(q)):
                raise ValueError("knowledge values contain non-finite entries")
            g = self.config.dhdp.gamma
            if self.config.shaping == "rlks":
                shaped = shaped_cost(cost, alpha, q[:N_PHASES], q[N_PHASES:], g, terminal)
            else:  # potential-based: the values are V'(x_k), V'(x_{k+1})
                shaped = potential_shaped_cost(cost, alpha * q[:N_PHASES], alpha * q[N_PHASES:], g, terminal)
        u_next = self.agent.update(self._x, self._u, shaped, x_next, terminal, self._u_pre,
                                   shaping=np.asarray(shaped) - cost, alpha=alpha)
        self.last = {"cost": cost, "shaped_cost": np.asarray(shaped, dtype=float), "alpha": alpha,
                     "knowledge_used": knowledge_values is not None and alpha > 0.0,
                     "critic_cycles": self.agent.info.critic_cycles, "q": self.agent.info.q}
        self._u_pre = None
        if failed:
            self.agent.end_trial()
            self._x = self._u = None
            return np.zeros((N_PHASES, 3))
        self._x, self._u = x_next, self._explore(u_next)
        return self._u.copy()

    def observe(self, x_next: np.ndarray, failed: bool) -> np.ndarray:
        """`query` + local knowledge + `complete`, for offline use (the experiment)."""
        q = self.query(x_next)
        values = None
        if q is not None and self.knowledge is not None:
            states, actions, _ = q
            if self.config.shaping == "rlks":
                values = self.knowledge.value(states, actions, self.agent.policy)
            else:
                values = self.knowledge.state_value(states, self.agent.policy)
        return self.complete(x_next, failed, values)

    @staticmethod
    def _state(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.size != 2 * N_PHASES:
            raise ValueError(f"state has {x.size} values: expected 4 phases x [peak error, duration error]")
        x = x.reshape(N_PHASES, 2)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"state contains non-finite values: {x.tolist()}")
        return x
