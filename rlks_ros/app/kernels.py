"""Compile the numba kernels into their on-disk cache once (``python -m rlks_ros.app.kernels``).

The kernels (`core._dhdp_kernels`, `core._rollout_kernel`, `core.boxqp`) are compiled at their
first call and cached beside their source (``cache=True``). A process that finds no cache compiles
every kernel it calls, about 20 s for all of them; processes started together (the workers of
`make test` or of a sweep, the command-line tests' subprocesses) each compile the same ones. This
runs every cart-pole agent and every prosthesis loop mode of the benchmarks for a few steps, the
code paths (and so the type signatures) the project runs, so that later processes load the cache.
`make test` calls it once after the install (a sweep can too); it changes no result.
"""

from __future__ import annotations

import time
from dataclasses import replace

from rlks_ros.app.bench import STEP_MODES, agent_step_time, tuner_step_times
from rlks_ros.experiments import cartpole as cp
from rlks_ros.modes import names

__all__ = ["compile_kernels", "main"]


def compile_kernels() -> float:
    """Run each mode's kernels once (cached on disk from then on); returns the seconds it took."""
    t0 = time.perf_counter()
    for mode in STEP_MODES:
        agent_step_time(mode, steps=20, fit_epochs=2)
    # a cart-pole run's own path too: its critic probes (Q_hat at fixed states) between trials
    cfg = replace(cp.CartPoleConfig(), max_trials=2, probe_trials=1)
    cp.run_one("naive", None, cfg.source_length, 0, 0, cfg.to_dict())
    tuner_step_times(cycles=3, modes=(*names("node"), "ks-init+guard"), fit_epochs=2)
    return time.perf_counter() - t0


def main() -> None:
    print(f"numba kernels compiled and cached in {compile_kernels():.1f} s", flush=True)


if __name__ == "__main__":
    main()
