"""Tuner node: RL-KS knee-impedance tuning, one update per gait cycle.

Graph (names relative to the node's namespace)::

    gait_features      (rlks_msgs/GaitFeatures, latched)      -> tuner
    applied_impedance  (rlks_msgs/ImpedanceCommand, latched)  -> tuner   (initial impedance)
    tuner -> impedance_command (rlks_msgs/ImpedanceCommand)   cycle = the features' cycle
    tuner -> tuner_status      (rlks_msgs/TunerStatus)        once per handled cycle
    tuner -> query_knowledge   (rlks_msgs/QueryKnowledge)     client, asynchronous
    tuner -> get_knowledge_info (rlks_msgs/GetKnowledgeInfo)  client, polled until answered
    services (std_srvs/Trigger): pause, resume, reset, approve, reject

Per gait cycle the node drives the one tuning loop (:class:`rlks_ros.tuning.loop.TuningLoop`,
ROS-free; the experiment, the session and ``rlks replay --retune`` drive the same loop):

- the features message is decoded from raw CDR and checked (:func:`~rlks_ros.tuning.loop.features_from_msg`):
  an undecodable message, a wrong array length, a non-finite value or a value out of range
  (|peak_angle| > pi, duration < 0 or > 2 s, |peak_angle_error| > 2 pi, |duration_error| > 2 s)
  is dropped with a logged reason naming the field and never becomes a command;
- ``loop.observe``; when the update asks for knowledge, an asynchronous QueryKnowledge call
  (call_async + done callback; a one-shot timer of ``knowledge_timeout`` s) -> ``loop.finish``
  with the answer, or without knowledge (alpha treated as 0) when the server is absent, not
  ready, failed or too slow;
- failures, restarts, success and the safety envelope are the loop's (see its module);
- the command is published (or, in step mode, waits for ``approve``/``reject``); the status
  reports clipped flags, costs, alpha, whether knowledge was used, and success.

The paper's similarity D (Definition 2) and benefit C (eq. 69) are not in TunerStatus: both
compare the knowledge-shaped learner with a naive one on the same task, which an online tuner does
not run (the experiments report them).

Events are data: ``TunerStatus.events`` carries EVENT_* bits, so a replay can reproduce them:
EVENT_RESET on the cycle a reset took effect, EVENT_REJECTED / EVENT_APPROVED on an operator's
decision, EVENT_PAUSED while held, EVENT_KNOWLEDGE_MISSING when an update went on without the
knowledge it asked for, EVENT_FAILURE on a failed cycle, and EVENT_DEVICE_OVERRIDE when
applied_impedance showed that the device ran the cycle with another impedance than the tuner's
last command (lost command, restarted plant): the tuner then continues, and rate-limits, from the
device's impedance.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus
from rlks_msgs.srv import GetKnowledgeInfo, QueryKnowledge
from std_srvs.srv import Trigger

from rlks_ros.contract import N_PHASES, prescribed_impedance
from rlks_ros.core.knowledge import load_knowledge
from rlks_ros.nodes.common import (
    APPLIED,
    COMMAND,
    FEATURES,
    INFO,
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
    subscribe_device_topic,
)
from rlks_ros.safety import SafetyLimits
from rlks_ros.tuning.learner import LEARNERS, MODEL_MODES, TunerConfig, mode_config
from rlks_ros.tuning.loop import Decision, FeatureSample, LoopConfig, Step, TuningLoop, features_from_msg
from rlks_ros.tuning.task import TaskConfig

__all__ = ["TunerNodeConfig", "Tuner", "status_msg", "main"]

STATE_DIM, ACTION_DIM = 2, 3
NODE_MODES = ("naive", "rlks", "ks-init", "ks-guided", "ks-init+guided", "model")
"""The modes the node runs (potential shaping needs V', which the knowledge server does not serve)."""


@dataclass(frozen=True)
class TunerNodeConfig:
    """Defaults of the tuner node; each field is a ROS parameter of the same name."""

    learner: str = field(default="fixed", metadata=param(
        "the learner's settings: 'fixed' (default) or 'paper' (the paper-literal dHDP)",
        additional_constraints="one of: " + ", ".join(LEARNERS)))
    mode: str = field(default="rlks", metadata=param(
        "how the source knowledge is used: naive, rlks (the paper's shaping, Q' from the knowledge "
        "server), ks-init, ks-guided, ks-init+guided, model (these four use the coupled source "
        "model F_s from knowledge_file)", additional_constraints="one of: " + ", ".join(NODE_MODES)))
    knowledge_file: str = field(default="", metadata=param(
        "npz of the coupled source model F_s for the modes that use it (ks-*, model)"))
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
        if self.mode not in NODE_MODES:
            raise ValueError(f"parameter mode = {self.mode!r} is not allowed: one of {NODE_MODES}")
        base = TunerConfig.preset(self.learner, schedule=self.schedule)
        mode = self.mode if self.alpha0 > 0 or self.mode == "model" else "naive"
        return mode_config(base, mode, self.alpha0)

    @property
    def uses_model(self) -> bool:
        """The mode needs the coupled source model F_s."""
        return self.mode in MODEL_MODES and (self.alpha0 > 0 or self.mode == "model")

    def safety_limits(self) -> SafetyLimits:
        return SafetyLimits(band=self.safety_band, max_step=self.max_step)

    def loop_config(self, task: TaskConfig | None = None) -> LoopConfig:
        """The loop's settings; ``task`` (e.g. a recorded one) supplies the feature spec."""
        base = task or TaskConfig()
        task = dataclasses.replace(base, success_window=self.success_window, success_count=self.success_count)
        return LoopConfig(learner=self.tuner_config(), task=task, safety=self.safety_limits(), seed=self.seed)

    def prescribed(self) -> np.ndarray:
        if self.prescribed_impedance:
            arr = np.asarray(self.prescribed_impedance, dtype=np.float64)
            if arr.size != 12 or not np.all(np.isfinite(arr)):
                raise ValueError("parameter prescribed_impedance: give 12 finite values (or none)")
            return arr.reshape(4, 3)
        return prescribed_impedance()

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["prescribed_impedance"] = list(self.prescribed_impedance)
        return d


# --------------------------------------------------------------------------------------------
# The node


def _stamp(node: Node, msg: Any) -> None:
    msg.header.stamp = node.get_clock().now().to_msg()


def status_msg(decision: Decision, *, knowledge: bool, paused: bool, awaiting: bool,
               message: str, events: int = 0, stamp: Any = None) -> TunerStatus:
    """The TunerStatus of a decision; ``events``: EVENT_* bits (EVENT_FAILURE is added for a
    failed cycle)."""
    st = TunerStatus()
    if stamp is not None:
        st.header.stamp = stamp
    st.cycle = int(decision.cycle)
    st.iteration = int(decision.iteration)
    st.trial = int(decision.trial)
    st.alpha = float(decision.alpha)
    st.cost = [float(c) for c in decision.cost]
    st.in_tolerance = [bool(v) for v in decision.in_tolerance]
    st.clipped = [bool(v) for v in decision.clipped.reshape(-1)]
    st.success = bool(decision.success)
    st.knowledge_available = bool(knowledge)
    st.paused = bool(paused)
    st.awaiting_approval = bool(awaiting)
    st.events = int(events) | (TunerStatus.EVENT_FAILURE if decision.failed else 0)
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
                 knowledge: Any = None, **node_kwargs: Any) -> None:
        """``knowledge``: the coupled source knowledge for the model modes, in process (else the
        ``knowledge_file`` parameter)."""
        super().__init__(node_name, **node_kwargs)
        self.cfg: TunerNodeConfig = declare_config(self, config or TunerNodeConfig())
        if self.cfg.success_count > self.cfg.success_window:
            raise ValueError(f"success_count = {self.cfg.success_count} exceeds success_window = "
                             f"{self.cfg.success_window}")
        model = None
        if self.cfg.uses_model:
            if knowledge is None and not self.cfg.knowledge_file:
                raise ValueError(f"mode {self.cfg.mode} needs the coupled source model F_s: set the "
                                 "parameter knowledge_file (or use mode rlks or naive)")
            knowledge = knowledge if knowledge is not None else load_knowledge(self.cfg.knowledge_file)
            model = getattr(knowledge, "model", None)
        self.local_knowledge = knowledge if self.cfg.uses_model else None
        self.loop = TuningLoop(self.cfg.prescribed(), self.cfg.loop_config(),
                               uses_knowledge=self.cfg.alpha0 > 0 and not self.cfg.uses_model, model=model)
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
        self._events: dict[int, int] = {}  # EVENT_* bits of the cycles not yet fully reported
        self._knowledge_version = ""
        self._knowledge_problem = ""
        self._info_future = None
        self.dropped = 0
        self.last_drop = ""
        self.handled = 0

        self._cmd_pub = self.create_publisher(ImpedanceCommand, COMMAND, STREAM_QOS)
        self._status_pub = self.create_publisher(TunerStatus, STATUS, STREAM_QOS)
        # applied_impedance first: when both are ready, the executor takes it before the features
        subscribe_device_topic(self, ImpedanceCommand, APPLIED, self._on_applied)
        subscribe_device_topic(self, GaitFeatures, FEATURES, self._on_features)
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
        mode = (f"RL-KS alpha0 {self.cfg.alpha0}" if self.loop.uses_knowledge else
                f"{self.cfg.mode}" + (f" alpha0 {self.cfg.alpha0}" if self.cfg.mode.startswith("ks") else "")
                if self.cfg.uses_model else "naive (alpha0 0)")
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
        if not self.context.ok():
            return  # shutting down (SIGINT/SIGTERM): the clients are no longer valid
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
        self.last_drop = f"{what} dropped: {reason}"
        self.get_logger().warning(self.last_drop)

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
        events = 0
        device = self._applied.pop(sample.cycle, None)
        if device is not None and not np.array_equal(device, self.loop.current):
            # the device ran this cycle with another impedance than the tuner believes (a lost
            # command, a restarted plant): rate limits are taken from what the device has
            self.get_logger().warning(
                f"cycle {sample.cycle}: the device applied {_format_impedance(device)}, not the "
                f"commanded {_format_impedance(self.loop.current)}: continuing from the device's")
            self.loop.current = device.copy()
            events |= TunerStatus.EVENT_DEVICE_OVERRIDE
        if self._reset_requested:
            self._reset_requested = False
            self.loop.reset()
            events |= TunerStatus.EVENT_RESET
        self._events = {sample.cycle: events}
        if self._paused:
            self._events[sample.cycle] |= TunerStatus.EVENT_PAUSED
            decision = self.loop.hold(sample, "paused: commands held at their last value")
            self._finish(decision, decision.message)
            return
        step = self.loop.observe(sample)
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
        if note:  # every note here says the update went on without the knowledge it asked for
            self._events[step.sample.cycle] = self._events.get(step.sample.cycle, 0) | \
                TunerStatus.EVENT_KNOWLEDGE_MISSING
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

    def _send(self, decision: Decision, message: str, events: int = 0) -> None:
        cmd = ImpedanceCommand()
        _stamp(self, cmd)
        cmd.cycle = int(decision.cycle)
        fill_impedance(cmd, decision.command)
        if not np.all(np.isfinite(decision.command)):  # cannot happen: the envelope holds
            self.get_logger().error("non-finite command withheld")
            return
        self._cmd_pub.publish(cmd)
        self._last_sent = decision
        self._publish_status(decision, message, awaiting=False, events=events)

    def _publish_status(self, decision: Decision, message: str, *, awaiting: bool, events: int = 0) -> None:
        events |= self._events.get(decision.cycle, 0)
        st = status_msg(decision, knowledge=decision.knowledge_used, paused=self._paused,
                        awaiting=awaiting, message=message, events=events,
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
            self._send(held, held.message + " (reset)", TunerStatus.EVENT_REJECTED)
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
        self._send(decision, message + "; approved", TunerStatus.EVENT_APPROVED)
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
        self._send(held, held.message, TunerStatus.EVENT_REJECTED)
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

