"""Source knowledge for the prosthesis: per-phase F_s from a few source gait cycles (paper VII-C).

Samples (x_k, u_k, x_{k+1}) per phase come from the source subject (body weight 0.10) under
uniformly random adjustments (the exploratory policy of Section IV-B); one linear least-squares
F_s per phase (eqs. 21-22); Q'(x, u) = w ||F_s(x, u)||^2 in the units of the stage cost. The
same builder serves the experiment, the knowledge server and the session, from simulation or
from a recorded source session.
"""

from __future__ import annotations

import functools
import json
from typing import Any

import numpy as np

from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.knowledge import PerAgentKnowledge, SquaredNextStateKnowledge
from sim_nodes.prosthesis.env import ProsthesisTuningEnv

__all__ = ["collect_source_samples", "fit_phase_knowledge", "fit_coupled_model", "coupled_knowledge",
           "build_source_knowledge", "COST_WEIGHT"]

COST_WEIGHT = 25.0
"""w of the tuner's stage cost w (x1^2 + x2^2 + 0.01 |u|^2) (`tuning.TunerConfig.cost_weight`)."""


def collect_source_samples(body_weight: float, n: int, seed: int,
                           env_kwargs: dict[str, Any] | None = None) -> tuple[np.ndarray, ...]:
    """n transitions per phase, X (n, 4, 2), U (n, 4, 3), Xn (n, 4, 2), in normalised units.

    A transition that crosses a trial restart (the environment reset the impedance after a
    failure) is not a response to u_k and is left out.

    The simulated subject is deterministic, so the same arguments give bitwise the same samples: a
    process keeps the last few sets and hands out copies. Runs with the same index share their
    seed across methods and targets (`experiments.common.run_seed`), so a worker walks each set
    once instead of once per run.
    """
    kw = json.dumps(env_kwargs or {}, sort_keys=True)
    return tuple(a.copy() for a in _collect(float(body_weight), int(n), int(seed), kw))


@functools.lru_cache(maxsize=16)
def _collect(body_weight: float, n: int, seed: int, env_kwargs: str) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    env = ProsthesisTuningEnv(body_weight=body_weight, **json.loads(env_kwargs))
    try:
        x, _ = env.reset(seed=int(rng.integers(2**31)))
        X, U, Xn = [], [], []
        while len(X) < n:
            u = rng.uniform(-1.0, 1.0, size=(4, 3))
            x_next, _, terminated, truncated, info = env.step(u)
            X.append(np.asarray(x, dtype=np.float64))
            U.append(u)
            Xn.append(np.asarray(x_next, dtype=np.float64))
            x = x_next
            if info["failure"]:
                # the next cycle starts from the trial's initial impedance: measure it, no sample
                x, _, terminated, truncated, _ = env.step(np.zeros((4, 3)))
            if terminated or truncated:
                x, _ = env.reset()
        out = tuple(np.array(a) for a in (X, U, Xn))
    finally:
        env.close()
    for a in out:
        a.setflags(write=False)
    return out


def fit_phase_knowledge(X: np.ndarray, U: np.ndarray, Xn: np.ndarray,
                        meta: dict[str, Any] | None = None, weight: float = COST_WEIGHT) -> PerAgentKnowledge:
    """One least-squares F_s per phase and Q' = w ||F_s(x, u)||^2; meta records the fit errors.

    w (default: the tuner's stage-cost weight, 25) puts Q' in the units of the stage cost it is
    added to; with w = 1 the knowledge would weigh 1/25 of the cost.
    """
    X, U, Xn = (np.asarray(a, dtype=np.float64) for a in (X, U, Xn))
    if X.ndim != 3 or X.shape[1:] != (4, 2) or U.shape != (X.shape[0], 4, 3) or Xn.shape != X.shape:
        raise ValueError(f"samples have shapes X {X.shape}, U {U.shape}, Xn {Xn.shape}: expected "
                         "(n, 4, 2), (n, 4, 3), (n, 4, 2)")
    if X.shape[0] < 7:
        raise ValueError(f"{X.shape[0]} samples per phase are too few for a linear F_s (6 parameters "
                         "per output): give at least 7")
    sources, mse = [], []
    for p in range(4):
        model = LinearDynamics.fit(X[:, p], U[:, p], Xn[:, p])
        mse.append(model.loss(X[:, p], U[:, p], Xn[:, p]))
        sources.append(SquaredNextStateKnowledge(model, -1.0, 1.0, meta={"phase": p}, weight=weight))
    return PerAgentKnowledge(sources, meta={"samples": int(X.shape[0]), "fit_mse": mse, **(meta or {})})


def fit_coupled_model(X: np.ndarray, U: np.ndarray, Xn: np.ndarray, ridge: float = 1e-3) -> LinearDynamics:
    """The coupled F_s of all four phases together (`rlks_ros.tuning.model`): x' = x + J u, x (8)
    the normalised errors, u (12) the steps as applied, by (slightly ridged) least squares. The
    offset is held at 0: the plant is static, so without a step the errors do not change on average
    (a fitted offset only learns the drift of the random walk the samples came from)."""
    X, U, Xn = (np.asarray(a, dtype=np.float64) for a in (X, U, Xn))
    if X.ndim != 3 or X.shape[1:] != (4, 2) or U.shape != (X.shape[0], 4, 3) or Xn.shape != X.shape:
        raise ValueError(f"samples have shapes X {X.shape}, U {U.shape}, Xn {Xn.shape}: expected "
                         "(n, 4, 2), (n, 4, 3), (n, 4, 2)")
    n = X.shape[0]
    if n < 13:
        raise ValueError(f"{n} samples are too few for the coupled F_s (12 parameters per output): "
                         "give at least 13")
    return LinearDynamics.fit(X.reshape(n, 8), U.reshape(n, 12), Xn.reshape(n, 8), ridge=ridge,
                              incremental=True, offset=False)


def coupled_knowledge(X: np.ndarray, U: np.ndarray, Xn: np.ndarray, meta: dict[str, Any] | None = None,
                      ridge: float = 1e-3) -> SquaredNextStateKnowledge:
    """The coupled F_s (`fit_coupled_model`) as a knowledge source (Q' = w ||F_s(x, u)||^2 over all
    phases) that saves, loads, fingerprints and travels in a bag like the per-phase one; the modes
    that use the model (ks-*, model) take its ``model``."""
    model = fit_coupled_model(X, U, Xn, ridge=ridge)
    return SquaredNextStateKnowledge(model, -1.0, 1.0, weight=COST_WEIGHT,
                                     meta={"coupled": True, "samples": int(np.shape(X)[0]), **(meta or {})})


def build_source_knowledge(body_weight: float = 0.10, samples: int = 50, seed: int = 0,
                           env_kwargs: dict[str, Any] | None = None,
                           coupled: bool = False) -> PerAgentKnowledge | SquaredNextStateKnowledge:
    """Collect `samples` source cycles in simulation and fit the per-phase knowledge (the paper's),
    or with ``coupled`` the coupled F_s of the model modes, on the same cycles."""
    X, U, Xn = collect_source_samples(body_weight, samples, seed, env_kwargs)
    meta = {"source": "simulation", "body_weight": body_weight, "seed": seed}
    return coupled_knowledge(X, U, Xn, meta) if coupled else fit_phase_knowledge(X, U, Xn, meta=meta)
