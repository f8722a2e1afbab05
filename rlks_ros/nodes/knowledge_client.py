"""The tuner's side of the knowledge server: ``get_knowledge_info`` polled until answered, and one
asynchronous ``query_knowledge`` at a time with a timeout (call_async, a done callback and a
one-shot timer: the executor is never blocked). The answer comes back through the callback given
to `KnowledgeClient.ask`: the values, or None and the reason the update goes on without them."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.node import Node
from rlks_msgs.srv import GetKnowledgeInfo, QueryKnowledge

from rlks_ros.contract import INFO, N_PHASES, QUERY
from rlks_ros.nodes.tuner_params import ACTION_DIM, STATE_DIM

__all__ = ["KnowledgeClient", "Answer"]

Answer = Callable[[np.ndarray | None, str], None]
"""``answer(values, note)``: the 2 x 4 unweighted Q' values, or None with the reason."""


class KnowledgeClient:
    """Clients of the knowledge server's two services on ``node``."""

    def __init__(self, node: Node, timeout: float, poll_info: bool) -> None:
        self.node = node
        self.timeout = timeout
        self.version = ""
        """The server's knowledge version, once get_knowledge_info (or a query) told it."""
        self.problem = ""
        """Why the server's knowledge is not used (wrong dimensions), else empty."""
        self._query = node.create_client(QueryKnowledge, QUERY)
        self._info = node.create_client(GetKnowledgeInfo, INFO)
        self._timer = node.create_timer(timeout, self._on_timeout, autostart=False)
        self._info_timer = node.create_timer(0.2, self._poll_info) if poll_info else None
        self._info_future: tuple[Any, float] | None = None
        self._inflight: tuple[Any, Answer] | None = None

    def set_timeout(self, timeout: float) -> None:
        self.timeout = timeout
        self._timer.timer_period_ns = int(timeout * 1e9)

    def ask(self, query: tuple[np.ndarray, np.ndarray, np.ndarray], answer: Answer) -> None:
        """Ask for Q' at (states (8, 2), actions (8, 3), phases (8,)); ``answer`` is called once,
        possibly before this returns (no server, wrong knowledge)."""
        if self.problem:
            answer(None, f"no knowledge ({self.problem}): alpha treated as 0")
            return
        if not self._query.service_is_ready():
            answer(None, "no knowledge server (query_knowledge not available): alpha treated as 0")
            return
        states, actions, phases = query
        req = QueryKnowledge.Request()
        req.batch = int(states.shape[0])
        req.state_dim = STATE_DIM
        req.action_dim = ACTION_DIM
        req.states = states.astype(np.float64).reshape(-1).tolist()
        req.actions = actions.astype(np.float64).reshape(-1).tolist()
        req.phases = [int(p) for p in phases]
        future = self._query.call_async(req)
        self._inflight = (future, answer)
        self._timer.reset()
        future.add_done_callback(self._on_answer)

    def _on_answer(self, future: Any) -> None:
        if self._inflight is None or self._inflight[0] is not future:
            return  # answered after the timeout: already handled without knowledge
        self._timer.cancel()
        answer = self._inflight[1]
        self._inflight = None
        try:
            resp = future.result()
        except Exception as exc:  # noqa: BLE001
            resp, err = None, str(exc)
        else:
            err = "no answer" if resp is None else resp.message
        if resp is not None and resp.success and len(resp.values) == 2 * N_PHASES:
            self.version = resp.knowledge_version
            answer(np.asarray(resp.values, dtype=np.float64), "")
        else:
            answer(None, f"knowledge query failed ({err}): alpha treated as 0")

    def _on_timeout(self) -> None:
        self._timer.cancel()
        if self._inflight is None:
            return
        future, answer = self._inflight
        self._inflight = None
        self._query.remove_pending_request(future)
        answer(None, f"knowledge server slower than {self.timeout:g} s: alpha treated as 0")

    def _poll_info(self) -> None:
        if not self.node.context.ok():
            return  # shutting down (SIGINT/SIGTERM): the clients are no longer valid
        if self._info_future is not None:
            future, asked = self._info_future
            if time.monotonic() - asked < 2.0:
                return
            self._info.remove_pending_request(future)  # never answered (server gone): ask again
            self._info_future = None
        if not self._info.service_is_ready():
            return
        future = self._info.call_async(GetKnowledgeInfo.Request())
        self._info_future = (future, time.monotonic())
        future.add_done_callback(self._on_info)

    def _on_info(self, future: Any) -> None:
        if self._info_future is None or self._info_future[0] is not future:
            return
        self._info_future = None
        log = self.node.get_logger()
        try:
            info = future.result()
        except Exception as exc:  # noqa: BLE001 - a failed call is just "no answer yet"
            log.warning(f"get_knowledge_info failed: {exc}")
            return
        if info is None or not info.available:
            return
        dims = (info.state_dim, info.action_dim, info.num_phases)
        if dims != (STATE_DIM, ACTION_DIM, N_PHASES):
            self.problem = (f"knowledge dimensions (state, action, phases) = {dims}, not "
                            f"({STATE_DIM}, {ACTION_DIM}, {N_PHASES}): not used")
            log.error(self.problem)
        else:
            self.problem = ""
            self.version = info.knowledge_version
            log.info(f"knowledge server ready: version {info.knowledge_version}, {info.kind}, "
                     f"{info.source_task}")
        if self._info_timer is not None:
            self._info_timer.cancel()
