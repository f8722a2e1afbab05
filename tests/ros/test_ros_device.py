"""The device contract from the outside: the example driver, started as its own process with
the rclpy default QoS, gets a command for every cycle from a tuner it has never heard of."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from rclpy.executors import SingleThreadedExecutor

from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.rosutil import start_lifecycle


def test_the_example_driver_gets_one_command_per_cycle(ros_context, executor: SingleThreadedExecutor,
                                                       spin, tmp_path) -> None:
    from conftest import DOMAIN_ID

    tuner = start_lifecycle(Tuner(TunerNodeConfig(mode="naive", person=False), context=ros_context))
    executor.add_node(tuner)
    env = {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN_ID)}
    log = open(tmp_path / "driver.log", "w")
    p = subprocess.Popen([sys.executable, "-m", "sim_nodes.example_driver", "--cycles", "12"],
                         stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        assert spin(lambda: p.poll() is not None, timeout=60.0), "the driver did not finish"
    finally:
        if p.poll() is None:
            p.kill()
        log.close()
    out = (tmp_path / "driver.log").read_text()
    assert p.returncode == 0, out
    assert "12 cycles published, 12 commands applied" in out, out
    assert tuner.handled == 12 and tuner.dropped == 0


@pytest.mark.serial  # the driver streams in real time: a busy machine loses its cycles (at 2 x real
# time, with one other busy process on 2 cores, a 500 Hz stream lost 277 of 901 samples: it runs at 1 x)
def test_the_stream_driver_is_tuned_through_the_gait_cycle_node(ros_context, executor: SingleThreadedExecutor,
                                                                spin, tmp_path) -> None:
    """A device that only streams its joint state and load (`sim_nodes/stream_driver.py`, its own
    process, the rclpy default QoS): the gait-cycle node makes its cycles' features, the tuner
    answers each, and the driver applies the commands."""
    from conftest import DOMAIN_ID

    from rlks_ros.nodes.gait_cycles import GaitCycleConfig, GaitCycles
    from sim_nodes.stream_driver import WEIGHT_N

    cycles = start_lifecycle(GaitCycles(GaitCycleConfig(weight_n=WEIGHT_N), context=ros_context))
    tuner = start_lifecycle(Tuner(TunerNodeConfig(mode="naive", person=False), context=ros_context))
    executor.add_node(cycles)
    executor.add_node(tuner)
    env = {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN_ID)}
    log = open(tmp_path / "stream_driver.log", "w")
    p = subprocess.Popen([sys.executable, "-m", "sim_nodes.stream_driver", "--cycles", "10", "--speed", "1"],
                         stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        assert spin(lambda: p.poll() is not None, timeout=60.0), "the driver did not finish"
    finally:
        if p.poll() is None:
            p.kill()
        log.close()
    out = (tmp_path / "stream_driver.log").read_text()
    assert p.returncode == 0, out
    valid = [c for c in cycles.published if not (c.invalid or c.failure)]
    assert len(valid) >= 6, [(c.invalid, c.failure) for c in cycles.published]  # the first ones: sync
    assert tuner.handled == len(cycles.published) and tuner.dropped == 0
    applied = int(out.split(" commands applied")[0].rsplit(" ", 1)[1])
    assert applied >= tuner.handled - 1, out  # the last command may come after the driver stopped
