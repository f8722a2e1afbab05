"""The ROS 2 side of the `rlks` command line (session, replay, bag info, bench ros)."""

from __future__ import annotations

import argparse
from typing import Any


def add_ros_commands(sub: Any, bench_sub: Any) -> None:
    """Add the ROS subcommands to the `rlks` parser (`sub`) and to `rlks bench` (`bench_sub`)."""


def dispatch_ros(args: argparse.Namespace) -> int | None:
    """Run a ROS subcommand; None when `args` is not one of them."""
    return None
