"""Shared pieces of the ROS tests (no tests here): a stub plant, synthetic knowledge, CDR tampering."""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.serialization import serialize_message
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand, TunerStatus
from std_srvs.srv import Trigger

from rlks_ros.contract import prescribed_impedance
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.knowledge import PerAgentKnowledge, SquaredNextStateKnowledge
from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    FEATURES,
    LATCHED_QOS,
    STATUS,
    STREAM_QOS,
    fill_impedance,
    impedance_from_msg,
)

PRESCRIBED = prescribed_impedance()


def synthetic_knowledge(seed: int = 0) -> PerAgentKnowledge:
    rng = np.random.default_rng(seed)
    sources = []
    for _ in range(4):
        w = np.hstack([0.8 * np.eye(2), 0.3 * rng.standard_normal((2, 3)), np.zeros((2, 1))])
        sources.append(SquaredNextStateKnowledge(LinearDynamics(w, 2, 3)))
    return PerAgentKnowledge(sources, meta={"source": "synthetic"})


def features(cycle: int, err: float = 0.01, **fields: Any) -> GaitFeatures:
    msg = GaitFeatures()
    msg.cycle = cycle
    msg.peak_angle = [0.28, 0.1, 1.08, 0.07]
    msg.duration = [0.12, 0.43, 0.16, 0.29]
    msg.peak_angle_error = [err, -err, err, -err]
    msg.duration_error = [err, err, -err, -err]
    msg.body_weight = 0.08
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def wrong_length_cdr(msg: GaitFeatures, extra: int) -> bytes:
    """CDR of ``msg`` with ``extra`` doubles added to (extra > 0) or taken from (extra < 0) its
    peak_angle array: what a sender with ROS_PYTHON_CHECK_FIELDS unset, or any non-rclpy sender,
    can put on the wire. (A float64[4] carries no length in CDR: the bytes after it shift.)"""
    probe = GaitFeatures()
    probe.peak_angle = [0.123456789, 0.0, 0.0, 0.0]
    data = serialize_message(probe)
    offset = data.find(struct.pack("<d", 0.123456789))
    assert offset > 0
    data = serialize_message(msg)
    end = offset + 32
    if extra > 0:
        return data[:end] + struct.pack(f"<{extra}d", *([0.5] * extra)) + data[end:]
    return data[:end + 8 * extra] + data[end:]


class StubPlant:
    """A test node standing in for the plant: publishes (latched) features and the applied
    impedance, collects commands and statuses, calls the tuner's Trigger services."""

    def __init__(self, context: Any, namespace: str | None = None, name: str = "stub_plant",
                 qos: Any = LATCHED_QOS) -> None:
        """``qos``: of the two publishers (10 = the rclpy default a device driver would use)."""
        kw = {"namespace": namespace} if namespace else {}
        self.node = Node(name, context=context, **kw)
        self.features_pub = self.node.create_publisher(GaitFeatures, FEATURES, qos)
        self.applied_pub = self.node.create_publisher(ImpedanceCommand, APPLIED, qos)
        self.commands: list[ImpedanceCommand] = []
        self.statuses: list[TunerStatus] = []
        self.node.create_subscription(ImpedanceCommand, COMMAND, self.commands.append, STREAM_QOS)
        self.node.create_subscription(TunerStatus, STATUS, self.statuses.append, STREAM_QOS)
        self._clients: dict[str, Any] = {}

    def publish_applied(self, impedance: np.ndarray = PRESCRIBED, cycle: int = 0) -> None:
        msg = ImpedanceCommand()
        msg.cycle = cycle
        fill_impedance(msg, impedance)
        self.applied_pub.publish(msg)

    def command_for(self, cycle: int) -> np.ndarray | None:
        for c in reversed(self.commands):
            if c.cycle == cycle:
                return impedance_from_msg(c)
        return None

    def exchange(self, spin: Callable[..., bool], cycle: int, err: float = 0.01,
                 timeout: float = 5.0, **fields: Any) -> np.ndarray | None:
        """Publish the features of ``cycle``; the command answering it (None if none came)."""
        self.features_pub.publish(features(cycle, err, **fields))
        spin(lambda: self.command_for(cycle) is not None and self.last_status(cycle) is not None,
             timeout=timeout)
        return self.command_for(cycle)

    def call(self, spin: Callable[..., bool], service: str, timeout: float = 5.0, node: str = "tuner") -> Any:
        """Call the tuner's private Trigger service ``~/<service>`` (``<ns>/<node>/<service>``)."""
        client = self._clients.get(service)
        if client is None:
            client = self._clients[service] = self.node.create_client(Trigger, f"{node}/{service}")
        assert spin(client.service_is_ready, timeout=timeout), f"service {service} not available"
        future = client.call_async(Trigger.Request())
        assert spin(future.done, timeout=timeout)
        return future.result()

    def last_status(self, cycle: int) -> TunerStatus | None:
        for s in reversed(self.statuses):
            if s.cycle == cycle:
                return s
        return None


def wait(spin: Callable[..., bool], seconds: float) -> None:
    spin(lambda: False, timeout=seconds)


def monotonic_deadline(seconds: float) -> Callable[[], bool]:
    end = time.monotonic() + seconds
    return lambda: time.monotonic() > end


def domain_id() -> int:
    """The test process's own domain id (tests/conftest.py)."""
    import os

    return int(os.environ["RLKS_TEST_DOMAIN_ID"])
