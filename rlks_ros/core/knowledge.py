"""Knowledge sources Q' taken from a source task (paper Section IV-B, eqs. 17-23).

Every source returns the *unweighted* knowledge value; the weight alpha_i of the current
iteration is applied where the shaped cost is formed (`shaping.shaped_cost`), so that
Q'_i = alpha_i * value(...). All values are costs (lower is better), like the critic's.

Direct (tabular) sources, one Q-table over the source's states and actions:
- `QTableKnowledge.from_table`   eq. 17, a Q-table learned on the source.
- `monte_carlo_table`            eq. 18, N-step Monte-Carlo returns under a policy mu.
- `q_learning_table`             eqs. 19-20, Q-learning on the source for j_max episodes.
Indirect (model) sources, from a learned source model F_s (eqs. 21-22, `dynamics.py`):
- `ModelRolloutKnowledge`        eq. 23, N-step return of F_s rolled out under the current pi_i.
- `SquaredNextStateKnowledge`    Q'(x, u) = ||F_s(x, u)||^2, the prosthesis experiment's choice.

Each source saves to and loads from one pickle-free file (`save`, `load_knowledge`).
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._rollout_kernel import failure_rollout
from .dynamics import DynamicsModel, dynamics_from_arrays
from .io import load_npz, save_npz

__all__ = [
    "Policy",
    "StageCost",
    "FailureCost",
    "QuadraticCost",
    "KnowledgeSource",
    "QTableKnowledge",
    "ModelRolloutKnowledge",
    "SquaredNextStateKnowledge",
    "values_by_agent",
    "PerAgentKnowledge",
    "KnowledgeLibrary",
    "monte_carlo_table",
    "q_learning_table",
    "load_knowledge",
    "stage_cost_from_dict",
]

Policy = Callable[[np.ndarray], np.ndarray]
"""A batch policy: states (B, n) -> actions (B, m)."""


# --------------------------------------------------------------------------- stage costs
class StageCost(ABC):
    """The source task's stage cost R_s(x_k, u_k), with the transition's terminal flag.

    It sees x_{k+1} too because a failure cost is charged on the transition that fails.
    """

    @abstractmethod
    def __call__(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batch -> (cost (B,), terminal (B,) bool)."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class FailureCost(StageCost):
    """Cost 1 on the transition whose next state leaves the box |x_i| <= bounds_i, else 0.

    The cart-pole's cost (Si & Wang's r = -1 on failure); the failed state is terminal.
    """

    bounds: tuple[float, ...]

    def __call__(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fail = (np.abs(x_next) > self.bounds).any(axis=1)
        return fail.astype(np.float64), fail

    def to_dict(self) -> dict[str, Any]:
        return {"type": "failure", "bounds": list(self.bounds)}


@dataclass(frozen=True)
class QuadraticCost(StageCost):
    """R(x, u) = sum_i w_x,i x_i^2 + sum_j w_u,j u_j^2; never terminal."""

    state_weight: tuple[float, ...]
    action_weight: tuple[float, ...]

    def __call__(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = (x**2) @ np.asarray(self.state_weight) + (u**2) @ np.asarray(self.action_weight)
        return c, np.zeros(x.shape[0], dtype=bool)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "quadratic", "state_weight": list(self.state_weight),
                "action_weight": list(self.action_weight)}


def stage_cost_from_dict(d: dict[str, Any]) -> StageCost:
    kind = d.get("type")
    if kind == "failure":
        return FailureCost(tuple(float(b) for b in d["bounds"]))
    if kind == "quadratic":
        return QuadraticCost(tuple(map(float, d["state_weight"])), tuple(map(float, d["action_weight"])))
    raise ValueError(f"stage cost type = {kind!r} is not allowed: choose 'failure' or 'quadratic'")


# --------------------------------------------------------------------------- sources
class KnowledgeSource(ABC):
    """Knowledge Q' from a source task; `value` is the unweighted Q'(x, u)."""

    kind: str = "abstract"
    needs_policy: bool = False
    """True when Q' depends on the learner's current policy pi_i (eq. 23)."""

    meta: dict[str, Any]

    @abstractmethod
    def value(self, x: np.ndarray, u: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        """Unweighted Q'(x, u) for a batch; `policy` is pi_i when `needs_policy`."""

    @abstractmethod
    def state_value(self, x: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        """A state potential V'(x) from the same knowledge (used by potential-based shaping)."""

    @abstractmethod
    def _arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]: ...

    def save(self, path: str | Path) -> Path:
        settings, arrays = self._arrays()
        return save_npz(path, f"knowledge/{self.kind}", {"settings": settings, "meta": self.meta}, arrays)

    def fingerprint(self) -> str:
        """A short content hash: the knowledge version a server reports."""
        settings, arrays = self._arrays()
        h = hashlib.sha256(json.dumps({"kind": self.kind, "settings": settings}, sort_keys=True).encode())
        for k in sorted(arrays):
            h.update(k.encode())
            h.update(np.ascontiguousarray(arrays[k]).tobytes())
        return h.hexdigest()[:12]


class QTableKnowledge(KnowledgeSource):
    """A source Q-table used directly: Q'(x, u) = Q_s(x, u)  (eq. 17; eq. 20 after Q-learning).

    `state_map` maps target state indices to source state indices when the tasks' state
    spaces differ (an inter-task mapping, e.g. a larger grid onto the source grid).
    """

    kind = "qtable"

    def __init__(self, table: np.ndarray, state_map: np.ndarray | None = None,
                 meta: dict[str, Any] | None = None) -> None:
        table = np.asarray(table, dtype=np.float64)
        if table.ndim != 2:
            raise ValueError(f"Q-table has shape {table.shape}: expected (n_states, n_actions)")
        if not np.all(np.isfinite(table)):
            raise ValueError("Q-table contains non-finite values")
        if state_map is not None:
            state_map = np.asarray(state_map, dtype=np.int64)
            if state_map.ndim != 1 or state_map.min() < 0 or state_map.max() >= table.shape[0]:
                raise ValueError(f"state_map must be 1-D with indices in [0, {table.shape[0]})")
        self.table = table
        self.state_map = state_map
        self.meta = dict(meta or {})

    @classmethod
    def from_table(cls, table: np.ndarray, **kwargs: Any) -> QTableKnowledge:
        """eq. 17: the Q-table of the source task, transferred as is."""
        return cls(table, **kwargs)

    def with_state_map(self, state_map: np.ndarray) -> QTableKnowledge:
        return QTableKnowledge(self.table, state_map, self.meta)

    def _src(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.int64)
        return self.state_map[x] if self.state_map is not None else x

    def value(self, x: np.ndarray, u: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        return self.table[self._src(x), np.asarray(u, dtype=np.int64)]

    def state_value(self, x: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        return self.table[self._src(x)].min(axis=-1)

    def _arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays = {"table": self.table}
        if self.state_map is not None:
            arrays["state_map"] = self.state_map
        return {}, arrays


def monte_carlo_table(
    sample: Callable[[int, int, np.random.Generator], tuple[int, float, bool]],
    n_states: int,
    n_actions: int,
    mu: Callable[[int, np.random.Generator], int],
    horizon: int,
    gamma: float,
    rollouts: int,
    rng: np.random.Generator,
    meta: dict[str, Any] | None = None,
) -> QTableKnowledge:
    """eq. 18: Q'(x, u) = R_s(x, u) + sum_{j=1}^{N-1} gamma^j R_s(x_j, mu(x_j)), averaged.

    `sample(s, a, rng) -> (s_next, cost, terminal)` simulates the source task from any state;
    `mu(s, rng)` is the exploratory or pretrained policy; the average over `rollouts` Monte-Carlo
    trajectories of N = `horizon` steps estimates the expectation. Terminal states end a rollout.
    """
    if horizon < 1 or rollouts < 1:
        raise ValueError(f"horizon = {horizon} and rollouts = {rollouts} must both be >= 1")
    table = np.zeros((n_states, n_actions))
    for s0 in range(n_states):
        for a0 in range(n_actions):
            total = 0.0
            for _ in range(rollouts):
                s, a, disc, ret = s0, a0, 1.0, 0.0
                for _j in range(horizon):
                    s, c, term = sample(s, a, rng)
                    ret += disc * c
                    if term:
                        break
                    disc *= gamma
                    a = mu(s, rng)
                total += ret
            table[s0, a0] = total / rollouts
    info = {"source": "monte_carlo", "horizon": horizon, "rollouts": rollouts, "gamma": gamma}
    return QTableKnowledge(table, meta={**info, **(meta or {})})


def q_learning_table(learn_episode: Callable[[np.ndarray], None], n_states: int, n_actions: int,
                     episodes: int, meta: dict[str, Any] | None = None) -> QTableKnowledge:
    """eqs. 19-20: Q-learning on the source task for j_max = `episodes` episodes.

    `learn_episode(Q)` runs one episode of plain Q-learning (eq. 19) on the source and updates
    Q in place; `tabular.QLearningAgent.run_episode` is the project's implementation.
    """
    table = np.zeros((n_states, n_actions))
    for _ in range(episodes):
        learn_episode(table)
    return QTableKnowledge(table, meta={"source": "q_learning", "episodes": episodes, **(meta or {})})


class ModelRolloutKnowledge(KnowledgeSource):
    """eq. 23: the N-step source cost of a rollout of F_s under the current policy pi_i.

    From (x_0, u_0) = (x, u): x_{j+1} = F_s(x_j, u_j), u_j = pi_i(x_j) for j >= 1, and
    Q'(x, u) = sum_{j=0}^{N-1} gamma^j R_s(x_j, u_j), stopped at a terminal (failed) state.
    """

    kind = "model_rollout"
    needs_policy = True

    def __init__(self, model: DynamicsModel, cost: StageCost, gamma: float, horizon: int,
                 meta: dict[str, Any] | None = None) -> None:
        if not 0.0 < gamma < 1.0:
            raise ValueError(f"gamma = {gamma!r} is not allowed: it must lie in (0, 1)")
        if horizon < 1:
            raise ValueError(f"horizon N = {horizon!r} is not allowed: it must be >= 1")
        self.model = model
        self.cost = cost
        self.gamma = float(gamma)
        self.horizon = int(horizon)
        compiled = isinstance(cost, FailureCost) and hasattr(model, "_wx")
        self._bounds = np.asarray(cost.bounds, dtype=np.float64) if compiled else None
        self.meta = dict(meta or {})

    def value(self, x: np.ndarray, u: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        if policy is None:
            raise ValueError("model-rollout knowledge (eq. 23) needs the current policy pi_i")
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u = np.asarray(u, dtype=np.float64).reshape(x.shape[0], -1)
        actor = self._compiled(policy)
        if actor is None:
            return self._rollout(x, u, policy)
        m = self.model
        return failure_rollout(m._wx, m._wu, m._c, self._bounds, np.ascontiguousarray(x),
                               np.ascontiguousarray(u), *actor, self.gamma, self.horizon)

    def _compiled(self, policy: Policy) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The actor's arrays for the compiled rollout (`_rollout_kernel`) when it applies: a
        linear F_s, the failure cost, and a policy that is one dHDP agent's actor
        (``actor_arrays``); else None (the numpy loop)."""
        if self._bounds is None:
            return None
        owner = getattr(policy, "__self__", None)
        return owner.actor_arrays() if hasattr(owner, "actor_arrays") else None

    def _rollout(self, x: np.ndarray, u: np.ndarray, policy: Policy) -> np.ndarray:
        """eq. 23 in numpy, for any model, stage cost and policy."""
        total = np.zeros(x.shape[0])
        alive = np.ones(x.shape[0], dtype=bool)  # rollouts not yet failed
        disc = 1.0
        predict = getattr(self.model, "predict_unchecked", self.model.predict)
        for j in range(self.horizon):
            x_next = predict(x, u)
            c, term = self.cost(x, u, x_next)
            total += disc * (c * alive)
            alive &= ~term
            if j == self.horizon - 1 or not alive.any():
                break
            disc *= self.gamma
            # rows keep their place (a batched policy may map rows to agents); failed rows are
            # carried along and masked out
            x = x_next
            u = np.asarray(policy(x), dtype=np.float64).reshape(x.shape[0], -1)
        return total

    def state_value(self, x: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        if policy is None:
            raise ValueError("model-rollout knowledge (eq. 23) needs the current policy pi_i")
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return self.value(x, policy(x), policy)

    def _arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        mmeta, marrays = self.model.to_arrays()
        settings = {"gamma": self.gamma, "horizon": self.horizon, "cost": self.cost.to_dict(),
                    "model_kind": self.model.kind, "model": mmeta}
        return settings, {f"model.{k}": v for k, v in marrays.items()}


class SquaredNextStateKnowledge(KnowledgeSource):
    """Q'(x, u) = w ||F_s(x, u)||^2: the squared predicted next state (the prosthesis experiment).

    With the state an error vector, this is the source model's prediction of how large the
    error will be after applying u: low for adjustments that worked on the source subject. The
    weight w puts it in the units of the learner's stage cost (the paper's Q' = x_{k+1}^2 goes
    with a cost in x^2; with the lab's cost 25 (x1^2 + x2^2 + ...), w = 25).
    """

    kind = "squared_next_state"

    def __init__(self, model: DynamicsModel, action_low: float = -1.0, action_high: float = 1.0,
                 meta: dict[str, Any] | None = None, weight: float = 1.0) -> None:
        if not (np.isfinite(weight) and weight > 0):
            raise ValueError(f"weight = {weight!r} is not allowed: it must be > 0")
        self.model = model
        self.action_low = float(action_low)
        self.action_high = float(action_high)
        self.weight = float(weight)
        self.meta = dict(meta or {})

    def value(self, x: np.ndarray, u: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        x_hat = self.model.predict(x, u)
        return self.weight * np.sum(x_hat**2, axis=1)

    def state_value(self, x: np.ndarray, policy: Policy | None = None, iters: int = 200) -> np.ndarray:
        """V'(x) = min over the action box of ||F_s(x, u)||^2 (projected gradient on u).

        Exact for a linear F_s (a convex problem) up to the iteration budget; a local minimum
        for an MLP. The gradient is taken by finite differences so any model works.
        """
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        m = self.model.action_dim
        u = np.zeros((x.shape[0], m))
        eps, step = 1e-5, 0.1
        for _ in range(iters):
            base = self.value(x, u)
            grad = np.empty_like(u)
            for j in range(m):
                du = np.zeros(m)
                du[j] = eps
                grad[:, j] = (self.value(x, u + du) - base) / eps
            u = np.clip(u - step * grad, self.action_low, self.action_high)
        return self.value(x, u)

    def _arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        mmeta, marrays = self.model.to_arrays()
        settings = {"model_kind": self.model.kind, "model": mmeta, "weight": self.weight,
                    "action_low": self.action_low, "action_high": self.action_high}
        return settings, {f"model.{k}": v for k, v in marrays.items()}


class PerAgentKnowledge(KnowledgeSource):
    """One knowledge source per agent of a batched learner (the prosthesis: one per gait phase).

    Row r of a batch belongs to agent r % n_agents, the convention of `DHDP.policy`.
    """

    kind = "per_agent"

    def __init__(self, sources: list[KnowledgeSource], meta: dict[str, Any] | None = None) -> None:
        if not sources:
            raise ValueError("PerAgentKnowledge needs at least one source")
        if any(isinstance(s, PerAgentKnowledge) for s in sources):
            raise ValueError("PerAgentKnowledge sources cannot be nested")
        self.sources = list(sources)
        self.needs_policy = any(s.needs_policy for s in sources)
        self.meta = dict(meta or {})

    def __len__(self) -> int:
        return len(self.sources)

    def _split(self, n: int) -> list[np.ndarray]:
        rows = np.arange(n)
        return [rows[rows % len(self.sources) == a] for a in range(len(self.sources))]

    def value(self, x: np.ndarray, u: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        u = np.asarray(u, dtype=np.float64).reshape(x.shape[0], -1)
        out = np.empty(x.shape[0])
        for src, rows in zip(self.sources, self._split(x.shape[0]), strict=True):
            if rows.size:
                out[rows] = src.value(x[rows], u[rows], policy)
        return out

    def value_for(self, agent: int, x: np.ndarray, u: np.ndarray,
                  policy: Policy | None = None) -> np.ndarray:
        """Q' of one agent's source for a batch of that agent's pairs (a server's query)."""
        if not 0 <= agent < len(self.sources):
            raise ValueError(f"agent/phase = {agent!r} is not allowed: use 0..{len(self.sources) - 1}")
        return self.sources[agent].value(x, u, policy)

    def state_value(self, x: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        out = np.empty(x.shape[0])
        for src, rows in zip(self.sources, self._split(x.shape[0]), strict=True):
            if rows.size:
                out[rows] = src.state_value(x[rows], policy)
        return out

    def _arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        settings: dict[str, Any] = {"sources": []}
        arrays: dict[str, np.ndarray] = {}
        for a, src in enumerate(self.sources):
            sset, sarr = src._arrays()
            settings["sources"].append({"kind": src.kind, "settings": sset, "meta": src.meta})
            arrays.update({f"a{a}.{k}": v for k, v in sarr.items()})
        return settings, arrays


class KnowledgeLibrary(KnowledgeSource):
    """Several sources of one task's knowledge, each named by its ``meta["name"]`` (for the
    prosthesis: the coupled F_s of subjects of different body weight, or of recorded sessions). A
    library is not one Q': a tuner picks a source from it (`rlks_ros.tuning.library`)."""

    kind = "library"

    def __init__(self, sources: list[KnowledgeSource], meta: dict[str, Any] | None = None) -> None:
        if not sources:
            raise ValueError("a knowledge library needs at least one source")
        names = [str(s.meta.get("name", "")) for s in sources]
        if any(not n for n in names) or len(set(names)) != len(names):
            raise ValueError(f"the library's sources are named {names}: every source needs a name "
                             "(meta['name']), and each name once")
        if any(isinstance(s, KnowledgeLibrary | PerAgentKnowledge) for s in sources):
            raise ValueError("a library's sources cannot be libraries or per-agent knowledge")
        self.sources = list(sources)
        self.meta = dict(meta or {})

    @property
    def names(self) -> list[str]:
        return [str(s.meta["name"]) for s in self.sources]

    def __len__(self) -> int:
        return len(self.sources)

    def __getitem__(self, name: str) -> KnowledgeSource:
        for s in self.sources:
            if s.meta["name"] == name:
                return s
        raise KeyError(f"source = {name!r} is not in the library: choose from {self.names}")

    def value(self, x: np.ndarray, u: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        raise ValueError("a knowledge library is not one Q': choose one of its sources")

    def state_value(self, x: np.ndarray, policy: Policy | None = None) -> np.ndarray:
        raise ValueError("a knowledge library is not one Q': choose one of its sources")

    _arrays = PerAgentKnowledge._arrays


def values_by_agent(knowledge: KnowledgeSource, states: np.ndarray, actions: np.ndarray | None,
                    agents: np.ndarray | None, kind: str = "value") -> np.ndarray:
    """Unweighted Q'(x, u) (kind 'value') or V'(x) = min_u Q'(x, u) (kind 'state_value') per row:
    the row's agent's own source for a `PerAgentKnowledge` (rows grouped by ``agents``), the one
    source otherwise. A knowledge server, a replay and an offline run all answer with this
    function, so their values agree bit for bit."""
    if kind not in ("value", "state_value"):
        raise ValueError(f"kind = {kind!r} is not allowed: 'value' or 'state_value'")
    states = np.asarray(states, dtype=np.float64)
    acts = None if actions is None else np.asarray(actions, dtype=np.float64)
    if kind == "value" and acts is None:
        raise ValueError("Q'(x, u) needs actions")

    def one(src: KnowledgeSource, rows: np.ndarray | slice) -> np.ndarray:
        if kind == "value":
            return np.asarray(src.value(states[rows], acts[rows]), dtype=np.float64)
        return np.asarray(src.state_value(states[rows]), dtype=np.float64)

    if not isinstance(knowledge, PerAgentKnowledge) or agents is None or len(agents) == 0:
        return one(knowledge, slice(None))
    agents = np.asarray(agents, dtype=np.int64)
    out = np.empty(states.shape[0])
    for a in np.unique(agents):
        if not 0 <= a < len(knowledge):
            raise ValueError(f"agent/phase = {int(a)} is not allowed: use 0..{len(knowledge) - 1}")
        rows = np.flatnonzero(agents == a)
        out[rows] = one(knowledge.sources[int(a)], rows)
    return out


@dataclass
class _Loaded:
    settings: dict[str, Any]
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def model(self) -> DynamicsModel:
        marr = {k[len("model."):]: v for k, v in self.arrays.items() if k.startswith("model.")}
        return dynamics_from_arrays(self.settings["model_kind"], self.settings["model"], marr)


def knowledge_to_bytes(knowledge: KnowledgeSource) -> bytes:
    """The knowledge file (npz, as `KnowledgeSource.save` writes it) as bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        return knowledge.save(Path(tmp) / "knowledge.npz").read_bytes()


def knowledge_from_bytes(data: bytes, version: str = "") -> KnowledgeSource:
    """Inverse of `knowledge_to_bytes`; ``version``: the fingerprint it must have (checked)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "knowledge.npz"
        path.write_bytes(bytes(data))
        kn = load_knowledge(path)
    if version and kn.fingerprint() != version:
        raise ValueError(f"knowledge has version {kn.fingerprint()}, expected {version}")
    return kn


def load_knowledge(path: str | Path) -> KnowledgeSource:
    """Load any knowledge source written by `KnowledgeSource.save`."""
    header, arrays = load_npz(path)
    kind = str(header.get("kind", ""))
    if not kind.startswith("knowledge/"):
        raise ValueError(f"{str(path)!r} holds {kind!r}: not a knowledge source this version can read")
    return _build(kind.split("/", 1)[1], header.get("settings", {}), header.get("meta", {}), arrays,
                  str(path))


def _build(kind: str, settings: dict[str, Any], meta: dict[str, Any], arrays: dict[str, np.ndarray],
           where: str) -> KnowledgeSource:
    ld = _Loaded(settings, meta, arrays)
    if kind == "qtable":
        return QTableKnowledge(arrays["table"], arrays.get("state_map"), meta)
    if kind == "model_rollout":
        s = settings
        return ModelRolloutKnowledge(ld.model(), stage_cost_from_dict(s["cost"]), float(s["gamma"]),
                                     int(s["horizon"]), meta)
    if kind == "squared_next_state":
        return SquaredNextStateKnowledge(ld.model(), settings["action_low"], settings["action_high"], meta,
                                         float(settings.get("weight", 1.0)))
    if kind in ("per_agent", "library"):
        sources = []
        for a, sub in enumerate(settings["sources"]):
            pre = f"a{a}."
            sub_arrays = {k[len(pre):]: v for k, v in arrays.items() if k.startswith(pre)}
            sources.append(_build(sub["kind"], sub["settings"], sub.get("meta", {}), sub_arrays, where))
        return (PerAgentKnowledge if kind == "per_agent" else KnowledgeLibrary)(sources, meta)
    raise ValueError(f"{where!r} holds knowledge kind {kind!r}: not one this version can read")
