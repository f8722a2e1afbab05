"""Fixtures for tests that run real rclpy: isolated contexts on a test-only domain id.

The environment is set here, before anything imports rclpy or a message module:
- ROS_PYTHON_CHECK_FIELDS=1: generated message classes check array sizes and value types
  (off by default, where a wrong-length float64[4] serializes garbage);
- ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: discovery stays on loopback.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator

os.environ["ROS_PYTHON_CHECK_FIELDS"] = "1"
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

# The generated modules read the variable once, at import: should another test package have
# imported one before this file ran, switch its check on too.
for _module in list(sys.modules.values()):
    if getattr(_module, "ros_python_check_fields", None) == "":
        _module.ros_python_check_fields = "1"

import warnings  # noqa: E402

import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

# Every message class loads its type support through rosidl_generator_py, which imports lark,
# which warns about the deprecated sre_parse module: a ROS wheel's matter, not ours.
with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import rosidl_generator_py  # noqa: E402, F401

# A domain of its own per test process (tests/conftest.py), so two test runs on one machine, or two
# workers of one, do not meet.
DOMAIN_ID = int(os.environ["RLKS_TEST_DOMAIN_ID"])


@pytest.fixture
def ros_context() -> Iterator[Context]:
    """An initialised rclpy context of its own, shut down after the test."""
    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def executor(ros_context: Context) -> Iterator[SingleThreadedExecutor]:
    """A SingleThreadedExecutor on ``ros_context``; its nodes are destroyed afterwards, and it
    is shut down before the context is (else the process can abort at exit)."""
    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        nodes = list(ex.get_nodes())
        ex.shutdown()
        for node in nodes:
            node.destroy_node()


@pytest.fixture
def spin(executor: SingleThreadedExecutor) -> Callable[..., bool]:
    """``spin(done, timeout=5.0, step=None)``: spin ``executor`` until ``done()`` or the
    timeout (s), running ``step()`` (e.g. a publish) before each spin; returns ``done()``."""

    def spin_until(
        done: Callable[[], bool], timeout: float = 5.0, step: Callable[[], None] | None = None
    ) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if step is not None:
                step()
            executor.spin_once(timeout_sec=0.02)
            if done():
                return True
        return done()

    return spin_until
