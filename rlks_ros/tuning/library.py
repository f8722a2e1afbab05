"""Choosing the knowledge from a library of sources while a subject walks (ROS-free).

A library holds the coupled F_s of several source subjects (`core.knowledge.KnowledgeLibrary`):
x_{k+1} = x_k + J_s u_k (`tuning.model`). The tuner starts with the library's first source (the
product's usual one). Every step it takes is then a test of every source: the step's outcome, the
mean gait before (x, variance v) and after it (x', v'), is scored under each source as a Gaussian
one-step prediction with the variance v + v' + sigma_s^2, sigma_s^2 the source's own one-cycle
prediction variance (its misfit and its subject's stride noise on its own cycles):

    S_s = sum over the steps, over the 8 features, of r^2 / (v + v' + sigma_s^2) + log(v + v' + sigma_s^2),
    r = x' - x - J_s u,

-2 times the log-likelihood of the steps walked so far: the model's one-step residual, the quantity
the Gauss-Newton step relies on. Before each step is planned the selector switches to the source with
the lowest S when it is lower than the current source's by more than ``SelectionConfig.margin``
(default 2 ln 20: a likelihood ratio of 20, evidence that the other source explains the subject's
steps clearly better); never on fewer than ``SelectionConfig.min_steps`` steps.

Why not the subject's gait itself (how near each source's gait at the prescribed impedance is to
the new subject's): measured, the source nearest in body weight is the worse knowledge at the edges
of the range (docs/prosthesis.md), so what a source explains must be what the tuner uses of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.knowledge import KnowledgeLibrary

from .model import STATE_DIM, check_coupled

__all__ = ["SelectionConfig", "SourceSelector", "Switch", "library_models", "check_coupled_knowledge",
           "coupled_for_loop", "source_name"]

DEFAULT_MARGIN = 2.0 * math.log(20.0)
NOISES = ("common", "own")


@dataclass(frozen=True)
class SelectionConfig:
    """How the selector switches sources."""

    margin: float = DEFAULT_MARGIN
    """Switch when another source's score (-2 log-likelihood) is lower by more than this."""
    min_steps: int = 2
    """Steps scored before the first switch."""
    noise: str = "common"
    """The model noise sigma^2 in every source's score: 'common', the library's first source's for
    all (the sources are compared on their residuals alone), or 'own', each source's own (a source
    that fits its own subject worse then explains a larger miss as noise)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"SelectionConfig.margin = {self.margin!r} is not allowed: >= 0")
        if self.min_steps < 1:
            raise ValueError(f"SelectionConfig.min_steps = {self.min_steps!r} is not allowed: >= 1")
        if self.noise not in NOISES:
            raise ValueError(f"SelectionConfig.noise = {self.noise!r} is not allowed: one of {NOISES}")


@dataclass(frozen=True)
class Switch:
    """A change of source: at which gait cycle, from which source to which, after how many steps,
    and every source's score then."""

    cycle: int
    source: str
    previous: str
    steps: int
    scores: dict[str, float] = field(default_factory=dict)


def library_models(library: KnowledgeLibrary) -> dict[str, LinearDynamics]:
    """Name -> coupled F_s of every source of ``library``; ValueError naming a source without one."""
    out = {}
    for src in library.sources:
        name = str(src.meta["name"])
        try:
            out[name] = check_coupled(getattr(src, "model", None))
        except ValueError as exc:
            raise ValueError(f"library source {name!r}: {exc}") from None
    return out


class SourceSelector:
    """Scores a library's sources on the steps walked and picks one (module docstring)."""

    def __init__(self, models: dict[str, LinearDynamics], config: SelectionConfig | None = None) -> None:
        if not models:
            raise ValueError("the selector needs at least one source")
        self.names = list(models)
        self.models = [check_coupled(m) for m in models.values()]
        self.config = config or SelectionConfig()
        own = [np.full(STATE_DIM, 1e-9) if m.prediction_variance is None
               else np.maximum(m.prediction_variance, 1e-9) for m in self.models]
        self._var = own if self.config.noise == "own" else [own[0]] * len(own)
        self.score = np.zeros(len(self.models))
        """S_s of every source on the steps observed so far."""
        self.steps = 0
        self.current = 0
        self.history: list[Switch] = []
        """Every switch, in order."""

    @property
    def name(self) -> str:
        return self.names[self.current]

    @property
    def model(self) -> LinearDynamics:
        return self.models[self.current]

    def observe_step(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray, variance: np.ndarray) -> None:
        """One step's outcome: normalised mean gait ``x`` (8,) before it, the action ``u`` (12,), the
        mean gait ``x_next`` after it and the (8,) variance of ``x_next - x`` (0 for single cycles:
        the sources' own prediction variance is added)."""
        x, x_next, v = (np.asarray(a, dtype=np.float64).reshape(STATE_DIM) for a in (x, x_next, variance))
        u = np.asarray(u, dtype=np.float64).reshape(-1)
        if not all(np.all(np.isfinite(a)) for a in (x, u, x_next, v)):
            return
        for i, m in enumerate(self.models):
            var = np.maximum(v, 0.0) + self._var[i]
            r = x_next - m.predict(x.reshape(1, -1), u.reshape(1, -1))[0]
            self.score[i] += float(np.sum(r * r / var + np.log(var)))
        self.steps += 1

    def choose(self, cycle: int) -> Switch | None:
        """Before a step is planned: switch when another source explains the steps clearly better
        (module docstring); the `Switch`, or None when the source stays."""
        if self.steps < self.config.min_steps:
            return None
        best = int(np.argmin(self.score))
        if best == self.current or not self.score[self.current] - self.score[best] > self.config.margin:
            return None
        previous, self.current = self.name, best
        switch = Switch(int(cycle), self.name, previous, self.steps,
                        dict(zip(self.names, map(float, self.score), strict=True)))
        self.history.append(switch)
        return switch


def check_coupled_knowledge(knowledge: Any, what: str = "") -> None:
    """ValueError unless ``knowledge`` is what the modes on the coupled F_s run on: a coupled F_s, or a
    library whose every source has one (the error names the source); ``what`` describes it in the
    error."""
    if isinstance(knowledge, KnowledgeLibrary):
        library_models(knowledge)
    elif getattr(knowledge, "model", None) is None:
        raise ValueError("the coupled knowledge has no coupled source model F_s (model)"
                         + (f": {what}" if what else ""))


def coupled_for_loop(knowledge: Any) -> dict[str, Any]:
    """The `TuningLoop` arguments for a mode's coupled knowledge: ``library`` (a selector on all its
    sources, the first to start) for a `KnowledgeLibrary`, else ``model`` (its coupled F_s, None
    when it has none)."""
    if isinstance(knowledge, KnowledgeLibrary):
        return {"library": SourceSelector(library_models(knowledge))}
    return {"model": getattr(knowledge, "model", None)}


def source_name(knowledge: Any) -> str:
    """How a status names a single coupled source: its ``meta['name']``, else its version; empty
    for a library (its selector names the source in use) or no knowledge."""
    if knowledge is None or isinstance(knowledge, KnowledgeLibrary):
        return ""
    return str(knowledge.meta.get("name") or knowledge.fingerprint())
