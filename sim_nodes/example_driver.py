"""An example device driver: the smallest program that tunes through the tuner node.

It stands in for the code on a real prosthesis. It uses plain rclpy the way most drivers do
(publishers with the default QoS: reliable, volatile, depth 10) and the contract module for
names (`rlks_ros.contract`, no PyBullet, no rlks_ros.nodes). Per gait cycle k it:

1. publishes ``applied_impedance`` (cycle k, the impedance this cycle ran with),
2. publishes ``gait_features`` (cycle k, the measured features and their errors),
3. applies the ``impedance_command`` that answers cycle k from cycle k + 1 on (it waits up to
   20 periods for it; a cycle without an answer is walked with the impedance it has).

The "knee" here is a toy: each feature error is a fixed linear function of the impedance's
relative offset from an ideal set (about 10 % off the prescribed one), plus noise. A real driver
measures the features instead.

    python -m sim_nodes.example_driver --cycles 30 [--ros-args -r __ns:=/subject1]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand

from rlks_ros.contract import APPLIED, COMMAND, FEATURES, FeatureSpec, prescribed_impedance

__all__ = ["ExampleDriver", "main"]


class ExampleDriver(Node):
    """Publishes one toy gait cycle per ``period`` s and applies the tuner's commands."""

    def __init__(self, cycles: int, period: float = 0.05, seed: int = 0) -> None:
        super().__init__("example_driver")
        self.spec = FeatureSpec()
        self.impedance = prescribed_impedance()
        rng = np.random.default_rng(seed)
        self.ideal = self.impedance * (1.0 + 0.1 * rng.choice([-1.0, 1.0], size=self.impedance.shape))
        self.gain = 0.3 * self.spec.failure_bounds[:, :, None] * rng.uniform(0.5, 1.0, size=(4, 2, 3))
        self.rng, self.cycles, self.cycle = rng, cycles, 0
        self.commands = 0
        self.answered = True  # the last published cycle's command came (or there was none)
        self.waited = 0
        self.applied_pub = self.create_publisher(ImpedanceCommand, APPLIED, 10)
        self.features_pub = self.create_publisher(GaitFeatures, FEATURES, 10)
        self.create_subscription(ImpedanceCommand, COMMAND, self.on_command, 10)
        self.timer = self.create_timer(period, self.step)

    def on_command(self, msg: ImpedanceCommand) -> None:
        cmd = np.stack([msg.stiffness, msg.damping, msg.equilibrium_angle], axis=1)
        if msg.cycle == self.cycle - 1 and np.all(np.isfinite(cmd)):
            self.impedance = cmd
            self.commands += 1
            self.answered = True

    def step(self) -> None:
        if self.features_pub.get_subscription_count() == 0:
            return  # nobody listens yet: a cycle now would be lost (volatile publishers)
        if not self.answered and self.waited < 20:
            self.waited += 1  # give the tuner up to 20 periods to answer, then walk on
            return
        if self.cycle >= self.cycles:
            raise SystemExit(0)
        self.answered, self.waited = False, 0
        k = self.cycle
        applied = ImpedanceCommand(cycle=k, stiffness=self.impedance[:, 0].tolist(),
                                   damping=self.impedance[:, 1].tolist(),
                                   equilibrium_angle=self.impedance[:, 2].tolist())
        offset = (self.impedance - self.ideal) / np.abs(self.ideal)  # (4, 3)
        noise = self.rng.normal(0.0, 0.02, (4, 2)) * self.spec.tolerances
        err = np.einsum("pfj,pj->pf", self.gain, offset) + noise
        feat = self.spec.targets + err
        msg = GaitFeatures(cycle=k, peak_angle=feat[:, 0].tolist(), duration=feat[:, 1].tolist(),
                           peak_angle_error=err[:, 0].tolist(), duration_error=err[:, 1].tolist(),
                           fell=False, failure_reason="", body_weight=float("nan"))
        msg.header.stamp = applied.header.stamp = self.get_clock().now().to_msg()
        self.applied_pub.publish(applied)
        self.features_pub.publish(msg)
        self.cycle += 1


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv if argv is None else argv
    ros_args = rclpy.utilities.remove_ros_args(argv)
    ap = argparse.ArgumentParser(prog="example_driver", description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=30)
    ap.add_argument("--period", type=float, default=0.05, help="s between cycles")
    args = ap.parse_args(ros_args[1:])
    rclpy.init(args=argv)
    node = ExampleDriver(args.cycles, args.period)
    code = 0
    try:
        rclpy.spin(node)
    except SystemExit as stop:
        code = int(stop.code or 0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    print(f"example driver: {node.cycle} cycles published, {node.commands} commands applied", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(code)


if __name__ == "__main__":
    main()
