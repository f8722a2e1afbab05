"""Where a knowledge server's (or a session's) knowledge comes from (`load_source`):

1. a knowledge file: an npz written by ``KnowledgeSource.save``;
2. a recorded MCAP session of the source subject. Per namespace of the bag, gait_features give
   x_k (errors / failure bounds, clipped to [-1, 1]) and applied_impedance (else the
   impedance_command answering cycle k - 1) gives p_k; each pair of consecutive cycles k, k + 1
   whose cycle k did not fail gives a transition (x_k, u_k = (p_{k+1} - p_k) / (0.05 |prescribed|),
   x_{k+1}) for every phase; then ``fit_phase_knowledge`` (needs at least 7 transitions).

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
from rlks_ros.knowledge.prosthesis import coupled_knowledge, fit_phase_knowledge
from rlks_ros.rosutil import APPLIED, COMMAND, FEATURES, decode, impedance_from_msg
from rlks_ros.tuning.loop import features_from_msg
from rlks_ros.tuning.task import TaskConfig, assess

__all__ = ["transitions_from_bag", "knowledge_from_bag", "load_source", "describe_knowledge"]


def _namespace(topic: str, name: str) -> str | None:
    if topic == name or topic.endswith("/" + name):
        return topic[: -len(name)]
    return None


def transitions_from_bag(path: str | Path, prescribed: np.ndarray | None = None,
                         action_scale: float = TaskConfig().action_scale,
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-phase transitions (X (n, 4, 2), U (n, 4, 3), Xn (n, 4, 2)) of a recorded session
    (module docstring); undecodable or invalid feature messages are skipped."""
    if prescribed is None:
        prescribed = prescribed_impedance()
    spec = FeatureSpec()
    scale = action_scale * np.abs(np.asarray(prescribed, dtype=np.float64).reshape(4, 3))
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
    X, U, Xn = [], [], []
    for ns, by_cycle in feats.items():
        app, cmd = applied.get(ns, {}), commands.get(ns, {})

        def impedance_at(k: int, app=app, cmd=cmd) -> np.ndarray | None:
            return app[k] if k in app else cmd.get(k - 1)

        for k in sorted(by_cycle):
            if k + 1 not in by_cycle or by_cycle[k].failed:
                continue
            p0, p1 = impedance_at(k), impedance_at(k + 1)
            if p0 is None or p1 is None:
                continue
            X.append(by_cycle[k].x)
            U.append((p1 - p0) / scale)
            Xn.append(by_cycle[k + 1].x)
    if not X:
        return np.zeros((0, 4, 2)), np.zeros((0, 4, 3)), np.zeros((0, 4, 2))
    return np.array(X), np.array(U), np.array(Xn)


def knowledge_from_bag(path: str | Path, prescribed: np.ndarray | None = None,
                       coupled: bool = False) -> KnowledgeSource:
    """Fit the per-phase knowledge (or the coupled F_s) to a recorded source session (module docstring)."""
    X, U, Xn = transitions_from_bag(path, prescribed)
    need = 13 if coupled else 7
    if X.shape[0] < need:
        raise ValueError(f"{path}: {X.shape[0]} usable transitions (consecutive cycles, the first "
                         f"not failed, with their impedances); at least {need} are needed")
    meta = {"source": "bag", "bag": str(path), "transitions": int(X.shape[0])}
    return coupled_knowledge(X, U, Xn, meta) if coupled else fit_phase_knowledge(X, U, Xn, meta=meta)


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
    if src == "simulation":
        return (f"prosthesis, body weight {meta.get('body_weight')} (simulation, "
                f"{meta.get('samples')} samples, seed {meta.get('seed')})")
    if src == "bag":
        return f"prosthesis, recorded session {meta.get('bag')} ({meta.get('transitions')} transitions)"
    return f"prosthesis ({src})"

