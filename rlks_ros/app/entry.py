"""Console-script entry points that exit cleanly on SIGINT or SIGTERM at any moment.

A process stopped while it is still importing (torch, rclpy and PyBullet take seconds) would
otherwise die of the signal (exit -15), print a KeyboardInterrupt traceback, or abort
(`rlks_ros.interrupts`). Each entry point installs the handler before importing the node module,
and an interrupt anywhere ends the process with code 0. Once rclpy is initialised its own handlers
also shut the context down, and the node's ``main()`` ends (`rosutil.spin_node`).
"""

from __future__ import annotations

import importlib
import sys
from typing import NoReturn

from rlks_ros.interrupts import install_sigterm, interrupted, stop_requested

__all__ = ["run", "tuner", "gait_sim", "knowledge_server", "recorder", "gait_cycles", "osl", "NODES"]


def run(module: str, func: str = "main") -> NoReturn:
    """Import ``module`` and call its ``func`` with SIGTERM raising KeyboardInterrupt meanwhile;
    exit with its return code (an interrupt: 0)."""
    install_sigterm()
    try:
        code = getattr(importlib.import_module(module), func)()
    except KeyboardInterrupt:
        code = 0
    except Exception:
        if not stop_requested():
            raise
        code = 0  # an import cut short by the signal (numpy: "ImportError: initialization failed")
    sys.exit(code or interrupted())  # the node's main() may have handled the interrupt itself


def tuner() -> NoReturn:
    run("rlks_ros.nodes.tuner")


def gait_sim() -> NoReturn:
    run("sim_nodes.gait_node")


def knowledge_server() -> NoReturn:
    run("rlks_ros.nodes.knowledge_server")


def recorder() -> NoReturn:
    run("rlks_ros.nodes.recorder")


def gait_cycles() -> NoReturn:
    run("rlks_ros.nodes.gait_cycles")


def osl() -> NoReturn:
    run("rlks_ros.nodes.osl")


NODES = {"tuner": tuner, "gait_sim": gait_sim, "knowledge_server": knowledge_server, "recorder": recorder,
         "gait_cycles": gait_cycles, "osl": osl}
"""The nodes by name: ``python -m rlks_ros.app.entry NAME [--ros-args ...]`` runs one (as `rlks launch`
does)."""


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in NODES:
        sys.exit(f"usage: python -m rlks_ros.app.entry {{{','.join(NODES)}}} [--ros-args ...]")
    NODES[sys.argv.pop(1)]()
