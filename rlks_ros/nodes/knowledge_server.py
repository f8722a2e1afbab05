"""Knowledge server node: answers QueryKnowledge with the source task's unweighted Q'(x, u).

Services (relative names): ``query_knowledge`` (rlks_msgs/QueryKnowledge: a batch of
(state, action, phase) -> Q' values and the knowledge version = the knowledge's fingerprint)
and ``get_knowledge_info`` (rlks_msgs/GetKnowledgeInfo: available, version, kind, dimensions).

Where the knowledge comes from (first that applies):

1. parameter ``knowledge_file``: an npz written by ``PerAgentKnowledge.save``;
2. parameter ``source_bag``: a recorded MCAP session of the source subject. Per namespace of the
   bag, gait_features give x_k (errors / failure bounds, clipped to [-1, 1]) and
   applied_impedance (else the impedance_command answering cycle k - 1) gives p_k; each pair of
   consecutive cycles k, k + 1 whose cycle k did not fail gives a transition
   (x_k, u_k = (p_{k+1} - p_k) / (0.05 |prescribed|), x_{k+1}) for every phase; then
   ``fit_phase_knowledge`` (needs at least 7 transitions);
3. otherwise ``build_source_knowledge(source_body_weight, samples, seed)`` in simulation
   (about 5 s for 50 samples; done in a background thread, ``get_knowledge_info`` answers
   available = false and queries fail until it is ready).

Run alone: ``rlks-knowledge-server --ros-args --params-file rlks_ros/params/knowledge_server.yaml``.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.node import Node
from rlks_msgs.msg import GaitFeatures, ImpedanceCommand
from rlks_msgs.srv import GetKnowledge, GetKnowledgeInfo, QueryKnowledge

from rlks_ros.bag import read_messages
from rlks_ros.contract import FETCH, FeatureSpec, prescribed_impedance
from rlks_ros.core.knowledge import (
    KnowledgeSource,
    PerAgentKnowledge,
    knowledge_to_bytes,
    load_knowledge,
    values_by_agent,
)
from rlks_ros.prosthesis_knowledge import build_source_knowledge, coupled_knowledge, fit_phase_knowledge
from rlks_ros.rosutil import (
    APPLIED,
    COMMAND,
    FEATURES,
    INFO,
    QUERY,
    declare_config,
    decode,
    frange,
    impedance_from_msg,
    irange,
    param,
    spin_node,
)
from rlks_ros.tuning.loop import features_from_msg
from rlks_ros.tuning.task import assess

__all__ = [
    "KnowledgeServerConfig", "KnowledgeServer", "check_query",
    "transitions_from_bag", "knowledge_from_bag", "load_or_build", "describe_knowledge", "main",
]

MAX_BATCH = 100_000


@dataclass(frozen=True)
class KnowledgeServerConfig:
    """Defaults of the knowledge server; each field is a read-only ROS parameter."""

    knowledge_file: str = field(default="", metadata=param(
        "knowledge npz (PerAgentKnowledge.save); empty: source_bag or simulation"))
    source_bag: str = field(default="", metadata=param(
        "MCAP bag of a source session to fit the knowledge from; empty: simulation"))
    source_body_weight: float = field(default=0.10, metadata=param(
        "body weight of the simulated source subject (normalised)",
        floating_point_range=frange(0.05, 0.15)))
    samples: int = field(default=50, metadata=param(
        "source gait cycles simulated per phase for the fit", integer_range=irange(7, 100000)))
    seed: int = field(default=0, metadata=param(
        "seed of the simulated source cycles", integer_range=irange(0, 2**31 - 1)))
    save_to: str = field(default="", metadata=param(
        "write the loaded or built knowledge to this npz (empty: do not write)"))


# --------------------------------------------------------------------------------------------
# ROS-free pieces, shared with the session and `rlks replay --retune`


def knowledge_dims(knowledge: KnowledgeSource) -> tuple[int, int, int]:
    """(state_dim, action_dim, num_phases) of a knowledge source."""
    sources = knowledge.sources if isinstance(knowledge, PerAgentKnowledge) else [knowledge]
    model = getattr(sources[0], "model", None)
    state_dim = int(getattr(model, "state_dim", 2))
    action_dim = int(getattr(model, "action_dim", 3))
    return state_dim, action_dim, len(sources) if isinstance(knowledge, PerAgentKnowledge) else 0


def check_query(knowledge: KnowledgeSource, batch: int, state_dim: int, action_dim: int,
                states: Iterable[float], actions: Iterable[float], phases: Iterable[int]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The request's arrays, shaped (batch, state_dim), (batch, action_dim), (batch,); ValueError
    naming the problem (sizes, dimensions, phase indices, non-finite values)."""
    sd, ad, n_phases = knowledge_dims(knowledge)
    if not 1 <= batch <= MAX_BATCH:
        raise ValueError(f"batch = {batch}: allowed 1 .. {MAX_BATCH}")
    if (state_dim, action_dim) != (sd, ad):
        raise ValueError(f"state_dim, action_dim = {state_dim}, {action_dim}; the knowledge has {sd}, {ad}")
    s = np.asarray(states, dtype=np.float64)
    a = np.asarray(actions, dtype=np.float64)
    p = np.asarray(phases, dtype=np.int64)
    if s.size != batch * sd or a.size != batch * ad:
        raise ValueError(f"{s.size} state and {a.size} action values for batch {batch}: expected "
                         f"{batch * sd} and {batch * ad}")
    if n_phases:
        if p.size != batch:
            raise ValueError(f"{p.size} phase indices for batch {batch}: one per pair needed")
        if p.size and (p.min() < 0 or p.max() >= n_phases):
            raise ValueError(f"phase indices {sorted(set(p.tolist()))}: allowed 0 .. {n_phases - 1}")
    elif p.size:
        raise ValueError("this knowledge has no phases: leave phases empty")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(a))):
        raise ValueError("states or actions contain non-finite values")
    return s.reshape(batch, sd), a.reshape(batch, ad), p


def _namespace(topic: str, name: str) -> str | None:
    if topic == name or topic.endswith("/" + name):
        return topic[: -len(name)]
    return None


def transitions_from_bag(path: str | Path, prescribed: np.ndarray | None = None,
                         action_scale: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def load_or_build(knowledge_file: str = "", source_bag: str = "", body_weight: float = 0.10,
                  samples: int = 50, seed: int = 0, coupled: bool = False) -> KnowledgeSource:
    """The knowledge from a file, else from a bag, else by simulation (module docstring). A
    ``knowledge_file`` ending in ``.mcap`` is taken as a bag. ``coupled``: the coupled F_s of the
    model modes (from a bag or by simulation; a file holds whichever was saved)."""
    if knowledge_file and knowledge_file.endswith(".mcap"):
        knowledge_file, source_bag = "", knowledge_file
    if knowledge_file:
        return load_knowledge(knowledge_file)
    if source_bag:
        return knowledge_from_bag(source_bag, coupled=coupled)

    return build_source_knowledge(body_weight, samples, seed, coupled=coupled)


def describe_knowledge(knowledge: KnowledgeSource) -> str:
    meta = knowledge.meta
    src = meta.get("source", "?")
    if src == "simulation":
        return (f"prosthesis, body weight {meta.get('body_weight')} (simulation, "
                f"{meta.get('samples')} samples, seed {meta.get('seed')})")
    if src == "bag":
        return f"prosthesis, recorded session {meta.get('bag')} ({meta.get('transitions')} transitions)"
    return f"prosthesis ({src})"


# --------------------------------------------------------------------------------------------
# The node


class KnowledgeServer(Node):
    """Serves ``query_knowledge`` and ``get_knowledge_info``. ``knowledge`` given here is served
    as is (the session passes the knowledge it embeds in the bag); otherwise the parameters say
    where it comes from (module docstring)."""

    def __init__(self, config: KnowledgeServerConfig | None = None, *,
                 knowledge: KnowledgeSource | None = None, node_name: str = "knowledge_server",
                 background: bool = True, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.cfg: KnowledgeServerConfig = declare_config(self, config or KnowledgeServerConfig())
        self._lock = threading.Lock()
        self._knowledge: KnowledgeSource | None = None
        self._version = ""
        self._error = ""
        self._thread: threading.Thread | None = None
        self.queries = 0
        self.create_service(QueryKnowledge, QUERY, self._on_query)
        self.create_service(GetKnowledgeInfo, INFO, self._on_info)
        self.create_service(GetKnowledge, FETCH, self._on_fetch)
        if knowledge is not None:
            self._set(knowledge)
        elif self.cfg.knowledge_file or self.cfg.source_bag:
            self._set(load_or_build(self.cfg.knowledge_file, self.cfg.source_bag))
        elif background:
            self.get_logger().info(
                f"building knowledge by simulation (body weight {self.cfg.source_body_weight}, "
                f"{self.cfg.samples} samples, seed {self.cfg.seed}) in the background")
            self._thread = threading.Thread(target=self._build, name="knowledge-build", daemon=True)
            self._thread.start()
        else:
            self._build()

    def _build(self) -> None:
        try:
            kn = load_or_build(body_weight=self.cfg.source_body_weight, samples=self.cfg.samples,
                               seed=self.cfg.seed)
        except Exception as exc:  # noqa: BLE001 - reported by get_knowledge_info
            self._error = f"building the knowledge failed: {exc}"
            self.get_logger().error(self._error)
            return
        self._set(kn)

    def _set(self, knowledge: KnowledgeSource) -> None:
        version = knowledge.fingerprint()
        with self._lock:
            self._knowledge, self._version = knowledge, version
        if self.cfg.save_to:
            knowledge.save(self.cfg.save_to)
        self.get_logger().info(f"knowledge {version} ready: {describe_knowledge(knowledge)}")

    @property
    def knowledge(self) -> KnowledgeSource | None:
        with self._lock:
            return self._knowledge

    @property
    def version(self) -> str:
        with self._lock:
            return self._version

    def wait_ready(self, timeout: float | None = None) -> bool:
        if self._thread is not None:
            self._thread.join(timeout)
        return self.knowledge is not None

    def _on_query(self, request: QueryKnowledge.Request,
                  response: QueryKnowledge.Response) -> QueryKnowledge.Response:
        self.queries += 1
        kn, version = self.knowledge, self.version
        response.knowledge_version = version
        if kn is None:
            response.success = False
            response.message = self._error or "knowledge not loaded yet"
            return response
        try:
            s, a, p = check_query(kn, int(request.batch), int(request.state_dim),
                                  int(request.action_dim), request.states, request.actions,
                                  request.phases)
            values = values_by_agent(kn, s, a, p)
        except ValueError as exc:
            response.success = False
            response.message = str(exc)
            return response
        response.values = values.tolist()
        response.success = True
        return response

    def _loaded(self, response: Any) -> KnowledgeSource | None:
        """Fill ``available``, ``knowledge_version`` (or why not) of an info or fetch response."""
        kn = self.knowledge
        response.available = kn is not None
        if kn is None:
            response.message = self._error or "building the knowledge"
        else:
            response.knowledge_version = self.version
        return kn

    def _on_fetch(self, request: GetKnowledge.Request,
                  response: GetKnowledge.Response) -> GetKnowledge.Response:
        kn = self._loaded(response)
        if kn is not None:
            response.data = knowledge_to_bytes(kn)
        return response

    def _on_info(self, request: GetKnowledgeInfo.Request,
                 response: GetKnowledgeInfo.Response) -> GetKnowledgeInfo.Response:
        kn = self._loaded(response)
        if kn is None:
            return response
        sd, ad, n = knowledge_dims(kn)
        sources = kn.sources if isinstance(kn, PerAgentKnowledge) else [kn]
        response.kind = sources[0].kind
        response.state_dim, response.action_dim, response.num_phases = sd, ad, n
        response.source_task = describe_knowledge(kn)
        return response


def main(args: list[str] | None = None) -> None:
    """``rlks-knowledge-server [--ros-args -p knowledge_file:=k.npz -r __ns:=/subject1]``"""
    spin_node(KnowledgeServer, args)


if __name__ == "__main__":
    main()
