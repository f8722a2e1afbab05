"""The coupled source model of the prosthesis and the model-based tuner that uses it directly.

Knowledge (eqs. 21-22 on the whole task): one least-squares F_s for all four phases together,

    x_{k+1} = F_s(x_k, u_k) = x_k + J u_k,     x in R^8 (4 phases x 2 errors), u in R^12,

fitted on the source subject's cycles under random adjustments (`rlks_ros.knowledge.prosthesis`).
The state coefficient is held at the identity (`LinearDynamics.fit(incremental=True)`): the plant is
static, so the next errors depend on the state only through where the adjustments have taken the
impedance. Unlike the paper's per-phase F_s, J has the cross terms: a stance parameter moves a swing
feature, a swing parameter the stance duration.

`ModelTuner` (mode ``model``, the baseline without RL): damped Gauss-Newton on F_s each cycle,

    u = clip(-(J_W^T J_W + lambda I)^-1 J_W^T W (x + c), -1, 1),  J_W = W J,

with W the errors in units of their tolerance (failure bound / tolerance per feature), so every
feature counts by how far it is from its tolerance. It has the learners' interface, so the one loop
drives it with the same envelope, failure handling and success rule.

With ``ModelTunerConfig.adapt`` > 0 the tuner also learns the subject's own J from the steps it
takes (`ModelTuner.learn_step`, fed by the loop: for a person with the mean gaits before and after
each step, in the paper's loop with one stride each): Bayesian linear regression per feature, the
source's row of J_W as the prior mean with an SD of ``adapt`` times that row's RMS entry, each
step's change of the mean gait an observation with the variance of the two estimates (recursive
least squares):

    k = P u / (u^T P u + s^2),   J_W,i += k (y_i - J_W,i u),   P -= k u^T P,

y_i the step's change of feature i in tolerance units less F_s's offset. The source's knowledge
starts the search and the subject's steps correct it where the two differ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rlks_ros.contract import N_PHASES, FeatureSpec
from rlks_ros.core.boxqp import box_qp
from rlks_ros.core.dynamics import LinearDynamics

from .interface import UpdateResult
from .task import RESTARTS, TaskConfig, adjust_impedance, stage_cost

__all__ = ["STATE_DIM", "ACTION_DIM", "MODEL_ADAPT", "SOLVERS", "tolerance_weights", "gauss_newton",
           "ModelTunerConfig", "ModelTuner", "check_coupled"]

STATE_DIM = 2 * N_PHASES
ACTION_DIM = 3 * N_PHASES
MODEL_ADAPT = 1.0
"""Mode model-adapt's prior SD of the subject's J about the source's (`ModelTunerConfig.adapt`),
chosen on the validation subjects (docs/prosthesis.md)."""


def check_coupled(model: Any) -> LinearDynamics:
    """The model as a coupled (8 -> 8, 12 actions) linear F_s, or ValueError saying what it is."""
    dims = (getattr(model, "state_dim", "?"), getattr(model, "action_dim", "?"))
    if not isinstance(model, LinearDynamics) or dims != (STATE_DIM, ACTION_DIM):
        raise ValueError(f"the coupled knowledge needs a linear F_s with state 8 and action 12, got "
                         f"{type(model).__name__} with {dims}")
    return model


def tolerance_weights(spec: FeatureSpec) -> np.ndarray:
    """(8,) factors that turn the normalised state into errors in units of their tolerance."""
    return (spec.failure_bounds / spec.tolerances).reshape(-1)


SOLVERS = ("exact", "bvls")


def gauss_newton(model: LinearDynamics, x: np.ndarray, weights: np.ndarray, damping: float,
                 lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                 solver: str = "exact") -> np.ndarray:
    """The damped Gauss-Newton adjustment (4, 3) that drives F_s(x, u) toward 0 (module docstring):
    min ||W (x + J u + c)||^2 + lambda ||u||^2 over the box lower <= u <= upper (default [-1, 1];
    the loop passes the box that also keeps the impedance inside the safety bounds), solved exactly
    (`core.boxqp.box_qp` on H = J_W^T J_W + lambda I, q = J_W^T W (x + c)).

    ``solver="bvls"``: scipy's `lsq_linear(method="bvls")` with its default iteration limit, which
    can stop short of the minimiser; used only by ks-init's teacher (`ImpedanceTuner.teacher`),
    whose committed fits were made with it."""
    e = np.asarray(x, dtype=np.float64).reshape(STATE_DIM)
    jw = model.B * weights[:, None]
    r = weights * (e + model.c)
    lo = np.full(ACTION_DIM, -1.0) if lower is None else np.asarray(lower, dtype=np.float64).reshape(-1)
    hi = np.full(ACTION_DIM, 1.0) if upper is None else np.asarray(upper, dtype=np.float64).reshape(-1)
    if solver == "bvls":
        from scipy.optimize import lsq_linear  # noqa: PLC0415

        lo, hi = np.minimum(lo, hi - 1e-12), np.maximum(hi, lo + 1e-12)  # a box with room
        a = np.vstack([jw, np.sqrt(damping) * np.eye(ACTION_DIM)])
        b = np.concatenate([-r, np.zeros(ACTION_DIM)])
        return np.clip(lsq_linear(a, b, bounds=(lo, hi), method="bvls").x, lo, hi).reshape(N_PHASES, 3)
    if solver != "exact":
        raise ValueError(f"gauss_newton: solver = {solver!r} is not allowed: one of {SOLVERS}")
    h = jw.T @ jw
    h[np.diag_indices(ACTION_DIM)] += damping
    return box_qp(h, jw.T @ r, lo, hi).reshape(N_PHASES, 3)


@dataclass(frozen=True)
class ModelTunerConfig:
    """Settings of the model-based tuner."""

    damping: float = 1.0
    """lambda of the damped Gauss-Newton step (in squared tolerance units)."""
    failure_damping: float = 4.0
    """After a failed cycle lambda is multiplied by this, after a cycle that did not fail divided by
    it again (down to `damping`): the Levenberg-Marquardt trust-region rule, so a step that failed
    is not repeated as it was."""
    restart: str = "last_safe"
    """Where a trial restarts after a failure (`task.restart_impedance`)."""
    adapt: float = 0.0
    """0: F_s as the source gave it. > 0: J learnt from the subject's steps (module docstring), the
    prior SD of each entry this many times the RMS entry of its row of J_W."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.adapt) and self.adapt >= 0):
            raise ValueError(f"ModelTunerConfig.adapt = {self.adapt!r} is not allowed: >= 0")
        if not (np.isfinite(self.damping) and self.damping > 0):
            raise ValueError(f"ModelTunerConfig.damping = {self.damping!r} is not allowed: > 0")
        if not (np.isfinite(self.failure_damping) and self.failure_damping >= 1):
            raise ValueError(f"ModelTunerConfig.failure_damping = {self.failure_damping!r} is not "
                             "allowed: >= 1")
        if self.restart not in RESTARTS:
            raise ValueError(f"ModelTunerConfig.restart = {self.restart!r} is not allowed: one of {RESTARTS}")


class ModelTuner:
    """Mode ``model``: Gauss-Newton on the coupled source model every cycle, no learning; a
    `interface.Learner`."""

    uses_knowledge = False
    query_kind = "value"

    def __init__(self, prescribed: np.ndarray, model: LinearDynamics, config: ModelTunerConfig | None = None,
                 task: TaskConfig | None = None,
                 bounds: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``bounds``: (lower, upper) (4, 3) impedance bounds of the safety envelope, so a step is
        never planned past them (None: only the action box)."""
        self.config = config or ModelTunerConfig()
        self.task = task or TaskConfig()
        self.model = check_coupled(model)
        self.prescribed = np.asarray(prescribed, dtype=np.float64).reshape(N_PHASES, 3)
        self._w = tolerance_weights(self.task.spec)
        self._steps = 0
        self._in_trial = False
        self.damping = self.config.damping
        self.adapt = self.config.adapt
        """The prior SD of J's entries as a multiple of each row's RMS entry (0: J as given); from
        `ModelTunerConfig.adapt`, or set by `start_adapting`."""
        self.bounds = None if bounds is None else (np.asarray(bounds[0], dtype=np.float64),
                                                   np.asarray(bounds[1], dtype=np.float64))
        self.result: UpdateResult | None = None
        self.use_model(self.model)

    def use_model(self, model: LinearDynamics) -> None:
        """Plan with ``model`` from the next step on (another source of a library); a tuner that
        adapts J starts again from this model's J as its prior."""
        self.model = check_coupled(model)
        self.adapted = 0
        """Steps `learn_step` has learnt from (since the last model given)."""
        self._jw = self.model.B * self._w[:, None]  # J in tolerance units, per unit action
        rms = np.sqrt(np.mean(self._jw**2, axis=1))
        self._p = np.stack([np.eye(ACTION_DIM) * (self.adapt * r) ** 2 for r in rms])

    def start_adapting(self, adapt: float) -> bool:
        """Learn J from the subject's steps from now on (`learn_step`), the J planned with now as the
        prior, its entries' SD ``adapt`` times their row's RMS entry (`tuning.loop.PersonConfig.adapt_after`);
        False, and nothing changed, when the tuner already learns."""
        if not (math.isfinite(adapt) and adapt > 0):
            raise ValueError(f"ModelTuner.start_adapting: adapt = {adapt!r} is not allowed: > 0")
        if self.adapt > 0:
            return False
        self.adapt = float(adapt)
        self.use_model(self.model)
        return True

    def learn_step(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray, variance: np.ndarray) -> None:
        """Learn J from one step (module docstring): the normalised mean gait ``x`` before it, the
        action ``u`` (12,) it took, the mean gait ``x_next`` after it and the (8,) variance of
        ``x_next - x`` (normalised). Nothing without ``ModelTunerConfig.adapt``."""
        if self.adapt <= 0:
            return
        u = np.asarray(u, dtype=np.float64).reshape(ACTION_DIM)
        dx = (np.asarray(x_next, dtype=np.float64).reshape(STATE_DIM)
              - np.asarray(x, dtype=np.float64).reshape(STATE_DIM))
        var = np.asarray(variance, dtype=np.float64).reshape(STATE_DIM)
        if not all(np.all(np.isfinite(a)) for a in (u, dx, var)) or not u.any():
            return
        y = self._w * (dx - self.model.c)
        s2 = np.maximum(self._w**2 * var, 1e-12)
        pu = self._p @ u  # (8, 12)
        k = pu / (pu @ u + s2)[:, None]
        self._jw += k * (y - self._jw @ u)[:, None]
        self._p -= k[:, :, None] * pu[:, None, :]
        weights = self.model.weights.copy()
        weights[:, STATE_DIM:STATE_DIM + ACTION_DIM] = self._jw / self._w[:, None]
        learnt = LinearDynamics(weights, STATE_DIM, ACTION_DIM, self.model.prediction_variance,
                                self.model.change_moment)
        learnt.heldout = self.model.heldout
        self.model = learnt
        self.adapted += 1

    @property
    def restart(self) -> str:
        return self.config.restart

    @property
    def iteration(self) -> int:
        return self._steps

    @property
    def in_trial(self) -> bool:
        return self._in_trial

    def stage_cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return stage_cost(x, u, self.task)

    def adjust(self, impedance: np.ndarray, u: np.ndarray,
               in_tolerance: np.ndarray | None = None) -> np.ndarray:
        return adjust_impedance(impedance, u, self.prescribed, self.task.action_scale)

    def _u(self, x: np.ndarray, impedance: np.ndarray | None) -> np.ndarray:
        lo, hi = self._box(impedance)
        self._u_last = gauss_newton(self.model, x, self._w, self.damping, lo, hi)
        return self._u_last.copy()

    def _box(self, impedance: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Steps that keep the impedance inside the safety bounds (within [-1, 1])."""
        if impedance is None or self.bounds is None:
            return np.full((N_PHASES, 3), -1.0), np.full((N_PHASES, 3), 1.0)
        step = self.task.action_scale * np.abs(self.prescribed)
        step[step == 0] = 1.0
        imp = np.asarray(impedance, dtype=np.float64).reshape(N_PHASES, 3)
        lower, upper = self.bounds
        return (np.clip((lower - imp) / step, -1.0, 0.0), np.clip((upper - imp) / step, 0.0, 1.0))

    def start(self, x0: np.ndarray, impedance: np.ndarray | None = None,
              in_tolerance: np.ndarray | None = None) -> np.ndarray:
        self._in_trial = True
        return self._u(x0, impedance)

    def query(self, x_next: np.ndarray, impedance: np.ndarray | None = None,
              in_tolerance: np.ndarray | None = None) -> None:
        return None

    def learn(self) -> None:
        """Nothing is left for after the command (the model's own learning is in the loop's library)."""

    def complete(self, x_next: np.ndarray, failed: bool, knowledge_values: np.ndarray | None,
                 failed_phases: np.ndarray | None = None, in_tolerance: np.ndarray | None = None,
                 impedance: np.ndarray | None = None) -> np.ndarray:
        self._steps += 1
        cost = self.stage_cost(x_next, self._u_last)
        self.result = UpdateResult(cost, cost, 0.0, False)
        f = self.config.failure_damping
        self.damping = self.damping * f if failed else max(self.config.damping, self.damping / f)
        if failed:
            self._in_trial = False
            return np.zeros((N_PHASES, 3))
        return self._u(x_next, impedance)
