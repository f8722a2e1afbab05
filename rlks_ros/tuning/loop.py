"""The tuning loop, ROS-free: a gait cycle's features in, a safe impedance command out.

This is the one loop of the system. The prosthesis experiment (:func:`run_tuning` with the
simulated plant), ``rlks session`` and the tuner node (features from ROS messages, knowledge from
the knowledge server) and ``rlks replay --retune`` (features from a bag) all drive it, so the
published tables measure the deployed tuner.

Per gait cycle (``observe`` then ``finish``, or ``handle`` with local knowledge; then ``learn``
once the command has left):

- the cycle is judged by the task's rules (`task.assess`, `task.SuccessWindow`);
- trial start (first cycle, or the first cycle after a failed trial returned): ``start``;
- otherwise the learner's update, with knowledge values when ``step.query`` asks for them
  (None: the update runs without knowledge, alpha treated as 0);
- a failure ends the trial: the loop steers back to the restart impedance (`task.restart_impedance`:
  the impedance of the last cycle that did not fail, or the initial impedance for the paper's
  learner), in rate-limited steps if the safety envelope requires, and starts a new trial on the
  features of the first cycle run there;
- every proposal passes the safety envelope (:mod:`rlks_ros.tuning.safety`) before it becomes the command;
- with ``LoopConfig.guard`` and a coupled source model, a negative-transfer guard
  (`core.guard.NegativeTransferGuard`) compares each cycle's errors with what F_s predicted from
  the previous cycle's errors and the step actually applied (`core.guard.unexplained_share`: the
  miss in units of a typical source step); when it judges the knowledge wrong, the learner is
  replaced by
  ``LoopConfig.fallback`` (plain RL, no knowledge), which starts a new trial where the device is.

``current`` is the impedance the device applies after the last command; ``initial`` the
impedance it had when the loop started (``set_initial``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

import numpy as np

from rlks_ros.contract import N_PHASES, PHASE_NAMES, FeatureSpec, validate_impedance
from rlks_ros.core.boxqp import box_qp
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.guard import (
    MODEL_ALLOWANCE,
    MODEL_CAP,
    MODEL_THRESHOLD,
    NegativeTransferGuard,
    standardized_miss,
    unexplained_share,
)
from rlks_ros.core.knowledge import KnowledgeSource, values_by_agent
from rlks_ros.tuning.safety import SafetyEnvelope, SafetyLimits

from .estimate import EstimateConfig, GaitEstimate, MeanGait, MeanGaitRule
from .interface import Learner, Query
from .learner import ImpedanceTuner, TunerConfig, knowledge_weights
from .library import SourceSelector
from .model import MODEL_ADAPT, ModelTuner, ModelTunerConfig
from .task import Assessment, SuccessWindow, TaskConfig, assess, normalised_state, restart_impedance

__all__ = ["LoopConfig", "FeatureSample", "features_from_msg", "Step", "Decision", "Mode", "StepKind",
           "DecisionKind",
           "TuningLoop", "TuningOutcome", "run_tuning", "answer_query", "MAX_DURATION_S"]

MAX_DURATION_S = 2.0
"""Longest phase duration (and |duration error|) a features message may carry, s."""


@dataclass(frozen=True)
class PersonConfig:
    """How the loop meets a person whose strides vary (`LoopConfig.person`; None is the paper's
    loop: a step after every cycle, success by the window rule).

    Each cycle goes into the estimate of the mean gait at the current impedance
    (`estimate.GaitEstimate`). The loop steps when the estimate supports it: some feature is out of
    tolerance with the confidence of ``estimate.step_confidence`` (far from the target one stride says
    enough), or ``max_hold`` cycles have been walked at the impedance; otherwise it holds the
    impedance and walks another cycle. The learner sees the estimated mean, not the stride, each
    feature shrunk toward 0 by its noise (positive-part James-Stein): a feature inside its noise
    asks for no step, so a step does not chase the noise.
    Success is `estimate.MeanGaitRule`. With ``safeguard``, a step after which the estimated cost is
    worse than before it, beyond the two estimates' uncertainty, is undone (back to the impedance
    before it) and the step shrinks by ``shrink`` (down to ``min_radius`` of the learner's step); an
    accepted step lets it grow again by ``grow`` (up to the full step)."""

    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    """The estimate of the mean gait and the success rule's confidence."""
    aim: float = 0.5
    """The band the loop aims for, a fraction of each tolerance: it steps as soon as some feature's
    mean is outside it with ``estimate.step_confidence`` (the success test then has a margin)."""
    max_hold: int = 6
    """Most cycles at one impedance before the loop steps on the estimate as it is."""
    max_confirm: int = 20
    """Most cycles at an impedance whose estimated mean is inside every tolerance, walked to confirm
    it with the rule's confidence, before the loop steps anyway."""
    hold_confirmable: bool = False
    """Where every mean is inside its limit and the success test would pass within ``max_confirm``
    cycles if mean and spread stayed as estimated (each feature's (t SD / (limit - |mean|))^2, the
    limit the tolerance less the rule's guard band), hold to confirm even with a feature outside the
    aim band: a step from an impedance that is nearly confirmed risks it for a margin (False: step
    whenever outside the aim band)."""
    safeguard: bool = True
    """Undo a step after which the estimated cost got worse beyond its uncertainty."""
    shrink: float = 0.5
    """Factor on the step radius after an undone step."""
    grow: float = 1.5
    """Factor on the step radius after an accepted step (at most 1)."""
    min_radius: float = 0.125
    """Smallest step radius (fraction of the learner's step)."""
    anchor_after: int = 0
    """0: off (the default; measured as a probe, docs/prosthesis.md). n > 0: once a run has walked n
    cycles without a declared success and the safeguard has undone at least ``anchor_undone`` of its
    steps, it goes back to the prescribed impedance (the source subject's, where its knowledge was
    fitted) and starts a new trial there, once per run: a search caught in a region its linear F_s
    does not describe (where strides switch between gait patterns, and steps that F_s plans make the
    mean gait worse) starts again from the knowledge's own optimum."""
    anchor_undone: int = 0
    """Undone steps a run needs before `anchor_after` takes it back."""
    hold_scale: bool = False
    """False: the hold counts as given. True: ``max_hold`` and ``max_confirm`` scaled by the stride
    variance pooled over the run relative to a typical person's (`estimate.EstimateConfig.prior_sd`;
    the median of the features' ratios, never below 1): a mean is confirmed in cycles that grow with
    the variance, so at twice a typical spread the loop holds four times as long."""
    odd_strides: int = 0
    """0: every stride past a failure bound ends the trial (the default; the paper's rule). n > 0: a
    stride past a failure bound in which the person did not fall, at an impedance that has already
    been walked without failure since the loop stepped there (so the step did not cause it), is an
    odd stride of the person's: the impedance is held, the stride is left out of the mean gait,
    nothing is learnt from it and the trial goes on; up to n of them at one impedance, the next ends
    the trial. Where a subject's strides vary widely a stride can cross a bound now and then even
    at the target, and ending a trial at each keeps such a subject from ever being confirmed."""

    adapt_after: int = 0
    """0: off (the default). n > 0: once a run has walked n cycles without a declared success, the
    model-based tuner (mode ``model``) learns the subject's J from its steps from there on, as mode
    model-adapt does from its first step (`tuning.model.ModelTuner.start_adapting`, the prior SD
    `tuning.model.MODEL_ADAPT`): the source's J is trusted until the strides show that it does not
    get the subject there, and then only the steps walked where it stalled correct it (the walker's
    J changes from one region of impedances to another, and steps far from where a run stalled
    teach another region's). Nothing changes in a run declared within n cycles."""

    def __post_init__(self) -> None:
        if not 1 <= self.max_hold <= self.max_confirm:
            raise ValueError(f"PersonConfig.max_hold = {self.max_hold!r}, max_confirm = "
                             f"{self.max_confirm!r}: need 1 <= max_hold <= max_confirm")
        if not 0 < self.aim <= 1:
            raise ValueError(f"PersonConfig.aim = {self.aim!r} is not allowed: (0, 1]")
        for name in ("anchor_after", "anchor_undone", "odd_strides", "adapt_after"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 0):
                raise ValueError(f"PersonConfig.{name} = {value!r} is not allowed: a whole number >= 0")
        if not (0 < self.shrink < 1 and self.grow >= 1 and 0 < self.min_radius <= 1):
            raise ValueError(f"PersonConfig: shrink {self.shrink!r} must be in (0, 1), grow {self.grow!r} "
                             f">= 1, min_radius {self.min_radius!r} in (0, 1]")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PersonConfig:
        d = dict(d)
        est = dict(d.pop("estimate"))
        est["prior_sd"] = tuple(est["prior_sd"])
        return cls(estimate=EstimateConfig(**est), **d)


@dataclass(frozen=True)
class LoopConfig:
    """Everything the loop needs besides the prescribed impedance."""

    learner: TunerConfig = field(default_factory=TunerConfig)
    """The per-phase learner (`TunerConfig`; ``TunerConfig.preset('paper')`` for the paper's)."""
    task: TaskConfig = field(default_factory=TaskConfig)
    """Cost, success rule, impedance step and feature spec."""
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    """Bounds and rate limit of every command."""
    seed: int = 0
    """Seed of the learner's initial weights and exploration noise."""
    guard: bool = False
    """Watch the coupled source model's one-step predictions (needs ``model`` and ``fallback``)."""
    fallback: TunerConfig | None = None
    """The learner that takes over when the guard judges the knowledge wrong (plain RL)."""
    guard_allowance: float = MODEL_ALLOWANCE
    """The guard's reference m on F_s's `core.guard.unexplained_share` of each cycle."""
    guard_threshold: float = MODEL_THRESHOLD
    """The guard's h."""
    person: PersonConfig | None = None
    """Stride-to-stride variation: estimate the mean gait, hold to see it, undo a worse step,
    success by the mean gait (`PersonConfig`); None: the paper's loop."""

    @property
    def success_rule(self) -> str:
        """The success rule in words: the mean gait's (`PersonConfig`) or the paper's window."""
        if self.person is not None:
            return MeanGaitRule(self.task.spec, self.person.estimate).describe()
        return self.task.success_rule

    def __post_init__(self) -> None:
        if self.guard and self.fallback is None:
            raise ValueError("LoopConfig.guard needs a fallback learner (LoopConfig.fallback)")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LoopConfig:
        task = dict(d["task"])
        spec = {k: tuple(v) if isinstance(v, list) else v for k, v in task.pop("spec").items()}
        extra = {k: d[k] for k in ("guard", "guard_allowance", "guard_threshold") if k in d}
        if d.get("fallback") is not None:
            extra["fallback"] = TunerConfig.from_dict(d["fallback"])
        if d.get("person") is not None:
            extra["person"] = PersonConfig.from_dict(d["person"])
        return cls(learner=TunerConfig.from_dict(d["learner"]),
                   task=TaskConfig(spec=FeatureSpec(**spec), **task),
                   safety=SafetyLimits(**d["safety"]), seed=int(d["seed"]), **extra)


@dataclass(frozen=True)
class FeatureSample:
    """One checked gait cycle: the loop's boundary (ValueError naming the problem on construction)."""

    cycle: int
    errors: np.ndarray
    """(4, 2) [peak-angle error rad, duration error s] per phase."""
    fell: bool
    """The device reported a failed cycle (the task's bounds are applied by the loop)."""
    reason: str
    invalid: str = ""
    """'' for a measured cycle; else why its measurement could not be trusted (a damaged stream:
    `rlks_ros.gait.stream`): the loop skips it (`TuningLoop.skip`)."""

    def __post_init__(self) -> None:
        e = np.asarray(self.errors, dtype=np.float64)
        if e.size != 2 * N_PHASES:
            raise ValueError(f"errors of cycle {self.cycle} have {e.size} values: expected 4 phases x "
                             "[peak_angle_error rad, duration_error s]")
        e = e.reshape(N_PHASES, 2)
        if not np.all(np.isfinite(e)):
            raise ValueError(f"errors of cycle {self.cycle} are not finite: {e.tolist()}")
        object.__setattr__(self, "errors", e)


def features_from_msg(msg: Any) -> FeatureSample:
    """Check a GaitFeatures message (or anything with its fields); ValueError naming the field.

    Array lengths are checked explicitly (a sender with ROS_PYTHON_CHECK_FIELDS unset can fill
    a float64[4] with another count), then finiteness and ranges: |peak_angle| <= pi rad,
    0 <= duration <= 2 s, |peak_angle_error| <= 2 pi rad, |duration_error| <= 2 s.
    """
    arrays = {}
    for name in ("peak_angle", "duration", "peak_angle_error", "duration_error"):
        arr = np.asarray(getattr(msg, name), dtype=np.float64).reshape(-1)
        if arr.size != N_PHASES:
            raise ValueError(f"{name} has {arr.size} values, not {N_PHASES}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} is not finite: {arr.tolist()}")
        arrays[name] = arr
    checks = (
        ("peak_angle", np.abs(arrays["peak_angle"]) > math.pi, "|peak_angle| > pi rad"),
        ("duration", (arrays["duration"] < 0) | (arrays["duration"] > MAX_DURATION_S),
         f"duration outside [0, {MAX_DURATION_S}] s"),
        ("peak_angle_error", np.abs(arrays["peak_angle_error"]) > 2 * math.pi,
         "|peak_angle_error| > 2 pi rad"),
        ("duration_error", np.abs(arrays["duration_error"]) > MAX_DURATION_S,
         f"|duration_error| > {MAX_DURATION_S} s"),
    )
    for name, bad, text in checks:
        if bad.any():
            phases = ", ".join(PHASE_NAMES[i] for i in np.flatnonzero(bad))
            raise ValueError(f"{name} out of range: {text} ({phases}: {arrays[name].tolist()})")
    errors = np.stack([arrays["peak_angle_error"], arrays["duration_error"]], axis=1)
    invalid = str(getattr(msg, "invalid_reason", "") or "invalid") if getattr(msg, "invalid", False) else ""
    return FeatureSample(int(msg.cycle), errors, bool(msg.fell), str(msg.failure_reason), invalid)


class StepKind(StrEnum):
    """What a gait cycle is to the loop (`Step.kind`)."""

    START = "start"
    """The first cycle of a trial."""
    UPDATE = "update"
    """A learning update."""
    RETURN = "return"
    """A cycle while steering back to the restart impedance."""
    ESTIMATE = "estimate"
    """Another cycle at the same impedance, for the estimate of the mean gait (`PersonConfig`)."""


class DecisionKind(StrEnum):
    """What the loop decided for a cycle (`Decision.kind`)."""

    START = "start"
    UPDATE = "update"
    FAIL = "fail"
    """The update of a failed cycle: the trial ends, steering back begins."""
    RETURN = "return"
    HOLD = "hold"
    """Paused, or a cycle not measured (`TuningLoop.skip`): the command stays."""
    ESTIMATE = "estimate"
    """The impedance is held for another cycle of the mean-gait estimate."""
    UNDO = "undo"
    """The safeguard undid the last step: back to the impedance before it."""
    REJECT = "reject"
    """The operator rejected the command."""


class Mode(Enum):
    """The loop's state."""

    IDLE = "idle"
    """The next cycle starts a trial."""
    RUNNING = "running"
    """A trial runs: the next cycle is a learning update."""
    RETURNING = "returning"
    """Steering back to the restart impedance after a failure or a reset."""


_STEP_IN = {Mode.IDLE: StepKind.START, Mode.RUNNING: StepKind.UPDATE, Mode.RETURNING: StepKind.RETURN}
"""The kind of the next cycle in each state of the loop."""


@dataclass
class Step:
    """A gait cycle being handled: what to ask for knowledge (``query``), if anything."""

    sample: FeatureSample
    kind: StepKind
    assessment: Assessment
    success: bool
    query: Query | None = None
    query_kind: str = "value"
    """'value': Q'(x, u) per row; 'state_value': V'(x) (potential shaping)."""
    notes: list[str] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return self.assessment.failed


@dataclass
class Decision:
    """The outcome of one gait cycle: the command to send and what the status reports."""

    cycle: int
    command: np.ndarray
    clipped: np.ndarray
    kind: DecisionKind
    trial: int
    iteration: int
    alpha: float
    knowledge_used: bool
    cost: np.ndarray
    in_tolerance: np.ndarray
    success: bool
    failed: bool
    message: str
    prev_current: np.ndarray | None = None
    prev_mode: Mode = Mode.IDLE
    estimate: MeanGait | None = None
    """`PersonConfig`: the mean gait estimated at the impedance this cycle was walked at, with this
    cycle (None: the paper's loop, or a cycle that said nothing of the mean gait)."""
    source: str = ""
    """The library source the tuner plans with (`tuning.library`; empty: no library)."""
    source_switched: bool = False
    """The tuner switched to ``source`` at this cycle."""


def answer_query(knowledge: KnowledgeSource, step: Step) -> np.ndarray | None:
    """The knowledge values ``step.query`` asks for, from a local knowledge source."""
    if step.query is None:
        return None
    states, actions, phases = step.query
    return values_by_agent(knowledge, states, actions, phases, step.query_kind)


class TuningLoop:
    """The cycle logic (module docstring)."""

    def __init__(self, prescribed: np.ndarray, config: LoopConfig | None = None, *,
                 uses_knowledge: bool = False, tuner: Learner | None = None,
                 model: LinearDynamics | None = None, library: SourceSelector | None = None) -> None:
        """``uses_knowledge``: updates ask for knowledge values (when the learner has an alpha0);
        ``tuner``: start from this learner (e.g. pretrained) instead of a fresh one; ``model``: the
        coupled source model F_s for the modes that use it (ks-*, model); ``library``: choose F_s
        among several sources as the subject walks (`tuning.library`; it gives ``model``). The model
        tuner plans with the source chosen from the next step on; a learner that only starts from F_s
        (ks-*) takes a new choice at its next trial."""
        self.config = config or LoopConfig()
        self.prescribed = np.asarray(prescribed, dtype=np.float64).reshape(N_PHASES, 3)
        self.safety = SafetyEnvelope(self.prescribed, self.config.safety)
        self.task = self.config.task
        self.spec = self.task.spec
        self._uses_knowledge = bool(uses_knowledge)
        self.library = library
        if library is not None:
            if model is not None:
                raise ValueError("give the coupled source model or a library, not both")
            model = library.model
        self.model = model
        self.initial: np.ndarray | None = None
        self.current: np.ndarray | None = None
        self.last_safe: np.ndarray | None = None
        self.target: np.ndarray | None = None
        self.window = SuccessWindow(self.task.success_window, self.task.success_count)
        person = self.config.person
        self.estimate = GaitEstimate(person.estimate) if person is not None else None
        self._cost_at: tuple[int, tuple[float, float]] | None = None  # `_estimated_cost` of a version
        self.rule = MeanGaitRule(self.spec, person.estimate) if person is not None else None
        self.radius = 1.0
        """The step's radius, a fraction of the learner's step (`PersonConfig.safeguard`)."""
        self._before: tuple[np.ndarray, float, float] | None = None  # impedance, cost, its variance
        self._walked = 0  # cycles handled (`PersonConfig.anchor_after`)
        self._anchored = False
        self._undone = 0  # steps the safeguard undid
        self._odd = 0  # odd strides at the current impedance (`PersonConfig.odd_strides`)
        self._declared = False  # success was declared in this run
        self.guard: NegativeTransferGuard | None = None
        self._guard_weights: np.ndarray | None = None
        self._new_tuner(tuner)

    def _new_tuner(self, tuner: Learner | None = None) -> None:
        learner = self.config.learner
        if tuner is not None:
            self.tuner = tuner
        elif learner.knowledge_use == "model":
            if self.model is None:
                raise ValueError("mode model needs the coupled source model (model=...)")
            cfg = ModelTunerConfig(damping=learner.teacher_damping, restart=learner.restart,
                                   adapt=learner.model_adapt)
            self.tuner = ModelTuner(self.prescribed, self.model, cfg, self.task,
                                    bounds=(self.safety.lower, self.safety.upper))
        else:
            self.tuner = ImpedanceTuner(self.prescribed, learner, self._uses_knowledge, seed=self.config.seed,
                                        task=self.task, model=self.model)
        self.trial = 1
        self.mode = Mode.IDLE
        self.window.clear()
        if self.estimate is not None:
            self._new_segment()
            self.radius, self._before = 1.0, None
        self._arm_guard()

    def _arm_guard(self) -> None:
        self.guard, self._guard_weights, self._guard_prev = None, None, None
        if not self.config.guard:
            return
        if self.model is None:
            raise ValueError("LoopConfig.guard needs the coupled source model (model=...): it watches "
                             "F_s's predictions, so it works with the modes that use F_s (ks-*, model)")
        if getattr(self.model, "change_moment", None) is None:
            raise ValueError("the guard needs the source model's step size (change_moment: a fitted model)")
        self._guard_weights = knowledge_weights(self.task) ** 2
        if self.config.person is not None:
            # a person's strides: each step's miss in units of its own noise, the allowance from the
            # source's held-out residuals (`core.guard.standardized_miss`, `HeldOut`)
            held = getattr(self.model, "heldout", None)
            if held is None:
                raise ValueError("the guard for a person needs the source model's held-out residuals "
                                 "(model.heldout: a coupled F_s fitted by knowledge.prosthesis)")
            m, h = held.allowance, self.config.guard_threshold
            self.guard = NegativeTransferGuard(m, h, m + 0.6 * h)  # no single step trips it
            return
        self.guard = NegativeTransferGuard(self.config.guard_allowance, self.config.guard_threshold,
                                           MODEL_CAP)

    def _watch(self, step: Step) -> str | None:
        """Feed the guard with this cycle's prediction error; on a trip, switch to the fallback
        learner (a new trial from where the device is) and return a note."""
        if step.kind is StepKind.ESTIMATE:
            return None  # the pending step's outcome is still being estimated
        prev, self._guard_prev = self._guard_prev, None
        if prev is None or step.kind is not StepKind.UPDATE:
            return None
        x, before, after = prev
        u = self._action(before, after)
        x_next = np.asarray(step.assessment.x, dtype=np.float64).reshape(-1)
        if self._adapting():  # one stride: the source's own one-step error as its noise
            pv = self.model.prediction_variance
            self.tuner.learn_step(x, u, x_next, np.full(x.size, 1e-6) if pv is None else 2 * pv)
        if self.library is not None:
            self.library.observe_step(x, u, x_next, np.zeros(x.size))
        if self.guard is None or self.guard.tripped:
            return None
        r = x_next - self.model.predict(x.reshape(1, -1), u.reshape(1, -1))[0]
        e = unexplained_share(r, self.model.change_moment, self._guard_weights)
        if self.guard.update(e):
            return None
        return self._fall_back()

    def _select(self, step: Step) -> str | None:
        """With a library, before a step is planned: switch to the source that explains the steps
        walked clearly better (`tuning.library.SourceSelector`); a note when it did."""
        if self.library is None or step.kind not in (StepKind.START, StepKind.UPDATE):
            return None
        switch = self.library.choose(step.sample.cycle)
        if switch is None:
            return None
        scores = ", ".join(f"{k} {v:.1f}" for k, v in switch.scores.items())
        self.model = self.library.model
        if isinstance(self.tuner, ModelTuner):
            self.tuner.use_model(self.model)
        if self.guard is not None and not self.guard.tripped:
            self._arm_guard()  # the new source is watched afresh
        return (f"source: switched from {switch.previous} to {switch.source}, which explains the "
                f"{switch.steps} steps walked clearly better (-2 log-likelihood {scores})")

    def _fall_back(self) -> str:
        assert self.config.fallback is not None and self.guard is not None
        self.tuner = ImpedanceTuner(self.prescribed, self.config.fallback, False, seed=self.config.seed,
                                    task=self.task)
        self.mode = Mode.IDLE
        return (f"guard: the source model's predictions are off ({self.guard.steps} cycles watched): "
                "knowledge off, plain RL from here")

    def _seen_now(self, a: Assessment, step: Step,
                  snap: MeanGait | None) -> tuple[np.ndarray, np.ndarray] | None:
        """`PersonConfig`: the normalised mean gait at the current impedance and its variance (the
        estimate ``snap``'s, or one stride's when the cycle did not go into it), for the guard."""
        if a.failed:
            return None
        bounds = self.spec.failure_bounds.reshape(-1)
        if snap is not None and step.kind is not StepKind.RETURN:
            x = (snap.mean.reshape(-1) / bounds).clip(-1.0, 1.0)
            return x, (snap.se.reshape(-1) / bounds) ** 2
        sd = self.estimate.pooled_sd().reshape(-1) / bounds
        return np.asarray(a.x, dtype=np.float64).reshape(-1), sd**2

    def _action(self, before: np.ndarray, after: np.ndarray) -> np.ndarray:
        """(12,) the step from impedance ``before`` to ``after`` in the tuners' action units."""
        width = self.task.action_scale * np.abs(self.prescribed)
        return np.divide(after - before, width, out=np.zeros_like(width), where=width > 0).reshape(-1)

    def _adapting(self) -> bool:
        """The tuner learns from the outcomes of its steps (`tuning.model.ModelTuner.learn_step`)."""
        return isinstance(self.tuner, ModelTuner) and self.tuner.adapt > 0

    def _from_steps(self) -> bool:
        """Something learns from the outcomes of the steps: the tuner, or a library's selector."""
        return self._adapting() or self.library is not None

    def _watch_person(self, step: Step, a: Assessment, snap: MeanGait | None) -> str | None:
        """`PersonConfig`: feed the last step's outcome, once it is known, to the guard and to a
        tuner that learns from it (mode model-adapt). For the guard a failed cycle after
        any step counts as the largest miss; else the miss of F_s's prediction between the mean gaits
        before and after the step (`core.guard.standardized_miss`, the two estimates' variances and
        the model's own held-out misfit as its noise). Steps back after a failure and undone steps
        are watched as well: F_s predicts them too. On a trip: the fallback learner."""
        watching = self.guard is not None and not self.guard.tripped
        if not (watching or self._from_steps()):
            return None
        if step.kind is StepKind.ESTIMATE:
            return None  # the step's outcome is still being estimated (an odd stride says nothing of it)
        prev, self._guard_prev = self._guard_prev, None
        if prev is None:
            return None
        x, v, before, after = prev
        if a.failed:
            if not watching:
                return None
            e = math.inf if self.guard.cap is None else self.guard.cap
        else:
            now = self._seen_now(a, step, snap)
            assert now is not None
            x_next, v_next = now
            u = self._action(before, after)
            if self._adapting():
                self.tuner.learn_step(x, u, x_next, v + v_next)
            if self.library is not None:
                self.library.observe_step(x, u, x_next, v + v_next)
            if not watching:
                return None
            r = x_next - self.model.predict(x.reshape(1, -1), u.reshape(1, -1))[0]
            stride = (self.estimate.pooled_sd().reshape(-1) / self.spec.failure_bounds.reshape(-1)) ** 2
            misfit = np.maximum(0.0, self.model.heldout.moment - 2.0 * stride)
            e = standardized_miss(r, v + v_next + misfit, self._guard_weights)
        if self.guard.update(e):
            return None
        return self._fall_back()

    @property
    def uses_knowledge(self) -> bool:
        return self.tuner.uses_knowledge

    @property
    def source(self) -> str:
        """The library source planned with (empty without a library)."""
        return self.library.name if self.library is not None else ""

    def warm_up(self) -> None:
        """Run the compiled kernels once (the agents', on a throwaway learner, and the model tuner's
        step): their first call loads them (0.3-0.7 s), which would otherwise delay the first
        command. A loop that plans with the model and has no fallback learner never builds a
        learner, and does not load one (torch) here either."""
        if not isinstance(self.tuner, ModelTuner) or self.config.fallback is not None:
            t = ImpedanceTuner(self.prescribed, TunerConfig(alpha0=None), False, seed=0, task=self.task)
            x = np.zeros((N_PHASES, 2))
            t.start(x, self.prescribed)
            t.query(x, self.prescribed)
            t.complete(x, False, None, impedance=self.prescribed)
        box_qp(np.eye(1), np.zeros(1), -np.ones(1), np.ones(1))  # the model tuner's step (`core.boxqp`)
        if self.estimate is not None:
            self.estimate.warm_up(self.rule.config.confidence)

    def set_initial(self, impedance: np.ndarray) -> bool:
        """The device's impedance before the first command; True when it was taken (only once)."""
        if self.initial is not None:
            return False
        arr = np.asarray(impedance, dtype=np.float64)
        imp = validate_impedance(arr.reshape(N_PHASES, 3) if arr.size == 12 else arr, "initial impedance")
        # outside the safety bounds: the first command brings it inside (`SafetyEnvelope.apply`)
        self.initial = imp.copy()
        self.current = imp.copy()
        return True

    def reset(self) -> None:
        """A new learner (same seed), trial 1, back to the initial impedance."""
        self._new_tuner()
        self.last_safe = None
        if self.current is not None and not self.safety.reached(self.current, self.initial):
            self.target = self.initial.copy()
            self.mode = Mode.RETURNING

    # -- per cycle

    def observe(self, sample: FeatureSample) -> Step:
        """Begin handling a cycle; ``step.query`` is what to ask for knowledge (or None)."""
        if self.current is None:
            raise RuntimeError("TuningLoop.set_initial() was not called")
        a = assess(sample.errors, sample.fell, sample.reason, self.spec)
        if self.estimate is None:
            step = Step(sample, _STEP_IN[self.mode], a, self.window.add(a))
        else:
            step = self._observe_person(sample, a)
        if step.kind is StepKind.UPDATE:
            x = step.assessment
            step.query = self.tuner.query(x.x, self.current, x.in_tolerance)
            step.query_kind = self.tuner.query_kind
        return step

    def _observe_person(self, sample: FeatureSample, a: Assessment) -> Step:
        """`PersonConfig`: the cycle into the estimate; the step's state is the estimated mean."""
        est, kind = self.estimate, _STEP_IN[self.mode]
        if a.failed and kind is not StepKind.RETURN and self._odd_stride(sample, a):
            self._odd += 1
            return Step(sample, StepKind.ESTIMATE, a, False,
                        notes=[f"odd stride ({a.reason}, {self._odd} of at most "
                               f"{self.config.person.odd_strides} here): left out, impedance held"])
        if a.failed or kind is StepKind.RETURN:
            self._new_segment()  # a failed stride says nothing of the mean gait; returning moves on
            return Step(sample, kind, a, False)
        est.add(sample.errors)
        success = self.rule.success(est)
        snap = est.snapshot()
        mean, se = snap.mean, snap.se
        tol, z = self.spec.tolerances, self.rule.config.z_step
        # what the estimate supports: each mean shrunk toward 0 by its noise (positive-part
        # James-Stein, m (1 - SE^2 / m^2)+), so a feature inside its noise asks for no step and one
        # well outside it for nearly its whole step
        ratio = np.divide(se**2, mean**2, out=np.full(mean.shape, np.inf), where=mean != 0)
        shrunk = mean * np.maximum(0.0, 1.0 - ratio)
        size = np.abs(mean)
        seen = Assessment(normalised_state(shrunk, self.spec), False, np.zeros(N_PHASES, dtype=bool), "",
                          (size < tol).all(axis=1))
        person = self.config.person
        # step when some feature is, with confidence, outside the band the tuner aims for (a part of
        # the tolerance: the success test needs a margin), else hold to see the mean gait better
        off = bool((size - z * se > person.aim * tol).any())
        limit = self.rule.limit_for(est)
        max_hold, max_confirm = self._hold_counts()
        inside = bool((size < limit).all())  # every mean inside: walk on to confirm it
        if inside and person.hold_confirmable and off:
            # cycles the success test needs if mean and spread stay as estimated
            t = est.quantile(self.rule.config.confidence)
            need = float(((t * est.sd() / (limit - size)) ** 2).max())
            off = need > max_confirm
        ready = not success and (off or est.n >= (max_confirm if inside else max_hold))
        return Step(sample, kind if ready else StepKind.ESTIMATE, seen, success)

    def _hold_counts(self) -> tuple[int, int]:
        """`PersonConfig.max_hold` and ``max_confirm``, scaled as `PersonConfig.hold_scale` says."""
        person = self.config.person
        if not person.hold_scale:
            return person.max_hold, person.max_confirm
        prior = np.asarray(person.estimate.prior_sd, dtype=np.float64)
        scale = max(1.0, float(np.median((self.estimate.pooled_sd() / prior) ** 2)))
        return math.ceil(person.max_hold * scale), math.ceil(person.max_confirm * scale)

    def _odd_stride(self, sample: FeatureSample, a: Assessment) -> bool:
        """`PersonConfig.odd_strides`: this failed stride is one of the person's odd strides."""
        n = self.config.person.odd_strides
        # a failed stride in which the person did not fall crossed a failure bound (`task.assess`)
        return bool(n and self._odd < n and not sample.fell and self.estimate.n >= 1)

    def _new_segment(self) -> None:
        """The estimate starts a new segment (the impedance changed, or a failure or return)."""
        self.estimate.new_segment()
        self._odd = 0

    def leave(self) -> np.ndarray:
        """Where a session that ends without success leaves the device: with `PersonConfig`, the
        impedance it started at (no other was confirmed: a person is never left further from the
        target than they started, whatever the strides of a search said); else the current one."""
        if self.config.person is not None and self.initial is not None:
            return self.initial.copy()
        return self.current.copy()

    def _estimated_cost(self) -> tuple[float, float]:
        """The stage cost of the estimated mean gait and its variance (delta method, with the
        squared-noise term); computed once per state of the estimate."""
        if self._cost_at is not None and self._cost_at[0] == self.estimate.version:
            return self._cost_at[1]
        bounds = self.spec.failure_bounds
        x = (self.estimate.mean() / bounds).clip(-1.0, 1.0)
        s = self.estimate.se() / bounds
        w = self.task.cost_weight
        cost = float(w * (x**2).sum()), float(w**2 * (4 * x**2 * s**2 + 2 * s**4).sum())
        self._cost_at = (self.estimate.version, cost)
        return cost

    def learn(self) -> None:
        """The learner's update on the cycle just decided, when it acts first (`TunerConfig.act_first`):
        called once the command has left; the next cycle runs it first if nobody did."""
        self.tuner.learn()

    def handle(self, sample: FeatureSample, knowledge: KnowledgeSource | None = None) -> Decision:
        """``observe`` + the knowledge values from a local source (None: without) + ``finish``."""
        step = self.observe(sample)
        values = answer_query(knowledge, step) if knowledge is not None else None
        return self.finish(step, values)

    def _adapt_due(self) -> bool:
        """`PersonConfig.adapt_after`: from this cycle on the model-based tuner learns J."""
        person = self.config.person
        return bool(person is not None and person.adapt_after and self._walked > person.adapt_after
                    and not self._declared and isinstance(self.tuner, ModelTuner) and self.tuner.adapt == 0)

    def _anchor_due(self, step: Step) -> bool:
        """`PersonConfig.anchor_after`: this cycle goes back to the prescribed impedance."""
        person = self.config.person
        return bool(person is not None and person.anchor_after and not self._anchored
                    and self._walked > person.anchor_after and self._undone >= person.anchor_undone
                    and not self._declared
                    and step.kind in (StepKind.ESTIMATE, StepKind.UPDATE) and not step.assessment.failed
                    and not self.safety.reached(self.current, self.prescribed))

    def _remember_before(self) -> None:
        """Before a step: the impedance and its estimated cost, for the safeguard."""
        if self.estimate is not None and self.config.person.safeguard and self.estimate.n:
            self._before = (self.current.copy(), *self._estimated_cost())

    def _worse_than_before(self) -> bool:
        """The safeguard's test: the cost estimated now exceeds the one before the last step by more
        than z times the two estimates' combined SD."""
        if self._before is None or self.estimate is None or not self.estimate.n:
            return False
        c_now, v_now = self._estimated_cost()
        _, c_before, v_before = self._before
        return c_now - c_before > self.rule.config.z_step * math.sqrt(v_now + v_before)

    def _begin_return(self, notes: list[str], why: str) -> Any:
        self.target = restart_impedance(self.tuner.restart, self.initial, self.last_safe)
        self.mode = Mode.RETURNING
        where = ("the last impedance that did not fail" if self.tuner.restart == "last_safe"
                 and self.last_safe is not None else "the initial impedance")
        notes.insert(0, f"{why}: trial ends, back to {where}")
        return self.safety.step_toward(self.current, self.target)

    def finish(self, step: Step, values: np.ndarray | None) -> Decision:
        """The decision for ``step``; ``values`` answers ``step.query`` (None: no knowledge)."""
        prev_current, prev_mode = self.current.copy(), self.mode
        notes = list(step.notes)
        a = step.assessment
        # the mean gait at the impedance walked: nothing below changes the estimate before the end
        seen = self.estimate.snapshot() if self.estimate is not None else None
        if self.estimate is not None:
            note = self._watch_person(step, a, seen)
        else:
            note = self._watch(step) if not a.failed else None
        if note is not None:
            notes.append(note)
            self.trial += 1
            step = dataclasses.replace(step, kind=StepKind.START)
        chosen = self._select(step)
        if chosen is not None:
            notes.append(chosen)
        self._walked += 1
        self._declared = self._declared or bool(step.success)
        if self._adapt_due():
            self.tuner.start_adapting(MODEL_ADAPT)
            notes.append(f"no success in {self._walked - 1} cycles: the tuner learns the subject's J "
                         "from its steps from here")
        alpha, used = 0.0, False
        zero_u = np.zeros((N_PHASES, 3))
        cost = self.tuner.stage_cost(a.x, zero_u)
        failure = f"failure ({a.reason or 'failure bound'})"
        if step.kind is StepKind.START and a.failed and not self.safety.reached(self.current, self.initial):
            # the restart impedance failed again (the walker changed): fall back to the initial one
            self.last_safe = None
            self.trial += 1
            kind = DecisionKind.FAIL
            result = self._begin_return(notes, failure + " at the trial's start")
        elif self._anchor_due(step):
            self._anchored = True
            self.trial += 1
            self.target, self.mode = self.prescribed.copy(), Mode.RETURNING
            self._before = None
            kind = DecisionKind.RETURN
            result = self.safety.step_toward(self.current, self.target)
            notes.insert(0, f"no success in {self._walked - 1} cycles: back to the prescribed impedance, "
                            "where a new trial starts")
        elif step.kind is StepKind.ESTIMATE:
            result = self.safety.apply(self.current, self.current)
            kind = DecisionKind.ESTIMATE
            notes.insert(0, f"{self.estimate.n} cycle(s) at this impedance: held for the mean gait")
        elif step.kind is StepKind.START:
            u = self.tuner.start(a.x, self.current, a.in_tolerance)
            result = self.safety.apply(self.current, self.tuner.adjust(self.current, u * self.radius,
                                                                       a.in_tolerance))
            self.mode = Mode.RUNNING
            kind = DecisionKind.START
            notes.insert(0, f"trial {self.trial} starts")
            self._remember_before()
        elif step.kind is StepKind.UPDATE:
            if values is not None:
                values = np.asarray(values, dtype=np.float64).reshape(-1)
                if values.size != 2 * N_PHASES or not np.all(np.isfinite(values)):
                    notes.append(f"knowledge answer rejected ({values.size} values or non-finite)")
                    values = None
            u = self.tuner.complete(a.x, a.failed, values, a.failed_phases, a.in_tolerance, self.current)
            r = self.tuner.result
            cost, alpha, used = np.asarray(r.cost), float(r.alpha), bool(r.knowledge_used)
            if a.failed:
                self.trial += 1
                kind = DecisionKind.FAIL
                result = self._begin_return(notes, failure)
            elif self._worse_than_before():
                imp, c_before, _ = self._before
                c_now, _ = self._estimated_cost()
                self._before = None
                self.radius = max(self.config.person.min_radius, self.radius * self.config.person.shrink)
                self.mode = Mode.IDLE  # the agents re-synchronise at the next step (as after a reject)
                kind = DecisionKind.UNDO
                self._undone += 1
                result = self.safety.step_toward(self.current, imp)
                notes.insert(0, f"safeguard: the estimated cost rose from {c_before:.2f} to {c_now:.2f}: "
                                f"step undone, the next ones at {self.radius:.3g} of the learner's")
            else:
                kind = DecisionKind.UPDATE
                if self.estimate is not None:
                    self.radius = min(1.0, self.radius * self.config.person.grow)
                result = self.safety.apply(self.current, self.tuner.adjust(self.current, u * self.radius,
                                                                           a.in_tolerance))
                self._remember_before()
        else:  # return
            result = self.safety.step_toward(self.current, self.target)
            kind = DecisionKind.RETURN
            notes.insert(0, "returning to the restart impedance")
        if not a.failed and step.kind is not StepKind.RETURN:
            self.last_safe = self.current.copy()
        watching = self.guard is not None and not self.guard.tripped
        moved = not (result.command == self.current).all()
        if self.estimate is not None:
            # a person: every step is watched (steps back and undone steps too), from the mean gait
            # it left; a cycle that failed left none
            left = self._seen_now(a, step, seen) if watching or self._from_steps() else None
            if left is not None and moved:
                self._guard_prev = (*left, self.current.copy(), result.command.copy())
        elif kind in (DecisionKind.START, DecisionKind.UPDATE) and (watching or self._from_steps()):
            self._guard_prev = (np.asarray(a.x, dtype=np.float64).reshape(-1).copy(), self.current.copy(),
                                result.command.copy())
        returning = kind in (DecisionKind.FAIL, DecisionKind.RETURN)
        if returning and self.safety.reached(result.command, self.target):
            self.mode = Mode.IDLE
            notes.append("restart impedance reached: next cycle starts a trial")
        if not result.ok or result.reason:
            notes.append(f"safety: {result.reason}")
        if self.estimate is not None and moved:
            self._new_segment()
        self.current = result.command.copy()
        return Decision(step.sample.cycle, result.command.copy(), result.clipped.copy(), kind,
                        self.trial, self.tuner.iteration, alpha, used, np.asarray(cost, dtype=float),
                        a.in_tolerance, step.success, a.failed, "; ".join(notes), prev_current, prev_mode,
                        seen, self.source, chosen is not None)

    def hold(self, sample: FeatureSample, note: str = "paused") -> Decision:
        """Paused: no learning, the command stays at the current impedance."""
        a = assess(sample.errors, sample.fell, sample.reason, self.spec)
        if self.estimate is None:
            success = self.window.add(a)
        elif a.failed:
            self._new_segment()
            success = False
        else:
            self.estimate.add(sample.errors)
            success = self.rule.success(self.estimate)
        cost = self.tuner.stage_cost(a.x, np.zeros((N_PHASES, 3)))
        return Decision(sample.cycle, self.current.copy(), np.zeros((N_PHASES, 3), dtype=bool),
                        DecisionKind.HOLD, self.trial, self.tuner.iteration, 0.0, False, cost,
                        a.in_tolerance, success, a.failed, note, self.current.copy(), self.mode,
                        self.estimate.snapshot() if self.estimate is not None else None, self.source)

    def skip(self, sample: FeatureSample) -> Decision:
        """A cycle whose measurement could not be trusted (`FeatureSample.invalid`): nothing is
        learnt or judged from it (the estimate, the window and the trial are untouched), and the
        command stays."""
        return Decision(sample.cycle, self.current.copy(), np.zeros((N_PHASES, 3), dtype=bool),
                        DecisionKind.HOLD, self.trial, self.tuner.iteration, 0.0, False, np.zeros(N_PHASES),
                        np.zeros(N_PHASES, dtype=bool), False, False,
                        f"cycle not measured ({sample.invalid}): impedance held", self.current.copy(),
                        self.mode, None, self.source)

    def reject(self, decision: Decision) -> Decision:
        """The operator rejected ``decision``: the device stays at the impedance before it. A
        rejected trial start or update re-synchronises the agents at the next cycle (a new trial
        segment, no failure counted); a rejected return step is tried again next cycle."""
        self.current = decision.prev_current.copy()
        self.mode = Mode.RETURNING if decision.kind in (DecisionKind.FAIL, DecisionKind.RETURN) else Mode.IDLE
        return dataclasses.replace(decision, command=self.current.copy(),
                                   clipped=np.zeros((N_PHASES, 3), dtype=bool), kind=DecisionKind.REJECT,
                                   message=f"[rejected] command for cycle {decision.cycle}; holding")


# --------------------------------------------------------------------------------------------
# Driving the loop with an in-process plant (the experiment path)


@dataclass
class TuningOutcome:
    """What one tuning run did."""

    success: bool
    cycles: int
    """Gait cycles walked, the first one (at the initial impedance) included: at least 7 for a
    success (the success window), at most the budget."""
    trials: int
    clipped_cycles: int
    """Cycles whose command the safety envelope changed."""
    in_tolerance_phases: list[int]
    """Phases in tolerance per gait cycle, the first included."""
    final_impedance: np.ndarray
    """Where the run leaves the device: the last command after a success, else `TuningLoop.leave`."""
    final_errors: np.ndarray
    errors: list[list[list[float]]] = field(default_factory=list)
    """Per cycle (initial first) the (4, 2) errors, when recorded."""
    commands: list[np.ndarray] = field(default_factory=list)
    """Every command sent, when recorded."""


Plant = Callable[[np.ndarray], FeatureSample]
"""Runs one gait cycle at the given impedance and returns its checked features."""


def run_tuning(loop: TuningLoop, plant: Plant, first: FeatureSample, max_cycles: int,
               knowledge: KnowledgeSource | None = None, record: bool = False) -> TuningOutcome:
    """Tune until success or ``max_cycles`` gait cycles in all: ``first`` is the cycle run at the
    initial impedance (``loop.set_initial`` was called with it); ``plant`` runs each command."""
    sample = first
    errors = [first.errors.tolist()] if record else []
    commands: list[np.ndarray] = []
    in_tol: list[int] = []
    clipped = 0
    decision = loop.handle(sample, knowledge)
    loop.learn()
    in_tol.append(int(np.sum(decision.in_tolerance)))
    cycles = 1
    success = decision.success
    while not success and cycles < max_cycles:
        if record:
            commands.append(decision.command.copy())
        sample = plant(decision.command)
        cycles += 1
        decision = loop.handle(sample, knowledge)
        loop.learn()  # the command has left (a device walks it meanwhile)
        clipped += int(np.any(decision.clipped))
        in_tol.append(int(np.sum(decision.in_tolerance)))
        if record:
            errors.append(sample.errors.tolist())
        success = decision.success
    final = loop.current.copy() if success else loop.leave()
    return TuningOutcome(success, cycles, loop.trial, clipped, in_tol, final,
                         np.asarray(sample.errors, dtype=float).copy(), errors, commands)
