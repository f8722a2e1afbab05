"""Knowledge for a session or a launch: from a file or a recorded session, else built by walking
the simulated source subject (`rlks_ros.tasks.prosthesis.collect_source_samples`, about 5 s for
50 cycles) and fitting it (`rlks_ros.knowledge.prosthesis`)."""

from __future__ import annotations

from typing import Any

from rlks_ros.core.knowledge import KnowledgeSource, PerAgentKnowledge, SquaredNextStateKnowledge
from rlks_ros.knowledge.prosthesis import coupled_knowledge, fit_phase_knowledge
from rlks_ros.knowledge.sources import load_source
from rlks_ros.tasks.prosthesis import collect_source_samples

__all__ = ["build_source_knowledge", "load_or_build"]


def build_source_knowledge(body_weight: float = 0.10, samples: int = 50, seed: int = 0,
                           env_kwargs: dict[str, Any] | None = None,
                           coupled: bool = False) -> PerAgentKnowledge | SquaredNextStateKnowledge:
    """Collect `samples` source cycles in simulation and fit the per-phase knowledge (the paper's),
    or with ``coupled`` the coupled F_s of the model modes, on the same cycles."""
    X, U, Xn = collect_source_samples(body_weight, samples, seed, env_kwargs)
    meta = {"source": "simulation", "body_weight": body_weight, "seed": seed}
    return coupled_knowledge(X, U, Xn, meta) if coupled else fit_phase_knowledge(X, U, Xn, meta=meta)


def load_or_build(path: str = "", body_weight: float = 0.10, samples: int = 50, seed: int = 0,
                  coupled: bool = False, variability: float = 0.0) -> KnowledgeSource:
    """The knowledge in ``path`` (npz, or a recorded session .mcap), else built by simulation (the
    source subject's strides varying at ``variability``)."""
    if path:
        return load_source(path, coupled=coupled)
    env = {"variability": float(variability)} if variability else None
    return build_source_knowledge(body_weight, samples, seed, env, coupled=coupled)
