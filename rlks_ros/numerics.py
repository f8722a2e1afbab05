"""One choice of numerical kernels on every x86-64 CPU with AVX2, made before numpy or torch load.

torch, its bundled MKL and numpy's OpenBLAS each pick SIMD kernels by the CPU they find (AVX-512 on
one machine, AVX2 on another) and split work by the number of cores. The results then differ in
the last digits, and a learner that is sensitive to its weights (the cart-pole's dHDP) turns such a
difference into another trial length. So that a run gives the same record on any such machine (and
a sweep over a mixed cluster the same records as on one machine), importing `rlks_ros` sets:

- ``ATEN_CPU_CAPABILITY=avx2``: torch's own kernels;
- ``MKL_CBWR=COMPATIBLE``: MKL's conditional numerical reproducibility, the one branch that is the
  same on Intel and AMD processors (``AVX2`` is honoured on Intel only);
- ``ONEDNN_MAX_CPU_ISA=AVX2``: oneDNN's kernels;
- ``OPENBLAS_CORETYPE=Haswell``: OpenBLAS's kernels and blocking;
- one thread each for OpenMP, MKL and OpenBLAS: a reduction split over threads is summed in
  another order, and the split depends on the core count.

The variables must be set before the libraries load (OpenBLAS reads them when numpy is imported),
so `pin` runs at the top of ``rlks_ros/__init__``. ``RLKS_NUMERICS=native`` keeps whatever the
environment says (faster on a machine with more cores, reproducible only on that machine). On a CPU
without AVX2, or when numpy or torch were loaded before `rlks_ros`, the pin cannot hold: `problems`
says why, and the experiment runner records `fingerprint` in every ``results.meta.json``.

What "the same" then means: the same (config, seed) gives the same record, bit for bit, on every
x86-64 CPU with AVX2, with the library versions the fingerprint lists (another torch, numpy or glibc
may round differently).
"""

from __future__ import annotations

import os
import platform
import sys
from typing import Any

__all__ = ["PORTABLE", "pin", "pinned", "problems", "fingerprint", "cpu_flags"]

PORTABLE: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "COMPATIBLE",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "OPENBLAS_CORETYPE": "Haswell",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
}
"""The environment of the portable kernel choice (module docstring)."""

_LIBRARIES = ("numpy", "torch", "scipy")
_state: dict[str, Any] = {"pinned": False, "loaded_before": [], "reason": "pin() was not called"}


def cpu_flags() -> set[str]:
    """The CPU's feature flags (Linux /proc/cpuinfo; empty where it is not readable)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def pin() -> bool:
    """Set the portable kernel choice in the environment (module docstring); True when it was set.
    Idempotent."""
    mode = os.environ.get("RLKS_NUMERICS", "portable")
    if mode not in ("portable", "native"):
        raise ValueError(f"RLKS_NUMERICS = {mode!r} is not allowed: 'portable' (the default) or 'native'")
    if mode == "native":
        _state.update(pinned=False, reason="RLKS_NUMERICS=native")
        return False
    if platform.machine() not in ("x86_64", "AMD64"):
        _state.update(pinned=False, reason=f"not an x86-64 CPU ({platform.machine()})")
        return False
    if "avx2" not in cpu_flags():
        _state.update(pinned=False, reason="the CPU has no AVX2 (or its flags are not readable)")
        return False
    _state["loaded_before"] = [m for m in _LIBRARIES if m in sys.modules]
    os.environ.update(PORTABLE)
    _state.update(pinned=True, reason="")
    return True


def pinned() -> bool:
    """`pin` set the environment."""
    return bool(_state["pinned"])


def _openblas() -> list[dict[str, Any]]:
    from threadpoolctl import threadpool_info

    return [{"architecture": i.get("architecture"), "num_threads": i.get("num_threads"),
             "version": i.get("version")} for i in threadpool_info() if i.get("internal_api") == "openblas"]


def problems() -> list[str]:
    """Why records made in this process may differ from another machine's (empty: they should not).
    Loads numpy and torch to ask them."""
    import torch

    out = []
    if not _state["pinned"]:
        out.append(f"the portable kernel choice is off: {_state['reason']}")
        return out
    if _state["loaded_before"]:
        out.append(f"{', '.join(_state['loaded_before'])} loaded before rlks_ros: their kernels were "
                   "chosen before the pin")
    cap = torch.backends.cpu.get_cpu_capability()
    if cap != "AVX2":
        out.append(f"torch runs its {cap} kernels, not AVX2")
    if torch.get_num_threads() != 1:
        out.append(f"torch runs {torch.get_num_threads()} threads, not 1")
    for lib in _openblas():
        if str(lib["architecture"]).lower() != "haswell" or lib["num_threads"] != 1:
            out.append(f"OpenBLAS {lib['version']} runs {lib['architecture']} kernels on "
                       f"{lib['num_threads']} threads, not Haswell on 1")
    return out


def fingerprint() -> dict[str, Any]:
    """What made the numbers: the kernel choice in effect, the CPU and the library versions."""
    import numba
    import numpy
    import pybullet
    import scipy
    import torch

    flags = cpu_flags()
    return {
        "portable": pinned(),
        "problems": problems(),
        "env": {k: os.environ.get(k) for k in PORTABLE},
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "openblas": _openblas(),
        "cpu": {"machine": platform.machine(), "avx2": "avx2" in flags, "avx512f": "avx512f" in flags,
                "fma": "fma" in flags},
        "versions": {"python": platform.python_version(), "numpy": numpy.__version__,
                     "scipy": scipy.__version__, "torch": torch.__version__, "numba": numba.__version__,
                     "pybullet": getattr(pybullet, "__version__", None) or str(pybullet.getAPIVersion()),
                     "glibc": "-".join(platform.libc_ver())},
    }
