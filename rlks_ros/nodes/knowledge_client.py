"""The tuner's side of the knowledge server.

- ``get_knowledge_info`` is polled (every second): it gives the knowledge's version and dimensions.
- Once the version is known, ``get_knowledge`` fetches the knowledge file itself. From then on Q'
  is evaluated here, with the server's own function (`core.knowledge.values_by_agent`), so the
  values are the server's bit for bit and an update costs no round trip. The file is fetched again
  only when the version changes; if the server goes away, the tuner keeps the knowledge it has.
- Until the file is here (or if fetching fails), each update asks ``query_knowledge``
  asynchronously, one call at a time, with a timeout (call_async, a done callback, a one-shot
  timer: the executor is never blocked).

The answer reaches the callback given to `KnowledgeClient.ask`: the values, or None and the reason
the update goes on without them.

The modes that run on the coupled source model F_s (ks-*, model) take it from the server too:
`KnowledgeClient.fetch_coupled` asks ``get_knowledge`` with ``which`` "coupled" every 0.2 s until the
server has answered with it, and hands it to its callback once. Everything runs on the node's
executor thread."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.node import Node
from rlks_msgs.srv import GetKnowledge, GetKnowledgeInfo, QueryKnowledge

from rlks_ros.contract import FEATURE_COLUMNS, FETCH, IMPEDANCE_COLUMNS, INFO, N_PHASES, QUERY
from rlks_ros.core.knowledge import KnowledgeSource, knowledge_from_bytes, values_by_agent
from rlks_ros.tuning.library import check_coupled_knowledge

__all__ = ["KnowledgeClient", "Answer"]

STATE_DIM, ACTION_DIM = len(FEATURE_COLUMNS), len(IMPEDANCE_COLUMNS)
"""The per-phase knowledge's state (peak and duration errors) and action (K, B, theta_e) sizes."""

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
        self.local: KnowledgeSource | None = None
        """The fetched knowledge (its version is `version`), evaluated here; None until fetched."""
        self._query = node.create_client(QueryKnowledge, QUERY)
        self._info = node.create_client(GetKnowledgeInfo, INFO)
        self._fetch = node.create_client(GetKnowledge, FETCH)
        self._timer = node.create_timer(timeout, self._on_timeout, autostart=False)
        self._info_timer = node.create_timer(0.2, self._poll_info) if poll_info else None
        self._info_future: tuple[Any, float] | None = None
        self._fetch_future: Any = None
        self._inflight: tuple[Any, Answer] | None = None
        self._coupled_timer: Any = None
        self._coupled_future: tuple[Any, float] | None = None
        self._coupled_done: Callable[[KnowledgeSource, str], None] | None = None
        self.coupled_problem = ""
        """Why the server has not given the coupled F_s yet (its answer), else empty."""

    def destroy(self) -> None:
        """Remove the clients and timers from the node (the tuner's lifecycle cleanup)."""
        for client in (self._query, self._info, self._fetch):
            self.node.destroy_client(client)
        for timer in (self._timer, self._info_timer, self._coupled_timer):
            if timer is not None:
                self.node.destroy_timer(timer)

    def set_timeout(self, timeout: float) -> None:
        self.timeout = timeout
        self._timer.timer_period_ns = int(timeout * 1e9)

    def ask(self, query: tuple[np.ndarray, np.ndarray, np.ndarray], answer: Answer) -> None:
        """Ask for Q' at (states (8, 2), actions (8, 3), phases (8,)); ``answer`` is called once,
        possibly before this returns (no server, wrong knowledge)."""
        if self.problem:
            answer(None, f"no knowledge ({self.problem}): alpha treated as 0")
            return
        if self.local is not None:
            try:
                values = values_by_agent(self.local, query[0], query[1], query[2])
            except ValueError as exc:
                answer(None, f"knowledge evaluation failed ({exc}): alpha treated as 0")
                return
            answer(values, "")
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
        elif info.knowledge_version != self.version or self.local is None:
            self.problem = ""
            if info.knowledge_version != self.version:
                log.info(f"knowledge server ready: version {info.knowledge_version}, {info.kind}, "
                         f"{info.source_task}")
                self.local = None  # a new version: the server answers until it is fetched
            self.version = info.knowledge_version
            self._request_file()
        if self._info_timer is not None:
            self._info_timer.timer_period_ns = int(1e9)  # from now on: watch for a new version

    def fetch_coupled(self, done: Callable[[KnowledgeSource, str], None]) -> None:
        """Fetch the coupled source model F_s from the server (module docstring); ``done(knowledge,
        version)`` is called once it is here."""
        self._coupled_done = done
        self._coupled_timer = self.node.create_timer(0.2, self._poll_coupled)
        self._poll_coupled()

    def _poll_coupled(self) -> None:
        if self._coupled_done is None or not self.node.context.ok():
            return
        if self._coupled_future is not None:
            future, asked = self._coupled_future
            if time.monotonic() - asked < 2.0:
                return
            self._fetch.remove_pending_request(future)  # never answered (server gone): ask again
            self._coupled_future = None
        if not self._fetch.service_is_ready():
            self.coupled_problem = "no knowledge server (get_knowledge not available)"
            return
        future = self._fetch.call_async(GetKnowledge.Request(which="coupled"))
        self._coupled_future = (future, time.monotonic())
        future.add_done_callback(self._on_coupled)

    def _on_coupled(self, future: Any) -> None:
        if self._coupled_future is None or self._coupled_future[0] is not future:
            return
        self._coupled_future = None
        try:
            resp = future.result()
            if resp is None or not resp.available:
                self.coupled_problem = resp.message if resp is not None else "no answer"
                return
            kn = knowledge_from_bytes(bytes(resp.data), resp.knowledge_version)
            check_coupled_knowledge(kn)
        except Exception as exc:  # noqa: BLE001 - asked again at the next poll
            self.coupled_problem = f"get_knowledge (coupled) failed: {exc}"
            self.node.get_logger().warning(self.coupled_problem, throttle_duration_sec=5.0)
            return
        done, self._coupled_done = self._coupled_done, None
        self.node.destroy_timer(self._coupled_timer)
        self._coupled_timer = None
        self.coupled_problem = ""
        self.version = resp.knowledge_version
        self.node.get_logger().info(f"coupled source model {self.version} fetched from the knowledge server")
        if done is not None:
            done(kn, resp.knowledge_version)

    def _request_file(self) -> None:
        if self._fetch_future is not None or not self._fetch.service_is_ready():
            return
        self._fetch_future = self._fetch.call_async(GetKnowledge.Request())
        self._fetch_future.add_done_callback(self._on_file)

    def _on_file(self, future: Any) -> None:
        self._fetch_future = None
        log = self.node.get_logger()
        try:
            resp = future.result()
            if resp is None or not resp.available:
                return
            kn = knowledge_from_bytes(bytes(resp.data), resp.knowledge_version)
        except Exception as exc:  # noqa: BLE001 - the server keeps answering queries instead
            log.warning(f"get_knowledge failed ({exc}): asking query_knowledge per update")
            return
        if resp.knowledge_version == self.version:
            self.local = kn
            log.info(f"knowledge {self.version} fetched: Q' is evaluated in the tuner")
