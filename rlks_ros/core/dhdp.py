"""Actor-critic RL-KS: direct heuristic dynamic programming (dHDP, Si & Wang 2001) in torch.

The critic Q_hat(x, u) has one hidden layer of "sigmoid" units and a linear output; the actor
pi(x) has one hidden layer and a tanh output (paper Section VI-B). The hidden activation is the
bipolar sigmoid (1 - e^-v) / (1 + e^-v) that Si & Wang use: with no bias units it gives
Q_hat(0, 0) = 0 and pi(0) = 0, as Assumption 1 asks.

One online iteration at time k, after u_k was applied and (R_k, x_{k+1}) observed:
1. u'_{k+1} = pi_i(x_{k+1});  R'_k from the shaper (eqs. 9-10), R'_k = R_k without one.
2. Critic: e_c = R'_k + gamma Q_hat_i(x_{k+1}, u'_{k+1}) - Q_hat_{i+1}(x_k, u_k)  (eq. 75), the
   bootstrap held fixed, gradient steps on E_c = e_c^2 / 2 (eq. 76) for up to N_c internal cycles
   until E_c < T_c. A terminal x_{k+1} has no bootstrap.
3. Actor: gradient steps on E_a = Q_hat(x_{k+1}, pi(x_{k+1}))^2 / 2 (eq. 77) for up to N_a
   cycles until E_a < T_a, i.e. the actor drives the cost-to-go toward 0 (U_c = 0).
4. u_{k+1} = pi_{i+1}(x_{k+1}).
Gradients are derived by hand (as in Si & Wang) and checked against autograd in the tests.
Learning rates start at l_c, l_a, drop by `lr_decay` every `lr_decay_every` steps to a floor, and
restart with every trial; a layer whose largest |weight| exceeds `weight_limit` is rescaled.

The class holds B independent agents (weights batched along a leading axis): the prosthesis
tuner runs one agent per gait phase, experiments may run independent seeds side by side.
The same class is the naive learner (no shaper), RL-KS (a `KnowledgeShaper`), the potential-
shaping baseline (a `PotentialShaper`), and the pretrained baseline (weights loaded from a
source run).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from . import _dhdp_kernels as K
from .dhdp_config import OBJECTIVES, DHDPConfig
from .io import load_npz, save_npz
from .shaping import PotentialShaper, Shaper

__all__ = ["DHDPConfig", "DHDP", "ActorGuide"]

Tensor = torch.Tensor


_PARAMS = ("Wc1", "Wc2", "Wa1", "Wa2")


@contextmanager
def _one_thread() -> Iterator[None]:
    """Torch on one thread for the duration (the networks are tiny: more threads only add
    synchronisation, and on a busy machine a lot of it)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _adam_fit(module: torch.nn.Module, loss_fn: Any, epochs: int, lr: float) -> float:
    """Full-batch Adam on ``loss_fn()`` over the module's parameters (which share the agent's
    weights); returns the last loss."""
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    loss = torch.zeros(())
    with _one_thread():
        for _ in range(epochs):
            opt.zero_grad()
            loss = loss_fn()
            loss.backward()
            opt.step()
    return float(loss.detach())


def bipolar_sigmoid(v: Tensor) -> Tensor:
    """(1 - e^-v) / (1 + e^-v) = tanh(v / 2); its derivative is (1 - f^2) / 2."""
    return torch.tanh(0.5 * v)


class _TorchCritic(torch.nn.Module):
    """Q_hat(x, u) = Wc2 f(Wc1 [x; u]) on normalised x, as a torch module."""

    def __init__(self, w1: Tensor, w2: Tensor, state_dim: int) -> None:
        super().__init__()
        self.w1 = torch.nn.Parameter(w1, requires_grad=True)
        self.w2 = torch.nn.Parameter(w2, requires_grad=True)
        self.state_dim = state_dim

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        z = torch.cat([x, u], dim=-1)
        return (bipolar_sigmoid(z @ self.w1.T) @ self.w2.T)[..., 0]


class _TorchActor(torch.nn.Module):
    """pi(x) = tanh(Wa2 f(Wa1 x)) on normalised x, as a torch module."""

    def __init__(self, w1: Tensor, w2: Tensor) -> None:
        super().__init__()
        self.w1 = torch.nn.Parameter(w1, requires_grad=True)
        self.w2 = torch.nn.Parameter(w2, requires_grad=True)

    def forward(self, x: Tensor) -> Tensor:
        return torch.tanh(bipolar_sigmoid(x @ self.w1.T) @ self.w2.T)


class ActorGuide(Protocol):
    """A knowledge term Q'(x, u) the actor minimises besides Q_hat (mode ks-guided, the paper's
    eq. 54 form Q_hat + Q'): E_a = Q_hat^2 / 2 + weight Q'(x, pi(x)), Q' quadratic in an agent's
    own action. The gradient is taken through the source model, not learned."""

    weight: float
    """Weight of Q' in the actor's objective (alpha_i; 0 switches the guide off)."""

    def terms(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For states (B, K, n) in physical units: H (B, m, m) and h (B, K, m) such that the
        gradient of Q' w.r.t. agent b's action u at state k is H[b] u + h[b, k]."""


@dataclass
class StepInfo:
    """Diagnostics of the last `DHDP.step` (one entry per agent)."""

    q: np.ndarray = field(default_factory=lambda: np.zeros(0))
    critic_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shaped_cost: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shaping: np.ndarray = field(default_factory=lambda: np.zeros(0))
    critic_cycles: int = 0
    actor_cycles: int = 0
    alpha: float = 0.0


class DHDP:
    """B independent dHDP agents; see the module docstring for one iteration."""

    def __init__(self, config: DHDPConfig, n_agents: int = 1, seed: int | None = None,
                 generator: torch.Generator | None = None, shaper: Shaper | None = None) -> None:
        if n_agents < 1:
            raise ValueError(f"n_agents = {n_agents!r} must be >= 1")
        self.config = config
        self.B = n_agents
        self.shaper = shaper
        self._dtype = torch.float64
        gen = generator if generator is not None else torch.Generator().manual_seed(
            0 if seed is None else int(seed))
        n, m, hc, ha = config.state_dim, config.action_dim, config.critic_hidden, config.actor_hidden
        r = config.init_range

        def init(*shape: int) -> Tensor:
            return (torch.rand(n_agents, *shape, generator=gen, dtype=self._dtype) * 2 - 1) * r

        self.Wc1 = init(hc, n + m)
        self.Wc2 = init(1, hc)
        self.Wa1 = init(ha, n)
        self.Wa2 = init(m, ha)
        self._views()
        self._scale = np.asarray(config.state_scale, dtype=np.float64)
        self.trial_steps = np.zeros(n_agents, dtype=np.int64)
        self.trials = np.zeros(n_agents, dtype=np.int64)
        self.steps = np.zeros(n_agents, dtype=np.int64)
        self.info = StepInfo()
        # Read-only kernel inputs of an unguided step (no guide term, U_c = 0), and a scratch row.
        self._no_guide = (np.zeros((n_agents, m, m)), np.zeros((n_agents, 1, m)), np.zeros(n_agents))
        for a in self._no_guide:
            a.setflags(write=False)
        self._h = np.empty(hc)
        cap = config.replay_capacity if config.replay_passes else 0
        self._buf = {"x": np.zeros((n_agents, cap, n)), "u": np.zeros((n_agents, cap, m)),
                     "c": np.zeros((n_agents, cap)), "x1": np.zeros((n_agents, cap, n)),
                     "t": np.zeros((n_agents, cap)), "uc": np.zeros((n_agents, cap))}
        self._buf_n = 0
        self._replay_rng = np.random.default_rng(
            np.random.SeedSequence([0 if seed is None else int(seed), 11]))

    # ------------------------------------------------------------------ networks
    def _views(self) -> None:
        """numpy views of the torch parameters, shared memory, for the compiled kernels."""
        self._np = {k: getattr(self, k).numpy() for k in _PARAMS}

    def act(self, x: np.ndarray) -> np.ndarray:
        """Greedy actions pi(x): x (B, n) -> (B, m), or x (B, K, n) -> (B, K, m)."""
        x = np.asarray(x, dtype=np.float64)
        squeeze = x.ndim == 2
        W = self._np
        if squeeze and self.B == 1:  # one agent, one state: its row is the batch
            return K.act_batch(W["Wa1"][0], W["Wa2"][0], np.ascontiguousarray(x), self._scale)
        xs = x[:, None, :] if squeeze else x
        u = np.stack([K.act_batch(W["Wa1"][b], W["Wa2"][b], np.ascontiguousarray(xs[b]), self._scale)
                      for b in range(self.B)])
        return u[:, 0, :] if squeeze else u

    def q_value(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Q_hat(x, u): (B, n), (B, m) -> (B,), or (B, K, .) -> (B, K)."""
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        squeeze = x.ndim == 2
        xs = x[:, None, :] if squeeze else x
        us = u[:, None, :] if squeeze else u
        W = self._np
        q = np.stack([K.q_batch(W["Wc1"][b], W["Wc2"][b], np.ascontiguousarray(xs[b]),
                                np.ascontiguousarray(us[b]), self._scale) for b in range(self.B)])
        return q[:, 0] if squeeze else q

    def policy(self, x: np.ndarray) -> np.ndarray:
        """The current policy pi_i for knowledge rollouts: rows r of x belong to agent r % B."""
        x = np.asarray(x, dtype=np.float64)
        if self.B == 1:
            return K.act_batch(self._np["Wa1"][0], self._np["Wa2"][0], np.ascontiguousarray(x),
                               self._scale)
        k = x.shape[0] // self.B
        if k * self.B != x.shape[0]:
            raise ValueError(f"policy got {x.shape[0]} states for {self.B} agents")
        u = self.act(x.reshape(k, self.B, -1).transpose(1, 0, 2))  # (B, k, m)
        return u.transpose(1, 0, 2).reshape(k * self.B, -1)

    def actor_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(Wa1, Wa2, state scale) of a one-agent actor, shared with the networks (for compiled
        knowledge rollouts that call the actor themselves); None with several agents."""
        if self.B != 1:
            return None
        return self._np["Wa1"][0], self._np["Wa2"][0], self._scale

    def critic_module(self, agent: int = 0) -> torch.nn.Module:
        """Agent `agent`'s critic as a torch module sharing this agent's weights (no copy)."""
        return _TorchCritic(self.Wc1[agent], self.Wc2[agent], self.config.state_dim)

    def actor_module(self, agent: int = 0) -> torch.nn.Module:
        """Agent `agent`'s actor as a torch module sharing this agent's weights (no copy)."""
        return _TorchActor(self.Wa1[agent], self.Wa2[agent])

    # ------------------------------------------------------------------ learning
    def _lr(self, *bases: float) -> list[np.ndarray]:
        """The learning rates of the current trial step, one array (B,) per base rate."""
        c = self.config
        decay = c.lr_decay * (self.trial_steps // c.lr_decay_every)
        return [np.maximum(base - decay, c.lr_floor) for base in bases]

    def iteration(self) -> np.ndarray:
        """Index i of alpha_i per agent (trials or steps, per `alpha_index`)."""
        return self.trials if self.config.alpha_index == "trial" else self.steps

    def start(self, x0: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Begin a new trial (for the agents in `mask`): restart their learning rates.

        Returns the first actions pi(x0) for all agents.
        """
        mask = np.ones(self.B, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.trial_steps[mask] = 0
        return self.act(x0)

    def end_trial(self, mask: np.ndarray | None = None) -> None:
        """Count a finished trial (it advances alpha_i when alpha_index = 'trial')."""
        mask = np.ones(self.B, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.trials[mask] += 1

    def _check(self, x: np.ndarray, u: np.ndarray, cost: np.ndarray, x_next: np.ndarray,
               terminal: np.ndarray) -> tuple[np.ndarray, ...]:
        c, B = self.config, self.B
        x = np.asarray(x, dtype=np.float64).reshape(B, c.state_dim)
        x_next = np.asarray(x_next, dtype=np.float64).reshape(B, c.state_dim)
        u = np.asarray(u, dtype=np.float64).reshape(B, c.action_dim)
        cost = np.asarray(cost, dtype=np.float64).reshape(B)
        terminal = np.asarray(terminal, dtype=bool).reshape(B)
        if not K.all_finite(x, x_next, u, cost):
            raise ValueError("dHDP step got non-finite x, u, cost or x_next")
        return x, u, cost, x_next, terminal

    def step(self, x: np.ndarray, u: np.ndarray, cost: np.ndarray, x_next: np.ndarray,
             terminal: np.ndarray, learn: bool = True, guide: ActorGuide | None = None) -> np.ndarray:
        """One online dHDP iteration (module docstring); returns u_{k+1} for every agent.

        x, x_next (B, n); u (B, m); cost, terminal (B,). At a terminal x_{k+1} the returned
        action is meaningless (the caller resets the plant). With a shaper, R' is formed here
        (eqs. 9-10) with u_{k+1} = pi_i(x_{k+1}); callers that obtain the knowledge values
        elsewhere (the ROS tuner asks a server) form R' themselves and call `update`. `guide`:
        see `update`.
        """
        x, u, cost, x_next, terminal = self._check(x, u, cost, x_next, terminal)
        u_pre = self.act(x_next)
        shaped, r_f = cost, np.zeros(self.B)
        alpha = 0.0
        actor_target = None
        if self.shaper is not None:
            i = int(self.iteration().min())
            alpha = float(self.shaper.alpha(i))
            if isinstance(self.shaper, PotentialShaper) and self.shaper.active(i):
                shaped, r_f, actor_target = self.shaper.shaped_and_target(cost, x, x_next, terminal, i,
                                                                          self.policy)
            elif self.shaper.active(i):
                shaped, r_f = self.shaper(cost, x, u, x_next, u_pre, terminal, i, self.policy)
        if shaped is not cost and not np.isfinite(shaped).all():
            raise ValueError("dHDP step got a non-finite shaped cost R' from its knowledge")
        return self._update(x, u, shaped, x_next, terminal, u_pre, learn, r_f, alpha, guide, actor_target)

    def update(self, x: np.ndarray, u: np.ndarray, shaped_cost: np.ndarray, x_next: np.ndarray,
               terminal: np.ndarray, u_pre: np.ndarray | None = None, learn: bool = True,
               shaping: np.ndarray | None = None, alpha: float = 0.0,
               guide: ActorGuide | None = None, actor_target: np.ndarray | None = None) -> np.ndarray:
        """Critic (eq. 75) and actor (eq. 77) cycles on a given cost R'; returns u_{k+1}.

        `u_pre` = pi_i(x_{k+1}) from before the update (computed if not given): the action of
        the bootstrap term and of the knowledge term u_{k+1}. `guide`: a knowledge term the actor
        minimises besides Q_hat (`ActorGuide`; None or weight 0: eq. 77 alone). `actor_target`
        (B,): U_c of eq. 77 at each agent's actor state (x_{k+1}; x_k where terminal), default 0;
        under potential-based shaping R + gamma Phi(x') - Phi(x) the critic's Q is shifted by
        -Phi(x), so its U_c is -Phi(x) (`step` sets it).
        """
        x, u, shaped, x_next, terminal = self._check(x, u, shaped_cost, x_next, terminal)
        return self._update(x, u, shaped, x_next, terminal, u_pre, learn, shaping, alpha, guide, actor_target)

    def _update(self, x: np.ndarray, u: np.ndarray, shaped: np.ndarray, x_next: np.ndarray,
                terminal: np.ndarray, u_pre: np.ndarray | None, learn: bool, shaping: np.ndarray | None,
                alpha: float, guide: ActorGuide | None, actor_target: np.ndarray | None) -> np.ndarray:
        """`update` on checked arrays (`_check`)."""
        c = self.config
        B = self.B
        u_pre = self.act(x_next) if u_pre is None else np.asarray(u_pre, dtype=np.float64).reshape(B, -1)
        W = self._np
        xn = x / self._scale
        xn1 = x_next / self._scale
        lr_c, lr_a = self._lr(c.lr_critic, c.lr_actor)
        limit = c.weight_limit if c.weight_limit_mode == "unit" else -c.weight_limit  # kernel convention
        q_next = np.empty(B)
        e = np.zeros(B)
        u_next = u_pre.copy()
        cc = ac = 0
        h = self._h
        gw = 0.0 if guide is None else float(guide.weight)
        obj = OBJECTIVES[c.actor_objective]
        gH, g_next, uc = self._no_guide
        g_now = g_next
        if actor_target is not None:
            uc = np.asarray(actor_target, dtype=np.float64).reshape(B)
        if learn and gw != 0.0:
            gH, g_next = guide.terms(x_next[:, None, :])
            _, g_now = guide.terms(x[:, None, :])
        for b in range(B):
            Wc1, Wc2, Wa1, Wa2 = W["Wc1"][b], W["Wc2"][b], W["Wa1"][b], W["Wa2"][b]
            q_next[b] = K.critic_forward(Wc1, Wc2, xn1[b], u_pre[b], h)
            target = shaped[b] + (0.0 if terminal[b] else c.gamma * q_next[b])
            if not learn:
                continue
            e[b], used = K.critic_cycles(Wc1, Wc2, xn[b], u[b], target, lr_c[b], c.critic_cycles,
                                         c.critic_tol, limit)
            cc = max(cc, used)
            if terminal[b]:
                if c.actor_at_failure:
                    used = K.actor_cycles_guided(Wa1, Wa2, Wc1, Wc2, xn[b], lr_a[b], c.actor_cycles,
                                                 c.actor_tol, limit, gH[b], g_now[b, 0], gw, obj, uc[b])
                    ac = max(ac, used)
                continue
            used = K.actor_cycles_guided(Wa1, Wa2, Wc1, Wc2, xn1[b], lr_a[b], c.actor_cycles,
                                         c.actor_tol, limit, gH[b], g_next[b, 0], gw, obj, uc[b])
            ac = max(ac, used)
            if used:
                u_next[b] = K.act_batch(Wa1, Wa2, x_next[b:b + 1], self._scale)[0]
        if learn and c.replay_passes:
            self._replay(xn, u, shaped, xn1, terminal, lr_c, lr_a, limit, guide, uc)
            for b in range(B):
                if not terminal[b]:
                    u_next[b] = K.act_batch(W["Wa1"][b], W["Wa2"][b], x_next[b:b + 1], self._scale)[0]
        self.trial_steps += 1
        self.steps += 1
        self.info = StepInfo(q=q_next, critic_error=e, shaped_cost=shaped,
                             shaping=np.zeros(B) if shaping is None else np.asarray(shaping, dtype=float),
                             critic_cycles=cc, actor_cycles=ac, alpha=alpha)
        return u_next

    def _replay(self, xn: np.ndarray, u: np.ndarray, cost: np.ndarray, xn1: np.ndarray,
                terminal: np.ndarray, lr_c: np.ndarray, lr_a: np.ndarray, limit: float,
                guide: ActorGuide | None, uc: np.ndarray) -> None:
        """Store this step's transitions and run the replay passes (`replay_passes`)."""
        c, buf = self.config, self._buf
        cap = c.replay_capacity
        k = self._buf_n % cap
        buf["x"][:, k], buf["u"][:, k], buf["c"][:, k] = xn, u, cost
        buf["x1"][:, k], buf["t"][:, k], buf["uc"][:, k] = xn1, terminal.astype(np.float64), uc
        self._buf_n += 1
        n = min(self._buf_n, cap)
        W = self._np
        m = c.action_dim
        gw = 0.0 if guide is None else float(guide.weight)
        gH, G = np.zeros((self.B, m, m)), np.zeros((self.B, n, m))
        if gw != 0.0:  # the guide's terms at each row's actor state (x_{k+1}; x_k when terminal)
            xa = np.where(buf["t"][:, :n, None] > 0, buf["x"][:, :n], buf["x1"][:, :n]) * self._scale
            gH, G = guide.terms(xa)
        passes = c.replay_passes
        if c.replay_budget > 0:
            passes = min(passes, max(1, c.replay_budget // n))
        for _ in range(passes):
            order = self._replay_rng.permutation(n)
            for b in range(self.B):
                K.replay_sweep(W["Wc1"][b], W["Wc2"][b], W["Wa1"][b], W["Wa2"][b], buf["x"][b], buf["u"][b],
                               buf["c"][b], buf["x1"][b], buf["t"][b], order, c.gamma, lr_c[b], lr_a[b],
                               c.actor_tol, limit, gH[b], np.ascontiguousarray(G[b]), gw,
                               OBJECTIVES[c.actor_objective], buf["uc"][b])

    def fit_critic(self, x: np.ndarray, u: np.ndarray, targets: np.ndarray, epochs: int = 500,
                   lr: float = 0.05, agent: int = 0) -> float:
        """Supervised fit of one agent's critic to given values (Q-value initialisation).

        Full-batch Adam on the mean squared error through the torch critic module, which shares
        the agent's weights; returns the final mean squared error.
        """
        x = np.asarray(x, dtype=np.float64)
        targets = torch.as_tensor(np.asarray(targets, dtype=np.float64).reshape(-1))
        xn = torch.from_numpy(x / self._scale)
        ut = torch.as_tensor(np.asarray(u, dtype=np.float64).reshape(x.shape[0], -1))
        critic = self.critic_module(agent)
        loss = _adam_fit(critic, lambda: torch.mean((critic(xn, ut) - targets) ** 2), epochs, lr)
        self._limit_weights(("Wc1", "Wc2"), agent)
        return loss

    def fit_actor(self, x: np.ndarray, u_targets: np.ndarray, epochs: int = 400, lr: float = 0.05,
                  agent: int = 0) -> float:
        """Supervised fit of one agent's actor to given actions (knowledge initialisation): full-batch
        Adam on the mean squared action error through the torch actor module, which shares the
        agent's weights; returns the final mean squared error."""
        x = np.asarray(x, dtype=np.float64)
        xn = torch.from_numpy(x / self._scale)
        target = torch.as_tensor(np.asarray(u_targets, dtype=np.float64).reshape(x.shape[0], -1))
        actor = self.actor_module(agent)
        loss = _adam_fit(actor, lambda: torch.mean((actor(xn) - target) ** 2), epochs, lr)
        self._limit_weights(("Wa1", "Wa2"), agent)
        return loss

    def _limit_weights(self, names: tuple[str, ...], agent: int) -> None:
        with torch.no_grad():
            for k in names:
                w = self._np[k][agent]
                big = np.max(np.abs(w))
                if big > self.config.weight_limit:
                    w *= (1.0 if self.config.weight_limit_mode == "unit" else self.config.weight_limit) / big

    # ------------------------------------------------------------------ weights
    def state_dict(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k).numpy().copy() for k in _PARAMS}

    def load_state_dict(self, state: dict[str, np.ndarray], agents: np.ndarray | None = None) -> None:
        """Copy weights in (the pretrained baseline); `agents` selects rows when shapes differ."""
        for k in _PARAMS:
            w = np.asarray(state[k], dtype=np.float64)
            if agents is not None:
                w = w[agents]
            cur = getattr(self, k)
            if tuple(w.shape) != tuple(cur.shape):
                raise ValueError(f"weights {k} have shape {w.shape}, expected {tuple(cur.shape)}")
            setattr(self, k, torch.from_numpy(w.copy()))
        self._views()

    def save(self, path: str | Path) -> Path:
        return save_npz(path, "agent/dhdp", {"config": asdict(self.config), "n_agents": self.B},
                        self.state_dict())

    @classmethod
    def load(cls, path: str | Path, shaper: Shaper | None = None) -> DHDP:
        header, arrays = load_npz(path, expect_kind="agent/dhdp")
        agent = cls(DHDPConfig.from_dict(header["config"]), int(header["n_agents"]), shaper=shaper)
        agent.load_state_dict(arrays)
        return agent
