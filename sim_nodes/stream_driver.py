"""An example stream driver: the smallest program that tunes a knee that streams its joint state.

It stands in for the code on a powered knee that publishes its sensors, as the Open Source Leg
does, and leaves gait segmentation and features to the gait-cycle node (`rlks-gait-cycles`). It uses
plain rclpy with the default QoS (reliable, volatile, depth 10) and the contract module for names
(`rlks_ros.contract`: no PyBullet, no rlks_ros.nodes). It:

1. publishes ``applied_impedance`` once (cycle 0: the impedance it starts with), so the tuner knows
   the device's impedance before its first command;
2. streams ``knee_state`` (sensor_msgs/JointState, joint ``knee``: flexion rad, flexion rate rad/s)
   and ``knee_load`` (geometry_msgs/WrenchStamped, force.z N, the same stamp) at ``--rate`` Hz;
3. applies the latest ``impedance_command`` from the next gait cycle on, and walks on with the
   impedance it has when none came, as a device does.

The "knee" is a toy: each cycle's knee-angle curve is a chain of cosine segments (loading flexion,
stance extension, swing flexion, swing extension, the foot loaded through stance) whose peaks and
phase lengths move with the impedance's relative offset from an ideal set (about 10 % off the
prescribed one), plus noise. A real driver reads its sensors instead.

    python -m sim_nodes.stream_driver --cycles 20 [--speed 2] [--ros-args -r __ns:=/subject1]
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rlks_msgs.msg import ImpedanceCommand
from sensor_msgs.msg import JointState

from rlks_ros.contract import APPLIED, COMMAND, KNEE_LOAD, KNEE_STATE, FeatureSpec, prescribed_impedance

__all__ = ["StreamDriver", "knee_cycle", "main"]

WEIGHT_N = 700.0
"""The toy subject's weight, N (the gait-cycle node's ``weight_n``)."""


def knee_cycle(features: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One toy gait cycle from heel strike: (knee flexion rad, its rate rad/s, load as a fraction
    of body weight) at ``rate_hz``, for wanted (4, 2) [peak rad, duration s] per phase. The knee
    rises to the STF peak, falls to the STE minimum and rises past it (the foot unloads there),
    rises to the SWF peak, falls to the SWE minimum and holds it until the next heel strike."""
    (p1, d1), (p2, d2), (p3, d3), (p4, d4) = features
    # the phase rules end STE 3 deg past its minimum: the minimum comes so much earlier that the
    # rise toward the swing peak crosses it at d1 + d2
    frac = min(0.9, math.radians(3.0) / max(p3 - p2, 1e-3))
    s = math.acos(1.0 - 2.0 * frac) / math.pi
    early = s * d3 / (1.0 - s)
    knots = [(0.0, p4), (d1, p1), (d1 + d2 - early, p2), (d1 + d2 + d3, p3), (d1 + d2 + d3 + 0.8 * d4, p4),
             (d1 + d2 + d3 + d4, p4)]
    n = max(2, round(knots[-1][0] * rate_hz))
    t = np.arange(n) / rate_hz
    theta = np.empty(n)
    omega = np.empty(n)
    for (ta, a), (tb, b) in zip(knots[:-1], knots[1:], strict=True):
        m = (t >= ta) & (t < tb)
        s = (t[m] - ta) / (tb - ta)
        theta[m] = a + (b - a) * 0.5 * (1.0 - np.cos(math.pi * s))
        omega[m] = (b - a) * 0.5 * math.pi * np.sin(math.pi * s) / (tb - ta)
    load = np.where(t < d1 + d2, 1.0, 0.0)
    return theta, omega, load


class StreamDriver(Node):
    """Streams a toy knee (module docstring) and applies the tuner's commands."""

    def __init__(self, cycles: int, rate_hz: float = 500.0, speed: float = 1.0, seed: int = 0) -> None:
        super().__init__("stream_driver")
        self.spec = FeatureSpec()
        self.impedance = prescribed_impedance()
        rng = np.random.default_rng(seed)
        self.ideal = self.impedance * (1.0 + 0.1 * rng.choice([-1.0, 1.0], size=self.impedance.shape))
        self.gain = 0.3 * self.spec.tolerances[:, :, None] * rng.uniform(5.0, 10.0, size=(4, 2, 3))
        self.rng, self.cycles, self.rate = rng, cycles, float(rate_hz)
        self.cycle, self.commands, self.sent = 0, 0, 0
        self.state_pub = self.create_publisher(JointState, KNEE_STATE, 10)
        self.load_pub = self.create_publisher(WrenchStamped, KNEE_LOAD, 10)
        self.applied_pub = self.create_publisher(ImpedanceCommand, APPLIED, 10)
        self.create_subscription(ImpedanceCommand, COMMAND, self.on_command, 10)
        self._pending: np.ndarray | None = None
        self._samples: list[tuple[float, float, float]] = []
        self._t0_ns = self.get_clock().now().nanoseconds
        self._k = 0  # samples streamed
        self._started = False
        self.tick = 0.01
        self._per_tick = max(1, round(self.rate * self.tick * speed))
        self.timer = self.create_timer(self.tick, self.step)

    def on_command(self, msg: ImpedanceCommand) -> None:
        cmd = np.stack([msg.stiffness, msg.damping, msg.equilibrium_angle], axis=1)
        if cmd.shape == (4, 3) and np.all(np.isfinite(cmd)):
            self._pending = cmd  # from the next gait cycle on
            self.commands += 1

    def _next_cycle(self) -> None:
        if self._pending is not None:
            self.impedance, self._pending = self._pending, None
        offset = (self.impedance - self.ideal) / np.abs(self.ideal)
        noise = self.rng.normal(0.0, 0.2, (4, 2)) * self.spec.tolerances
        err = np.einsum("pfj,pj->pf", self.gain, offset) + noise
        theta, omega, load = knee_cycle(self.spec.targets + err, self.rate)
        self._samples = list(zip(theta.tolist(), omega.tolist(), load.tolist(), strict=True))
        self.cycle += 1

    def step(self) -> None:
        if not self._started:
            if self.state_pub.get_subscription_count() == 0 or self.applied_pub.get_subscription_count() == 0:
                return  # nobody listens yet (volatile publishers)
            applied = ImpedanceCommand(cycle=0, stiffness=self.impedance[:, 0].tolist(),
                                       damping=self.impedance[:, 1].tolist(),
                                       equilibrium_angle=self.impedance[:, 2].tolist())
            self.applied_pub.publish(applied)
            self._started = True
        for _ in range(self._per_tick):
            if not self._samples:
                if self.cycle >= self.cycles:
                    raise SystemExit(0)
                self._next_cycle()
            theta, omega, load = self._samples.pop(0)
            sec, nsec = divmod(self._t0_ns + round(self._k * 1e9 / self.rate), 1_000_000_000)
            js = JointState(name=["knee"], position=[theta], velocity=[omega])
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            w = WrenchStamped()
            w.header.stamp = js.header.stamp
            w.wrench.force.z = load * WEIGHT_N
            self.state_pub.publish(js)
            self.load_pub.publish(w)
            self._k += 1
            self.sent += 1


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv if argv is None else argv
    ros_args = rclpy.utilities.remove_ros_args(argv)
    ap = argparse.ArgumentParser(prog="stream_driver", description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20)
    ap.add_argument("--rate", type=float, default=500.0, help="samples per second of the stream (500)")
    ap.add_argument("--speed", type=float, default=1.0, help="times real time (1)")
    args = ap.parse_args(ros_args[1:])
    rclpy.init(args=argv)
    node = StreamDriver(args.cycles, args.rate, args.speed)
    code = 0
    try:
        rclpy.spin(node)
    except SystemExit as stop:
        code = int(stop.code or 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    print(f"stream driver: {node.cycle} cycles streamed ({node.sent} samples), {node.commands} commands "
          "applied", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(code)


if __name__ == "__main__":
    main()
