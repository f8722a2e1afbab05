"""Nobody else steers the knee: a publisher on another ROS domain reaches no tuner, and sessions
default to localhost-only discovery."""

from __future__ import annotations

import os

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from test_ros_helpers import PRESCRIBED, StubPlant, features

from rlks_ros.app.session import SessionConfig
from rlks_ros.nodes.tuner import Tuner, TunerNodeConfig
from rlks_ros.rosutil import set_discovery, start_lifecycle


def test_a_publisher_on_another_domain_reaches_no_tuner(ros_context, executor, spin):
    from conftest import DOMAIN_ID

    tuner = start_lifecycle(Tuner(TunerNodeConfig(mode="naive", person=False), context=ros_context))
    executor.add_node(tuner)
    other = Context()
    rclpy.init(context=other, domain_id=(DOMAIN_ID + 50) % 100 + 100)
    ex2 = SingleThreadedExecutor(context=other)
    try:
        intruder = StubPlant(other, qos=10)
        ex2.add_node(intruder.node)
        intruder.publish_applied(PRESCRIBED)
        for k in range(20):
            intruder.features_pub.publish(features(k))
            ex2.spin_once(timeout_sec=0.02)
            spin(lambda: False, timeout=0.05)
        assert tuner.handled == 0 and tuner.loop.current is None
        assert intruder.features_pub.get_subscription_count() == 0
        # the same intruder on the tuner's own domain is heard (the test can fail)
        friend = StubPlant(ros_context, qos=10, name="friend")
        executor.add_node(friend.node)
        assert spin(lambda: friend.features_pub.get_subscription_count() >= 1, timeout=5.0)
        friend.publish_applied(PRESCRIBED)
        assert friend.exchange(spin, 0) is not None
    finally:
        ex2.shutdown()
        rclpy.try_shutdown(context=other)


def test_sessions_default_to_localhost_discovery(monkeypatch):
    assert SessionConfig().discovery == "localhost"
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    monkeypatch.setenv("ROS_STATIC_PEERS", "192.168.0.7")
    set_discovery("localhost")
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_STATIC_PEERS" not in os.environ
    set_discovery("subnet")
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    with pytest.raises(ValueError, match="discovery = 'internet' is not allowed"):
        SessionConfig(discovery="internet")
