"""Tuner node: RL-KS knee-impedance tuning, one update per gait cycle.

Graph (names relative to the node's namespace)::

    gait_features      (rlks_msgs/GaitFeatures)               -> tuner
    applied_impedance  (rlks_msgs/ImpedanceCommand)           -> tuner   (the device's impedance)
    tuner -> impedance_command (rlks_msgs/ImpedanceCommand)   cycle = the features' cycle
    tuner -> tuner_status      (rlks_msgs/TunerStatus)        once per handled cycle
    tuner -> query_knowledge   (rlks_msgs/QueryKnowledge)     client, asynchronous
    tuner -> get_knowledge_info (rlks_msgs/GetKnowledgeInfo)  client, polled until answered
    private services (std_srvs/Trigger): ~/pause, ~/resume, ~/reset, ~/approve, ~/reject

A lifecycle node (`rclpy.lifecycle`, as ros2/demos' lifecycle talker): the loop, the topics, the
services and the knowledge client are made at configure and destroyed at cleanup (a new configure
starts a fresh learner); commands and statuses are published only while it is active. ``rlks-tuner``
configures and activates it at start-up unless the parameter ``autostart`` is false (then a
lifecycle manager does). Features that arrive while it is not active are dropped with that reason.

Per gait cycle the node drives the one tuning loop (:class:`rlks_ros.tuning.loop.TuningLoop`,
ROS-free; the experiment, the session and ``rlks replay --retune`` drive the same loop):

- the features message is decoded from raw CDR and checked (`tuning.loop.features_from_msg`):
  a bad one is dropped with a logged reason naming the field and never becomes a command;
- ``loop.observe``; when the update asks for knowledge, an asynchronous query
  (`knowledge_client.KnowledgeClient`) -> ``loop.finish`` with the answer, or without knowledge
  (alpha treated as 0) when the server is absent, failed or slower than ``knowledge_timeout``;
- failures, restarts, success and the safety envelope are the loop's (see its module);
- the command is published (or, in step mode, waits for ``approve``/``reject``);
- then ``loop.learn``: a learner that acts first (`TunerConfig.act_first`, the fixed learner)
  runs its update on the cycle after the command has left, off the device's critical path.

Where a cycle is in its handling is one explicit state (`CycleState`); a cycle that arrives while
the tuner is busy is queued (the newest one). ``TunerStatus.events`` carries EVENT_* bits, which
the replay uses. EVENT_DEVICE_OVERRIDE: applied_impedance showed that the device ran the cycle
with another impedance than the last command (lost command, restarted plant); the tuner then
continues, and rate-limits, from the device's impedance.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus
from std_srvs.srv import Trigger

from rlks_ros.contract import TUNER_SERVICES
from rlks_ros.nodes.knowledge_client import KnowledgeClient
from rlks_ros.nodes.tuner_params import TunerNodeConfig, format_impedance, status_msg
from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    FEATURES,
    STATUS,
    TUNER_STREAM_QOS,
    ReleasingNode,
    declare_config,
    decode,
    fill_impedance,
    impedance_from_msg,
    spin_node,
    subscribe_device_topic,
)
from rlks_ros.tuning.controller import CycleHandler, Event
from rlks_ros.tuning.library import coupled_for_loop, source_name
from rlks_ros.tuning.loop import Decision, DecisionKind, FeatureSample, Step, TuningLoop, features_from_msg

RECORDER_WAIT_S = 30.0
"""`TunerNodeConfig.wait_for_recorder`: the longest wait before the first command (s)."""
_MATCH_POLL_S = 0.02

__all__ = ["CycleState", "Tuner", "TunerNodeConfig", "status_msg", "main"]


class CycleState(enum.Enum):
    """Where the tuner is in handling gait cycles."""

    WAITING_FOR_KNOWLEDGE = "waiting for the coupled source model from the knowledge server"
    WAITING_FOR_DEVICE = "waiting for the device's applied_impedance"
    WAITING_FOR_RECORDER = "waiting for a recorder to match the command and status publishers"
    READY = "ready"
    QUERYING = "querying the knowledge server"
    AWAITING_APPROVAL = "awaiting approval"


class Tuner(ReleasingNode):
    """The tuner node (module docstring). ``config`` gives the parameter defaults."""

    def __init__(self, config: TunerNodeConfig | None = None, *, node_name: str = "tuner",
                 knowledge: Any = None, **node_kwargs: Any) -> None:
        """``knowledge``: the coupled source knowledge for the model modes, in process (else the
        ``knowledge_file`` parameter, loaded at configure). The parameters are checked here; the
        loop and every topic, service and client are made in `on_configure`."""
        super().__init__(node_name, **node_kwargs)
        self.cfg: TunerNodeConfig = declare_config(self, config or TunerNodeConfig())
        self.cfg.check()
        self._given_knowledge = knowledge
        self._source = ""
        self.loop: TuningLoop | None = None
        self.cycles: CycleHandler | None = None
        self._configured = False
        self.knowledge: KnowledgeClient | None = None
        self.active = False
        self.step_mode = self.cfg.step_mode
        self.dropped = 0
        self.last_drop = ""
        self.handled = 0
        self._fresh_cycle_state()
        self.add_post_set_parameters_callback(self._apply_params)  # ranges: the descriptors' (rclpy)

    def _fresh_cycle_state(self) -> None:
        self.state = CycleState.WAITING_FOR_DEVICE
        self._last_cycle: int | None = None
        self._held: FeatureSample | None = None  # WAITING_FOR_DEVICE: the first cycle
        self._queued: FeatureSample | None = None  # a cycle that came while busy
        self._pending: tuple[Decision, str] | None = None  # AWAITING_APPROVAL
        self._applied: dict[int, np.ndarray] = {}
        self._device_initial: np.ndarray | None = None  # the device's first impedance
        self._events: dict[int, int] = {}  # EVENT_* bits of the cycle being handled
        self._matched = not self.cfg.wait_for_recorder  # the recorder's subscriptions (first command)
        self._match_timer: Any = None

    # -- lifecycle: made at configure, commands only while active, gone at cleanup

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            local = self.cfg.coupled_knowledge(self._given_knowledge)
        except (OSError, ValueError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self._configured = True
        self._fresh_cycle_state()
        self._cmd_pub = self.create_lifecycle_publisher(ImpedanceCommand, COMMAND, TUNER_STREAM_QOS)
        self._status_pub = self.create_lifecycle_publisher(TunerStatus, STATUS, TUNER_STREAM_QOS)
        # applied_impedance first: when both are ready, the executor takes it before the features
        self._subscriptions_made = (subscribe_device_topic(self, ImpedanceCommand, APPLIED, self._on_applied)
                                    + subscribe_device_topic(self, GaitFeatures, FEATURES, self._on_features))
        self._services_made = [self.create_service(Trigger, f"~/{name}", getattr(self, f"_srv_{name}"))
                               for name in TUNER_SERVICES]
        if self.cfg.uses_model and local is None:
            # the coupled source model comes from the knowledge server: the loop is made when it is
            # here, and the cycles that come before wait for it (the device keeps its impedance)
            self.knowledge = KnowledgeClient(self, self.cfg.knowledge_timeout, poll_info=False)
            self.state = CycleState.WAITING_FOR_KNOWLEDGE
            self.knowledge.fetch_coupled(self._on_coupled)
        else:
            self._build_loop(local)
            self.knowledge = KnowledgeClient(self, self.cfg.knowledge_timeout,
                                             poll_info=self.loop.uses_knowledge)
        self.get_logger().info(f"tuner configured: {self.cfg.describe()}"
                               + ("; the coupled source model from the knowledge server"
                                  if self.loop is None else ""))
        return super().on_configure(state)

    def _build_loop(self, knowledge: Any) -> None:
        self.loop = TuningLoop(self.cfg.prescribed(), self.cfg.loop_config(),
                               uses_knowledge=self.cfg.queries_knowledge, **coupled_for_loop(knowledge))
        self._source = source_name(knowledge)
        if self.loop.library is not None:
            self.get_logger().info(f"knowledge library of {len(self.loop.library.names)} sources "
                                   f"{self.loop.library.names}: starting with {self.loop.source}")
        self.loop.warm_up()
        self.cycles = CycleHandler(self.loop)

    def _on_coupled(self, knowledge: Any, version: str) -> None:
        """The coupled source model arrived from the knowledge server: the loop is made, and a cycle
        that waited for it is handled."""
        self._build_loop(knowledge)
        self.state = CycleState.WAITING_FOR_DEVICE
        if self._device_initial is not None:
            self.loop.set_initial(self._device_initial)
            self.state = CycleState.READY
            if self._held is not None:
                sample, self._held = self._held, None
                self._accept(sample)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        return super().on_deactivate(state)

    def _release(self) -> None:
        self.active = False  # (a shutdown can come straight from active)
        if not self._configured:
            return
        self._configured = False
        if self._match_timer is not None:
            self.destroy_timer(self._match_timer)
            self._match_timer = None
        self.knowledge.destroy()
        self.destroy_lifecycle_publisher(self._cmd_pub)
        self.destroy_lifecycle_publisher(self._status_pub)
        for sub_ in self._subscriptions_made:
            self.destroy_subscription(sub_)
        for srv in self._services_made:
            self.destroy_service(srv)
        self.loop = self.cycles = self.knowledge = None

    # -- parameters

    def _apply_params(self, params: list) -> None:
        for p in params:
            if p.name == "knowledge_timeout" and self.knowledge is not None:
                self.knowledge.set_timeout(float(p.value))
            elif p.name == "step_mode":
                self.step_mode = bool(p.value)
                if not self.step_mode and self.state is CycleState.AWAITING_APPROVAL:
                    decision, message = self._take_pending()
                    self._send(decision, message + "; step mode off: sent")

    @property
    def awaiting_approval(self) -> bool:
        return self.state is CycleState.AWAITING_APPROVAL

    @property
    def status_readers(self) -> int:
        """Subscriptions matched to the tuner's status publisher (0 before configure)."""
        pub = getattr(self, "_status_pub", None)
        return pub.get_subscription_count() if pub is not None else 0

    @property
    def knowledge_version(self) -> str:
        """Version of the server's knowledge once get_knowledge_info (or a query) told it."""
        return self.knowledge.version if self.knowledge is not None else ""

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
        if self._device_initial is None:
            self._device_initial = imp.copy()
        if self.loop is None:
            return  # waiting for the coupled source model: the loop takes the device's impedance then
        if self.loop.set_initial(imp):
            self.get_logger().info(f"initial impedance from the device: {format_impedance(imp)}")
            if self.state is CycleState.WAITING_FOR_DEVICE:
                self.state = CycleState.READY
                if self._held is not None:
                    sample, self._held = self._held, None
                    self._accept(sample)

    def _on_features(self, data: bytes) -> None:
        try:
            sample = features_from_msg(decode(data, GaitFeatures))
        except ValueError as exc:
            self._drop("gait_features", str(exc))
            return
        self._accept(sample)

    def _accept(self, sample: FeatureSample) -> None:
        if not self.active:
            self._drop("gait_features", f"cycle {sample.cycle}: the tuner is not active (lifecycle)")
            return
        if sample.cycle == self._last_cycle:
            self._drop("gait_features", f"cycle {sample.cycle} was handled already")
            return
        if not self._matched and self.state is CycleState.READY:
            self._wait_for_recorder(sample)
        elif self.state is CycleState.WAITING_FOR_KNOWLEDGE:
            if self._held is None:
                why = self.knowledge.coupled_problem or "asked"
                self.get_logger().info("waiting for the coupled source model from the knowledge server "
                                       f"before the first command ({why})")
            self._held = sample
        elif self.state is CycleState.WAITING_FOR_DEVICE:
            if self._held is None:
                self.get_logger().info("waiting for applied_impedance (the device's impedance) "
                                       "before the first command")
            self._held = sample
        elif self.state is CycleState.WAITING_FOR_RECORDER:
            self._drop("gait_features", f"cycle {self._held.cycle} superseded by {sample.cycle} before "
                       "the first command (waiting for a recorder)")
            self._held = sample
        elif self.state is CycleState.AWAITING_APPROVAL:
            self._drop("gait_features", f"cycle {sample.cycle}: the command for cycle "
                       f"{self._pending[0].cycle} awaits approval")
        elif self.state is CycleState.QUERYING:
            if self._queued is not None:
                self._drop("gait_features", f"cycle {self._queued.cycle} superseded by {sample.cycle}")
            self._queued = sample
        else:
            self._handle(sample)

    def _wait_for_recorder(self, sample: FeatureSample) -> None:
        """`wait_for_recorder`: the first cycle is held until the command publisher has matched the
        device and a recorder and the status publisher a recorder (polled), or `RECORDER_WAIT_S`."""
        self._held = sample
        self.state = CycleState.WAITING_FOR_RECORDER
        self.get_logger().info("waiting for a recorder to match the command and status publishers "
                               "before the first command")
        t0 = self.get_clock().now().nanoseconds

        def check() -> None:
            matched = (self._cmd_pub.get_subscription_count() >= 2
                       and self._status_pub.get_subscription_count() >= 1)
            waited = 1e-9 * (self.get_clock().now().nanoseconds - t0)
            if not matched and waited < RECORDER_WAIT_S:
                return
            if not matched:
                self.get_logger().warning(
                    f"first command after {RECORDER_WAIT_S:g} s without a recorder matched: "
                    f"{self._cmd_pub.get_subscription_count()} subscription(s) of {COMMAND}, "
                    f"{self._status_pub.get_subscription_count()} of {STATUS}")
            self.destroy_timer(self._match_timer)
            self._match_timer = None
            self._matched = True
            self.state = CycleState.READY
            held, self._held = self._held, None
            if held is not None:
                self._accept(held)

        self._match_timer = self.create_timer(_MATCH_POLL_S, check)

    def _next_queued(self) -> None:
        if self.state is CycleState.READY and self._queued is not None:
            sample, self._queued = self._queued, None
            self._accept(sample)

    # -- one cycle

    def _handle(self, sample: FeatureSample) -> None:
        self._last_cycle = sample.cycle
        commanded = self.loop.current
        begun, events = self.cycles.begin(sample, self._applied.pop(sample.cycle, None))
        if events & Event.DEVICE_OVERRIDE:
            # the device ran this cycle with another impedance than the tuner believes (a lost
            # command, a restarted plant): rate limits are taken from what the device has
            self.get_logger().warning(
                f"cycle {sample.cycle}: the device applied {format_impedance(self.loop.current)}, not "
                f"the commanded {format_impedance(commanded)}: continuing from the device's")
        self._events = {sample.cycle: int(events)}
        if isinstance(begun, Decision):  # paused: held
            self._finish(begun, begun.message)
            return
        step = begun
        if step.query is None:
            self._complete(step, None, "")
        else:
            self.state = CycleState.QUERYING
            self.knowledge.ask(step.query, lambda values, note: self._answered(step, values, note))

    def _answered(self, step: Step, values: np.ndarray | None, note: str) -> None:
        self.state = CycleState.READY
        self._complete(step, values, note)

    def _complete(self, step: Step, values: np.ndarray | None, note: str) -> None:
        if note:  # every note here says the update went on without the knowledge it asked for
            cycle = step.sample.cycle
            self._events[cycle] = self._events.get(cycle, 0) | Event.KNOWLEDGE_MISSING
        decision = self.cycles.finish(step, values)
        parts = [decision.message]
        if decision.knowledge_used:
            parts.append(f"knowledge {self.knowledge.version or 'used'}")
        if note:
            parts.append(note)
        self._finish(decision, "; ".join(p for p in parts if p))
        self.loop.learn()  # acts first: the update runs once the command has left
        self._next_queued()

    def _finish(self, decision: Decision, message: str) -> None:
        self.handled += 1
        if self.step_mode and decision.kind is not DecisionKind.HOLD:
            self._pending = (decision, message)
            self.state = CycleState.AWAITING_APPROVAL
            self._publish_status(decision, message + f"; awaiting approval: "
                                 f"{format_impedance(decision.command)}", awaiting=True)
            return
        self._send(decision, message)

    def _take_pending(self) -> tuple[Decision, str]:
        pending, self._pending = self._pending, None
        self.state = CycleState.READY
        return pending

    def _send(self, decision: Decision, message: str, events: int = 0) -> None:
        cmd = ImpedanceCommand()
        cmd.header.stamp = self.get_clock().now().to_msg()
        cmd.cycle = int(decision.cycle)
        fill_impedance(cmd, decision.command)
        if not np.all(np.isfinite(decision.command)):  # cannot happen: the envelope holds
            self.get_logger().error("non-finite command withheld")
            return
        self._cmd_pub.publish(cmd)
        self._publish_status(decision, message, awaiting=False, events=events)

    def _publish_status(self, decision: Decision, message: str, *, awaiting: bool, events: int = 0) -> None:
        events |= self._events.get(decision.cycle, 0)
        st = status_msg(decision, knowledge=decision.knowledge_used, paused=self.paused,
                        awaiting=awaiting, message=message, events=events,
                        stamp=self.get_clock().now().to_msg(), source=self._source)
        self._status_pub.publish(st)

    # -- services (private: ~/pause, ...)

    def _reply(self, response: Trigger.Response, success: bool, text: str) -> Trigger.Response:
        response.success, response.message = success, text
        if success:
            self.get_logger().info(text)
        return response

    @property
    def paused(self) -> bool:
        return self.cycles is not None and self.cycles.paused

    def _srv_pause(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.cycles is None:
            return self._reply(response, False, self.state.value)
        self.cycles.paused = True
        return self._reply(response, True, "paused: from the next cycle, commands are held at their "
                                           "last value")

    def _srv_resume(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.cycles is None:
            return self._reply(response, False, self.state.value)
        was, self.cycles.paused = self.cycles.paused, False
        return self._reply(response, True, "resumed" if was else "was not paused")

    def _srv_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.cycles is None:
            return self._reply(response, False, self.state.value)
        self.cycles.reset_requested = True
        text = "reset: a new tuner from the next cycle, back to the initial impedance"
        if self.state is CycleState.AWAITING_APPROVAL:
            decision, _ = self._take_pending()
            held = self.cycles.reject(decision)
            self._send(held, held.message + " (reset)", Event.REJECTED)
            text += f"; the command for cycle {decision.cycle} awaiting approval was rejected"
        return self._reply(response, True, text)

    def _srv_approve(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.state is not CycleState.AWAITING_APPROVAL:
            return self._reply(response, False, "no command awaits approval")
        decision, message = self._take_pending()
        self._send(decision, message + "; approved", Event.APPROVED)
        self._next_queued()
        return self._reply(response, True, f"command for cycle {decision.cycle} sent: "
                                           f"{format_impedance(decision.command)}")

    def _srv_reject(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.state is not CycleState.AWAITING_APPROVAL:
            return self._reply(response, False, "no command awaits approval")
        decision, _ = self._take_pending()
        held = self.cycles.reject(decision)
        self._send(held, held.message, Event.REJECTED)
        self._next_queued()
        return self._reply(response, True, f"command for cycle {decision.cycle} rejected; holding the "
                                           "impedance")


def main(args: list[str] | None = None) -> None:
    """``rlks-tuner [--ros-args --params-file rlks_ros/params/tuner.yaml -r __ns:=/subject1]``"""
    spin_node(Tuner, args)


if __name__ == "__main__":
    main()
