"""Per-phase knee-impedance learner: four dHDP agents with optional RL-KS knowledge (paper VII-C).

One dHDP agent per gait phase (STF, STE, SWF, SWE), batched in one `DHDP` with B = 4. The
learner's state per phase is x = [peak-angle error, duration error] / failure bound (the task's
state), optionally followed by the phase's impedance offset (p - prescribed) / (band |prescribed|)
(three more inputs); its action u in [-1, 1]^3 adjusts (K, B, theta_e) by the task's impedance
step. The stage cost is the task's c = w (x1^2 + x2^2 + r |u|^2). With knowledge, R' = R +
alpha_i [Q'(x_k, u_k) - gamma Q'(x_{k+1}, u_{k+1})] (eqs. 9-10), Q' = w ||F_s(x, u)||^2 of the
phase, i = gait cycles; with potential shaping (mode pbrs), R' = R + gamma Phi(x_{k+1}) - Phi(x_k),
Phi = min_u Q' with a constant weight 1, and the actor's eq. 77 aimed at U_c = -Phi (the shaped
Q is Q - Phi).

Two named settings (`TunerConfig.preset`):

- ``paper``: the learner as the paper and the lab's code describe it (5-8-1 critic, 2-8-3 actor,
  gamma 0.95, T_c = 0.05, Si & Wang's weight normalisation; a failure ends the trial for every
  phase with its stage cost only and the trial restarts at the initial impedance), with the three
  settings of scale chosen earlier on the source subject (weight limit 10, constant learning rates
  0.1 / 0.02, exploration noise 0.3 / (1 + 0.02 k)).
- ``fixed`` (the default): the same networks and update equations, with the causes of failure
  found in the paper setting removed (README, "A learner that works at this cost scale"); every
  setting chosen on the source subject (0.10) and the validation weight 0.105 only.

The same object runs in every path (experiment, session, replay, node) inside
`rlks_ros.tuning.loop.TuningLoop`: `start` begins a trial, `query` says which knowledge values an
update needs, `complete` finishes the update with them (or without knowledge).
"""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from rlks_ros.contract import N_PHASES
from rlks_ros.core.dhdp_config import DHDPConfig
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.shaping import AlphaSchedule, make_schedule, potential_shaped_cost, shaped_cost
from rlks_ros.modes import ModeSpec, Use, resolve

from .interface import Query, UpdateResult
from .model import MODEL_ADAPT, check_coupled, gauss_newton, tolerance_weights
from .task import RESTARTS, TaskConfig, adjust_impedance, stage_cost

if TYPE_CHECKING:
    from rlks_ros.core.dhdp import DHDP

__all__ = ["TunerConfig", "ImpedanceTuner", "LEARNERS", "Query", "mode_config"]

LEARNERS = ("fixed", "paper")
"""Named learner settings (`TunerConfig.preset`)."""
KNOWLEDGE_USES = ("shaping", "init", "guided", "init+guided", "model")
"""How knowledge reaches the learner (`TunerConfig.knowledge_use`; a mode sets it: `mode_config`)."""


def _paper_dhdp() -> DHDPConfig:
    """The paper's 5-8-1 / 2-8-3 networks and gamma 0.95; three settings differ from the
    cart-pole's, each for a reason of scale (chosen on the source subject, body weight 0.10):
    - weight_limit 10: with 1.5 the critic's output is bounded by 8 x 1.5 = 12, below the
      cost-to-go of the quadratic cost;
    - constant learning rates 0.1 (critic) and 0.02 (actor): Si & Wang's schedule restarts at
      every trial and reaches its floor of 0.005 after 30 steps, but a tuning trial restarts
      only after a failure, so it would learn at the floor almost throughout.
    """
    return DHDPConfig(state_dim=2, action_dim=3, critic_hidden=8, actor_hidden=8, gamma=0.95,
                      state_scale=(1.0, 1.0), alpha_index="step", weight_limit=10.0,
                      lr_critic=0.1, lr_actor=0.02, lr_decay=0.0)


@dataclass(frozen=True)
class TunerConfig:
    """Settings of the per-phase learner. Defaults: the ``fixed`` learner; ``preset('paper')``
    gives the paper-literal one."""

    dhdp: DHDPConfig = field(default_factory=lambda: _FIXED_DHDP)
    """The four agents' actor-critic; `alpha_index` = 'step' counts gait cycles."""
    alpha0: float | None = 0.8
    """alpha_0 of the knowledge weight; None = no knowledge (the naive tuner)."""
    schedule: str = "power"
    """Name of the alpha schedule (`shaping.SCHEDULES`)."""
    schedule_param: float | None = None
    """The schedule's second parameter when it has one (half_life, scale or horizon), else its default."""
    shaping: str = "rlks"
    """'rlks' (eqs. 9-10 with Q'(x, u)) or 'pbrs' (Ng's potential shaping with V'(x) = min_u Q'(x, u))."""
    exploration: float = 0.5
    """Std of Gaussian noise added to each actor output before it is applied (clipped to [-1, 1];
    paper setting 0.3).
    Without it a phase whose actor starts near u = 0 never varies u, so its critic never learns
    how the adjustment changes the cost and the actor never moves (seen in tuning traces)."""
    exploration_decay: float = 0.02
    """The noise std is exploration / (1 + exploration_decay x cycle)."""
    exploration_in_tolerance: float = 0.0
    """Factor on the noise std of a phase that is in tolerance (0 = none; paper 1: the noise walks
    an in-tolerance SWF peak by 0.4-0.75 deg per cycle)."""
    step_in_tolerance: float = 0.2
    """Factor on the impedance step of a phase that is in tolerance (the lab's 0.2; paper 1: one
    saturated SWF theta_e step moves that peak by about 2.5 deg, past the +-1 deg tolerance)."""
    value_scale: float = 5.0
    """The critic learns Q / value_scale (the cost R' is divided by it): keeps the network's
    output O(1) whatever the cost's units. 1 = the cost as it is (paper)."""
    failure_cost: float | None = 50.0
    """Cost-to-go charged to a failed phase (terminal, in the cost's units); None: its stage cost
    only (paper; at most about 50, so failing could look cheaper than going on)."""
    failed_phases_only: bool = True
    """A failure is terminal only for the phases past a bound (True), or for all four (paper)."""
    restart: str = "last_safe"
    """Where a trial restarts after a failure: 'last_safe' or 'trial_start' (`task.restart_impedance`)."""
    impedance_state: bool = False
    """Append the phase's impedance offset (p - prescribed) / (offset_band |prescribed|) to the
    learner's state, so an actor can see the safety bounds it is pushing against."""
    offset_band: float = 0.5
    """Normalisation of the impedance offset in the state (the safety band)."""
    knowledge_use: str = "shaping"
    """How knowledge reaches the learner: 'shaping' (the cost, R' of eqs. 9-10 or potential
    shaping: modes rlks and pbrs), or from the coupled source model F_s (`tuning.model`):
    'init' (mode ks-init: actors fitted to the model's Gauss-Newton policy, critics to alpha_0 Q'),
    'guided' (mode ks-guided: the actor minimises Q_hat^2 / 2 + alpha_i Q' through F_s), or
    'init+guided' (both), or 'model' (mode model: no learner, the model-based tuner of
    `tuning.model` acts; the loop builds it)."""
    full_state: bool = False
    """Every phase's agent sees all eight errors (the coupled model's state), not only its own two."""
    teacher_damping: float = 0.3
    """lambda of the Gauss-Newton policy the knowledge-initialised actor is fitted to (and of the
    model baseline; chosen on the validation weight from 0.1, 0.3 and 1)."""
    model_adapt: float = 0.0
    """Mode model-adapt: the prior SD of the subject's J about the source's, a multiple of each
    row's RMS entry (`tuning.model.ModelTunerConfig.adapt`; 0: the source's F_s as it is; the mode
    sets `tuning.model.MODEL_ADAPT` where this is 0)."""
    init_states: int = 400
    """States drawn to fit the knowledge-initialised actor and critic."""
    init_spread: float = 0.6
    """They are drawn from U(-init_spread, init_spread) in every normalised error."""
    init_epochs: int = 400
    """Adam steps of each fit."""
    act_first: bool = True
    """Act, then learn: `complete` returns u_{k+1} from the actor as it was before the update on
    cycle k's transition, and the update runs in `learn` (after the command has left; the next
    call runs it if nobody did). A one-update lag, off the device's critical path. False: the
    update first, then the updated actor acts (the paper's order; `preset('paper')`). A config
    written without the field was made in that order (`from_dict`)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.model_adapt) and self.model_adapt >= 0):
            raise ValueError(f"TunerConfig.model_adapt = {self.model_adapt!r} is not allowed: >= 0")
        if self.shaping not in ("rlks", "pbrs"):
            raise ValueError(f"TunerConfig.shaping = {self.shaping!r} is not allowed: 'rlks' or 'pbrs'")
        top_ok = self.schedule == "constant" and self.alpha0 == 1.0  # a constant weight 1 (pbrs)
        if self.alpha0 is not None and not (0.0 <= self.alpha0 < 1.0 or top_ok):
            raise ValueError(f"TunerConfig.alpha0 = {self.alpha0!r} is not allowed: None or in [0, 1) "
                             "(1 only with the constant schedule)")
        if self.restart not in RESTARTS:
            raise ValueError(f"TunerConfig.restart = {self.restart!r} is not allowed: one of {RESTARTS}")
        if self.knowledge_use not in KNOWLEDGE_USES:
            raise ValueError(f"TunerConfig.knowledge_use = {self.knowledge_use!r} is not allowed: one of "
                             f"{KNOWLEDGE_USES}")
        if self.impedance_state and self.full_state:
            raise ValueError("TunerConfig: impedance_state and full_state cannot be combined")
        want = 5 if self.impedance_state else 8 if self.full_state else 2
        if self.dhdp.state_dim != want:
            raise ValueError(f"TunerConfig.dhdp.state_dim = {self.dhdp.state_dim}: the learner's state "
                             f"has {want} inputs (impedance_state = {self.impedance_state}, full_state = "
                             f"{self.full_state})")
        if self.dhdp.action_dim != 3:
            raise ValueError(f"TunerConfig.dhdp.action_dim = {self.dhdp.action_dim}: must be 3 "
                             "(K, B, theta_e)")
        for name in ("value_scale", "offset_band"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"TunerConfig.{name} = {v!r} is not allowed: > 0")
        for name in ("exploration", "exploration_decay", "exploration_in_tolerance", "step_in_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"TunerConfig.{name} = {v!r} is not allowed: >= 0")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> TunerConfig:
        """The named learner ('fixed' or 'paper'), with field overrides."""
        if name not in LEARNERS:
            raise ValueError(f"learner = {name!r} is not allowed: one of {LEARNERS}")
        base = cls() if name == "fixed" else cls(
            dhdp=_paper_dhdp(), exploration=0.3, exploration_decay=0.02, exploration_in_tolerance=1.0,
            step_in_tolerance=1.0, value_scale=1.0, failure_cost=None, failed_phases_only=False,
            restart="trial_start", impedance_state=False, act_first=False)
        return replace(base, **overrides)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TunerConfig:
        d = dict(d)
        d.setdefault("act_first", False)  # written before the field: made learning first
        return cls(dhdp=DHDPConfig.from_dict(d.pop("dhdp")), **d)


# The fixed learner (README, "A learner that works at this cost scale"): the paper's networks and
# update equations; every setting below was chosen on the source subject (0.10) and the validation
# weight 0.105 (seed 100, never the reported targets' seed), from about 40 candidates.
_FIXED_DHDP = DHDPConfig(
    state_dim=2, action_dim=3, critic_hidden=8, actor_hidden=8, gamma=0.95, state_scale=(1.0, 1.0),
    alpha_index="step",
    weight_limit=10.0, weight_limit_mode="limit",  # scale a layer back to the limit, not to 1
    lr_critic=0.1, lr_actor=0.02, lr_decay=0.0,
    critic_tol=1e-6, actor_tol=1e-6,  # learn every TD error (T_c = 0.05 ignored the in-tolerance range)
    critic_cycles=1, actor_cycles=1,  # one step on the newest transition ...
    replay_passes=100, replay_budget=3000,  # ... then passes over all of them (at most 3000 steps)
    actor_at_failure=True)  # learn from the failing action itself



def _schedule_kwargs(name: str, param: float | None) -> dict[str, float]:
    if param is None:
        return {}
    key = {"exponential": "half_life", "harmonic": "scale", "linear": "horizon"}.get(name)
    if key is None:
        raise ValueError(f"schedule {name!r} takes no parameter (schedule_param = {param!r})")
    return {key: int(param) if key == "horizon" else float(param)}


class ImpedanceTuner:
    """Four dHDP agents, one per phase, with optional RL-KS knowledge (module docstring); a
    `interface.Learner`.

    ``uses_knowledge``: whether updates ask for knowledge values (alpha0 set and a knowledge
    source present, local or answered by a server).
    """

    def __init__(self, prescribed: np.ndarray, config: TunerConfig | None = None,
                 uses_knowledge: bool = False, seed: int = 0, task: TaskConfig | None = None,
                 model: LinearDynamics | None = None) -> None:
        """``uses_knowledge``: shaping updates ask for Q' values (`query`); ``model``: the coupled
        source model F_s, needed when the knowledge is used from the model (ks-init, ks-guided)."""
        self.config = config or TunerConfig()
        self.task = task or TaskConfig()
        self.prescribed = np.asarray(prescribed, dtype=np.float64).reshape(N_PHASES, 3)
        if not np.all(np.isfinite(self.prescribed)):
            raise ValueError("prescribed impedance contains non-finite values")
        if self.config.knowledge_use == "model":
            raise ValueError("knowledge_use = 'model' has no learner: use tuning.model.ModelTuner")
        from_model = self.config.knowledge_use != "shaping" and self.config.alpha0 is not None
        if from_model and model is None:
            raise ValueError(f"knowledge_use = {self.config.knowledge_use!r} needs the coupled source model")
        self.model = check_coupled(model) if from_model else None
        self.uses_knowledge = bool(uses_knowledge and self.config.alpha0 and not from_model)
        self.schedule: AlphaSchedule | None = None
        if self.uses_knowledge or from_model:
            extra = _schedule_kwargs(self.config.schedule, self.config.schedule_param)
            self.schedule = make_schedule(self.config.schedule, self.config.alpha0, **extra)
        from rlks_ros.core.dhdp import DHDP  # noqa: PLC0415 - torch loads with the first learner

        self.agent = DHDP(self.config.dhdp, n_agents=N_PHASES, seed=seed)
        self._noise = np.random.default_rng(np.random.SeedSequence([seed, 7]))
        self._qw = knowledge_weights(self.task)
        guided = self.model is not None and "guided" in self.config.knowledge_use
        self._guide = _ModelGuide(self, 0.0) if guided else None  # its weight follows alpha_i (`complete`)
        if self.model is not None and "init" in self.config.knowledge_use:
            self._init_from_model(np.random.default_rng(np.random.SeedSequence([seed, 13])))
        self._s: np.ndarray | None = None  # learner state of x_k
        self._x: np.ndarray | None = None  # task state of x_k
        self._u: np.ndarray | None = None
        self._f: np.ndarray | None = None  # step factor of u_k per phase (1 = the full step)
        self._s_next: np.ndarray | None = None
        self._u_pre: np.ndarray | None = None
        self._pending: tuple[tuple, dict[str, Any], bool] | None = None  # act_first: the update to run
        self.result: UpdateResult | None = None

    # ------------------------------------------------------------------ pieces
    @property
    def restart(self) -> str:
        """Where the loop restarts a trial after a failure."""
        return self.config.restart

    @property
    def query_kind(self) -> str:
        """What `query` asks for: Q'(x, u) ('value') or, for potential shaping, V'(x)."""
        return "state_value" if self.config.shaping == "pbrs" else "value"

    @property
    def iteration(self) -> int:
        """Updates so far (the i of alpha_i), the one `learn` has still to run included."""
        return int(self.agent.iteration().min()) + self._pending_count(self.config.dhdp.alpha_index)

    def _pending_count(self, counter: str) -> int:
        """1 when the update left for `learn` will advance ``counter`` ('step' or 'trial')."""
        if self._pending is None:
            return 0
        return 1 if counter == "step" or self._pending[2] else 0

    def learn(self) -> None:
        """Run the update `complete` left for after the command (`TunerConfig.act_first`); else nothing."""
        if self._pending is None:
            return
        args, kwargs, failed = self._pending
        self._pending = None
        self.agent.update(*args, **kwargs)
        if failed:
            self.agent.end_trial()

    @property
    def in_trial(self) -> bool:
        return self._x is not None

    def alpha(self) -> float:
        return 0.0 if self.schedule is None else float(self.schedule(self.iteration))

    def stage_cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The task's stage cost per phase for the state reached x (4, 2) under u (4, 3)."""
        return stage_cost(x, u, self.task)

    def _factor(self, in_tolerance: np.ndarray | None) -> np.ndarray:
        """(4, 1) step factor per phase: step_in_tolerance where in tolerance, else 1."""
        f = np.ones((N_PHASES, 1))
        if in_tolerance is not None:
            f[np.asarray(in_tolerance, dtype=bool).reshape(N_PHASES)] = self.config.step_in_tolerance
        return f

    def step_scale(self, in_tolerance: np.ndarray | None) -> np.ndarray:
        """Per-phase impedance step (fraction of |prescribed| per unit action)."""
        s = np.full(N_PHASES, self.task.action_scale)
        if in_tolerance is not None:
            s = np.where(np.asarray(in_tolerance, dtype=bool), s * self.config.step_in_tolerance, s)
        return s

    def adjust(self, impedance: np.ndarray, u: np.ndarray,
               in_tolerance: np.ndarray | None = None) -> np.ndarray:
        """The proposed impedance after u (4, 3) (before the safety envelope)."""
        return adjust_impedance(impedance, u, self.prescribed, self.step_scale(in_tolerance))

    def _learner_state(self, x: np.ndarray, impedance: np.ndarray | None) -> np.ndarray:
        x = self._check_state(x)
        if self.config.full_state:
            return np.tile(x.reshape(1, 2 * N_PHASES), (N_PHASES, 1))
        if not self.config.impedance_state:
            return x
        if impedance is None:
            raise ValueError("this learner's state includes the impedance: pass the current impedance")
        imp = np.asarray(impedance, dtype=np.float64).reshape(N_PHASES, 3)
        width = self.config.offset_band * np.abs(self.prescribed)
        width[width == 0] = 1.0
        return np.hstack([x, np.clip((imp - self.prescribed) / width, -1.0, 1.0)])

    def _explore(self, u: np.ndarray, in_tolerance: np.ndarray | None) -> np.ndarray:
        """The applied adjustment: the actor's output plus exploration noise, in [-1, 1]."""
        c = self.config
        if c.exploration <= 0.0:
            return u
        steps = int(self.agent.steps.min()) + self._pending_count("step")
        base = c.exploration / (1.0 + c.exploration_decay * steps)
        std = np.full((N_PHASES, 1), base)
        if in_tolerance is not None:
            std[np.asarray(in_tolerance, dtype=bool)] *= c.exploration_in_tolerance
        noise = self._noise.standard_normal(u.shape)
        return np.clip(u + std * noise, -1.0, 1.0)

    # ------------------------------------------------------------------ online use
    def start(self, x0: np.ndarray, impedance: np.ndarray | None = None,
              in_tolerance: np.ndarray | None = None) -> np.ndarray:
        """Begin a trial at the state x0 (4, 2) of its first cycle (at ``impedance``); returns u_0."""
        self.learn()
        s0 = self._learner_state(x0, impedance)
        self._x, self._s = self._check_state(x0), s0
        self._u = self._explore(self.agent.start(s0), in_tolerance)
        self._f = self._factor(in_tolerance)
        return self._u.copy()

    def query(self, x_next: np.ndarray, impedance: np.ndarray | None = None,
              in_tolerance: np.ndarray | None = None) -> Query | None:
        """The knowledge this update needs: (states (8, 2), actions (8, 3), phases (8,)) for
        Q'(x_k, u_k) and Q'(x_{k+1}, pi_i(x_{k+1})) of every phase -- for potential shaping
        V'(x_k) and V'(x_{k+1}) (the actions are then unused); None when no knowledge is used
        (or alpha_i = 0). Must be followed by `complete` with the same x_next.

        The actions are the steps as applied, in units of a full step (u x step factor), the
        units F_s was fitted in."""
        self.learn()
        if self._x is None:
            raise RuntimeError("ImpedanceTuner.start() was not called")
        self._s_next = self._learner_state(x_next, impedance)
        self._u_pre = self.agent.act(self._s_next)
        if not self.uses_knowledge or self.alpha() <= 0.0:
            return None
        phases = np.tile(np.arange(N_PHASES), 2)
        actions = np.vstack([self._u * self._f, self._u_pre * self._factor(in_tolerance)])
        return np.vstack([self._x, self._check_state(x_next)]), actions, phases

    def complete(self, x_next: np.ndarray, failed: bool, knowledge_values: np.ndarray | None,
                 failed_phases: np.ndarray | None = None, in_tolerance: np.ndarray | None = None,
                 impedance: np.ndarray | None = None) -> np.ndarray:
        """Finish the update for the cycle that produced x_next (4, 2); returns u_{k+1} (4, 3).

        `knowledge_values` (8,) answers `query` (unweighted Q', first the four (x_k, u_k), then
        the four (x_{k+1}, u_{k+1})); None runs the update without knowledge (alpha treated as 0).
        A failed cycle ends the trial; call `start` for the next one. With
        `TunerConfig.act_first` the update itself is left for `learn`.
        """
        self.learn()  # (after `query`, which ran it, nothing is left)
        if self._x is None or self._u is None:
            raise RuntimeError("ImpedanceTuner.start() was not called")
        c = self.config
        x_next = self._check_state(x_next)
        if self._s_next is None:
            self._s_next = self._learner_state(x_next, impedance)
            self._u_pre = self.agent.act(self._s_next)
        cost = self.stage_cost(x_next, self._u)
        if failed and c.failed_phases_only and failed_phases is not None:
            terminal = np.asarray(failed_phases, dtype=bool).reshape(N_PHASES).copy()
        else:
            terminal = np.full(N_PHASES, bool(failed))
        alpha = self.alpha() if knowledge_values is not None else 0.0
        shaped = cost
        actor_target = None
        if knowledge_values is not None and alpha > 0.0:
            q = np.asarray(knowledge_values, dtype=np.float64).reshape(2 * N_PHASES)
            if not np.all(np.isfinite(q)):
                raise ValueError("knowledge values contain non-finite entries")
            g = c.dhdp.gamma
            if c.shaping == "rlks":
                shaped = shaped_cost(cost, alpha, q[:N_PHASES], q[N_PHASES:], g, terminal)
            else:  # potential-based: the values are V'(x_k), V'(x_{k+1})
                shaped = potential_shaped_cost(cost, alpha * q[:N_PHASES], alpha * q[N_PHASES:], g, terminal)
                # the shaped Q is Q - Phi(x): eq. 77's target at the actor's state is -Phi
                actor_target = -alpha * np.where(terminal, q[:N_PHASES], q[N_PHASES:]) / c.value_scale
        learn_cost = np.asarray(shaped, dtype=np.float64)
        if c.failure_cost is not None:
            learn_cost = np.where(terminal, learn_cost + c.failure_cost, learn_cost)
        guide = self._guide
        if guide is not None:
            alpha = self.alpha()
            guide.weight = alpha / c.value_scale
        args = (self._s, self._u, learn_cost / c.value_scale, self._s_next, terminal, self._u_pre)
        kwargs = {"shaping": (np.asarray(shaped) - cost) / c.value_scale, "alpha": alpha, "guide": guide,
                  "actor_target": actor_target}
        if c.act_first:  # u_{k+1} = pi(x_{k+1}) of the actor before this update
            u_next = self._u_pre.copy()
            self._pending = (args, kwargs, bool(failed))
        else:
            u_next = self.agent.update(*args, **kwargs)
        self.result = UpdateResult(cost, np.asarray(shaped, dtype=float), alpha,
                                   (knowledge_values is not None or guide is not None) and alpha > 0.0)
        s_next = self._s_next
        self._u_pre = self._s_next = None
        if failed:
            if not c.act_first:
                self.agent.end_trial()
            self._x = self._s = self._u = None
            return np.zeros((N_PHASES, 3))
        self._x, self._s = x_next, s_next
        self._u = self._explore(u_next, in_tolerance)
        self._f = self._factor(in_tolerance)
        return self._u.copy()

    # ------------------------------------------------------------------ knowledge from F_s
    def model_value(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Q'(x, u) of the coupled model for a batch: x (K, 8) normalised errors, u (K, 12)
        steps as applied -> (K,): w ||W (x + J u + c)||^2 in the stage cost's units."""
        r = np.asarray(x, dtype=np.float64) + np.asarray(u, dtype=np.float64) @ self.model.B.T + self.model.c
        return self.task.cost_weight * np.sum((self._qw * r) ** 2, axis=1)

    def teacher(self, x: np.ndarray) -> np.ndarray:
        """u'(x) = the damped Gauss-Newton minimiser of Q'(x, .) in the action box, (K, 4, 3)."""
        w = tolerance_weights(self.task.spec)
        # scipy's BVLS, as the committed ks-init fits were made (`gauss_newton`'s solver)
        return np.stack([gauss_newton(self.model, xi, w, self.config.teacher_damping, solver="bvls")
                         for xi in np.asarray(x, dtype=np.float64).reshape(-1, 2 * N_PHASES)])

    def _init_from_model(self, rng: np.random.Generator) -> None:
        """ks-init: each actor fitted to the teacher u'(x), each critic to alpha_0 Q'(x, u) of its
        own phase's next errors around it (the knowledge at i = 0, in the critic's value units)."""
        c = self.config
        S = rng.uniform(-c.init_spread, c.init_spread, size=(c.init_states, 2 * N_PHASES))
        teach = self.teacher(S)  # (K, 4, 3)
        U = np.clip(teach + rng.normal(0.0, 0.3, size=teach.shape), -1.0, 1.0)
        r = S + U.reshape(len(S), -1) @ self.model.B.T + self.model.c
        per_phase = (self._qw * r).reshape(len(S), N_PHASES, 2)
        q = self.task.cost_weight * np.sum(per_phase**2, axis=2) * c.alpha0 / c.value_scale  # (K, 4)
        learner_states = [self._learner_state(si.reshape(N_PHASES, 2), self.prescribed) for si in S]
        states = [np.stack([ls[p] for ls in learner_states]) for p in range(N_PHASES)]
        # the fits are a function of their inputs and the weights they start from: a run of the same
        # seed and source (another target of one run index) gets the weights fitted before
        key = _fit_key(self.agent, states, teach, U, q, c.init_epochs)
        fitted = _FITTED.get(key)
        if fitted is not None:
            _FITTED.move_to_end(key)
            self.agent.load_state_dict(fitted)
            return
        for p in range(N_PHASES):
            self.agent.fit_actor(states[p], teach[:, p], epochs=c.init_epochs, agent=p)
            self.agent.fit_critic(states[p], U[:, p], q[:, p], epochs=c.init_epochs, agent=p)
        _FITTED[key] = self.agent.state_dict()
        while len(_FITTED) > _FITTED_MAX:
            _FITTED.popitem(last=False)

    @staticmethod
    def _check_state(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.size != 2 * N_PHASES:
            raise ValueError(f"state has {x.size} values: expected 4 phases x [peak error, duration error]")
        x = x.reshape(N_PHASES, 2)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"state contains non-finite values: {x.tolist()}")
        return x


_FITTED: OrderedDict[str, dict[str, np.ndarray]] = OrderedDict()
"""ks-init's fitted weights by `_fit_key`, the most recent `_FITTED_MAX` in this process."""
_FITTED_MAX = 16


def _fit_key(agent: DHDP, states: list[np.ndarray], teach: np.ndarray, u: np.ndarray, q: np.ndarray,
             epochs: int) -> str:
    """Everything ks-init's actor and critic fits read: the agents' settings and starting weights,
    the states, the teacher's actions, the critic's actions and targets, the epochs."""
    h = hashlib.sha256(json.dumps([asdict(agent.config), int(epochs)], sort_keys=True,
                                  default=str).encode())
    for name, w in sorted(agent.state_dict().items()):
        h.update(name.encode())
        h.update(np.ascontiguousarray(w).tobytes())
    for a in (*states, teach, u, q):
        a = np.ascontiguousarray(a, dtype=np.float64)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def knowledge_weights(task: TaskConfig) -> np.ndarray:
    """(8,) weights of the coupled knowledge Q' = w ||W r||^2: errors in tolerance units, scaled so
    that the mean of W^2 is 1 (Q' stays in the stage cost's units)."""
    w = tolerance_weights(task.spec)
    return w / np.sqrt(np.mean(w**2))


class _ModelGuide:
    """The ks-guided term (`core.dhdp.ActorGuide`): Q'(x, u) of the coupled model over all phases,
    differentiated in one agent's action with the other agents' actions at their actors' outputs."""

    def __init__(self, tuner: ImpedanceTuner, weight: float) -> None:
        self.weight = float(weight)
        self._t = tuner
        B, q = tuner.model.B, tuner._qw
        self._cols = [q[:, None] * B[:, 3 * p:3 * p + 3] for p in range(N_PHASES)]  # W B_{:,p}
        w2 = 2.0 * tuner.task.cost_weight
        self._H = np.stack([w2 * cp.T @ cp for cp in self._cols])

    def terms(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = self._t
        states = np.asarray(states, dtype=np.float64)  # (4, K, n) learner states
        u = t.agent.act(states)  # (4, K, 3): every agent's action at its own state
        x = states[0][:, :2 * N_PHASES] if t.config.full_state else \
            states[:, :, :2].transpose(1, 0, 2).reshape(states.shape[1], -1)
        u_all = u.transpose(1, 0, 2).reshape(states.shape[1], -1)
        r = t._qw * (x + u_all @ t.model.B.T + t.model.c)  # (K, 8), weighted residual
        w2 = 2.0 * t.task.cost_weight
        h = np.stack([w2 * (r - u[p] @ cp.T) @ cp for p, cp in enumerate(self._cols)])  # (4, K, 3)
        return self._H, h


_KNOWLEDGE_USE = {Use.SHAPING: "shaping", Use.POTENTIAL: "shaping", Use.POLICY_INIT: "init",
                  Use.GUIDED: "guided", Use.INIT_GUIDED: "init+guided", Use.CONTROL: "model"}


def mode_config(base: TunerConfig, mode: str | ModeSpec, alpha0: float | None = 0.8) -> TunerConfig:
    """The learner settings of a mode (`rlks_ros.modes`) on top of ``base`` (the experiment, the
    session and the node all take them from here). ``model`` has no learner: the loop builds
    `tuning.model.ModelTuner`; the modes without a knowledge weight (naive, pretrained, qinit)
    get alpha0 None."""
    spec = mode if isinstance(mode, ModeSpec) else resolve(mode, "prosthesis").spec
    use = spec.use
    if use is Use.CONTROL:
        adapt = (base.model_adapt or MODEL_ADAPT) if spec.adapts else 0.0
        return replace(base, alpha0=None, knowledge_use="model", model_adapt=adapt)
    if use in (Use.NONE, Use.PRETRAIN, Use.VALUE_INIT):
        cfg = replace(base, alpha0=None)
        return _all_errors(cfg) if spec.all_errors else cfg  # naive8: the ks-* modes' inputs
    if use is Use.SHAPING:
        return replace(base, alpha0=alpha0, shaping="rlks", knowledge_use="shaping")
    if use is Use.POTENTIAL:  # policy-invariant: a constant weight 1, no decay (``alpha0`` is not used)
        return replace(base, alpha0=1.0, schedule="constant", schedule_param=None, shaping="pbrs",
                       knowledge_use="shaping")
    return _all_errors(replace(base, alpha0=alpha0, knowledge_use=_KNOWLEDGE_USE[use]))


def _all_errors(cfg: TunerConfig) -> TunerConfig:
    """``cfg`` with every phase's agent seeing all eight errors (the coupled model's state)."""
    dh = replace(cfg.dhdp, state_dim=2 * N_PHASES, state_scale=(1.0,) * (2 * N_PHASES))
    return replace(cfg, full_state=True, impedance_state=False, dhdp=dh)
