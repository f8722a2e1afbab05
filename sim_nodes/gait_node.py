"""Gait sim node: the PyBullet knee-prosthesis walker as a ROS 2 plant, one gait cycle per command.

Topics (relative names; QoS in :mod:`rlks_ros.rosutil`):

- subscribes ``impedance_command`` (rlks_msgs/ImpedanceCommand): each command runs one gait
  cycle with the commanded impedance. A command whose ``cycle`` is not the last published
  cycle is still applied, and logged; an invalid one (wrong array length, non-finite, K or
  B < 0, undecodable) is refused and logged;
- publishes ``applied_impedance`` (ImpedanceCommand, latched: the impedance the cycle ran with,
  ``cycle`` = that cycle) and then ``gait_features`` (rlks_msgs/GaitFeatures, latched: peak
  angle, duration and their errors against ``FeatureSpec`` targets, fell + failure_reason,
  body weight, cycle counter from 0, header.stamp at the end of the cycle).

A lifecycle node: the plant, its topics and timers are made at configure and destroyed at cleanup;
it walks only while active, and deactivated it holds the next command until activated again.
``rlks-gait-sim`` configures and activates it at start-up unless ``autostart`` is false.
On activation it runs a first cycle at its initial impedance (``initial_impedance``, else the
prescribed impedance x (1 + U(-init_noise, init_noise)) drawn with ``seed``) and publishes it,
once the nodes it waits for are there (``wait_for_tuner``, ``wait_for_recorder``): the tuner's
commands and statuses are volatile, so a recorder that matched them late would miss the first
cycles. After ``wait_timeout`` it starts anyway and logs what is missing.
``fell`` is true when the walker failed (fall, buckle, timeout, missing phase, ...), as a device
reports what it detected; the failure bounds on the errors are the tuner's rule. The plant is
`sim_nodes.prosthesis.plant.GaitPlant` (the experiments run the same): a walker failure rebuilds
the walker before the next cycle, warmed up with the next commanded impedance, so it keeps walking.

Pacing: ``real_time_factor`` 0 runs a cycle as soon as its command arrives; r > 0 lets a cycle
start no earlier than (simulated duration of the previous cycle) / r after the previous one
started, so 1 means one cycle per simulated second. The wait is a one-shot timer: the executor
is never blocked (a cycle itself takes ~10-50 ms of CPU inside its callback).

Run alone: ``rlks-gait-sim --ros-args --params-file rlks_ros/params/gait_sim.yaml
-r __ns:=/subject1``.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, KneePhase
from sensor_msgs.msg import JointState

from rlks_ros.contract import BODY_WEIGHT_RANGE, prescribed_impedance, validate_impedance
from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    FEATURES,
    KNEE_LOAD,
    KNEE_PHASE,
    KNEE_STATE,
    KNEE_STREAM_QOS,
    LATCHED_QOS,
    STATUS,
    STREAM_QOS,
    ReleasingNode,
    declare_config,
    decode,
    fill_impedance,
    frange,
    impedance_from_msg,
    irange,
    param,
    spin_node,
)
from sim_nodes.prosthesis.plant import GaitPlant

__all__ = ["GaitSimConfig", "GaitSim", "initial_impedance", "main"]

_GATE_POLL_S = 0.05
"""How often the first cycle's wait looks at the graph, s."""
_STREAM_TICK_S = 0.005
"""How often the stream publishes its due samples, s."""
_STREAM_FAST = 1.0
"""The stream's real-time factor when the plant runs as fast as possible (real_time_factor 0). One
SingleThreadedExecutor took both topics of a 500 Hz stream without a loss at 5 and lost about half
at 10 (measured, the gait-cycle node alone); with a recorder on the same executor taking both topics
too, it lost samples at 4 now and then, and at 2 on a machine busy with other work (measured in
sessions): the stream goes out in real time, as a device's does."""
_GATE_SETTLE_S = 0.3
"""How long the awaited nodes must have been seen before the first cycle runs, s."""


@dataclass(frozen=True)
class GaitSimConfig:
    """Defaults of the gait sim node; each field is a read-only ROS parameter."""

    body_weight: float = field(default=0.10, metadata=param(
        "normalised body weight of the simulated subject (source subject 0.10)",
        floating_point_range=frange(*BODY_WEIGHT_RANGE)))
    seed: int = field(default=0, metadata=param(
        "seed of the initial-impedance noise and of the subject's strides",
        integer_range=irange(0, 2**31 - 1)))
    variability: float = field(default=0.0, metadata=param(
        "the subject's stride-to-stride variation: 0 none (the deterministic plant), 1 typical (peak "
        "angles vary by about 1 deg, durations by about 10 ms), 2 twice typical",
        floating_point_range=frange(0.0, 5.0)))
    real_time_factor: float = field(default=0.0, metadata=param(
        "0: a cycle as soon as its command arrives; r > 0: at most r simulated seconds per "
        "second (1 = one cycle per simulated second)", floating_point_range=frange(0.0, 100.0)))
    init_noise: float = field(default=0.1, metadata=param(
        "initial impedance = prescribed x (1 + U(-init_noise, init_noise)) (fraction)",
        floating_point_range=frange(0.0, 0.5)))
    initial_impedance: tuple[float, ...] = field(default=(), metadata=param(
        "initial impedance, 12 values phase-major [K, B, theta_e] x STF, STE, SWF, SWE; empty: "
        "prescribed with init_noise"))
    autostart: bool = field(default=True, metadata=param(
        "rlks-gait-sim configures and activates the lifecycle node at start-up, which runs the "
        "first cycle (false: a lifecycle manager, or the session, does)"))
    wait_for_tuner: bool = field(default=True, metadata=param(
        "run the first cycle only once a tuner is there (a node that subscribes gait_features and "
        "publishes impedance_command)"))
    wait_for_recorder: bool = field(default=False, metadata=param(
        "run the first cycle only once a recorder is there too (a node besides this one that "
        "subscribes impedance_command, and a subscriber of tuner_status), so the bag holds every "
        "cycle from cycle 0 (`rlks launch` sets it)"))
    wait_timeout: float = field(default=30.0, metadata=param(
        "longest wait for those nodes, s; then the first cycle runs anyway and the log says what "
        "is missing", floating_point_range=frange(0.0, 3600.0)))
    stream: bool = field(default=False, metadata=param(
        "publish each cycle's stream as a powered knee does: knee_state (sensor_msgs/JointState, joint "
        "'knee') and knee_load (geometry_msgs/WrenchStamped, force.z N), at stream_rate_hz, for the "
        "gait-cycle node; applied_impedance is then published once, for the first cycle"))
    stream_phase: bool = field(default=False, metadata=param(
        "with stream: publish the controller's phase per sample too, knee_phase (rlks_msgs/KneePhase), "
        "as a device that has it does"))
    features: bool = field(default=True, metadata=param(
        "publish each cycle's gait_features (false with stream: the gait-cycle node computes them)"))
    stream_rate_hz: float = field(default=500.0, metadata=param(
        "the stream's rate: the walker's 500 Hz divided by a whole number", floating_point_range=frange(
            50.0, 500.0)))
    stream_wait: float = field(default=1.0, metadata=param(
        "with stream: how long after a cycle the plant waits for a command before it walks on with the "
        "impedance it has, as a device does not stop (s)", floating_point_range=frange(0.0, 60.0)))
    max_cycles: int = field(default=0, metadata=param(
        "0: run until stopped; n > 0: after n gait cycles the node shuts its context down (1 s "
        "later, so the last command and status are still recorded) and the process ends with "
        "code 0; `rlks launch` then stops the other nodes", integer_range=irange(0, 10**9)))


def initial_impedance(cfg: GaitSimConfig, prescribed: np.ndarray | None = None) -> np.ndarray:
    """The impedance the plant starts with (seeded; see the module docstring)."""
    p = prescribed_impedance() if prescribed is None else np.asarray(prescribed, dtype=np.float64)
    if cfg.initial_impedance:
        arr = np.asarray(cfg.initial_impedance, dtype=np.float64)
        if arr.size != 12:
            raise ValueError(f"parameter initial_impedance has {arr.size} values: give 12 (or none)")
        return validate_impedance(arr.reshape(4, 3), "initial_impedance")
    rng = np.random.default_rng(cfg.seed)
    return validate_impedance(p * (1.0 + rng.uniform(-cfg.init_noise, cfg.init_noise, size=p.shape)),
                              "initial impedance")


class GaitSim(ReleasingNode):
    """The plant node (module docstring): a lifecycle node that walks only while active."""

    def __init__(self, config: GaitSimConfig | None = None, *, node_name: str = "gait_sim",
                 **node_kwargs: Any) -> None:
        """The parameters are checked here; the plant, the topics and the timers are made in
        `on_configure`."""
        super().__init__(node_name, **node_kwargs)
        self.cfg: GaitSimConfig = declare_config(self, config or GaitSimConfig())
        self.initial = initial_impedance(self.cfg)
        self.plant: GaitPlant | None = None
        self._limit: int | None = self.cfg.max_cycles or None
        self._fresh()

    def _fresh(self) -> None:
        self._impedance = self.initial.copy()
        self._cycle = -1  # last published cycle
        self._pending: tuple[np.ndarray, int] | None = None
        self._next_due = 0.0
        self._stopped = False
        self._gate: Any = None
        self._started = False
        self.cycles = 0
        self.falls = 0
        self.refused = 0
        self.cycle_cpu_s = 0.0
        self.walked_on: list[int] = []
        """The cycles run without a command (stream: none came within stream_wait)."""
        self._streaming: deque[Any] = deque()
        self._streamed = False  # the last cycle's stream is out: the wait for a command runs

    # -- lifecycle: made at configure, walking while active, gone at cleanup

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._fresh()
        self.plant = GaitPlant(self.cfg.body_weight, self.initial, variability=self.cfg.variability,
                               seed=self.cfg.seed)
        self._features_pub = self.create_lifecycle_publisher(GaitFeatures, FEATURES, LATCHED_QOS)
        self._applied_pub = self.create_lifecycle_publisher(ImpedanceCommand, APPLIED, LATCHED_QOS)
        self._stream_pubs: tuple[Any, Any] | None = None
        if self.cfg.stream:
            self._streamer = self.plant.streamer(self.cfg.stream_rate_hz, with_phase=self.cfg.stream_phase,
                                                 start_ns=self.get_clock().now().nanoseconds)
            self._weight_n = self.plant.weight_n
            self._stream_pubs = (self.create_lifecycle_publisher(JointState, KNEE_STATE, KNEE_STREAM_QOS),
                                 self.create_lifecycle_publisher(WrenchStamped, KNEE_LOAD, KNEE_STREAM_QOS),
                                 self.create_lifecycle_publisher(KneePhase, KNEE_PHASE, KNEE_STREAM_QOS)
                                 if self.cfg.stream_phase else None)
            self._stream_timer = self.create_timer(_STREAM_TICK_S, self._on_stream_tick, autostart=False)
        self._command_sub = self.create_subscription(ImpedanceCommand, COMMAND, self._on_command,
                                                     STREAM_QOS, raw=True)
        self._timer = self.create_timer(0.0, self._on_timer, autostart=False)
        self.get_logger().info(
            f"gait sim configured: body weight {self.cfg.body_weight}, variability "
            f"{self.cfg.variability:g}, real-time factor "
            f"{self.cfg.real_time_factor:g}, initial impedance "
            + ("given" if self.cfg.initial_impedance else
               f"prescribed x (1 +- {self.cfg.init_noise:g}), seed {self.cfg.seed}"))
        return super().on_configure(state)

    def _release(self) -> None:
        if self.plant is None:
            return  # not configured
        self.stop()
        if self._gate is not None:
            self.destroy_timer(self._gate)
            self._gate = None
        self.destroy_timer(self._timer)
        self.destroy_subscription(self._command_sub)
        self.destroy_lifecycle_publisher(self._features_pub)
        self.destroy_lifecycle_publisher(self._applied_pub)
        if self._stream_pubs is not None:
            self.destroy_timer(self._stream_timer)
            for pub in self._stream_pubs:
                if pub is not None:
                    self.destroy_lifecycle_publisher(pub)
            self._stream_pubs = None
        self.plant.close()
        self.plant = None

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)
        if self._started:
            self._stopped = False
            if self._pending is not None and self._gate is None:  # (a gated first cycle waits on)
                self._arm(0.0)
        else:
            self.start()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.stop()
        return super().on_deactivate(state)

    # -- control

    def start(self) -> None:
        """Run the first cycle (at the initial impedance) once the nodes it waits for are there."""
        if self._started:
            return
        self._started = True
        self._pending = (self.initial.copy(), -1)
        self._wait_since = time.monotonic()
        self._ready_since: float | None = None
        self._gate = self.create_timer(_GATE_POLL_S, self._check_gate)
        self._check_gate()

    def missing(self) -> list[str]:
        """What the first cycle still waits for (the ROS graph as this node sees it)."""
        def others(infos: Any) -> set[tuple[str, str]]:
            me = (self.get_namespace(), self.get_name())
            return {(i.node_namespace, i.node_name) for i in infos} - {me}

        c = self.cfg
        out = []
        readers = others(self.get_subscriptions_info_by_topic(self.resolve_topic_name(FEATURES)))
        if c.wait_for_tuner and not self.count_publishers(self.resolve_topic_name(COMMAND)):
            out.append(f"a tuner (no publisher of {COMMAND})")
        if c.stream and c.wait_for_tuner:  # the gait-cycle node (and the recorder) from the first sample on
            want = 1 + int(c.wait_for_recorder)
            have = len(others(self.get_subscriptions_info_by_topic(self.resolve_topic_name(KNEE_STATE))))
            if have < want:
                out.append(f"{want - have} more subscriber(s) of {KNEE_STATE} (a gait-cycle node"
                           + (", a recorder)" if c.wait_for_recorder else ")"))
        need = int(c.wait_for_tuner) + int(c.wait_for_recorder)
        if len(readers) < need:
            out.append(f"{need - len(readers)} more subscriber(s) of {FEATURES}")
        if c.wait_for_recorder:
            if not others(self.get_subscriptions_info_by_topic(self.resolve_topic_name(COMMAND))):
                out.append(f"a recorder (no other subscriber of {COMMAND})")
            if not self.count_subscribers(self.resolve_topic_name(STATUS)):
                out.append(f"a recorder (no subscriber of {STATUS})")
        return out

    def _check_gate(self) -> None:
        if self._gate is None:
            return
        now = time.monotonic()
        missing = self.missing()
        if missing:
            self._ready_since = None
            if now - self._wait_since < self.cfg.wait_timeout:
                return
            self.get_logger().warning(f"first cycle after {self.cfg.wait_timeout:g} s without: "
                                      + "; ".join(missing))
        else:
            # the graph shows them; let the other nodes match each other too (same discovery, a
            # few ms apart) before the first message
            self._ready_since = self._ready_since if self._ready_since is not None else now
            if now - self._ready_since < _GATE_SETTLE_S:
                return
        self.destroy_timer(self._gate)
        self._gate = None
        if self._stopped:
            return
        self._arm(0.0)

    def stop(self) -> None:
        """Ignore further commands (deactivated, or the session ends)."""
        self._stopped = True
        if self.plant is not None:
            self._timer.cancel()

    def limit_cycles(self, n: int | None) -> None:
        """Run at most ``n`` gait cycles in all (None: no limit); later commands are ignored."""
        self._limit = None if n is None else int(n)

    @property
    def spent(self) -> bool:
        """`limit_cycles` reached: no further cycle will be walked."""
        return self._limit is not None and self.cycles >= self._limit

    @property
    def cycle(self) -> int:
        """Last published cycle (-1 before the first)."""
        return self._cycle

    # -- commands

    def _on_command(self, data: bytes) -> None:  # kept while inactive, run on activation
        try:
            msg = decode(data, ImpedanceCommand)
            imp = validate_impedance(impedance_from_msg(msg), "impedance_command")
        except ValueError as exc:
            self.refused += 1
            self.get_logger().error(f"impedance_command refused: {exc}")
            return
        if int(msg.cycle) != self._cycle and not self.cfg.stream:  # a stream: the gait-cycle node counts
            self.get_logger().warning(
                f"impedance_command answers cycle {msg.cycle}, the last published cycle is "
                f"{self._cycle}: applied anyway")
        if self._pending is not None:
            self.get_logger().warning(
                f"impedance_command for cycle {msg.cycle} replaces the one for cycle "
                f"{self._pending[1]} that had not run yet")
        self._pending = (imp, int(msg.cycle))
        self._arm(self._next_due - time.monotonic())

    def _arm(self, delay: float) -> None:
        if self.cfg.real_time_factor <= 0 or delay <= 0:
            if self._started and self._cycle >= 0:
                if self._streaming:
                    return  # the cycle's stream is still going out: it runs when that is done
                self._timer.cancel()  # (a wait for a command, with stream)
                self._run_pending()  # as fast as possible: run in this callback
                return
            delay = 0.0
        self._timer.cancel()
        self._timer.timer_period_ns = int(max(delay, 0.0) * 1e9)
        self._timer.reset()

    def _on_timer(self) -> None:
        self._timer.cancel()
        if self._pending is None and self._streamed and not self._stopped:
            # no command came within stream_wait: a device walks on with the impedance it has
            self._pending = (self._impedance.copy(), self._cycle)
            self.walked_on.append(self._cycle + 1)
            self.get_logger().info(f"cycle {self._cycle + 1}: no command within stream_wait "
                                   f"({self.cfg.stream_wait:g} s): walking on with the impedance it has")
        self._run_pending()

    # -- the stream (parameter stream)

    def _send_stream(self, samples: list[Any]) -> None:
        """Publish a cycle's samples spread over its duration / real_time_factor (as fast as possible:
        `_STREAM_FAST` x real time); then the wait for a command starts."""
        self._streamed = False
        self._streaming = deque(samples)
        if samples:
            self._stream_t0, self._stream_s0 = time.monotonic(), samples[0].stamp_ns
        self._on_stream_tick()
        if self._streaming:
            self._stream_timer.reset()

    def _on_stream_tick(self) -> None:
        # as fast as possible, the stream still goes out paced: a whole cycle published in one
        # callback overruns the queues of a subscriber on the same executor
        rtf = self.cfg.real_time_factor if self.cfg.real_time_factor > 0 else _STREAM_FAST
        due = self._stream_s0 + int((time.monotonic() - self._stream_t0) * rtf * 1e9)
        state_pub, load_pub, phase_pub = self._stream_pubs
        while self._streaming and self._streaming[0].stamp_ns <= due:
            s = self._streaming.popleft()
            sec, nsec = divmod(int(s.stamp_ns), 1_000_000_000)
            js = JointState(name=["knee"], position=[float(s.theta)], velocity=[float(s.omega)])
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            w = WrenchStamped()
            w.header.stamp.sec, w.header.stamp.nanosec = sec, nsec
            w.wrench.force.z = float(s.load * self._weight_n)
            state_pub.publish(js)
            load_pub.publish(w)
            if phase_pub is not None:
                ph = KneePhase(phase=int(s.phase))
                ph.header.stamp = js.header.stamp
                phase_pub.publish(ph)
        if self._streaming:
            return
        self._stream_timer.cancel()
        self._streamed = True
        if self._pending is not None:  # a command came while the stream went out
            self._arm(self._next_due - time.monotonic())
        elif not self._stopped:
            self._timer.cancel()
            self._timer.timer_period_ns = int(max(self.cfg.stream_wait, 1e-3) * 1e9)
            self._timer.reset()

    # -- one gait cycle

    def _run_pending(self) -> None:
        if self._pending is None or self._stopped:
            return
        if self._limit is not None and self.cycles >= self._limit:
            self._pending = None
            return
        imp, _answered = self._pending
        self._pending = None
        t0 = time.monotonic()
        res = self.plant.run(imp)
        self.cycle_cpu_s += res.cpu_s
        if res.fell:
            self.falls += 1
        features, errors, fell, reason = res.features, res.errors, res.fell, res.reason
        self._impedance = imp
        self._cycle += 1
        self.cycles += 1
        stamp = self.get_clock().now().to_msg()
        applied = ImpedanceCommand()
        applied.header.stamp = stamp
        applied.cycle = self._cycle
        fill_impedance(applied, imp)
        msg = GaitFeatures()
        msg.header.stamp = stamp
        msg.cycle = self._cycle
        msg.peak_angle = [float(v) for v in features[:, 0]]
        msg.duration = [float(v) for v in features[:, 1]]
        msg.peak_angle_error = [float(v) for v in errors[:, 0]]
        msg.duration_error = [float(v) for v in errors[:, 1]]
        msg.fell = fell
        msg.failure_reason = reason if fell else ""
        msg.body_weight = float(self.cfg.body_weight)
        if not self.cfg.stream or self._cycle == 0:
            self._applied_pub.publish(applied)
        if self.cfg.features:
            self._features_pub.publish(msg)
        if self.cfg.stream:
            last = self.plant.last_result
            self._send_stream(self._streamer.cycle(last) if last is not None else [])
        if res.fell:
            self.get_logger().info(f"cycle {self._cycle}: walker failed ({reason}); it restarts")
        rtf = self.cfg.real_time_factor
        self._next_due = t0 + (res.duration_s if res.duration_s > 0 else 1.0) / rtf if rtf > 0 else 0.0
        if self.cfg.max_cycles and self.cycles == self.cfg.max_cycles:
            self.get_logger().info(f"{self.cycles} gait cycles run (max_cycles): shutting down in 1 s")
            self.create_timer(1.0, self.context.try_shutdown)

    def destroy_node(self) -> None:
        self._release()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """``rlks-gait-sim [--ros-args --params-file rlks_ros/params/gait_sim.yaml -r __ns:=/subject1]``"""
    spin_node(GaitSim, args)


if __name__ == "__main__":
    main()
