"""Source knowledge for the prosthesis, fitted to source gait cycles (paper VII-C).

Samples (x_k, u_k, x_{k+1}) per phase come from the source subject under uniformly random
adjustments (the exploratory policy of Section IV-B), walked in simulation
(`rlks_ros.tasks.prosthesis.collect_source_samples`) or read from a recorded session
(`rlks_ros.knowledge.sources`); one linear least-squares F_s per phase (eqs. 21-22), or the
coupled F_s of all phases (`rlks_ros.tuning.model`); Q'(x, u) = w ||F_s(x, u)||^2 in the units of
the stage cost. The experiment, the knowledge server and the session use the same fits.

The coupled F_s, x' = x + J u, has two fits (`COUPLED_FITS`):

- ``steps`` (`fit_coupled_model`): J from the transitions, x' - x on u by least squares (eqs. 21-22
  with the state coefficient held at the identity);
- ``levels`` (`fit_coupled_levels`): J from the cycles themselves, x on the impedance walked,
  x = c + J a + e (a the impedance's offset from the prescribed one in steps). The plant is
  static, so both estimate the same J. Where a subject's strides vary, the levels fit sees each
  stride's variation once (a difference of two strides has twice it), and its regressors spread
  over the whole walk (a random walk's offsets grow with its length; a step is at most one unit), so
  it needs fewer cycles for the same J (`tests/tuning/test_tuning_model.py`). On the varying
  source subject its J predicts the walk's held-out transitions better than the steps fit's own
  (docs/prosthesis.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.guard import heldout_of, heldout_residuals
from rlks_ros.core.knowledge import PerAgentKnowledge, SquaredNextStateKnowledge
from rlks_ros.tuning.learner import knowledge_weights
from rlks_ros.tuning.task import TaskConfig

__all__ = ["fit_phase_knowledge", "fit_coupled_model", "fit_coupled_levels", "fit_coupled", "check_fit",
           "coupled_knowledge", "box_knowledge", "check_design", "COUPLED_FITS", "COUPLED_FIT", "COUPLED_BOX",
           "SOURCE_DESIGNS", "COST_WEIGHT"]

COUPLED_FITS = ("steps", "levels")
"""How the coupled F_s is fitted (module docstring)."""
COUPLED_FIT = "levels"
"""The fit of the coupled F_s that the session, `rlks launch` and `rlks knowledge build` use, chosen
on the validation subjects at a typical variability (docs/prosthesis.md). The studies of the
deterministic plant were made with ``steps`` (`experiments.prosthesis.ProsthesisConfig.model_fit`)."""
SOURCE_DESIGNS = ("walk", "box")
"""Where the source subject walks for the coupled F_s (`check_design`): its random walk of random
adjustments, or one cycle at each impedance drawn in the box of starts (`COUPLED_BOX`)."""
COUPLED_BOX = 0.2
"""Where the source subject walks for that F_s: one cycle at each impedance drawn uniformly in
prescribed x (1 ± 0.2), the box the validation subjects' tuning started in
(`tasks.prosthesis.collect_source_box`, `box_knowledge`), chosen on them with the 30 % guard band
(docs/prosthesis.md); the studies of ``--source-design walk`` and the per-phase knowledge take the
source's random walk."""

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


def fit_coupled_levels(E: np.ndarray, A: np.ndarray, ridge: float = 1e-3) -> LinearDynamics:
    """The coupled F_s, x' = x + J u, with J fitted on the levels (module docstring): E (m, 4, 2) the
    normalised errors of the cycles walked, A (m, 4, 3) the impedance each was walked at as its
    offset from the prescribed one in steps (`tasks.prosthesis.collect_source_levels`). J by
    (slightly ridged) least squares of E on [A, 1], the intercept unshrunk and then dropped (the
    source's own errors at the prescribed impedance are not a step's effect). The model's one-step
    statistics, for the guard and the library (`LinearDynamics.change_moment`,
    ``prediction_variance``, ``heldout``), are those of the walk's consecutive cycles, x_k to
    x_{k+1} under u = a_{k+1} - a_k; the held-out ones from 5 contiguous folds of those transitions,
    each predicted by the J fitted on the cycles outside the fold's."""
    E, A = np.asarray(E, dtype=np.float64), np.asarray(A, dtype=np.float64)
    if E.ndim != 3 or E.shape[1:] != (4, 2) or A.shape != (E.shape[0], 4, 3):
        raise ValueError(f"levels have shapes E {E.shape}, A {A.shape}: expected (m, 4, 2), (m, 4, 3)")
    m = E.shape[0]
    if m < 15:  # 13 parameters per output, and the one-step residuals' variance needs m - 1 > 13
        raise ValueError(f"{m} cycles are too few for the levels fit of the coupled F_s (13 parameters "
                         "per output and a residual variance): give at least 15")
    e, a = E.reshape(m, 8), A.reshape(m, 12)
    phi = np.hstack([a, np.ones((m, 1))])
    reg = ridge * np.eye(13)
    reg[-1, -1] = 0.0  # never shrink the intercept

    def jacobian(rows: np.ndarray) -> np.ndarray:
        rows_phi = phi[rows]
        return np.linalg.solve(rows_phi.T @ rows_phi + reg, rows_phi.T @ e[rows])[:12].T  # (8, 12)

    x, u, xn = e[:-1], a[1:] - a[:-1], e[1:]
    J = jacobian(np.arange(m))
    model = LinearDynamics(np.hstack([np.eye(8), J, np.zeros((8, 1))]), 8, 12,
                           change_moment=np.mean((xn - x) ** 2, axis=0))
    n, p = x.shape[0], 13
    rss = np.sum((xn - model.predict_unchecked(x, u)) ** 2, axis=0)
    model.prediction_variance = rss / (n - p) * (1.0 + p / n)
    res = np.empty_like(xn)
    for idx in np.array_split(np.arange(n), 5):
        keep = np.ones(m, dtype=bool)
        keep[idx[0]:idx[-1] + 2] = False  # the cycles of the fold's transitions
        res[idx] = xn[idx] - x[idx] - u[idx] @ jacobian(np.flatnonzero(keep)).T
    model.heldout = heldout_of(res, knowledge_weights(TaskConfig()) ** 2)
    return model


def check_fit(fit: str, name: str = "fit") -> str:
    """``fit`` if it is one of `COUPLED_FITS`, else ValueError naming the setting ``name``."""
    if fit not in COUPLED_FITS:
        raise ValueError(f"{name} = {fit!r} is not allowed: one of {COUPLED_FITS}")
    return fit


def check_design(design: str, fit: str | None = None, name: str = "design", fit_name: str = "fit") -> str:
    """``design`` if it is one of `SOURCE_DESIGNS` and, where the coupled F_s is fitted as ``fit``,
    one that fit can take (the box's cycles are no steps: ``levels`` only); else ValueError naming
    the settings ``name`` and ``fit_name``."""
    if design not in SOURCE_DESIGNS:
        raise ValueError(f"{name} = {design!r} is not allowed: one of {SOURCE_DESIGNS}")
    if design == "box" and fit is not None and check_fit(fit, fit_name) != "levels":
        raise ValueError(f"{name} = 'box' needs {fit_name} = 'levels', got {fit!r}: the box's cycles are "
                         "no steps")
    return design


def fit_coupled(fit: str, samples: tuple[np.ndarray, np.ndarray, np.ndarray],
                levels: tuple[np.ndarray, np.ndarray] | None, ridge: float = 1e-3) -> LinearDynamics:
    """The coupled F_s fitted as ``fit`` says (`COUPLED_FITS`): on the walk's transitions ``samples``
    (X, U, Xn; `fit_coupled_model`) or on its ``levels`` (E, A; `fit_coupled_levels`)."""
    if check_fit(fit) == "steps":
        return fit_coupled_model(*samples, ridge=ridge)
    if levels is None:
        raise ValueError("the levels fit of the coupled F_s needs the walk's levels (E, A): none given")
    return fit_coupled_levels(*levels, ridge=ridge)


def coupled_knowledge(X: np.ndarray, U: np.ndarray, Xn: np.ndarray, meta: dict[str, Any] | None = None,
                      ridge: float = 1e-3, fit: str = "steps",
                      levels: tuple[np.ndarray, np.ndarray] | None = None) -> SquaredNextStateKnowledge:
    """The coupled F_s as a knowledge source (Q' = w ||F_s(x, u)||^2 over all phases) that saves,
    loads, fingerprints and travels in a bag like the per-phase one; the modes that use the model
    (ks-*, model) take its ``model``. Fitted as ``fit`` says (`fit_coupled`: on the transitions, or
    on ``levels`` (E, A) of the same walk); ``meta['fit']`` says which."""
    return _as_knowledge(fit_coupled(fit, (X, U, Xn), levels, ridge=ridge), fit, int(np.shape(X)[0]), meta)


def box_knowledge(E: np.ndarray, A: np.ndarray, meta: dict[str, Any] | None = None,
                  ridge: float = 1e-3) -> SquaredNextStateKnowledge:
    """`coupled_knowledge` of the source's cycles in the box of starts (`COUPLED_BOX`): F_s fitted on
    their levels E (m, 4, 2) and A (m, 4, 3) (`fit_coupled_levels`); ``meta['design']`` is ``box``."""
    return _as_knowledge(fit_coupled_levels(E, A, ridge=ridge), "levels", int(np.shape(E)[0]),
                         {"design": "box", **(meta or {})})


def _as_knowledge(model: LinearDynamics, fit: str, samples: int,
                  meta: dict[str, Any] | None) -> SquaredNextStateKnowledge:
    return SquaredNextStateKnowledge(model, -1.0, 1.0, weight=COST_WEIGHT,
                                     meta={"coupled": True, "fit": fit, "samples": samples, **(meta or {})})
