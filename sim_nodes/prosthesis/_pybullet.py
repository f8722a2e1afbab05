"""Import pybullet without its build-time banner, which its C code prints on import (it would
end up in the JSON and table output of the command line)."""

from __future__ import annotations

import ctypes
import os
import sys
from types import ModuleType


def _quiet_import() -> ModuleType:
    try:
        fds = [sys.stdout.fileno(), sys.stderr.fileno()]
    except (AttributeError, OSError, ValueError):  # no real descriptors (captured): nothing to hide
        import pybullet

        return pybullet
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "w") as null:
            for fd in fds:
                os.dup2(null.fileno(), fd)
            import pybullet

            # a banner still in C's stdio buffer (a pipe is fully buffered) goes to devnull too
            ctypes.CDLL(None).fflush(None)
    finally:
        for fd, old in zip(fds, saved, strict=True):
            os.dup2(old, fd)
            os.close(old)
    return pybullet


pb = _quiet_import()
