"""Knowledge for a session or a launch: from a file or a recorded session, else built by walking
the simulated source subject (`rlks_ros.tasks.prosthesis.collect_source_samples`, about 5 s for
50 cycles; the coupled F_s on cycles in the box of starts, `collect_source_box`) and fitting it
(`rlks_ros.knowledge.prosthesis`); and the knowledge library of
`rlks knowledge build` / `list` (`core.knowledge.KnowledgeLibrary`: coupled F_s of several sources,
from which the tuner picks as a subject walks, `rlks_ros.tuning.library`)."""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import pickle
import tempfile
from importlib import metadata
from pathlib import Path
from typing import Any

from rlks_ros.core.knowledge import (
    KnowledgeLibrary,
    KnowledgeSource,
    PerAgentKnowledge,
    SquaredNextStateKnowledge,
    load_knowledge,
)
from rlks_ros.knowledge.prosthesis import (
    COUPLED_BOX,
    COUPLED_FIT,
    box_knowledge,
    check_design,
    coupled_knowledge,
    fit_phase_knowledge,
)
from rlks_ros.knowledge.sources import describe_knowledge, knowledge_from_bag, load_source
from rlks_ros.tasks.prosthesis import collect_source_box, collect_source_levels, collect_source_samples
from rlks_ros.tuning.library import library_models

__all__ = ["build_source_knowledge", "load_or_build", "default_coupled", "library_source", "add_to_library",
           "library_rows", "cache_dir", "CACHE_ENV"]

CACHE_ENV = "RLKS_CACHE_DIR"
"""The folder where knowledge built by simulation is kept (`cache_dir`); set empty, none is kept."""
_PACKAGES = ("rlks_ros", "sim_nodes")
"""The code a built source depends on: every .py and data file of these packages is in its key."""


def build_source_knowledge(body_weight: float = 0.10, samples: int = 50, seed: int = 0,
                           env_kwargs: dict[str, Any] | None = None, coupled: bool = False,
                           fit: str = COUPLED_FIT,
                           design: str = "box") -> PerAgentKnowledge | SquaredNextStateKnowledge:
    """Collect `samples` source cycles in simulation and fit the per-phase knowledge (the paper's, on
    the source's random walk), or with ``coupled`` the coupled F_s of the model modes (``fit``, one of
    `knowledge.prosthesis.COUPLED_FITS`): with ``design`` ``box`` and the levels fit on cycles in the
    box of starts (`knowledge.prosthesis.COUPLED_BOX`, the product's), else on the same walk; named by
    the body weight (``meta['name']``, what a tuner's status calls the source)."""
    meta = {"source": "simulation", "body_weight": body_weight, "seed": seed, "name": f"{body_weight:g}"}
    design = check_design(design, fit if coupled else None)  # the per-phase knowledge takes the walk
    if coupled and design == "box":
        box = (env_kwargs or {}) | {"init_noise": COUPLED_BOX}
        E, A = collect_source_box(body_weight, samples, seed, box)
        try:
            return box_knowledge(E, A, meta)
        except ValueError as e:  # too few cycles that did not fail
            raise ValueError(f"samples = {samples}: {len(E)} of the source's cycles in the box of starts "
                             f"did not fail; {e} that did not") from e
    X, U, Xn = collect_source_samples(body_weight, samples, seed, env_kwargs)
    if not coupled:
        return fit_phase_knowledge(X, U, Xn, meta=meta)
    # the same walk's levels: the walk is kept, so this walks nothing again
    levels = collect_source_levels(body_weight, samples, seed, env_kwargs)
    return coupled_knowledge(X, U, Xn, meta, fit=fit, levels=levels)


def cache_dir() -> Path | None:
    """Where `load_or_build` keeps what it built: ``$RLKS_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/rlks-ros/knowledge`` (``~/.cache/...``); None when ``RLKS_CACHE_DIR`` is set
    empty."""
    if CACHE_ENV in os.environ:
        return Path(os.environ[CACHE_ENV]) if os.environ[CACHE_ENV] else None
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "rlks-ros" / "knowledge"


@functools.cache
def _code_hash() -> str:
    """A hash of every source and data file of the packages a built source comes from, and of the
    versions of the libraries that compute it: any change of either makes a new cache key."""
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        spec = importlib.util.find_spec(pkg)
        assert spec is not None and spec.origin is not None, pkg
        root = Path(spec.origin).parent
        for f in sorted(root.rglob("*")):
            if f.suffix in (".py", ".json", ".yaml") and f.is_file() and "__pycache__" not in f.parts:
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
    for lib in ("numpy", "scipy", "pybullet", "gymnasium"):
        try:
            h.update(f"{lib}={metadata.version(lib)}".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{lib}=-".encode())
    h.update(os.environ.get("RLKS_NUMERICS", "").encode())  # the kernel choice (`rlks_ros.numerics`)
    return h.hexdigest()


def _cached_build(body_weight: float, samples: int, seed: int, coupled: bool,
                  variability: float) -> KnowledgeSource:
    """`build_source_knowledge`, remembered in `cache_dir` under a key of every argument and the
    code (`_code_hash`): the build is deterministic, and a session's start-up then loads in
    milliseconds what 200 source cycles take seconds to walk. The whole object is kept (pickle, this
    machine's own files), the fitted model's held-out residuals too, which a knowledge file does not
    carry. An unreadable entry is built again; an entry is written whole or not at all."""
    env = {"variability": float(variability)} if variability else None
    folder = cache_dir()
    if folder is None:
        return build_source_knowledge(body_weight, samples, seed, env, coupled=coupled)
    args = {"body_weight": float(body_weight), "samples": int(samples), "seed": int(seed),
            "coupled": bool(coupled), "variability": float(variability), "code": _code_hash()}
    path = folder / (hashlib.sha256(json.dumps(args, sort_keys=True).encode()).hexdigest()[:24] + ".pickle")
    if path.exists():
        try:
            knowledge = pickle.loads(path.read_bytes())
            if isinstance(knowledge, KnowledgeSource):
                return knowledge
        except Exception:  # noqa: BLE001 - cut short or damaged: build it again
            pass
    knowledge = build_source_knowledge(body_weight, samples, seed, env, coupled=coupled)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, suffix=".part", delete=False) as f:
            f.write(pickle.dumps(knowledge, protocol=pickle.HIGHEST_PROTOCOL))
        os.replace(f.name, path)
    except OSError:
        pass  # a cache that cannot be written is no cache
    return knowledge


def load_or_build(path: str = "", body_weight: float = 0.10, samples: int = 50, seed: int = 0,
                  coupled: bool = False, variability: float = 0.0) -> KnowledgeSource:
    """The knowledge in ``path`` (npz, or a recorded session .mcap), else built by simulation (the
    source subject's strides varying at ``variability``), or read from where an earlier build was
    kept (`cache_dir`; the same knowledge, bit for bit)."""
    if path:
        return load_source(path, coupled=coupled)
    return _cached_build(body_weight, samples, seed, coupled, variability)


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
