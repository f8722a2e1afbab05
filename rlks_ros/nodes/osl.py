"""Open Source Leg adapter: the knee's finite-state impedance controller on opensourceleg's actuator API.

Graph (names relative to the node's namespace)::

    impedance_command (rlks_msgs/ImpedanceCommand)  -> osl   the tuner's command, from the next cycle on
    osl -> applied_impedance (ImpedanceCommand, latched)      the impedance it starts with (cycle 0), once
    osl -> knee_state (sensor_msgs/JointState)                joint ``joint``, at the loop rate
    osl -> knee_load  (geometry_msgs/WrenchStamped)           the foot's load, same stamp
    osl -> knee_phase (rlks_msgs/KneePhase)                   its controller's phase, same stamp

The knee is a Dephy actuator (`opensourceleg.actuators.dephy.DephyActuator`) with the Dephy load
cell amplifier (`opensourceleg.sensors.loadcell.DephyLoadcellAmplifier`), as on the Open Source
Leg. A loop of the library's `SoftRealtimeLoop` at ``rate_hz`` reads both, runs the phase machine and
publishes the stream the gait-cycle node (`rlks-gait-cycles`) takes:

- knee_state: position = the actuator's output position, rad (zero at the straight knee once homed,
  flexion positive, as in the library's examples), velocity rad/s, effort = its output torque, N m;
- knee_load: ``force.z`` = ``load_sign`` x the load cell's Fz, N, positive when loaded (the OSL's
  load cell reads a negative Fz under load: ``load_sign`` -1);
- knee_phase: the phase the controller runs (the gait-cycle node's parameter ``phase`` takes it).

The phases are states of the library's `StateMachine` (STF, STE, SWF, SWE; it starts in SWE), and
its transitions' criteria are the project's phase rules (`rlks_ros.gait.phases.PhaseMachine`:
load as a fraction of ``weight_n`` and knee angle/velocity thresholds with hysteresis and minimum
phase times, counted in loop periods), so the device switches as the simulated knee does and as
the gait-cycle node detects. Entering a phase sets the actuator to the impedance control mode,
``set_output_impedance(k, b)`` and ``set_output_position(theta_e)`` with that phase's K, B and
theta_e.

A command passes the safety envelope (`rlks_ros.tuning.safety.SafetyEnvelope.apply`, around the
prescribed impedance, against the last command accepted): one that does not decode, has a wrong
array length or a non-finite value is dropped and logged; one out of the bounds or past the rate
limit is brought inside them (logged). Only the envelope's output reaches the actuator, from the
next heel strike on (the next gait cycle), and each phase's values are checked against the bounds
once more before the actuator calls.

A lifecycle node: the actuator and the load cell are made at configure; activation starts them
(with ``calibrate``: the library's homing of the knee and zeroing of the load cell, each waiting for
Enter on the console, at the first activation) and the controller; deactivation stops them (the
motor off). The loop runs in the main thread (the library's loop handles SIGINT and SIGTERM there),
the executor in another. opensourceleg is an optional extra (README "The Open Source Leg"),
imported when the node is made; ``offline`` runs the library's offline actuator and load cell (no
hardware). This module imports neither pybullet nor torch.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from functools import partial
from types import SimpleNamespace
from typing import Any

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.logging import get_logging_directory
from rlks_msgs.msg import ImpedanceCommand, KneePhase
from sensor_msgs.msg import JointState

from rlks_ros.contract import Phase, prescribed_impedance, validate_impedance
from rlks_ros.gait.phases import TRANSITIONS, PhaseMachine, PhaseMachineConfig
from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    KNEE_LOAD,
    KNEE_PHASE,
    KNEE_STATE,
    KNEE_STREAM_QOS,
    LATCHED_QOS,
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
from rlks_ros.tuning.safety import SafetyEnvelope, SafetyLimits

__all__ = ["OslConfig", "OslKnee", "OSL_INSTALL", "main"]

OSL_INSTALL = ("the Open Source Leg adapter needs opensourceleg 3.5.0, an optional extra: "
               "pip install -e '.[osl]' && pip install --no-deps opensourceleg==3.5.0 flexsea==12.2.3 "
               "(make test installs them; README 'The Open Source Leg')")
"""What the node says when opensourceleg cannot be imported."""

EVENTS = {(Phase.SWE, Phase.STF): "heel_strike", (Phase.SWF, Phase.STF): "early_heel_strike",
          (Phase.STF, Phase.STE): "stance_extension", (Phase.STE, Phase.SWF): "pre_swing",
          (Phase.SWF, Phase.SWE): "swing_extension"}
"""The library's event of each transition of the phase rules (`rlks_ros.gait.phases.TRANSITIONS`)."""


def _library() -> SimpleNamespace:
    """The parts of opensourceleg the node uses; ImportError naming the extra when it is missing."""
    try:
        from opensourceleg.actuators.base import CONTROL_MODES
        from opensourceleg.actuators.dephy import DephyActuator
        from opensourceleg.control.fsm import State, StateMachine
        from opensourceleg.logging.logger import Logger, LogLevel
        from opensourceleg.sensors.loadcell import DephyLoadcellAmplifier
        from opensourceleg.utilities import SoftRealtimeLoop
    except ImportError as exc:
        raise ImportError(f"{OSL_INSTALL}; import failed: {exc}") from exc
    return SimpleNamespace(CONTROL_MODES=CONTROL_MODES, DephyActuator=DephyActuator, State=State,
                           StateMachine=StateMachine, Logger=Logger, LogLevel=LogLevel,
                           DephyLoadcellAmplifier=DephyLoadcellAmplifier, SoftRealtimeLoop=SoftRealtimeLoop)


@dataclass(frozen=True)
class OslConfig:
    """Defaults of the Open Source Leg adapter; each field is a read-only ROS parameter."""

    joint: str = field(default="knee", metadata=param("name of the knee joint in knee_state's JointState"))
    port: str = field(default="/dev/ttyACM0", metadata=param("serial port of the knee's Dephy actuator"))
    firmware_version: str = field(default="7.2.0", metadata=param("the actuator's firmware version"))
    gear_ratio: float = field(default=9.0 * 83.0 / 18.0, metadata=param(
        "the knee's gear ratio, actuator to joint (the OSL knee: 9 x 83/18 = 41.5)",
        floating_point_range=frange(1.0, 1000.0)))
    rate_hz: int = field(default=500, metadata=param(
        "the loop's rate and the actuator's streaming frequency, Hz (the gait-cycle node's rate_hz)",
        integer_range=irange(50, 1000)))
    offline: bool = field(default=False, metadata=param(
        "the library's offline actuator and load cell: no hardware, the calls do nothing"))
    weight_n: float = field(default=0.0, metadata=param(
        "the subject's weight, N: the load over it is the fraction of body weight the phase rules use; "
        "must be > 0", floating_point_range=frange(0.0, 1e5)))
    load_sign: float = field(default=-1.0, metadata=param(
        "knee_load's force.z = load_sign x the load cell's Fz (positive when loaded): -1 (the OSL's load "
        "cell reads a negative Fz under load) or 1", floating_point_range=frange(-1.0, 1.0)))
    loadcell_matrix: tuple[float, ...] = field(default=(), metadata=param(
        "the load cell's 6 x 6 calibration matrix, 36 values row by row (its calibration sheet); "
        "required unless offline"))
    loadcell_bus: int = field(default=1, metadata=param(
        "I2C bus of the load cell amplifier", integer_range=irange(0, 255)))
    loadcell_address: int = field(default=0x66, metadata=param(
        "I2C address of the load cell amplifier (0x66 = 102)", integer_range=irange(0, 127)))
    calibrate: bool = field(default=True, metadata=param(
        "at the first activation, home the knee and zero the load cell with the library's routines "
        "(each waits for Enter on the console; the leg unloaded); false: the knee's zero is the "
        "actuator's own"))
    safety_band: float = field(default=0.5, metadata=param(
        "safety bounds: prescribed +- this fraction of |prescribed| per parameter (K, B >= 0)",
        floating_point_range=frange(0.0, 1.0)))
    max_step: float = field(default=0.1, metadata=param(
        "largest change of a parameter per command, fraction of |prescribed|",
        floating_point_range=frange(0.001, 1.0)))
    prescribed_impedance: tuple[float, ...] = field(default=(), metadata=param(
        "prescribed impedance, 12 values phase-major [K, B, theta_e] x STF, STE, SWF, SWE: the impedance "
        "the knee starts with and the centre of the safety envelope; empty: the shipped calibration"))
    log_dir: str = field(default="", metadata=param(
        "directory of the library's own log file (opensourceleg writes one per process); empty: the "
        "ROS log directory"))
    autostart: bool = field(default=True, metadata=param(
        "rlks-osl configures and activates the lifecycle node at start-up"))

    def prescribed(self) -> np.ndarray:
        """(4, 3) the prescribed impedance; ValueError naming the parameter."""
        if not self.prescribed_impedance:
            return prescribed_impedance()
        if len(self.prescribed_impedance) != 12:
            raise ValueError(f"parameter prescribed_impedance has {len(self.prescribed_impedance)} values: "
                             "give 12 (phase-major [K, B, theta_e] x STF, STE, SWF, SWE) or none")
        return validate_impedance(np.reshape(self.prescribed_impedance, (4, 3)),
                                  name="parameter prescribed_impedance")

    def check(self) -> None:
        """ValueError naming the parameter, its value and what is allowed."""
        if not self.weight_n > 0:
            raise ValueError(f"parameter weight_n = {self.weight_n!r} is not allowed: the subject's weight "
                             "in N (> 0), the phase rules' unit of load")
        if self.load_sign not in (-1.0, 1.0):
            raise ValueError(f"parameter load_sign = {self.load_sign!r} is not allowed: -1 or 1")
        if len(self.loadcell_matrix) not in ((0, 36) if self.offline else (36,)):
            raise ValueError(f"parameter loadcell_matrix has {len(self.loadcell_matrix)} values: give the 36 "
                             "of the load cell's 6 x 6 calibration matrix" + ("" if self.offline else
                                                                              " (required unless offline)"))
        if not all(math.isfinite(v) for v in self.loadcell_matrix):
            raise ValueError("parameter loadcell_matrix has non-finite values")
        self.prescribed()


class OslKnee(ReleasingNode):
    """The Open Source Leg adapter (module docstring)."""

    def __init__(self, config: OslConfig | None = None, *, node_name: str = "osl",
                 **node_kwargs: Any) -> None:
        """The parameters are checked here (ValueError naming the parameter) and opensourceleg is
        imported (ImportError naming the extra); the hardware is made in `on_configure`."""
        super().__init__(node_name, **node_kwargs)
        self.cfg: OslConfig = declare_config(self, config or OslConfig())
        self.cfg.check()
        self.osl = _library()
        self.prescribed = self.cfg.prescribed()
        self.envelope = SafetyEnvelope(self.prescribed, SafetyLimits(self.cfg.safety_band, self.cfg.max_step))
        self.rules = PhaseMachine(PhaseMachineConfig(), 1.0 / self.cfg.rate_hz)
        self.actuator: Any = None
        self.loadcell: Any = None
        self.fsm: Any = None
        self._lock = threading.RLock()
        """Held by the loop's step, a command's adoption and the lifecycle transitions."""
        self._topics: list[Any] = []
        self._homed = False
        self._announced = False
        self.current = self.prescribed.copy()
        """(4, 3) the impedance the knee runs this gait cycle."""
        self.latest = self.prescribed.copy()
        """(4, 3) the last command the envelope let through (the rate limit's reference)."""
        self._pending: np.ndarray | None = None
        self.accepted = 0
        self.rejected = 0
        self.steps = 0

    # -- lifecycle

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        cfg, osl = self.cfg, self.osl
        # the library's one logger: its file in log_dir, not in the working directory; its debug lines
        # (one per offline call and per loop period without a transition) not even made
        osl.Logger(log_path=cfg.log_dir or get_logging_directory(), file_level=osl.LogLevel.INFO,
                   stream_level=osl.LogLevel.WARNING).setLevel(logging.INFO)
        self.actuator = osl.DephyActuator(tag=cfg.joint, firmware_version=cfg.firmware_version,
                                          port=cfg.port, gear_ratio=cfg.gear_ratio, frequency=cfg.rate_hz,
                                          offline=cfg.offline)
        matrix = np.reshape(cfg.loadcell_matrix, (6, 6)) if cfg.loadcell_matrix else np.eye(6)
        self.loadcell = osl.DephyLoadcellAmplifier(calibration_matrix=matrix, bus=cfg.loadcell_bus,
                                                   i2c_address=cfg.loadcell_address, offline=cfg.offline)
        self._state_pub = self.create_lifecycle_publisher(JointState, KNEE_STATE, KNEE_STREAM_QOS)
        self._load_pub = self.create_lifecycle_publisher(WrenchStamped, KNEE_LOAD, KNEE_STREAM_QOS)
        self._phase_pub = self.create_lifecycle_publisher(KneePhase, KNEE_PHASE, KNEE_STREAM_QOS)
        self._applied_pub = self.create_lifecycle_publisher(ImpedanceCommand, APPLIED, LATCHED_QOS)
        self._command_sub = self.create_subscription(ImpedanceCommand, COMMAND, self._on_command, STREAM_QOS,
                                                     raw=True)
        self._topics = [self._state_pub, self._load_pub, self._phase_pub, self._applied_pub]
        self.get_logger().info(
            f"Open Source Leg knee on {'the offline actuator' if cfg.offline else cfg.port} at "
            f"{cfg.rate_hz} Hz, gear ratio {cfg.gear_ratio:g}, weight {cfg.weight_n:g} N; safety "
            f"+-{cfg.safety_band:.0%} / {cfg.max_step:.0%} per command")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._lock:
            self.actuator.start()
            self.loadcell.start()
            if self.cfg.calibrate and not self._homed:
                self.actuator.home()
                self.loadcell.calibrate()
            self._homed = True
            self.actuator.update()
            self.loadcell.update()
            self.rules.reset(Phase.SWE)
            self.fsm = self._build_fsm()
            result = super().on_activate(state)
            self.fsm.start()  # enters SWE: the actuator's impedance mode with SWE's impedance
            if not self._announced:
                self._applied_pub.publish(fill_impedance(ImpedanceCommand(cycle=0), self.current))
                self._announced = True
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.stop()
        return super().on_deactivate(state)

    def stop(self) -> None:
        """The controller off and the motor stopped (the library's stop: idle, port closed); the loop's
        steps do nothing until the next activation."""
        with self._lock:
            if self.fsm is not None:
                self.fsm = None
                self.actuator.stop()
                self.loadcell.stop()

    def destroy_node(self) -> None:
        """The controller stopped (the motor off), then the node destroyed."""
        self.stop()
        super().destroy_node()

    def _release(self) -> None:
        with self._lock:
            self.stop()
            for pub in self._topics:
                self.destroy_lifecycle_publisher(pub)
            if self._topics:
                self.destroy_subscription(self._command_sub)
            self._topics = []
            self.actuator = self.loadcell = None

    # -- the controller

    def _build_fsm(self) -> Any:
        """The library's state machine of the four phases, its criteria the phase rules'. The minimum
        phase times are the rules' (in loop periods, and a heel strike may end SWF early), not the
        library's ``minimum_time_in_state`` (wall-clock)."""
        states = {p: self.osl.State(name=p.name, entry_callbacks=[lambda p=p, **_: self._enter(p)])
                  for p in Phase}
        fsm = self.osl.StateMachine(states=list(states.values()), initial_state_name=Phase.SWE.name)
        for src, targets in TRANSITIONS.items():
            for to in targets:  # in the rules' order: the library tries the first added first
                fsm.add_transition(source=states[src], destination=states[to], event_name=EVENTS[src, to],
                                   criteria=partial(self.rules.may_switch, to))
        return fsm

    def _enter(self, phase: Phase) -> None:
        """A phase's entry: the rules switch, a heel strike takes the pending command, and the
        actuator gets the phase's impedance."""
        if phase != self.rules.phase:
            self.rules.switch(phase)
        if phase == Phase.STF and self._pending is not None:
            self.current, self._pending = self._pending, None
        row = self.current[phase]
        if not np.all((row >= self.envelope.lower[phase]) & (row <= self.envelope.upper[phase])):
            self.get_logger().error(f"{phase.name} impedance {row.tolist()} outside the safety bounds: not "
                                    "sent, the actuator keeps its last one")
            return
        k, b, theta_e = (float(v) for v in row)
        self.actuator.set_control_mode(self.osl.CONTROL_MODES.IMPEDANCE)
        self.actuator.set_output_impedance(k=k, b=b)
        self.actuator.set_output_position(value=theta_e)

    def _on_command(self, data: bytes) -> None:
        try:
            msg = decode(data, ImpedanceCommand)
            proposed = impedance_from_msg(msg)
        except ValueError as exc:
            self.rejected += 1
            self._warn(f"impedance_command dropped: {exc}")
            return
        with self._lock:
            result = self.envelope.apply(self.latest, proposed)
            if not result.ok:
                self.rejected += 1
                self._warn(f"impedance_command for cycle {msg.cycle} dropped: {result.reason}")
                return
            self.latest = self._pending = result.command
            self.accepted += 1
        if result.reason:
            self._warn(f"impedance_command for cycle {msg.cycle}: {result.reason}")

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=5.0)

    # -- the loop

    def step(self, stamp_ns: int | None = None) -> bool:
        """One loop period: read the knee and the load cell, run the phase machine, publish the
        sample (stamped ``stamp_ns``, default now). False (nothing done) unless active."""
        with self._lock:
            if self.fsm is None:
                return False
            self.actuator.update()
            self.loadcell.update()
            theta = float(self.actuator.output_position)
            omega = float(self.actuator.output_velocity)
            effort = float(self.actuator.output_torque)
            load_n = self.cfg.load_sign * float(self.loadcell.fz)
            if math.isfinite(theta) and math.isfinite(omega) and math.isfinite(load_n):
                self.rules.observe(theta, omega, load_n / self.cfg.weight_n)
                self.fsm.update()
            # else: the phase holds (a non-finite load would stay in the rules' filter); the gait-cycle
            # node marks the cycle invalid
            js = JointState(name=[self.cfg.joint], position=[theta], velocity=[omega], effort=[effort])
            ns = self.get_clock().now().nanoseconds if stamp_ns is None else int(stamp_ns)
            js.header.stamp.sec, js.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            load = WrenchStamped()
            load.header.stamp = js.header.stamp
            load.wrench.force.z = load_n
            phase = KneePhase(phase=int(self.rules.phase))
            phase.header.stamp = js.header.stamp
            self._state_pub.publish(js)
            self._load_pub.publish(load)
            self._phase_pub.publish(phase)
            self.steps += 1
        return True

    def run(self, seconds: float | None = None) -> int:
        """The library's `SoftRealtimeLoop` at ``rate_hz`` calling `step`, in the calling (main)
        thread, until a signal (SIGINT, SIGTERM, SIGHUP: the loop's own handlers, restored after),
        the context's shutdown or ``seconds``; returns the periods run."""
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        loop = self.osl.SoftRealtimeLoop(dt=1.0 / self.cfg.rate_hz, report=False)
        end = math.inf if seconds is None else time.monotonic() + seconds
        n = 0
        try:
            for _t in loop:
                if not self.context.ok() or time.monotonic() >= end:
                    break
                self.step()
                n += 1
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
        return n


def main(args: list[str] | None = None) -> None:
    """rlks-osl: the node, its executor in a thread, the loop in the main thread; when the loop ends
    (a signal, the context's shutdown) the node is destroyed, which stops the controller (the motor
    off)."""
    spin_node(lambda: OslKnee(), args, main_loop=lambda node: node.run())


if __name__ == "__main__":
    main()
