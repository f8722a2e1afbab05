"""Knowledge for a session or a launch: from a file or a recorded session, else built by walking
the simulated source subject (`rlks_ros.tasks.prosthesis.collect_source_samples`, about 5 s for
50 cycles) and fitting it (`rlks_ros.knowledge.prosthesis`); and the knowledge library of
`rlks knowledge build` / `list` (`core.knowledge.KnowledgeLibrary`: coupled F_s of several sources,
from which the tuner picks as a subject walks, `rlks_ros.tuning.library`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rlks_ros.core.knowledge import (
    KnowledgeLibrary,
    KnowledgeSource,
    PerAgentKnowledge,
    SquaredNextStateKnowledge,
    load_knowledge,
)
from rlks_ros.knowledge.prosthesis import coupled_knowledge, fit_phase_knowledge
from rlks_ros.knowledge.sources import describe_knowledge, knowledge_from_bag, load_source
from rlks_ros.tasks.prosthesis import collect_source_samples
from rlks_ros.tuning.library import library_models

__all__ = ["build_source_knowledge", "load_or_build", "default_coupled", "library_source", "add_to_library",
           "library_rows"]


def build_source_knowledge(body_weight: float = 0.10, samples: int = 50, seed: int = 0,
                           env_kwargs: dict[str, Any] | None = None,
                           coupled: bool = False) -> PerAgentKnowledge | SquaredNextStateKnowledge:
    """Collect `samples` source cycles in simulation and fit the per-phase knowledge (the paper's),
    or with ``coupled`` the coupled F_s of the model modes, on the same cycles; named by the body
    weight (``meta['name']``, what a tuner's status calls the source)."""
    X, U, Xn = collect_source_samples(body_weight, samples, seed, env_kwargs)
    meta = {"source": "simulation", "body_weight": body_weight, "seed": seed, "name": f"{body_weight:g}"}
    return coupled_knowledge(X, U, Xn, meta) if coupled else fit_phase_knowledge(X, U, Xn, meta=meta)


def load_or_build(path: str = "", body_weight: float = 0.10, samples: int = 50, seed: int = 0,
                  coupled: bool = False, variability: float = 0.0) -> KnowledgeSource:
    """The knowledge in ``path`` (npz, or a recorded session .mcap), else built by simulation (the
    source subject's strides varying at ``variability``)."""
    if path:
        return load_source(path, coupled=coupled)
    env = {"variability": float(variability)} if variability else None
    return build_source_knowledge(body_weight, samples, seed, env, coupled=coupled)


def default_coupled(seed: int = 0, samples: int | None = None) -> KnowledgeSource:
    """The coupled F_s a session builds by default (`SessionConfig`: its source subject walking at
    its variability for its ``knowledge_samples`` cycles, or ``samples``); what `rlks launch` serves
    and the benchmark of the product's decision uses."""
    from rlks_ros.app.session.config import SessionConfig  # noqa: PLC0415

    s = SessionConfig()
    return load_or_build("", s.source_weight, samples or s.knowledge_samples, seed, coupled=True,
                         variability=s.variability)


def library_source(name: str = "", body_weight: float = 0.10, bag: str = "", samples: int = 200,
                   seed: int = 0, variability: float = 1.0) -> SquaredNextStateKnowledge:
    """One library source: the coupled F_s fitted to a recorded session ``bag``, else to ``samples``
    cycles of the simulated subject ``body_weight`` walking at ``variability``; named ``name``
    (default: the bag's stem, or the body weight)."""
    if bag:
        kn = knowledge_from_bag(bag, coupled=True)
        kn.meta["name"] = name or Path(bag).stem
    else:
        kn = load_or_build("", body_weight, samples, seed, coupled=True, variability=variability)
        kn.meta |= {"name": name or kn.meta["name"], "variability": float(variability)}
    return kn


def add_to_library(path: str | Path, source: KnowledgeSource) -> KnowledgeLibrary:
    """Add ``source`` to the library file ``path`` (made when missing) and save it; a source of the
    same name is replaced in its place. The library's first source is the one a tuner starts with.
    Returns the library as saved."""
    path = Path(path)
    sources: list[KnowledgeSource] = []
    if path.exists():
        old = load_knowledge(path)
        if not isinstance(old, KnowledgeLibrary):
            raise ValueError(f"{str(path)!r} holds {describe_knowledge(old)}, not a knowledge library")
        sources = old.sources
    names = [s.meta["name"] for s in sources]
    if source.meta["name"] in names:
        sources[names.index(source.meta["name"])] = source
    else:
        sources.append(source)
    library = KnowledgeLibrary(sources)
    library_models(library)  # every source has its coupled F_s, else ValueError naming it
    library.save(path)
    return library


def library_rows(library: KnowledgeLibrary) -> list[dict[str, Any]]:
    """A row per source for `rlks knowledge list`: name, version, samples, what it is."""
    return [{"name": name, "version": src.fingerprint(), "samples": src.meta.get("samples"),
             "source": describe_knowledge(src)}
            for name, src in zip(library.names, library.sources, strict=True)]
