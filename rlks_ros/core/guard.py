"""A negative-transfer guard: a sequential test of whether the source knowledge fits the target.

The knowledge makes a prediction about every transition the learner sees on the target: a
Q-table predicts its own Bellman residual (zero for the task it was learned on, up to its
convergence), a dynamics model F_s predicts the next state. The guard accumulates how much
worse that prediction is on the target than on the source (one-sided CUSUM, Page 1954):

    S_k = max(0, S_{k-1} + e_k - m),    knowledge judged wrong once S_k > h,

with e_k the target's residual at step k, m the residual's mean on the source's own data (the
level at which the knowledge is "as right as it ever was"), and h the evidence needed, in the
residual's units. Once tripped it stays tripped: the learner turns its knowledge off (alpha_i =
0) and continues as plain RL. With knowledge that fits, S_k stays near 0; with wrong knowledge it
grows by about (e - m) per step and trips after h / (e - m) steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["NegativeTransferGuard", "UnexplainedShare", "unexplained_share", "MODEL_ALLOWANCE",
           "MODEL_THRESHOLD", "MODEL_CAP", "HeldOut", "heldout_residuals", "heldout_of", "standardized_miss"]

MODEL_ALLOWANCE = 0.5
"""m for a dynamics model's `unexplained_share`: a step counts as evidence against F_s once F_s
misses more than half of a typical source step."""
MODEL_THRESHOLD = 5.0
"""h for `unexplained_share`: ten steps' worth of that much excess."""
MODEL_CAP = 2.5
"""Largest `unexplained_share` one step counts with: a model whose effects are the wrong way round
misses two to four typical steps and trips in three steps; a single stumble cannot trip it."""


@dataclass
class NegativeTransferGuard:
    """One-sided CUSUM on the knowledge's residual on the target (see the module text)."""

    reference: float
    """m: the residual's mean on the source's own data."""
    threshold: float
    """h: accumulated excess residual at which the knowledge is judged wrong."""
    cap: float | None = None
    """Largest residual one step counts with (None: no limit): with a cap below m + h no single
    outlier (a stumble, a sensor glitch) can trip the guard; it takes several bad steps in a row."""
    statistic: float = field(default=0.0, init=False)
    """S_k."""
    steps: int = field(default=0, init=False)
    """Residuals seen."""
    tripped_at: int | None = field(default=None, init=False)
    """The step at which S_k first exceeded h (None while the knowledge is trusted)."""

    def __post_init__(self) -> None:
        for name in ("reference", "threshold"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"NegativeTransferGuard.{name} = {v!r} is not allowed: "
                                 "it must be finite and >= 0")
        if self.threshold == 0.0:
            raise ValueError("NegativeTransferGuard.threshold = 0 is not allowed: it must be > 0")
        if self.cap is not None and not (math.isfinite(self.cap) and self.cap > self.reference):
            raise ValueError(f"NegativeTransferGuard.cap = {self.cap!r} is not allowed: it must be finite "
                             f"and above the reference {self.reference!r}")

    @property
    def tripped(self) -> bool:
        return self.tripped_at is not None

    def update(self, residual: float) -> bool:
        """Add one residual e_k >= 0; returns True while the knowledge is still trusted.

        A non-finite residual counts as wrong knowledge (the prediction failed outright)."""
        if self.tripped:
            return False
        self.steps += 1
        r = float(residual)
        if not math.isfinite(r):
            self.statistic = math.inf
        else:
            if r < 0.0:
                raise ValueError(f"residual = {r!r} is not allowed: it must be >= 0 (a magnitude)")
            if self.cap is not None:
                r = min(r, self.cap)
            self.statistic = max(0.0, self.statistic + r - self.reference)
        if self.statistic > self.threshold:
            self.tripped_at = self.steps
            return False
        return True


class UnexplainedShare:
    """How much of a typical source step a dynamics model F_s missed on one observed step:

        e = sum_j w_j r_j^2 / sum_j w_j m_j

    with r = x' - F_s(x, u) the residual of the step, m the mean of (x' - x)^2 over F_s's source
    samples (`LinearDynamics.change_moment`) and w the weight of each state dimension. Averaged over
    the source's own samples e is the fit's unexplained share 1 - R^2; a model that predicts no
    change misses about 1, one whose effects are the wrong way round 2 to 4. The guard's residual
    for dynamics models (cart-pole, prosthesis). The denominator is fixed at construction, so a
    call costs one dot product (the cart-pole checks every 20 ms step)."""

    def __init__(self, change_moment: np.ndarray, weights: np.ndarray) -> None:
        m = np.asarray(change_moment, dtype=np.float64).reshape(-1)
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        den = float(np.sum(w * m))
        if not den > 0.0:
            raise ValueError(f"the typical source step has size {den!r}: the model's change_moment "
                             "must be > 0")
        self._v = w / den

    def __call__(self, residual: np.ndarray) -> float:
        r = np.asarray(residual, dtype=np.float64).reshape(-1)
        return float(self._v @ (r * r))


def unexplained_share(residual: np.ndarray, change_moment: np.ndarray, weights: np.ndarray) -> float:
    """`UnexplainedShare` for one step."""
    return UnexplainedShare(change_moment, weights)(residual)


def standardized_miss(residual: np.ndarray, variance: np.ndarray, weights: np.ndarray) -> float:
    """A step's miss in units of its own expected noise, for a person's strides:

        e = sum_j w_j r_j^2 / sum_j w_j v_j

    with r = x' - F_s(x, u) and v the variance r has where F_s is right (the noise of the two mean
    gaits it compares plus the model's own misfit). Where F_s is right e is about 1 whatever the
    step's size; a model that is wrong by more than the noise gives more. Unlike
    `unexplained_share` it is not a share of a typical source step, so small steps do not hide a
    wrong model: they only carry less evidence, as their noise says."""
    r = np.asarray(residual, dtype=np.float64).reshape(-1)
    v = np.asarray(variance, dtype=np.float64).reshape(-1)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    den = float(np.sum(w * v))
    if not den > 0.0:
        raise ValueError(f"the step's expected noise has size {den!r}: the variances must be > 0")
    return float(np.sum(w * r * r) / den)


@dataclass(frozen=True)
class HeldOut:
    """F_s's residuals on the source's own held-out samples (`heldout_residuals`)."""

    moment: np.ndarray
    """(n,) mean squared held-out residual of each output: the one-step error of a single cycle."""
    allowance: float
    """m for `standardized_miss`: the mean plus one SD of the held-out samples' own standardized miss
    (each with the variance ``moment``)."""
    samples: int


def heldout_residuals(fit: Callable[[np.ndarray, np.ndarray, np.ndarray], Any], x: np.ndarray, u: np.ndarray,
                      x_next: np.ndarray, weights: np.ndarray, folds: int = 5) -> HeldOut:
    """K-fold held-out residuals of the model ``fit`` builds on (x, u, x_next) (contiguous folds,
    each predicted by the model fitted on the others); the guard's allowance is calibrated on them."""
    x, u, x_next = (np.asarray(a, dtype=np.float64) for a in (x, u, x_next))
    n = x.shape[0]
    if not 2 <= folds <= n:
        raise ValueError(f"folds = {folds!r} is not allowed for {n} samples: 2 .. {n}")
    res = np.empty_like(x_next)
    for idx in np.array_split(np.arange(n), folds):
        keep = np.ones(n, dtype=bool)
        keep[idx] = False
        model = fit(x[keep], u[keep], x_next[keep])
        res[idx] = x_next[idx] - model.predict(x[idx], u[idx])
    return heldout_of(res, weights)


def heldout_of(residuals: np.ndarray, weights: np.ndarray) -> HeldOut:
    """`HeldOut` of one-step residuals (n, d) of held-out samples, however the folds were made."""
    res = np.asarray(residuals, dtype=np.float64)
    moment = np.mean(res**2, axis=0)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    z = (res**2 @ w) / float(w @ moment)
    return HeldOut(moment, float(z.mean() + z.std(ddof=1)), res.shape[0])
