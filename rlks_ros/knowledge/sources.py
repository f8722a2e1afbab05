"""Where a knowledge server's (or a session's) knowledge comes from (`load_source`):

1. a knowledge file: an npz written by ``KnowledgeSource.save``;
2. a recorded MCAP session of the source subject. Per namespace of the bag, gait_features give
   x_k (errors / failure bounds, clipped to [-1, 1]) and applied_impedance (else the
   impedance_command answering cycle k - 1) gives p_k; each pair of consecutive cycles k, k + 1
   whose cycle k did not fail gives a transition (x_k, u_k = (p_{k+1} - p_k) / (0.05 |prescribed|),
   x_{k+1}) for every phase; then ``fit_phase_knowledge`` (needs at least 7 transitions). The
   coupled F_s is fitted as `knowledge.prosthesis.COUPLED_FIT` says: on the levels, every cycle
   that did not fail with its p_k (`levels_from_bag`), or on the transitions.

Knowledge built by walking a simulated source subject is the application's
(`rlks_ros.app.knowledge`): this package runs no simulator.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand

from rlks_ros.bag import read_messages
from rlks_ros.contract import FeatureSpec, prescribed_impedance
from rlks_ros.core.knowledge import KnowledgeLibrary, KnowledgeSource, load_knowledge
from rlks_ros.knowledge.prosthesis import COUPLED_FIT, coupled_knowledge, fit_phase_knowledge
from rlks_ros.rosutil import APPLIED, COMMAND, FEATURES, decode, impedance_from_msg
from rlks_ros.tuning.loop import features_from_msg
from rlks_ros.tuning.task import TaskConfig, assess

__all__ = ["transitions_from_bag", "levels_from_bag", "knowledge_from_bag", "load_source",
           "describe_knowledge"]


def _namespace(topic: str, name: str) -> str | None:
    if topic == name or topic.endswith("/" + name):
        return topic[: -len(name)]
    return None


def _bag_cycles(path: str | Path, prescribed: np.ndarray | None, action_scale: float,
                ) -> tuple[list[list[tuple[int, Any, np.ndarray | None]]], np.ndarray, np.ndarray]:
    """Per namespace of a recorded session, its cycles in order: (cycle, assessment, the impedance
    walked, or None where the bag has none); and the prescribed impedance and the width of a step
    (action_scale |prescribed|). Undecodable or invalid feature messages are skipped."""
    if prescribed is None:
        prescribed = prescribed_impedance()
    spec = FeatureSpec()
    prescribed = np.asarray(prescribed, dtype=np.float64).reshape(4, 3)
    scale = action_scale * np.abs(prescribed)
    feats: dict[str, dict[int, Any]] = {}
    applied: dict[str, dict[int, np.ndarray]] = {}
    commands: dict[str, dict[int, np.ndarray]] = {}
    for m in read_messages(path, decode="none"):
        for name, store in ((FEATURES, feats), (APPLIED, applied), (COMMAND, commands)):
            ns = _namespace(m.topic, name)
            if ns is None:
                continue
            try:
                if name == FEATURES:
                    s = features_from_msg(decode(m.data, GaitFeatures))
                    store.setdefault(ns, {})[s.cycle] = assess(s.errors, s.fell, s.reason, spec)
                else:
                    msg = decode(m.data, ImpedanceCommand)
                    store.setdefault(ns, {})[int(msg.cycle)] = impedance_from_msg(msg)
            except ValueError:
                pass
    out = []
    for ns, by_cycle in feats.items():
        app, cmd = applied.get(ns, {}), commands.get(ns, {})
        rows = []
        for k in sorted(by_cycle):
            p = app[k] if k in app else cmd.get(k - 1)
            rows.append((k, by_cycle[k], p))
        out.append(rows)
    return out, prescribed, scale


def transitions_from_bag(path: str | Path, prescribed: np.ndarray | None = None,
                         action_scale: float = TaskConfig().action_scale,
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-phase transitions (X (n, 4, 2), U (n, 4, 3), Xn (n, 4, 2)) of a recorded session
    (module docstring); undecodable or invalid feature messages are skipped."""
    namespaces, _, scale = _bag_cycles(path, prescribed, action_scale)
    return _transitions(namespaces, scale)


def levels_from_bag(path: str | Path, prescribed: np.ndarray | None = None,
                    action_scale: float = TaskConfig().action_scale) -> tuple[np.ndarray, np.ndarray]:
    """The levels of a recorded session (E (m, 4, 2), A (m, 4, 3), as
    `tasks.prosthesis.collect_source_levels` gives them): every cycle that did not fail, with the
    impedance it was walked at."""
    return _levels(*_bag_cycles(path, prescribed, action_scale))


def _transitions(namespaces: list, scale: np.ndarray) -> tuple[np.ndarray, ...]:
    X, U, Xn = [], [], []
    for rows in namespaces:
        for (k, a, p0), (k1, a1, p1) in zip(rows, rows[1:], strict=False):
            if k1 != k + 1 or a.failed or p0 is None or p1 is None:
                continue
            X.append(a.x)
            U.append((p1 - p0) / scale)
            Xn.append(a1.x)
    if not X:
        return np.zeros((0, 4, 2)), np.zeros((0, 4, 3)), np.zeros((0, 4, 2))
    return np.array(X), np.array(U), np.array(Xn)


def _levels(namespaces: list, prescribed: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    E, A = [], []
    for rows in namespaces:
        for _, a, p in rows:
            if not a.failed and p is not None:
                E.append(a.x)
                A.append((p - prescribed) / scale)
    return np.array(E).reshape(-1, 4, 2), np.array(A).reshape(-1, 4, 3)


def knowledge_from_bag(path: str | Path, prescribed: np.ndarray | None = None,
                       coupled: bool = False, fit: str = COUPLED_FIT) -> KnowledgeSource:
    """Fit the per-phase knowledge (or the coupled F_s, as ``fit`` says) to a recorded source session
    (module docstring); the bag is read once."""
    namespaces, prescribed, scale = _bag_cycles(path, prescribed, TaskConfig().action_scale)
    X, U, Xn = _transitions(namespaces, scale)
    need = 13 if coupled else 7
    if X.shape[0] < need:
        raise ValueError(f"{path}: {X.shape[0]} usable transitions (consecutive cycles, the first "
                         f"not failed, with their impedances); at least {need} are needed")
    meta = {"source": "bag", "bag": str(path), "transitions": int(X.shape[0])}
    if not coupled:
        return fit_phase_knowledge(X, U, Xn, meta=meta)
    return coupled_knowledge(X, U, Xn, meta, fit=fit, levels=_levels(namespaces, prescribed, scale))


def load_source(path: str, coupled: bool = False) -> KnowledgeSource:
    """The knowledge in a file (npz), or fitted to a recorded session (a path ending in ``.mcap``;
    ``coupled``: the coupled F_s of the model modes); ValueError for an empty path."""
    if not path:
        raise ValueError("knowledge: give a knowledge file (npz) or a recorded session (mcap)")
    return knowledge_from_bag(path, coupled=coupled) if str(path).endswith(".mcap") else load_knowledge(path)


def describe_knowledge(knowledge: KnowledgeSource) -> str:
    if isinstance(knowledge, KnowledgeLibrary):
        parts = [f"{n}: {describe_knowledge(s)}"
                 for n, s in zip(knowledge.names, knowledge.sources, strict=True)]
        return f"library of {len(knowledge)} sources: " + "; ".join(parts)
    meta = knowledge.meta
    src = meta.get("source", "?")
    fit = f", F_s on the {meta['fit']}" if "fit" in meta else ""
    if src == "simulation":
        return (f"prosthesis, body weight {meta.get('body_weight')} (simulation, "
                f"{meta.get('samples')} samples, seed {meta.get('seed')}{fit})")
    if src == "bag":
        return f"prosthesis, recorded session {meta.get('bag')} ({meta.get('transitions')} transitions{fit})"
    return f"prosthesis ({src}{fit})"

