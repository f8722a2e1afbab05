"""Console-script entry points that exit cleanly on SIGINT or SIGTERM at any moment.

A process stopped while it is still importing (torch, rclpy and PyBullet take seconds) would
otherwise die of the signal (exit -15) or print a KeyboardInterrupt traceback. Each entry point
installs its SIGTERM handler before importing the node module, and an interrupt anywhere ends the
process with code 0. Once rclpy is initialised its own handlers take over and the node's
``main()`` shuts down (`rosutil.spin_node`).
"""

from __future__ import annotations

import importlib
import signal
import sys
import threading
from typing import Any, NoReturn

__all__ = ["run", "interrupted", "stop_requested", "install_sigterm", "tuner", "gait_sim",
           "knowledge_server", "recorder"]


_STOP = threading.Event()


def _interrupt(signum: int, frame: Any) -> None:
    _STOP.set()
    raise KeyboardInterrupt


def stop_requested() -> bool:
    """A SIGTERM came (through `install_sigterm`'s handler): long loops check this too, in case
    the KeyboardInterrupt it raised was swallowed by library code."""
    return _STOP.is_set()


def install_sigterm() -> Any:
    """SIGTERM raises KeyboardInterrupt in the main thread and sets `stop_requested`; returns a
    function that puts the previous handler back (a no-op off the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = signal.signal(signal.SIGTERM, _interrupt)
    return lambda: signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


def interrupted() -> int:
    """The exit code of a command ended by an interrupt it has handled: 0.

    CPython remembers an interrupt that struck inside Python code run by a C extension (numba's
    compiler, for one) as "unhandled" even when it was caught later, and then ends the process by
    SIGINT (exit 130) after main returns. Running one trivial statement through the same C API
    clears that mark (CPython's run_eval_code_obj resets it)."""
    import ctypes

    ctypes.pythonapi.PyRun_SimpleString(b"pass")
    return 0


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


NODES = {"tuner": tuner, "gait_sim": gait_sim, "knowledge_server": knowledge_server, "recorder": recorder}
"""The nodes by name: ``python -m rlks_ros.entry NAME [--ros-args ...]`` runs one (as `rlks launch`
does)."""


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in NODES:
        sys.exit(f"usage: python -m rlks_ros.entry {{{','.join(NODES)}}} [--ros-args ...]")
    NODES[sys.argv.pop(1)]()
