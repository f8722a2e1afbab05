"""Gait-cycle node: a powered knee's joint-state stream in, one checked GaitFeatures per gait cycle out.

Graph (names relative to the node's namespace)::

    knee_state    (sensor_msgs/JointState)         -> gait_cycles   the knee joint, at the device's rate
    knee_load     (geometry_msgs/WrenchStamped)    -> gait_cycles   force.z, N, same stamps (``load``)
    knee_phase    (rlks_msgs/KneePhase)            -> gait_cycles   the controller's phase, same stamps
                                                                    (``phase``: a device that has it)
    gait_cycles -> gait_features (rlks_msgs/GaitFeatures)           one per completed cycle (latched)

A real knee (the Open Source Leg, for one) streams its joint state and load at its loop rate; the
tuner needs one set of features per gait cycle. This node computes them as the simulator does
(`rlks_ros.gait`): it pairs each joint state with the load and/or the phase of the same stamp
(`gait.stream.StampPairing`), takes the device's phase where it has one, else finds the phases with
the controller's own rules from the knee angle, its velocity and the load as a fraction of the
subject's weight (``weight_n``), cuts the stream at heel strikes and checks every cycle
(`gait.stream.CycleSegmenter`):

- a cycle whose samples cannot be trusted (missing beyond ``max_missing``, a gap, stamps out of
  order, non-finite values) is published with ``invalid`` true, the reason in ``invalid_reason``
  and zero features: the tuner holds the impedance and learns nothing from it;
- a cycle whose gait failed (a missing or repeated phase, a cycle outside ``cycle_min_s`` -
  ``cycle_max_s``) is published with ``fell`` true and the reason, as a device reports a failed
  cycle: the tuner's failure rule ends the trial.

``cycle`` counts the published cycles from 0; header.stamp is the stamp of the heel strike that
ended the cycle. This module imports neither pybullet nor torch (a test holds it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from geometry_msgs.msg import WrenchStamped
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rlks_msgs.msg import GaitFeatures, KneePhase
from sensor_msgs.msg import JointState

from rlks_ros.contract import FeatureSpec
from rlks_ros.gait.stream import CycleSegmenter, KneeSample, StampPairing, StreamCycle, StreamLimits
from rlks_ros.rosutil import (
    FEATURES,
    KNEE_LOAD,
    KNEE_PHASE,
    KNEE_STATE,
    KNEE_STREAM_QOS,
    LATCHED_QOS,
    ReleasingNode,
    declare_config,
    decode,
    frange,
    irange,
    param,
    spin_node,
    stamp_ns,
)

__all__ = ["GaitCycleConfig", "GaitCycles", "main"]


@dataclass(frozen=True)
class GaitCycleConfig:
    """Defaults of the gait-cycle node; each field is a read-only ROS parameter."""

    joint: str = field(default="knee", metadata=param(
        "name of the knee joint in knee_state's JointState (the message may carry other joints)"))
    weight_n: float = field(default=0.0, metadata=param(
        "the subject's weight, N: knee_load's force.z divided by it is the load the phase rules "
        "use (a fraction of body weight); must be > 0 with load", floating_point_range=frange(0.0, 1e5)))
    load: bool = field(default=True, metadata=param(
        "subscribe knee_load (the phase rules need it where the device publishes no phase)"))
    phase: bool = field(default=False, metadata=param(
        "subscribe knee_phase (rlks_msgs/KneePhase) and use the device's phase instead of the rules"))
    body_weight: float = field(default=math.nan, metadata=param(
        "normalised body weight reported in GaitFeatures.body_weight (NaN: unknown)"))
    rate_hz: float = field(default=500.0, metadata=param(
        "the stream's nominal sample rate, Hz (the phase rules' step)",
        floating_point_range=frange(50.0, 5000.0)))
    max_missing: float = field(default=0.05, metadata=param(
        "largest fraction of a cycle's samples that may be missing before it is invalid",
        floating_point_range=frange(0.0, 0.5)))
    max_gap_periods: float = field(default=2.5, metadata=param(
        "longest interval between two samples, in sample periods, before the cycle is invalid",
        floating_point_range=frange(1.01, 1000.0)))
    cycle_min_s: float = field(default=0.4, metadata=param(
        "shortest plausible gait cycle, s", floating_point_range=frange(0.05, 10.0)))
    cycle_max_s: float = field(default=1.8, metadata=param(
        "longest plausible gait cycle, s (a cycle still open then is a timeout)",
        floating_point_range=frange(0.1, 10.0)))
    pairing_window: int = field(default=8, metadata=param(
        "joint states that may wait for the load of their stamp", integer_range=irange(1, 1000)))
    autostart: bool = field(default=True, metadata=param(
        "rlks-gait-cycles configures and activates the lifecycle node at start-up"))

    def limits(self) -> StreamLimits:
        return StreamLimits(rate_hz=self.rate_hz, max_missing=self.max_missing,
                            max_gap_periods=self.max_gap_periods,
                            cycle_s=(self.cycle_min_s, self.cycle_max_s))


class GaitCycles(ReleasingNode):
    """The gait-cycle node (module docstring)."""

    def __init__(self, config: GaitCycleConfig | None = None, *, node_name: str = "gait_cycles",
                 **node_kwargs: Any) -> None:
        """The parameters are checked here (ValueError naming the parameter); the topics are made in
        `on_configure`."""
        super().__init__(node_name, **node_kwargs)
        self.cfg: GaitCycleConfig = declare_config(self, config or GaitCycleConfig())
        if not (self.cfg.load or self.cfg.phase):
            raise ValueError("parameters load and phase are both false: the node needs the load (for the "
                             "phase rules) or the device's phase")
        if self.cfg.load and not self.cfg.weight_n > 0:
            raise ValueError(f"parameter weight_n = {self.cfg.weight_n!r} is not allowed: the subject's "
                             "weight in N (> 0), the unit of knee_load's force.z")
        self.limits = self.cfg.limits()  # ValueError naming the limit
        self.spec = FeatureSpec()
        self._subs: list[Any] = []
        self._fresh()

    def _fresh(self) -> None:
        self.segmenter = CycleSegmenter(self.limits)
        self.pairing = StampPairing(self.cfg.pairing_window, load=self.cfg.load, phase=self.cfg.phase)
        self.published: list[StreamCycle] = []
        self.received = [0, 0, 0]
        """Joint-state, load and phase messages received."""
        self.undecodable = 0
        self.no_joint = 0

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._fresh()
        self._pub = self.create_lifecycle_publisher(GaitFeatures, FEATURES, LATCHED_QOS)
        self._subs = [self.create_subscription(JointState, KNEE_STATE, self._on_state, KNEE_STREAM_QOS,
                                               raw=True)]
        if self.cfg.load:
            self._subs.append(self.create_subscription(WrenchStamped, KNEE_LOAD, self._on_load,
                                                       KNEE_STREAM_QOS, raw=True))
        if self.cfg.phase:
            self._subs.append(self.create_subscription(KneePhase, KNEE_PHASE, self._on_phase,
                                                       KNEE_STREAM_QOS, raw=True))
        inputs = [t for t, on in ((KNEE_LOAD, self.cfg.load), (KNEE_PHASE, self.cfg.phase)) if on]
        self.get_logger().info(f"gait cycles from {KNEE_STATE} (joint '{self.cfg.joint}') and "
                               f"{' and '.join(inputs)} at {self.cfg.rate_hz:g} Hz"
                               + (f", weight {self.cfg.weight_n:g} N" if self.cfg.load else "")
                               + (": the device's phase" if self.cfg.phase else ": the phase rules"))
        return super().on_configure(state)

    def _release(self) -> None:
        for sub in self._subs:
            self.destroy_subscription(sub)
        if self._subs:
            self.destroy_lifecycle_publisher(self._pub)
        self._subs = []

    # -- inputs

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=5.0)

    def _on_state(self, data: bytes) -> None:
        self.received[0] += 1
        try:
            msg = decode(data, JointState, sized=False)
        except ValueError as exc:
            self.undecodable += 1
            self._warn(f"knee_state dropped: {exc}")
            return
        try:
            i = list(msg.name).index(self.cfg.joint)
            theta = float(msg.position[i])
            omega = float(msg.velocity[i]) if len(msg.velocity) > i else math.nan
        except (ValueError, IndexError):
            self.no_joint += 1
            self._warn(f"knee_state dropped: no position of joint '{self.cfg.joint}' "
                       f"(names {list(msg.name)})")
            return
        self._push(self.pairing.state(stamp_ns(msg.header.stamp), theta, omega))

    def _on_load(self, data: bytes) -> None:
        msg = self._decode(data, WrenchStamped, 1, KNEE_LOAD)
        if msg is not None:
            self._push(self.pairing.load(stamp_ns(msg.header.stamp), float(msg.wrench.force.z)))

    def _on_phase(self, data: bytes) -> None:
        msg = self._decode(data, KneePhase, 2, KNEE_PHASE)
        if msg is not None:
            self._push(self.pairing.phase(stamp_ns(msg.header.stamp), int(msg.phase)))

    def _decode(self, data: bytes, cls: type, index: int, topic: str) -> Any:
        """A partner topic's message, counted in ``received[index]`` (None: undecodable, logged)."""
        self.received[index] += 1
        try:
            return decode(data, cls)
        except ValueError as exc:
            self.undecodable += 1
            self._warn(f"{topic} dropped: {exc}")
            return None

    def _push(self, paired: list[KneeSample]) -> None:
        for s in paired:
            load = s.load / self.cfg.weight_n if self.cfg.load else s.load
            cycle = self.segmenter.push(KneeSample(s.stamp_ns, s.theta, s.omega, load, s.phase))
            if cycle is not None:
                self._publish(cycle)

    def _publish(self, c: StreamCycle) -> None:
        msg = GaitFeatures(cycle=c.index, body_weight=float(self.cfg.body_weight))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(c.end_ns, 1_000_000_000)
        errors = c.features - self.spec.targets if not c.invalid else c.features
        msg.peak_angle = [float(v) for v in c.features[:, 0]]
        msg.duration = [float(v) for v in c.features[:, 1]]
        msg.peak_angle_error = [float(v) for v in errors[:, 0]]
        msg.duration_error = [float(v) for v in errors[:, 1]]
        msg.fell, msg.failure_reason = bool(c.failure), c.failure
        msg.invalid, msg.invalid_reason = bool(c.invalid), c.invalid
        if c.invalid or c.failure:
            self._warn(f"cycle {c.index}: {c.invalid or c.failure}")
        self.published.append(c)
        self._pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    spin_node(lambda: GaitCycles(), args)


if __name__ == "__main__":
    main()
