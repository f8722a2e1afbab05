"""Tuner node: RL-KS knee-impedance tuning, one update per gait cycle.

Graph (names relative to the node's namespace)::

    gait_features      (rlks_msgs/GaitFeatures, latched)      -> tuner
    applied_impedance  (rlks_msgs/ImpedanceCommand, latched)  -> tuner   (initial impedance)
    tuner -> impedance_command (rlks_msgs/ImpedanceCommand)   cycle = the features' cycle
    tuner -> tuner_status      (rlks_msgs/TunerStatus)        once per handled cycle
    tuner -> query_knowledge   (rlks_msgs/QueryKnowledge)     client, asynchronous
    tuner -> get_knowledge_info (rlks_msgs/GetKnowledgeInfo)  client, polled until answered
    services (std_srvs/Trigger): pause, resume, reset, approve, reject

Per gait cycle (:class:`TuningLoop`, ROS-free, also used by ``rlks replay --retune``):

- the features message is decoded from raw CDR and checked (:func:`features_from_msg`): an
  undecodable message, a wrong array length, a non-finite value or a value out of range
  (|peak_angle| > pi, duration < 0 or > 2 s, |peak_angle_error| > 2 pi, |duration_error| > 2 s)
  is dropped with a logged reason and never becomes a command;
- trial start (first cycle, or the first cycle after a finished trial): ``ImpedanceTuner.start``;
- otherwise ``query`` -> an asynchronous QueryKnowledge call (call_async + done callback; a
  one-shot timer of ``knowledge_timeout`` s) -> ``complete`` with the answer, or without
  knowledge (alpha treated as 0) when the server is absent, not ready, failed or too slow;
- a failure (fell, or any |error| >= the failure bound) ends the trial: the tuner steers back
  to the trial's initial impedance (the device's impedance when the tuner started), in
  rate-limited steps if the safety envelope requires, and starts a new trial on the features
  that follow the command that reached it;
- the proposal passes the safety envelope (:mod:`rlks_ros.safety`), then is published (or, in
  step mode, waits for ``approve``/``reject``); the status reports clipped flags, costs, alpha,
  whether knowledge was used, success (7 of the last 10 cycles with every phase in tolerance;
  the window restarts after a failure, as in the Gymnasium environment).

TunerStatus.similarity (D, Definition 2) and benefit (C, eq. 69) are NaN: both compare the
knowledge-shaped learner with a naive one on the same task, which an online tuner does not run.

Events show in the status message as tags, so a replay can reproduce them: ``[reset]`` on the
cycle a reset took effect, ``[rejected]`` on a rejected command, ``[paused]`` while held, and
``[device]`` when applied_impedance showed that the device ran the cycle with another impedance than
the tuner's last command (lost command, restarted plant): the tuner then continues, and rate-limits,
from the device's impedance.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus
from rlks_msgs.srv import GetKnowledgeInfo, QueryKnowledge
from std_srvs.srv import Trigger

from rlks_ros.core.knowledge import KnowledgeSource
from rlks_ros.nodes.common import (
    APPLIED,
    COMMAND,
    FEATURES,
    INFO,
    LATCHED_SUB_QOS,
    QUERY,
    STATUS,
    STREAM_QOS,
    declare_config,
    decode,
    fill_impedance,
    frange,
    impedance_from_msg,
    irange,
    param,
    spin_node,
)
from rlks_ros.safety import SafetyEnvelope, SafetyLimits
from rlks_ros.tuning import N_PHASES, PHASES, ImpedanceTuner, TunerConfig

__all__ = [
    "TunerNodeConfig", "FeatureLimits", "FeatureSample", "features_from_msg", "Decision", "Step",
    "TuningLoop", "Tuner", "status_msg", "main",
]

MAX_DURATION_S = 2.0
STATE_DIM, ACTION_DIM = 2, 3


@dataclass(frozen=True)
class TunerNodeConfig:
    """Defaults of the tuner node; each field is a ROS parameter of the same name."""

    alpha0: float = field(default=0.8, metadata=param(
        "alpha_0 of the knowledge weight alpha_i (power schedule over gait cycles); 0 = the naive "
        "tuner (no knowledge queried)", floating_point_range=frange(0.0, 0.999)))
    seed: int = field(default=0, metadata=param(
        "seed of the four dHDP agents' initial weights", integer_range=irange(0, 2**31 - 1)))
    schedule: str = field(default="power", metadata=param(
        "alpha schedule", additional_constraints="one of: power, exponential, harmonic, linear, "
        "constant, zero"))
    knowledge_timeout: float = field(default=0.2, metadata=param(
        "longest wait for a QueryKnowledge answer before the update goes on without knowledge (s)",
        read_only=False, floating_point_range=frange(0.001, 10.0)))
    safety_band: float = field(default=0.5, metadata=param(
        "safety bounds: prescribed +- this fraction of |prescribed| per parameter (K, B >= 0)",
        floating_point_range=frange(0.0, 1.0)))
    max_step: float = field(default=0.1, metadata=param(
        "largest change of a parameter per gait cycle, fraction of |prescribed|",
        floating_point_range=frange(0.001, 1.0)))
    step_mode: bool = field(default=False, metadata=param(
        "each new command waits for the 'approve' (publish) or 'reject' (hold) service",
        read_only=False))
    success_window: int = field(default=10, metadata=param(
        "cycles looked back on for success", integer_range=irange(1, 1000)))
    success_count: int = field(default=7, metadata=param(
        "cycles with every phase in tolerance needed within the window for success",
        integer_range=irange(1, 1000)))
    prescribed_impedance: tuple[float, ...] = field(default=(), metadata=param(
        "prescribed impedance, 12 values phase-major [K, B, theta_e] x STF, STE, SWF, SWE; empty: "
        "the shipped calibration"))

    def tuner_config(self) -> TunerConfig:
        return TunerConfig(alpha0=self.alpha0 if self.alpha0 > 0 else None, schedule=self.schedule)

    def safety_limits(self) -> SafetyLimits:
        return SafetyLimits(band=self.safety_band, max_step=self.max_step)

    def prescribed(self) -> np.ndarray:
        if self.prescribed_impedance:
            arr = np.asarray(self.prescribed_impedance, dtype=np.float64)
            if arr.size != 12 or not np.all(np.isfinite(arr)):
                raise ValueError("parameter prescribed_impedance: give 12 finite values (or none)")
            return arr.reshape(4, 3)
        from sim_nodes.prosthesis.prescribed import prescribed_impedance

        return prescribed_impedance()

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["prescribed_impedance"] = list(self.prescribed_impedance)
        return d


# --------------------------------------------------------------------------------------------
# Features


@dataclass(frozen=True)
class FeatureSample:
    """One checked gait cycle."""

    cycle: int
    errors: np.ndarray
    """(4, 2) [peak-angle error rad, duration error s] per phase."""
    fell: bool
    reason: str


@dataclass(frozen=True)
class FeatureLimits:
    """The parts of the plant's FeatureSpec the tuner uses (recorded in a session's bag, so a
    replay judges failures and tolerances as the session did)."""

    failure_bounds: np.ndarray
    """(4, 2) [peak rad, duration s]: failure at |error| >= bound; state = error / bound."""
    tolerances: np.ndarray
    """(4, 2): in tolerance at |error| < tolerance."""

    @classmethod
    def default(cls) -> FeatureLimits:
        from sim_nodes.prosthesis.features import FeatureSpec

        spec = FeatureSpec()
        return cls(np.asarray(spec.failure_bounds, dtype=np.float64),
                   np.asarray(spec.tolerances, dtype=np.float64))

    def to_dict(self) -> dict[str, Any]:
        return {"failure_bounds": self.failure_bounds.tolist(), "tolerances": self.tolerances.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureLimits:
        return cls(np.asarray(d["failure_bounds"], dtype=np.float64).reshape(4, 2),
                   np.asarray(d["tolerances"], dtype=np.float64).reshape(4, 2))


def features_from_msg(msg: Any) -> FeatureSample:
    """Check a GaitFeatures message; ValueError naming the first problem.

    Array lengths are checked explicitly (a sender with ROS_PYTHON_CHECK_FIELDS unset can fill
    a float64[4] with another count), then finiteness and ranges.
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
            phases = ", ".join(PHASES[i] for i in np.flatnonzero(bad))
            raise ValueError(f"out of range: {text} ({phases}: {arrays[name].tolist()})")
    errors = np.stack([arrays["peak_angle_error"], arrays["duration_error"]], axis=1)
    return FeatureSample(int(msg.cycle), errors, bool(msg.fell), str(msg.failure_reason))


# --------------------------------------------------------------------------------------------
# The ROS-free loop


@dataclass
class Step:
    """A gait cycle being handled: what to ask the knowledge server (``query``) if anything."""

    sample: FeatureSample
    kind: str
    """'start' (trial start), 'update' (learning update), 'return' (steering to the initial
    impedance after a failed trial or a reset)."""
    x: np.ndarray
    failed: bool
    in_tolerance: np.ndarray
    success: bool
    query: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)


@dataclass
class Decision:
    """The outcome of one gait cycle: the command to send and what the status reports."""

    cycle: int
    command: np.ndarray
    clipped: np.ndarray
    kind: str
    """start, update, fail (the update of a failed cycle), return, hold (paused), reject."""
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
    prev_mode: str = ""


class _RemoteKnowledge(KnowledgeSource):
    """Stands in for the knowledge held by the server: makes ImpedanceTuner.query ask for it."""

    kind = "remote"

    def __init__(self) -> None:
        self.meta = {}

    def value(self, x, u, policy=None):  # pragma: no cover - never evaluated locally
        raise RuntimeError("remote knowledge is answered by the knowledge server")

    def state_value(self, x, policy=None):  # pragma: no cover
        raise RuntimeError("remote knowledge is answered by the knowledge server")

    def _arrays(self):  # pragma: no cover
        raise RuntimeError("remote knowledge cannot be saved")


class TuningLoop:
    """The tuner's cycle logic without ROS: features in, a safe command out.

    Modes: 'idle' (the next cycle starts a trial), 'running', 'returning' (steering back to the
    initial impedance). ``current`` is the impedance the device applies after the last command;
    ``initial`` the impedance it had when the loop started (``set_initial``).
    """

    def __init__(self, prescribed: np.ndarray, config: TunerNodeConfig | None = None,
                 limits: FeatureLimits | None = None, core: TunerConfig | None = None) -> None:
        """``core``: the ImpedanceTuner settings (default ``config.tuner_config()``, i.e. the
        core's defaults with alpha0 and schedule from ``config``); a replay passes the recorded ones."""
        self.config = config or TunerNodeConfig()
        self.core = core or self.config.tuner_config()
        self.prescribed = np.asarray(prescribed, dtype=np.float64).reshape(4, 3)
        self.safety = SafetyEnvelope(self.prescribed, self.config.safety_limits())
        self.spec = limits or FeatureLimits.default()
        self._bounds = self.spec.failure_bounds
        self._tol = self.spec.tolerances
        self.initial: np.ndarray | None = None
        self.current: np.ndarray | None = None
        self.history: deque[bool] = deque(maxlen=self.config.success_window)
        self._new_tuner()

    def _new_tuner(self) -> None:
        cfg = self.core
        self.tuner = ImpedanceTuner(self.prescribed, cfg,
                                    _RemoteKnowledge() if cfg.alpha0 else None, seed=self.config.seed)
        self.trial = 1
        self.mode = "idle"
        self.history.clear()

    @property
    def uses_knowledge(self) -> bool:
        return self.tuner.knowledge is not None

    def warm_up(self) -> None:
        """Run the agents' compiled kernels once on a throwaway tuner: their first call loads
        them (about 0.3 s), which would otherwise delay the first command."""
        t = ImpedanceTuner(self.prescribed, dataclasses.replace(self.tuner.config, alpha0=None), None, seed=0)
        x = np.zeros((N_PHASES, 2))
        t.start(x)
        t.query(x)
        t.complete(x, False, None)

    def set_initial(self, impedance: np.ndarray) -> bool:
        """The device's impedance before the first command; True when it was taken (only once)."""
        if self.initial is not None:
            return False
        imp = np.asarray(impedance, dtype=np.float64).reshape(4, 3)
        if not np.all(np.isfinite(imp)):
            raise ValueError("initial impedance is not finite")
        self.initial = imp.copy()
        self.current = imp.copy()
        return True

    def reset(self) -> None:
        """A new tuner (same seed), trial 1, back to the initial impedance."""
        self._new_tuner()
        if self.current is not None and not self.safety.reached(self.current, self.initial):
            self.mode = "returning"

    # -- per cycle

    def _assess(self, sample: FeatureSample) -> tuple[np.ndarray, bool, np.ndarray, bool]:
        from sim_nodes.prosthesis.env import errors_to_observation

        err = sample.errors
        failed = bool(sample.fell or np.any(np.abs(err) >= self._bounds))
        x = errors_to_observation(err, self.spec).astype(np.float64)
        in_tol = np.all(np.abs(err) < self._tol, axis=1) & (not failed)
        self.history.append(bool(in_tol.all()))
        success = sum(self.history) >= self.config.success_count
        if failed:
            self.history.clear()
        return x, failed, in_tol, success

    def observe(self, sample: FeatureSample) -> Step:
        """Begin handling a cycle; ``step.query`` is what to ask the knowledge server (or None)."""
        if self.current is None:
            raise RuntimeError("TuningLoop.set_initial() was not called")
        x, failed, in_tol, success = self._assess(sample)
        step = Step(sample, self.mode if self.mode != "idle" else "start", x, failed, in_tol, success)
        if self.mode == "running":
            step.kind = "update"
            step.query = self.tuner.query(x)
        elif self.mode == "returning":
            step.kind = "return"
        return step

    def finish(self, step: Step, values: np.ndarray | None) -> Decision:
        """The decision for ``step``; ``values`` answers ``step.query`` (None: no knowledge)."""
        prev_current, prev_mode = self.current.copy(), self.mode
        notes = list(step.notes)
        alpha, used = 0.0, False
        if step.kind == "start":
            u = self.tuner.start(step.x)
            cost = self.tuner.stage_cost(step.x, np.zeros((N_PHASES, 3)))
            result = self.safety.apply(self.current, self.tuner.adjust(self.current, u))
            self.mode = "running"
            kind = "start"
            notes.insert(0, f"trial {self.trial} starts")
        elif step.kind == "update":
            if values is not None:
                values = np.asarray(values, dtype=np.float64).reshape(-1)
                if values.size != 2 * N_PHASES or not np.all(np.isfinite(values)):
                    notes.append(f"knowledge answer rejected ({values.size} values or non-finite)")
                    values = None
            u = self.tuner.complete(step.x, step.failed, values)
            last = self.tuner.last
            cost, alpha, used = np.asarray(last["cost"]), float(last["alpha"]), bool(last["knowledge_used"])
            if step.failed:
                self.trial += 1
                self.mode = "returning"
                kind = "fail"
                result = self.safety.step_toward(self.current, self.initial)
                notes.insert(0, f"failure ({step.sample.reason or 'failure bound'}): trial ends, "
                                "back to the initial impedance")
            else:
                kind = "update"
                result = self.safety.apply(self.current, self.tuner.adjust(self.current, u))
        else:  # return
            cost = self.tuner.stage_cost(step.x, np.zeros((N_PHASES, 3)))
            result = self.safety.step_toward(self.current, self.initial)
            kind = "return"
            notes.insert(0, "returning to the initial impedance")
        if kind in ("fail", "return") and self.safety.reached(result.command, self.initial):
            self.mode = "idle"
            notes.append("initial impedance reached: next cycle starts a trial")
        if not result.ok or result.reason:
            notes.append(f"safety: {result.reason}")
        self.current = result.command.copy()
        return Decision(step.sample.cycle, result.command.copy(), result.clipped.copy(), kind,
                        self.trial, self.tuner.iteration, alpha, used, np.asarray(cost, dtype=float),
                        step.in_tolerance, step.success, step.failed, "; ".join(notes),
                        prev_current, prev_mode)

    def hold(self, sample: FeatureSample, note: str = "paused") -> Decision:
        """Paused: no learning, the command stays at the current impedance."""
        x, failed, in_tol, success = self._assess(sample)
        cost = self.tuner.stage_cost(x, np.zeros((N_PHASES, 3)))
        return Decision(sample.cycle, self.current.copy(), np.zeros((4, 3), dtype=bool), "hold",
                        self.trial, self.tuner.iteration, 0.0, False, cost, in_tol, success, failed,
                        note, self.current.copy(), self.mode)

    def reject(self, decision: Decision) -> Decision:
        """The operator rejected ``decision``: the device stays at the impedance before it. A
        rejected trial start or update re-synchronises the agents at the next cycle (a new trial
        segment, no failure counted); a rejected return step is tried again next cycle."""
        self.current = decision.prev_current.copy()
        self.mode = "returning" if decision.kind in ("fail", "return") else "idle"
        return dataclasses.replace(decision, command=self.current.copy(),
                                   clipped=np.zeros((4, 3), dtype=bool), kind="reject",
                                   message=f"[rejected] command for cycle {decision.cycle}; holding")


# --------------------------------------------------------------------------------------------
# The node


def _stamp(node: Node, msg: Any) -> None:
    msg.header.stamp = node.get_clock().now().to_msg()


def status_msg(decision: Decision, *, knowledge: bool, paused: bool, awaiting: bool,
               message: str, stamp: Any = None) -> TunerStatus:
    """The TunerStatus of a decision (D and benefit NaN: see the module docstring)."""
    st = TunerStatus()
    if stamp is not None:
        st.header.stamp = stamp
    st.cycle = int(decision.cycle)
    st.iteration = int(decision.iteration)
    st.trial = int(decision.trial)
    st.alpha = float(decision.alpha)
    st.cost = [float(c) for c in decision.cost]
    st.similarity = [math.nan] * 4
    st.similarity_threshold = math.nan
    st.benefit = math.nan
    st.in_tolerance = [bool(v) for v in decision.in_tolerance]
    st.clipped = [bool(v) for v in decision.clipped.reshape(-1)]
    st.success = bool(decision.success)
    st.knowledge_available = bool(knowledge)
    st.paused = bool(paused)
    st.awaiting_approval = bool(awaiting)
    st.message = message
    return st


def _format_impedance(imp: np.ndarray) -> str:
    imp = np.asarray(imp).reshape(4, 3)
    return ("K=[" + ", ".join(f"{v:.1f}" for v in imp[:, 0]) + "] B=["
            + ", ".join(f"{v:.3f}" for v in imp[:, 1]) + "] theta_e=["
            + ", ".join(f"{v:.4f}" for v in imp[:, 2]) + "]")


class Tuner(Node):
    """The tuner node (module docstring). ``config`` gives the parameter defaults."""

    def __init__(self, config: TunerNodeConfig | None = None, *, node_name: str = "tuner",
                 **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.cfg: TunerNodeConfig = declare_config(self, config or TunerNodeConfig())
        if self.cfg.success_count > self.cfg.success_window:
            raise ValueError(f"success_count = {self.cfg.success_count} exceeds success_window = "
                             f"{self.cfg.success_window}")
        self.loop = TuningLoop(self.cfg.prescribed(), self.cfg)
        self.loop.warm_up()
        self._step_mode = self.cfg.step_mode
        self._timeout = self.cfg.knowledge_timeout
        self._paused = False
        self._reset_requested = False
        self._last_cycle: int | None = None
        self._waiting: FeatureSample | None = None
        self._queued: FeatureSample | None = None
        self._inflight: tuple[Step, Any] | None = None
        self._pending: tuple[Decision, str] | None = None
        self._last_sent: Decision | None = None
        self._applied: dict[int, np.ndarray] = {}
        self._knowledge_version = ""
        self._knowledge_problem = ""
        self._info_future = None
        self.dropped = 0
        self.handled = 0

        self._cmd_pub = self.create_publisher(ImpedanceCommand, COMMAND, STREAM_QOS)
        self._status_pub = self.create_publisher(TunerStatus, STATUS, STREAM_QOS)
        # applied_impedance first: when both are ready, the executor takes it before the features
        self.create_subscription(ImpedanceCommand, APPLIED, self._on_applied, LATCHED_SUB_QOS, raw=True)
        self.create_subscription(GaitFeatures, FEATURES, self._on_features, LATCHED_SUB_QOS, raw=True)
        self._query = self.create_client(QueryKnowledge, QUERY)
        self._info = self.create_client(GetKnowledgeInfo, INFO)
        for name, cb in (("pause", self._srv_pause), ("resume", self._srv_resume),
                         ("reset", self._srv_reset), ("approve", self._srv_approve),
                         ("reject", self._srv_reject)):
            self.create_service(Trigger, name, cb)
        self._timeout_timer = self.create_timer(self._timeout, self._on_timeout, autostart=False)
        self._info_timer = None
        if self.loop.uses_knowledge:
            self._info_timer = self.create_timer(0.2, self._poll_info)
        self.add_on_set_parameters_callback(self._check_params)
        self.add_post_set_parameters_callback(self._apply_params)
        mode = (f"RL-KS alpha0 {self.cfg.alpha0}" if self.loop.uses_knowledge else "naive (alpha0 0)")
        self.get_logger().info(
            f"tuner ready: {mode}, seed {self.cfg.seed}, knowledge timeout {self._timeout} s, safety "
            f"+-{self.cfg.safety_band:.0%} / {self.cfg.max_step:.0%} per cycle"
            + (", step mode" if self._step_mode else ""))

    # -- parameters

    def _check_params(self, params: list) -> SetParametersResult:
        for p in params:
            if p.name == "knowledge_timeout" and not (0.001 <= float(p.value) <= 10.0):
                return SetParametersResult(successful=False, reason="knowledge_timeout: 0.001 .. 10 s")
        return SetParametersResult(successful=True)

    def _apply_params(self, params: list) -> None:
        for p in params:
            if p.name == "knowledge_timeout":
                self._timeout = float(p.value)
                self._timeout_timer.timer_period_ns = int(self._timeout * 1e9)
            elif p.name == "step_mode":
                self._step_mode = bool(p.value)
                if not self._step_mode and self._pending is not None:
                    decision, message = self._pending
                    self._pending = None
                    self._send(decision, message + "; step mode off: sent")

    @property
    def step_mode(self) -> bool:
        return self._step_mode

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def awaiting_approval(self) -> bool:
        return self._pending is not None

    @property
    def knowledge_version(self) -> str:
        """Version of the server's knowledge once get_knowledge_info (or a query) told it."""
        return self._knowledge_version

    # -- knowledge server

    def _poll_info(self) -> None:
        if self._info_future is not None:
            future, asked = self._info_future
            if time.monotonic() - asked < 2.0:
                return
            self._info.remove_pending_request(future)  # never answered (server gone): ask again
            self._info_future = None
        if not self._info.service_is_ready():
            return
        future = self._info.call_async(GetKnowledgeInfo.Request())
        self._info_future = (future, time.monotonic())
        future.add_done_callback(self._on_info)

    def _on_info(self, future: Any) -> None:
        if self._info_future is None or self._info_future[0] is not future:
            return
        self._info_future = None
        try:
            info = future.result()
        except Exception as exc:  # noqa: BLE001 - a failed call is just "no answer yet"
            self.get_logger().warning(f"get_knowledge_info failed: {exc}")
            return
        if info is None or not info.available:
            return
        dims = (info.state_dim, info.action_dim, info.num_phases)
        if dims != (STATE_DIM, ACTION_DIM, N_PHASES):
            self._knowledge_problem = (f"knowledge dimensions (state, action, phases) = {dims}, not "
                                       f"({STATE_DIM}, {ACTION_DIM}, {N_PHASES}): not used")
            self.get_logger().error(self._knowledge_problem)
        else:
            self._knowledge_problem = ""
            self._knowledge_version = info.knowledge_version
            self.get_logger().info(f"knowledge server ready: version {info.knowledge_version}, "
                                   f"{info.kind}, {info.source_task}")
        if self._info_timer is not None:
            self._info_timer.cancel()

    # -- inputs

    def _drop(self, what: str, reason: str) -> None:
        self.dropped += 1
        self.get_logger().warning(f"{what} dropped: {reason}")

    def _on_applied(self, data: bytes) -> None:
        try:
            msg = decode(data, ImpedanceCommand)
            imp = impedance_from_msg(msg)
        except ValueError as exc:
            self._drop("applied_impedance", str(exc))
            return
        self._applied[int(msg.cycle)] = imp
        while len(self._applied) > 8:  # oldest first
            del self._applied[next(iter(self._applied))]
        if self.loop.set_initial(imp):
            self.get_logger().info(f"initial impedance from the device: {_format_impedance(imp)}")
            if self._waiting is not None:
                sample, self._waiting = self._waiting, None
                self._accept(sample)

    def _on_features(self, data: bytes) -> None:
        try:
            sample = features_from_msg(decode(data, GaitFeatures))
        except ValueError as exc:
            self._drop("gait_features", str(exc))
            return
        self._accept(sample)

    def _accept(self, sample: FeatureSample) -> None:
        if sample.cycle == self._last_cycle:
            self._drop("gait_features", f"cycle {sample.cycle} was handled already")
            return
        if self.loop.current is None:
            if self._waiting is None:
                self.get_logger().info("waiting for applied_impedance (the device's impedance) "
                                       "before the first command")
            self._waiting = sample
            return
        if self._pending is not None:
            self._drop("gait_features", f"cycle {sample.cycle}: the command for cycle "
                       f"{self._pending[0].cycle} awaits approval")
            return
        if self._inflight is not None:
            if self._queued is not None:
                self._drop("gait_features", f"cycle {self._queued.cycle} superseded by {sample.cycle}")
            self._queued = sample
            return
        self._handle(sample)

    # -- one cycle

    def _handle(self, sample: FeatureSample) -> None:
        self._last_cycle = sample.cycle
        tags = []
        device = self._applied.pop(sample.cycle, None)
        if device is not None and not np.array_equal(device, self.loop.current):
            # the device ran this cycle with another impedance than the tuner believes (a lost
            # command, a restarted plant): rate limits are taken from what the device has
            self.get_logger().warning(
                f"cycle {sample.cycle}: the device applied {_format_impedance(device)}, not the "
                f"commanded {_format_impedance(self.loop.current)}: continuing from the device's")
            self.loop.current = device.copy()
            tags.append("[device]")
        if self._reset_requested:
            self._reset_requested = False
            self.loop.reset()
            tags.append("[reset]")
        if self._paused:
            decision = self.loop.hold(sample, "[paused] commands held at their last value")
            self._finish(decision, " ".join(tags + [decision.message]))
            return
        step = self.loop.observe(sample)
        step.notes[:0] = tags
        if step.query is None:
            self._complete(step, None, "")
            return
        if self._knowledge_problem:
            self._complete(step, None, f"no knowledge ({self._knowledge_problem}): alpha treated as 0")
            return
        if not self._query.service_is_ready():
            self._complete(step, None, "no knowledge server (query_knowledge not available): "
                                       "alpha treated as 0")
            return
        states, actions, phases = step.query
        req = QueryKnowledge.Request()
        req.batch = int(states.shape[0])
        req.state_dim = STATE_DIM
        req.action_dim = ACTION_DIM
        req.states = states.astype(np.float64).reshape(-1).tolist()
        req.actions = actions.astype(np.float64).reshape(-1).tolist()
        req.phases = [int(p) for p in phases]
        future = self._query.call_async(req)
        self._inflight = (step, future)
        self._timeout_timer.reset()
        future.add_done_callback(self._on_answer)

    def _on_answer(self, future: Any) -> None:
        if self._inflight is None or self._inflight[1] is not future:
            return  # answered after the timeout: already handled without knowledge
        self._timeout_timer.cancel()
        step, _ = self._inflight
        self._inflight = None
        try:
            resp = future.result()
        except Exception as exc:  # noqa: BLE001
            resp, err = None, str(exc)
        else:
            err = "no answer" if resp is None else resp.message
        if resp is not None and resp.success and len(resp.values) == 2 * N_PHASES:
            self._knowledge_version = resp.knowledge_version
            self._complete(step, np.asarray(resp.values, dtype=np.float64), "")
        else:
            self._complete(step, None, f"knowledge query failed ({err}): alpha treated as 0")

    def _on_timeout(self) -> None:
        self._timeout_timer.cancel()
        if self._inflight is None:
            return
        step, future = self._inflight
        self._inflight = None
        self._query.remove_pending_request(future)
        self._complete(step, None, f"knowledge server slower than {self._timeout:g} s: "
                                   "alpha treated as 0")

    def _complete(self, step: Step, values: np.ndarray | None, note: str) -> None:
        decision = self.loop.finish(step, values)
        parts = [decision.message]
        if decision.knowledge_used:
            parts.append(f"knowledge {self._knowledge_version or 'used'}")
        if note:
            parts.append(note)
        self._finish(decision, "; ".join(p for p in parts if p))
        if self._queued is not None and self._inflight is None and self._pending is None:
            sample, self._queued = self._queued, None
            self._accept(sample)

    def _finish(self, decision: Decision, message: str) -> None:
        self.handled += 1
        if self._step_mode and decision.kind != "hold":
            self._pending = (decision, message)
            self._publish_status(decision, message + f"; awaiting approval: "
                                 f"{_format_impedance(decision.command)}", awaiting=True)
            return
        self._send(decision, message)

    def _send(self, decision: Decision, message: str) -> None:
        cmd = ImpedanceCommand()
        _stamp(self, cmd)
        cmd.cycle = int(decision.cycle)
        fill_impedance(cmd, decision.command)
        if not np.all(np.isfinite(decision.command)):  # cannot happen: the envelope holds
            self.get_logger().error("non-finite command withheld")
            return
        self._cmd_pub.publish(cmd)
        self._last_sent = decision
        self._publish_status(decision, message, awaiting=False)

    def _publish_status(self, decision: Decision, message: str, *, awaiting: bool) -> None:
        st = status_msg(decision, knowledge=decision.knowledge_used, paused=self._paused,
                        awaiting=awaiting, message=message,
                        stamp=self.get_clock().now().to_msg())
        self._status_pub.publish(st)

    # -- services

    def _srv_pause(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._paused = True
        response.success = True
        response.message = "paused: from the next cycle, commands are held at their last value"
        self.get_logger().info(response.message)
        return response

    def _srv_resume(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        was = self._paused
        self._paused = False
        response.success = True
        response.message = "resumed" if was else "was not paused"
        self.get_logger().info(response.message)
        return response

    def _srv_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._reset_requested = True
        text = "reset: a new tuner from the next cycle, back to the initial impedance"
        if self._pending is not None:
            decision, _ = self._pending
            self._pending = None
            held = self.loop.reject(decision)
            self._send(held, held.message + " (reset)")
            text += f"; the command for cycle {decision.cycle} awaiting approval was rejected"
        response.success = True
        response.message = text
        self.get_logger().info(text)
        return response

    def _srv_approve(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._pending is None:
            response.success = False
            response.message = "no command awaits approval"
            return response
        decision, message = self._pending
        self._pending = None
        self._send(decision, message + "; approved")
        response.success = True
        response.message = f"command for cycle {decision.cycle} sent: {_format_impedance(decision.command)}"
        self._after_operator()
        return response

    def _srv_reject(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._pending is None:
            response.success = False
            response.message = "no command awaits approval"
            return response
        decision, _ = self._pending
        self._pending = None
        held = self.loop.reject(decision)
        self._send(held, held.message)
        response.success = True
        response.message = f"command for cycle {decision.cycle} rejected; holding the impedance"
        self._after_operator()
        return response

    def _after_operator(self) -> None:
        if self._queued is not None and self._inflight is None and self._pending is None:
            sample, self._queued = self._queued, None
            self._accept(sample)


def main(args: list[str] | None = None) -> None:
    """``rlks-tuner [--ros-args --params-file rlks_ros/params/tuner.yaml -r __ns:=/subject1]``"""
    spin_node(Tuner, args)


if __name__ == "__main__":
    main()

