"""Knowledge server node: answers QueryKnowledge with the source task's unweighted Q'(x, u).

Services (relative names): ``query_knowledge`` (rlks_msgs/QueryKnowledge: a batch of
(state, action, phase) -> Q' values and the knowledge version = the knowledge's fingerprint),
``get_knowledge_info`` (rlks_msgs/GetKnowledgeInfo: available, version, kind, dimensions) and
``get_knowledge`` (rlks_msgs/GetKnowledge: the knowledge file itself, for a tuner that evaluates
Q' locally; with ``which`` "coupled", the coupled source model F_s the modes ks-* and model run on,
or a library of them, `rlks knowledge build`, from which the tuner picks as the subject walks).
The server is where every knowledge mode takes its knowledge from: the tuner fetches it once, and
keeps it when the server goes away.

Where the knowledge comes from: a file or a recorded source session (`rlks_ros.knowledge.sources`),
or the knowledge handed over in process (the session's). Without one, ``get_knowledge_info``
answers available = false and queries fail; ``rlks launch`` builds a file by simulation first.

Run alone: ``rlks-knowledge-server --ros-args --params-file rlks_ros/params/knowledge_server.yaml``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rclpy.node import Node
from rlks_msgs.srv import GetKnowledge, GetKnowledgeInfo, QueryKnowledge

from rlks_ros.contract import FETCH
from rlks_ros.core.knowledge import (
    KnowledgeLibrary,
    KnowledgeSource,
    PerAgentKnowledge,
    knowledge_to_bytes,
    values_by_agent,
)
from rlks_ros.knowledge.sources import describe_knowledge, load_source
from rlks_ros.rosutil import INFO, QUERY, declare_config, param, spin_node
from rlks_ros.tuning.library import check_coupled_knowledge

__all__ = [
    "KnowledgeServerConfig", "KnowledgeServer", "check_query", "knowledge_dims", "main",
]

MAX_BATCH = 100_000


@dataclass(frozen=True)
class KnowledgeServerConfig:
    """Defaults of the knowledge server; each field is a read-only ROS parameter."""

    knowledge_file: str = field(default="", metadata=param(
        "knowledge npz (KnowledgeSource.save); empty: source_bag"))
    source_bag: str = field(default="", metadata=param(
        "MCAP bag of a source session to fit the knowledge from"))
    save_to: str = field(default="", metadata=param(
        "write the loaded knowledge to this npz (empty: do not write)"))
    coupled_file: str = field(default="", metadata=param(
        "npz of the coupled source model F_s, or a library of them (the modes ks-*, model fetch it with "
        "get_knowledge, "
        "which 'coupled'); empty: coupled_source_bag"))
    coupled_source_bag: str = field(default="", metadata=param(
        "MCAP bag of a source session to fit the coupled F_s from"))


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


class KnowledgeServer(Node):
    """Serves ``query_knowledge`` and ``get_knowledge_info``. ``knowledge`` given here is served
    as is (the session passes the knowledge it embeds in the bag); otherwise the parameters say
    where it comes from (module docstring)."""

    def __init__(self, config: KnowledgeServerConfig | None = None, *,
                 knowledge: KnowledgeSource | None = None, coupled: KnowledgeSource | None = None,
                 node_name: str = "knowledge_server", **node_kwargs: Any) -> None:
        """``knowledge``: the per-phase Q' to serve, ``coupled``: the coupled source model F_s (both
        in process, e.g. the session's); else the parameters say where they come from."""
        super().__init__(node_name, **node_kwargs)
        self.cfg: KnowledgeServerConfig = declare_config(self, config or KnowledgeServerConfig())
        self.knowledge: KnowledgeSource | None = None
        self.version = ""
        self.coupled: KnowledgeSource | None = None
        self.coupled_version = ""
        self._error = "no knowledge: set the parameter knowledge_file (npz) or source_bag (mcap)"
        self._coupled_error = ("no coupled source model: set the parameter coupled_file (npz) or "
                               "coupled_source_bag (mcap)")
        self.queries = 0
        self.fetches = 0
        self.create_service(QueryKnowledge, QUERY, self._on_query)
        self.create_service(GetKnowledgeInfo, INFO, self._on_info)
        self.create_service(GetKnowledge, FETCH, self._on_fetch)
        if knowledge is not None:
            self._set(knowledge)
        elif self.cfg.knowledge_file or self.cfg.source_bag:
            self._set(load_source(self.cfg.knowledge_file or self.cfg.source_bag))
        if coupled is None and (self.cfg.coupled_file or self.cfg.coupled_source_bag):
            coupled = load_source(self.cfg.coupled_file or self.cfg.coupled_source_bag, coupled=True)
        if coupled is not None:
            check_coupled_knowledge(coupled, describe_knowledge(coupled))
            self.coupled, self.coupled_version = coupled, coupled.fingerprint()
            self.get_logger().info(f"coupled source model {self.coupled_version} ready: "
                                   f"{describe_knowledge(coupled)}")
        if self.knowledge is None and self.coupled is None:
            self.get_logger().error(self._error + "; or coupled_file / coupled_source_bag")

    def _set(self, knowledge: KnowledgeSource) -> None:
        if isinstance(knowledge, KnowledgeLibrary):
            raise ValueError("a knowledge library is not one per-phase Q' (mode rlks): serve it as the "
                             "coupled knowledge (coupled_file), for the modes on the coupled F_s "
                             "(ks-*, model)")
        self.knowledge, self.version = knowledge, knowledge.fingerprint()
        if self.cfg.save_to:
            knowledge.save(self.cfg.save_to)
        self.get_logger().info(f"knowledge {self.version} ready: {describe_knowledge(knowledge)}")

    def _on_query(self, request: QueryKnowledge.Request,
                  response: QueryKnowledge.Response) -> QueryKnowledge.Response:
        self.queries += 1
        kn, version = self.knowledge, self.version
        response.knowledge_version = version
        if kn is None:
            response.success = False
            response.message = self._error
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
            response.message = self._error
        else:
            response.knowledge_version = self.version
        return kn

    def _on_fetch(self, request: GetKnowledge.Request,
                  response: GetKnowledge.Response) -> GetKnowledge.Response:
        self.fetches += 1
        which = str(request.which)
        if which == "coupled":
            response.available = self.coupled is not None
            if self.coupled is None:
                response.message = self._coupled_error
            else:
                response.knowledge_version = self.coupled_version
                response.data = knowledge_to_bytes(self.coupled)
            return response
        if which:
            response.available = False
            response.message = f"which = {which!r} is not allowed: '' (the per-phase Q') or 'coupled'"
            return response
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
