"""Source knowledge for the prosthesis, fitted to source gait cycles (paper VII-C).

Samples (x_k, u_k, x_{k+1}) per phase come from the source subject under uniformly random
adjustments (the exploratory policy of Section IV-B), walked in simulation
(`rlks_ros.tasks.prosthesis.collect_source_samples`) or read from a recorded session
(`rlks_ros.knowledge.sources`); one linear least-squares F_s per phase (eqs. 21-22), or the
coupled F_s of all phases (`rlks_ros.tuning.model`); Q'(x, u) = w ||F_s(x, u)||^2 in the units of
the stage cost. The experiment, the knowledge server and the session use the same fits.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.guard import heldout_residuals
from rlks_ros.core.knowledge import PerAgentKnowledge, SquaredNextStateKnowledge
from rlks_ros.tuning.learner import knowledge_weights
from rlks_ros.tuning.task import TaskConfig

__all__ = ["fit_phase_knowledge", "fit_coupled_model", "coupled_knowledge", "COST_WEIGHT"]

COST_WEIGHT = TaskConfig().cost_weight
"""w of the task's stage cost w (x1^2 + x2^2 + r |u|^2): Q' in the cost's units."""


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
    def fit(x: np.ndarray, u: np.ndarray, xn: np.ndarray) -> LinearDynamics:
        return LinearDynamics.fit(x, u, xn, ridge=ridge, incremental=True, offset=False)

    x, u, xn = X.reshape(n, 8), U.reshape(n, 12), Xn.reshape(n, 8)
    model = fit(x, u, xn)
    if n >= 14:  # each fold's fit keeps at least 13 samples: 5 folds, or one sample out at a time
        folds = 5 if n >= 17 else n
        model.heldout = heldout_residuals(fit, x, u, xn, knowledge_weights(TaskConfig()) ** 2, folds=folds)
    return model


def coupled_knowledge(X: np.ndarray, U: np.ndarray, Xn: np.ndarray, meta: dict[str, Any] | None = None,
                      ridge: float = 1e-3) -> SquaredNextStateKnowledge:
    """The coupled F_s (`fit_coupled_model`) as a knowledge source (Q' = w ||F_s(x, u)||^2 over all
    phases) that saves, loads, fingerprints and travels in a bag like the per-phase one; the modes
    that use the model (ks-*, model) take its ``model``."""
    model = fit_coupled_model(X, U, Xn, ridge=ridge)
    return SquaredNextStateKnowledge(model, -1.0, 1.0, weight=COST_WEIGHT,
                                     meta={"coupled": True, "samples": int(np.shape(X)[0]), **(meta or {})})
