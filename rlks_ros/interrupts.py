"""Interrupts (SIGINT, SIGTERM) that end a process cleanly at any moment, never by an abort.

`install_sigterm` makes both signals raise KeyboardInterrupt in the main thread and set
`stop_requested`, but never inside an import or a `deferred` block. An import may run Python code
on behalf of a C++ extension (torch imports its submodules from its C++ initialisation), and a
KeyboardInterrupt that crosses C++ there becomes ``terminate called after throwing an instance of
'pybind11::error_already_set'`` and SIGABRT; raised half-way through building an rclpy executor or
node, it leaves an object that fails in its ``__del__``. A signal that comes then is remembered,
and a timer (SIGALRM every 20 ms) raises it as soon as no import and no deferred block runs.
This module imports nothing of the project.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType
from typing import Any

__all__ = ["install_sigterm", "stop_requested", "interrupted", "deferred", "in_import"]


_STOP = threading.Event()
_RETRY_S = 0.02
_BOOTSTRAP = ("<frozen importlib._bootstrap>", "<frozen importlib._bootstrap_external>")


def in_import(frame: FrameType | None) -> bool:
    """Whether ``frame`` or a frame that called it is running an import."""
    while frame is not None:
        if frame.f_code.co_filename in _BOOTSTRAP:
            return True
        frame = frame.f_back
    return False


_DEFERRED = [0]  # depth of `deferred` blocks
_PENDING = threading.Event()  # a signal came and its KeyboardInterrupt is not raised yet


def _raise_pending() -> None:
    signal.setitimer(signal.ITIMER_REAL, 0.0)
    _PENDING.clear()
    raise KeyboardInterrupt


def _raise_when_safe(frame: FrameType | None) -> None:
    if _DEFERRED[0] or in_import(frame):
        signal.setitimer(signal.ITIMER_REAL, _RETRY_S)  # look again in a moment
        return
    _raise_pending()


def _interrupt(signum: int, frame: FrameType | None) -> None:
    _STOP.set()
    _PENDING.set()
    _raise_when_safe(frame)


def _retry(signum: int, frame: FrameType | None) -> None:
    if _PENDING.is_set():
        _raise_when_safe(frame)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """No KeyboardInterrupt from a signal inside this block (e.g. while rclpy objects are built);
    one that came meanwhile is raised when the block ends. A block left by an exception of its own
    (rclpy's handler shut the context down under it, say) lets that one end the work instead."""
    _DEFERRED[0] += 1
    try:
        yield
    except BaseException:
        if _PENDING.is_set() and _DEFERRED[0] == 1:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            _PENDING.clear()
        raise
    finally:
        _DEFERRED[0] -= 1
    if _PENDING.is_set() and not _DEFERRED[0]:
        _raise_pending()


def stop_requested() -> bool:
    """A SIGINT or SIGTERM came (through `install_sigterm`'s handler): long loops check this too,
    in case the KeyboardInterrupt it raised was swallowed by library code."""
    return _STOP.is_set()


def install_sigterm() -> Any:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread (after any import that is
    running: module docstring) and set `stop_requested`; returns a function that puts the previous
    handlers back (a no-op off the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = {sig: signal.signal(sig, handler) for sig, handler in
                ((signal.SIGTERM, _interrupt), (signal.SIGINT, _interrupt), (signal.SIGALRM, _retry))}

    def restore() -> None:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)

    return restore


def interrupted() -> int:
    """The exit code of a command ended by an interrupt it has handled: 0.

    CPython remembers an interrupt that struck inside Python code run by a C extension (numba's
    compiler, for one) as "unhandled" even when it was caught later, and then ends the process by
    SIGINT (exit 130) after main returns. Running one trivial statement through the same C API
    clears that mark (CPython's run_eval_code_obj resets it)."""
    import ctypes

    ctypes.pythonapi.PyRun_SimpleString(b"pass")
    return 0


