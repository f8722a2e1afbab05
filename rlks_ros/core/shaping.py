"""Knowledge weighting schedules alpha_i and the knowledge-shaped cost R' (paper eqs. 9-10).

Conventions used throughout the project: the paper's framework minimises a *cost*; an
environment that reports a reward r is used with stage cost R = -r.

The paper asks for a sequence 0 < alpha_i < 1 with alpha_i -> 0 and proposes alpha_i = alpha_0^i
with 0 < alpha_0 < 1 the *initial* weight. Both cannot hold at i = 0 (alpha_0^0 = 1), so the
default schedule here is alpha_i = alpha_0^(i+1), i = 0, 1, ...: the first iteration is weighted
by alpha_0 and the sequence stays inside (0, 1). The other schedules are alternatives a user may
want to compare; each is documented where it is defined.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = [
    "AlphaSchedule",
    "PowerSchedule",
    "ExponentialSchedule",
    "HarmonicSchedule",
    "LinearSchedule",
    "ConstantSchedule",
    "ZeroSchedule",
    "SCHEDULES",
    "make_schedule",
    "shaping_term",
    "shaped_cost",
    "potential_shaped_cost",
    "KnowledgeShaper",
    "PotentialShaper",
    "CostScaleShaper",
    "Shaper",
]


class AlphaSchedule(Protocol):
    """A knowledge weighting sequence alpha_i, i = 0, 1, 2, ... (paper Section IV-B)."""

    def __call__(self, i: int) -> float: ...


def _check_alpha0(alpha0: float) -> None:
    if not (math.isfinite(alpha0) and 0.0 <= alpha0 < 1.0):
        raise ValueError(f"alpha0 = {alpha0!r} is not allowed: it must lie in [0, 1)")


def _check_index(i: int) -> None:
    if i < 0:
        raise ValueError(f"iteration index i = {i!r} is not allowed: it must be >= 0")


@dataclass(frozen=True)
class PowerSchedule:
    """alpha_i = alpha_0^(i+1): the paper's alpha_0^i, shifted so that alpha at i = 0 is alpha_0.

    Geometric decay; with alpha_0 = 0.8 the weight falls below 1 % after 20 iterations, with
    alpha_0 = 0.5 after 6. This is the default everywhere.
    """

    alpha0: float

    def __post_init__(self) -> None:
        _check_alpha0(self.alpha0)

    def __call__(self, i: int) -> float:
        _check_index(i)
        return self.alpha0 ** (i + 1)


@dataclass(frozen=True)
class ExponentialSchedule:
    """alpha_i = alpha_0 * 2^(-i / half_life): geometric decay with a chosen half-life (iterations).

    The same family as the power schedule, but the decay speed is set apart from the start weight.
    """

    alpha0: float
    half_life: float = 20.0

    def __post_init__(self) -> None:
        _check_alpha0(self.alpha0)
        if not (math.isfinite(self.half_life) and self.half_life > 0):
            raise ValueError(f"half_life = {self.half_life!r} is not allowed: it must be > 0")

    def __call__(self, i: int) -> float:
        _check_index(i)
        return self.alpha0 * 2.0 ** (-i / self.half_life)


@dataclass(frozen=True)
class HarmonicSchedule:
    """alpha_i = alpha_0 / (1 + i / scale): slow (non-summable) decay, still alpha_i -> 0."""

    alpha0: float
    scale: float = 10.0

    def __post_init__(self) -> None:
        _check_alpha0(self.alpha0)
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale = {self.scale!r} is not allowed: it must be > 0")

    def __call__(self, i: int) -> float:
        _check_index(i)
        return self.alpha0 / (1.0 + i / self.scale)


@dataclass(frozen=True)
class LinearSchedule:
    """alpha_i = alpha_0 * max(0, 1 - i / horizon): reaches exactly 0 after `horizon` iterations."""

    alpha0: float
    horizon: int = 50

    def __post_init__(self) -> None:
        _check_alpha0(self.alpha0)
        if self.horizon < 1:
            raise ValueError(f"horizon = {self.horizon!r} is not allowed: it must be >= 1")

    def __call__(self, i: int) -> float:
        _check_index(i)
        return self.alpha0 * max(0.0, 1.0 - i / self.horizon)


@dataclass(frozen=True)
class ConstantSchedule:
    """alpha_i = alpha_0 for all i, alpha_0 in [0, 1]. Breaks alpha_i -> 0 (so Theorem 3 does not
    apply to RL-KS): an ablation there; potential-based shaping, being policy-invariant, uses it
    with weight 1."""

    alpha0: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha0) and 0.0 <= self.alpha0 <= 1.0):
            raise ValueError(f"alpha0 = {self.alpha0!r} is not allowed: it must lie in [0, 1]")

    def __call__(self, i: int) -> float:
        _check_index(i)
        return self.alpha0


@dataclass(frozen=True)
class ZeroSchedule:
    """alpha_i = 0: no knowledge (R_f = 0), the naive learner."""

    alpha0: float = 0.0

    def __call__(self, i: int) -> float:
        _check_index(i)
        return 0.0


SCHEDULES: dict[str, type] = {
    "power": PowerSchedule,
    "exponential": ExponentialSchedule,
    "harmonic": HarmonicSchedule,
    "linear": LinearSchedule,
    "constant": ConstantSchedule,
    "zero": ZeroSchedule,
}


def make_schedule(name: str, alpha0: float, **kwargs: float) -> AlphaSchedule:
    """Build a schedule by name (one of SCHEDULES)."""
    try:
        cls = SCHEDULES[name]
    except KeyError:
        raise ValueError(
            f"alpha schedule = {name!r} is not allowed: choose one of {sorted(SCHEDULES)}"
        ) from None
    return cls(alpha0, **kwargs)


def shaping_term(
    alpha: float,
    q_now: np.ndarray | float,
    q_next: np.ndarray | float,
    gamma: float,
    terminal: np.ndarray | bool = False,
) -> np.ndarray | float:
    """R_f = Q'_i(x_k, u_k) - gamma Q'_i(x_{k+1}, u_{k+1})  (eq. 9), with Q'_i = alpha_i * Q'.

    `q_now` and `q_next` are the *unweighted* knowledge values; `alpha` is alpha_i. At a terminal
    x_{k+1} (failure, goal) the task has no future, so Q'(x_{k+1}, .) is taken as 0: the shaping
    then telescopes to alpha * Q'(x_0, u_0) along any finite episode.
    """
    q_next_eff = np.where(terminal, 0.0, q_next)
    out = alpha * (np.asarray(q_now, dtype=float) - gamma * q_next_eff)
    return float(out) if np.ndim(out) == 0 else out


def shaped_cost(
    cost: np.ndarray | float,
    alpha: float,
    q_now: np.ndarray | float,
    q_next: np.ndarray | float,
    gamma: float,
    terminal: np.ndarray | bool = False,
) -> np.ndarray | float:
    """R' = R + R_f  (eq. 10), R_f from eq. 9 (see `shaping_term`)."""
    if alpha == 0.0:
        return cost
    return cost + shaping_term(alpha, q_now, q_next, gamma, terminal)


def potential_shaped_cost(
    cost: np.ndarray | float,
    phi_now: np.ndarray | float,
    phi_next: np.ndarray | float,
    gamma: float,
    terminal: np.ndarray | bool = False,
) -> np.ndarray | float:
    """Potential-based shaping (Ng, Harada & Russell 1999) in the cost convention.

    Ng et al. add F = gamma Phi(s') - Phi(s) to the reward. With reward = -cost and the reward
    potential Phi = -V' (V' a cost-to-go estimate from the source), the shaped cost is
    R + gamma V'(x') - V'(x). The optimal policy is unchanged (the shaped Q is Q - V'(x)); a
    terminal x' has potential 0, as Ng et al. require for episodic tasks.
    """
    phi_next_eff = np.where(terminal, 0.0, phi_next)
    out = cost + gamma * phi_next_eff - np.asarray(phi_now, dtype=float)
    return float(out) if np.ndim(out) == 0 else out


# --------------------------------------------------------------------------- shapers
class _ScheduledShaper:
    """What both shapers share: a knowledge source, gamma, a weight schedule over iterations i
    and the threshold below which the knowledge is not evaluated at all."""

    name = "shaper"

    def __init__(self, knowledge: KnowledgeLike, gamma: float, schedule: AlphaSchedule | None,
                 skip_below: float = 0.0) -> None:
        if not 0.0 < gamma < 1.0:
            raise ValueError(f"gamma = {gamma!r} is not allowed: it must lie in (0, 1)")
        self.knowledge = knowledge
        self.gamma = gamma
        self.schedule = schedule
        self.skip_below = skip_below

    def alpha(self, i: int) -> float:
        return 1.0 if self.schedule is None else self.schedule(i)

    def active(self, i: int) -> bool:
        w = self.alpha(i)
        return w > 0.0 and w >= self.skip_below

    def __call__(self, cost: np.ndarray, x: np.ndarray, u: np.ndarray, x_next: np.ndarray,
                 u_next: np.ndarray, terminal: np.ndarray, i: int,
                 policy: object | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Batch of transitions -> (R', R' - R)."""
        if not self.active(i):
            return cost, np.zeros_like(np.asarray(cost, dtype=float))
        shaped = self._shape(cost, x, u, x_next, u_next, terminal, self.alpha(i), policy)
        return shaped, np.asarray(shaped - cost, dtype=float)

    def _shape(self, cost: np.ndarray, x: np.ndarray, u: np.ndarray, x_next: np.ndarray,
               u_next: np.ndarray, terminal: np.ndarray, w: float, policy: object | None) -> np.ndarray:
        raise NotImplementedError


class KnowledgeShaper(_ScheduledShaper):
    """RL-KS shaping: R' = R + alpha_i [Q'(x_k, u_k) - gamma Q'(x_{k+1}, u_{k+1})]  (eqs. 9-10).

    `u_next` is the current policy's action at x_{k+1} (pi_i of eq. 14). Knowledge values of
    (x_k, u_k) and (x_{k+1}, u_{k+1}) are evaluated in one batched call. When alpha_i falls below
    `skip_below` the knowledge is not evaluated at all and R' = R: with values of order one the
    neglected term is then below `skip_below` times that order (a speed setting; 0 = never skip).
    """

    name = "rlks"

    def __init__(self, knowledge: KnowledgeLike, schedule: AlphaSchedule, gamma: float,
                 skip_below: float = 0.0) -> None:
        super().__init__(knowledge, gamma, schedule, skip_below)

    def _shape(self, cost: np.ndarray, x: np.ndarray, u: np.ndarray, x_next: np.ndarray,
               u_next: np.ndarray, terminal: np.ndarray, w: float, policy: object | None) -> np.ndarray:
        n = np.shape(cost)[0]
        xs = np.concatenate([np.asarray(x), np.asarray(x_next)])
        us = np.concatenate([np.asarray(u), np.asarray(u_next)])
        q = self.knowledge.value(xs, us, policy)
        return cost + shaping_term(w, q[:n], q[n:], self.gamma, terminal)


class PotentialShaper(_ScheduledShaper):
    """Potential-based shaping (Ng et al. 1999) with the state potential Phi_i = w_i V'(x).

    V'(x) is the knowledge's state value (`state_value`: min_u Q_s for a table, Q'(x, pi_i(x))
    for a model rollout). The weight w_i follows a schedule (default: constant 1, Ng's form); a
    decaying schedule gives the same knowledge and the same decay as RL-KS, so the two differ
    only in the form of the shaping term. A potential that changes with i or with pi_i is a
    dynamic potential (Devlin & Kudenko 2012); invariance holds because both states of a
    transition are evaluated with the same potential.
    """

    name = "pbrs"

    def __init__(self, knowledge: KnowledgeLike, gamma: float,
                 schedule: AlphaSchedule | None = None, skip_below: float = 0.0) -> None:
        super().__init__(knowledge, gamma, schedule, skip_below)

    def _potentials(self, x: np.ndarray, x_next: np.ndarray, w: float,
                    policy: object | None) -> tuple[np.ndarray, np.ndarray]:
        """(Phi(x_k), Phi(x_{k+1})) = w V' of both states, in one call of the knowledge."""
        n = np.shape(x)[0]
        phi = w * self.knowledge.state_value(np.concatenate([np.asarray(x), np.asarray(x_next)]), policy)
        return phi[:n], phi[n:]

    def _shape(self, cost: np.ndarray, x: np.ndarray, u: np.ndarray, x_next: np.ndarray,
               u_next: np.ndarray, terminal: np.ndarray, w: float, policy: object | None) -> np.ndarray:
        phi_now, phi_next = self._potentials(x, x_next, w, policy)
        return potential_shaped_cost(cost, phi_now, phi_next, self.gamma, terminal)

    def shaped_and_target(self, cost: np.ndarray, x: np.ndarray, x_next: np.ndarray,
                          terminal: np.ndarray, i: int,
                          policy: object | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R', R' - R, -Phi at the actor's state): the shaped cost as `__call__` gives it, and
        eq. 77's target U_c = -Phi(x_{k+1}) (-Phi(x_k) where terminal), since the shaped Q is
        Q - Phi; the potentials are evaluated once for both. Call only when `active(i)`."""
        phi_now, phi_next = self._potentials(x, x_next, self.alpha(i), policy)
        shaped = potential_shaped_cost(cost, phi_now, phi_next, self.gamma, terminal)
        return shaped, np.asarray(shaped - cost, dtype=float), -np.where(terminal, phi_now, phi_next)


class CostScaleShaper(_ScheduledShaper):
    """A control, not a method: R' = (1 + alpha_i) R, no knowledge at all.

    With Q' = Q* of the target and the greedy successor, RL-KS's R_f equals alpha_i R (see
    `tests/core/test_core_theorems.py`), so this is what RL-KS reduces to when its knowledge is
    exact; a gain that this control also shows is not a gain from the knowledge."""

    name = "cost-scaled"

    def __init__(self, schedule: AlphaSchedule, gamma: float) -> None:
        super().__init__(None, gamma, schedule)  # type: ignore[arg-type]

    def _shape(self, cost: np.ndarray, x: np.ndarray, u: np.ndarray, x_next: np.ndarray,
               u_next: np.ndarray, terminal: np.ndarray, w: float, policy: object | None) -> np.ndarray:
        return (1.0 + w) * np.asarray(cost, dtype=float)


class KnowledgeLike(Protocol):
    """What a shaper needs of a knowledge source (see `knowledge.KnowledgeSource`)."""

    def value(self, x: np.ndarray, u: np.ndarray, policy: object | None = None) -> np.ndarray: ...

    def state_value(self, x: np.ndarray, policy: object | None = None) -> np.ndarray: ...


Shaper = KnowledgeShaper | PotentialShaper | CostScaleShaper
