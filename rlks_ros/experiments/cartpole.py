"""Cart-pole with a changed pole length (paper Section VII-B, Figs. 4 and 5).

Source task: half pole length 0.5 m. Targets: 0.3 .. 0.7 m. Per run and method:
- naive:       dHDP from scratch on the target (Si & Wang settings, gamma 0.9, critic 5-6-1,
               actor 4-6-1, weights U(-0.1, 0.1)).
- pretrained:  the same dHDP first trained for `source_samples` plant steps on the source.
- rlks:        dHDP on R' (eqs. 9-10) with Q' from eq. 23: a linear F_s fitted by least squares
               on `source_samples` source transitions under uniformly random actions (the
               exploratory policy of Section IV-B), rolled out N = 100 steps under the current
               actor with the source's failure cost; alpha_i = alpha_0^(i+1).
- pbrs:        potential-based shaping (Ng et al.) with Phi = w V'(x), V'(x) = min_u Q_L(x, u) =
               x'Px (in Q_L's units, below) from the LQR of the same F_s, a constant weight
               1 (policy-invariant, so no decay). The shaped Q is Q - Phi(x), so the actor's eq. 77
               targets U_c = -Phi(x) instead of 0 (`DHDP.update`'s actor_target).
- qinit:       the critic is first fitted to Q' on the source samples' states with random
               actions (Q-value initialisation), then naive dHDP.
- model:       no learning: the LQR of the same F_s (`core.lqr`, state weight diag(1 / scale^2),
               action weight `lqr_action_weight`), box-constrained to [-1, 1]; the baseline without RL.
- ks-init:     the actor fitted to that LQR policy u'(x) = argmin_u Q'(x, u) on the source samples'
               states, the critic to alpha_0 Q'(x, u) of eq. 23 with the LQR as the rollout policy
               around it (actions u'(x) + N(0, 0.3^2)), then naive dHDP.
- ks-guided:   dHDP whose actor minimises Q_hat^2 / 2 + alpha_i Q_L(x, pi(x)), Q_L the LQR's
               one-step Q-function x'Qx + u'Ru + x_+' P x_+ through F_s, in units of its value
               at the failure angle; alpha_i = alpha_0^(i+1) over trials. ks-init+guided: both.
A run is at most `max_trials` trials; it succeeds when a trial lasts `success_steps` steps.
Samples = plant steps over all trials including the successful one; `samples_before` leaves
that last trial out (a zero-shot success costs 6000 samples and 0 before).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from rlks_ros.core.dhdp import DHDP, DHDPConfig
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.guard import (
    MODEL_ALLOWANCE,
    MODEL_CAP,
    MODEL_THRESHOLD,
    NegativeTransferGuard,
    UnexplainedShare,
)
from rlks_ros.core.knowledge import FailureCost, ModelRolloutKnowledge
from rlks_ros.core.lqr import LQRPolicy, lqr
from rlks_ros.core.shaping import KnowledgeShaper, PotentialShaper, PowerSchedule
from rlks_ros.core.transfer import n_step_return
from rlks_ros.modes import Use, names, resolve
from sim_nodes.cartpole import FAILURE_BOUNDS, STATE_SCALE, ContinuousCartPoleEnv

from .common import expand_jobs, run_seed

__all__ = ["CartPoleConfig", "run_one", "source_knowledge", "collect_source_samples", "build_jobs",
           "source_lqr", "LQRGuide", "ALLOWED_METHODS", "PAPER_METHODS", "KnowledgeAgent"]

ALLOWED_METHODS = tuple(names("cartpole", guarded=True))
"""`--methods` of `rlks experiment cartpole` (`rlks_ros.modes`)."""
PAPER_METHODS = tuple(names("cartpole", paper=True))
"""Its default: the paper's method and baselines."""

TARGETS = (0.3, 0.4, 0.5, 0.6, 0.7)


@dataclass(frozen=True)
class CartPoleConfig:
    """Settings of the cart-pole transfer experiment (defaults: the paper's)."""

    source_length: float = 0.5
    """Half pole length of the source task (m)."""
    max_trials: int = 1000
    """Trials per run before it counts as failed."""
    success_steps: int = 6000
    """A trial this long (120 s at 0.02 s) is a success."""
    source_samples: int = 200
    """Source transitions for F_s, and source steps of the pretrained baseline."""
    horizon: int = 100
    """N of the model rollout (eq. 23)."""
    knowledge_skip_below: float = 1e-3
    """alpha_i below which Q' is not evaluated: |R_f| <= alpha_i (1 + gamma) < 0.2 % of the failure cost."""
    qinit_epochs: int = 300
    """Adam steps of the critic fit for the Q-value initialisation baseline."""
    lqr_action_weight: float = 1.0
    """R of the LQR (the state weight is diag(1 / STATE_SCALE^2)): the model baseline's only setting."""
    ks_alpha0: float = 0.8
    """alpha_0 of the knowledge modes (ks-init's critic target, ks-guided's alpha_i)."""
    init_epochs: int = 400
    """Adam steps of ks-init's actor and critic fits."""
    guard_allowance: float = MODEL_ALLOWANCE
    """The negative-transfer guard's reference m on F_s's `unexplained_share` of each step."""
    guard_threshold: float = MODEL_THRESHOLD
    """The guard's h."""
    source_action_sign: float = 1.0
    """-1: the source's actions are logged with the opposite sign (deliberately wrong knowledge, a
    different plant as far as F_s can tell; for the guard's test)."""
    probe_trials: int = 30
    """Critic values on fixed probe pairs are recorded after each of the first trials (for D)."""
    trace_steps: int = 0
    """Record (theta, x, u) for this many training steps (Fig. 5); 0 = none."""
    initial_angle: float | None = None
    """Every trial starts at this pole angle (rad), the rest 0 (Fig. 5); None = U(-5.7, 5.7) deg."""
    dhdp: DHDPConfig = field(default_factory=lambda: DHDPConfig(state_scale=STATE_SCALE))
    """The actor-critic."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CartPoleConfig:
        d = dict(d)
        d.pop("pbrs_alpha0", None)  # retired with the decaying potential; pbrs's weight is 1
        return cls(dhdp=DHDPConfig.from_dict(d.pop("dhdp")), **d)


def collect_source_samples(length: float, n: int, rng: np.random.Generator,
                           action_sign: float = 1.0) -> tuple[np.ndarray, ...]:
    """n transitions (x, u, x') of the source plant under uniformly random actions (logged as
    ``action_sign`` x u)."""
    env = ContinuousCartPoleEnv(length)
    env.reset(seed=int(rng.integers(2**31)))
    X, U, Xn = [], [], []
    x, _ = env.reset()
    while len(X) < n:
        u = rng.uniform(-1.0, 1.0, size=1)
        xn, _, term, trunc, _ = env.step(u)
        X.append(x)
        U.append(action_sign * u)
        Xn.append(xn)
        x = env.reset()[0] if (term or trunc) else xn
    return np.array(X), np.array(U), np.array(Xn)


def source_knowledge(cfg: CartPoleConfig, rng: np.random.Generator) -> tuple[ModelRolloutKnowledge, dict]:
    """F_s by least squares (eqs. 21-22) and the rollout knowledge of eq. 23."""
    X, U, Xn = collect_source_samples(cfg.source_length, cfg.source_samples, rng, cfg.source_action_sign)
    model = LinearDynamics.fit(X, U, Xn)
    info = {"source_length": cfg.source_length, "samples": cfg.source_samples,
            "fit_mse": model.loss(X, U, Xn)}
    kn = ModelRolloutKnowledge(model, FailureCost(FAILURE_BOUNDS), cfg.dhdp.gamma, cfg.horizon, meta=info)
    return kn, {"X": X, "U": U, "model": model, **info}


def source_lqr(model: LinearDynamics, cfg: CartPoleConfig) -> LQRPolicy:
    """The LQR of the fitted F_s (the model baseline and ks-init's teacher)."""
    return lqr(model.A, model.B, np.diag(1.0 / np.square(STATE_SCALE)),
               np.eye(model.action_dim) * cfg.lqr_action_weight, gamma=1.0)


class LQRGuide:
    """The LQR's one-step Q-function of F_s as knowledge: Q_L(x, u) = x'Qx + u'Ru + x_+' P x_+
    with x_+ = A x + B u (the regulator's own undiscounted problem, whose argmin over u is the LQR
    action -K x and whose minimum is V'(x) = x'Px), divided by Q_L's value at rest with the pole
    at the failure angle (so Q_L is about 1 where the failure cost is 1).

    It is ks-guided's knowledge term (`core.dhdp.ActorGuide`; quadratic in u, gradient H u + h,
    `weight` = alpha_i) and pbrs's potential (`state_value`, with `value` for the shaper's
    protocol)."""

    def __init__(self, model: LinearDynamics, policy: LQRPolicy, weight: float = 0.0) -> None:
        self.weight = weight
        self._A, self._B = model.A, model.B
        x_fail = np.zeros(model.state_dim)
        x_fail[0] = FAILURE_BOUNDS[0]
        xp = self._A @ x_fail
        self._scale = float(x_fail @ policy.Q @ x_fail + xp @ policy.P @ xp)
        self._Q, self._R = policy.Q / self._scale, policy.R / self._scale
        self._P = policy.P / self._scale
        self._H = 2.0 * (self._R + self._B.T @ self._P @ self._B)

    def value(self, x: np.ndarray, u: np.ndarray, policy: object | None = None) -> np.ndarray:
        """Q_L(x, u) for a batch: (K, n), (K, m) -> (K,)."""
        x, u = np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64)
        xp = x @ self._A.T + u @ self._B.T
        return (np.einsum("ki,ij,kj->k", x, self._Q, x) + np.einsum("ki,ij,kj->k", u, self._R, u)
                + np.einsum("ki,ij,kj->k", xp, self._P, xp))

    def state_value(self, x: np.ndarray, policy: object | None = None) -> np.ndarray:
        """V'(x) = min_u Q_L(x, u) = x'Px (the unconstrained minimum): (K, n) -> (K,)."""
        x = np.asarray(x, dtype=np.float64)
        return np.einsum("ki,ij,kj->k", x, self._P, x)

    def terms(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        states = np.asarray(states, dtype=np.float64)  # (B, K, n)
        h = 2.0 * (states @ self._A.T) @ self._P @ self._B  # (B, K, m)
        return np.broadcast_to(self._H, (states.shape[0], *self._H.shape)), h


class _FixedPolicy:
    """The model baseline as an agent of `_train`: acts with a fixed policy, learns nothing."""

    def __init__(self, policy: LQRPolicy) -> None:
        self.policy = policy
        self.trials = np.zeros(1, dtype=np.int64)

    def start(self, x0: np.ndarray) -> np.ndarray:
        return self.policy(x0)

    def step(self, x: np.ndarray, u: np.ndarray, cost: np.ndarray, x_next: np.ndarray,
             terminal: np.ndarray) -> np.ndarray:
        return self.policy(x_next)

    def end_trial(self) -> None:
        self.trials += 1


class KnowledgeAgent:
    """The knowledge modes as one agent of `_train`: the learner (or the model baseline's fixed
    policy), ks-guided's `LQRGuide` with alpha_i = alpha_0^(i+1) over trials, and optionally the
    negative-transfer guard (`core.guard`) on F_s's one-step error, which on a trip replaces the
    agent by ``fallback()`` (naive dHDP) with the knowledge off."""

    def __init__(self, agent: DHDP | _FixedPolicy, cfg: CartPoleConfig, guide: LQRGuide | None = None,
                 model: LinearDynamics | None = None, fallback: Any = None) -> None:
        self.agent, self.cfg, self.guide = agent, cfg, guide
        self.guard: NegativeTransferGuard | None = None
        self._model, self._fallback = model, fallback
        if fallback is not None:
            if model is None or model.change_moment is None:
                raise ValueError("the guard needs the fitted F_s with its source step size (change_moment)")
            # errors in units of the state box, as the networks see them
            self._share = UnexplainedShare(model.change_moment, 1.0 / np.square(STATE_SCALE))
            self.guard = NegativeTransferGuard(cfg.guard_allowance, cfg.guard_threshold, MODEL_CAP)

    @property
    def trials(self) -> np.ndarray:
        return self.agent.trials

    @property
    def info(self) -> Any:
        return getattr(self.agent, "info", None)

    def start(self, x0: np.ndarray) -> np.ndarray:
        return self.agent.start(x0)

    def step(self, x: np.ndarray, u: np.ndarray, cost: np.ndarray, x_next: np.ndarray,
             terminal: np.ndarray) -> np.ndarray:
        if self.guard is not None and not self.guard.tripped and not bool(terminal[0]):
            assert self._model is not None
            e = self._share(x_next - self._model.predict_unchecked(x, u))
            if not self.guard.update(e):
                self.agent, self.guide = self._fallback(), None  # learns from this step on
        if self.guide is not None:
            self.guide.weight = self.cfg.ks_alpha0 ** (int(self.agent.trials[0]) + 1)
            return self.agent.step(x, u, cost, x_next, terminal, guide=self.guide)
        return self.agent.step(x, u, cost, x_next, terminal)

    def end_trial(self) -> None:
        self.agent.end_trial()

    def q_value(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        if isinstance(self.agent, DHDP):
            return self.agent.q_value(x, u)
        return np.zeros((x.shape[0], x.shape[1]))


class _Trace:
    def __init__(self, n: int) -> None:
        self.n = n
        self.rows: list[list[float]] = []
        self.trial_starts: list[int] = []

    def add(self, x: np.ndarray, u: float) -> None:
        if len(self.rows) < self.n:
            self.rows.append([float(x[0]), float(x[2]), float(u)])


def _train(agent: DHDP | KnowledgeAgent, env: ContinuousCartPoleEnv, cfg: CartPoleConfig, max_trials: int,
           max_samples: int | None, rng_seed: int, trace: _Trace | None = None,
           probes: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, Any]:
    """Run trials until a success, `max_trials`, or `max_samples` steps."""
    options = None if cfg.initial_angle is None else {"initial_angle": cfg.initial_angle}
    env.reset(seed=rng_seed)
    lengths: list[int] = []
    costs: list[float] = []
    shaped: list[float] = []
    probe_q: list[list[float]] = []
    samples = 0
    success = False
    for _trial in range(max_trials):
        x, _ = env.reset(options=options)
        if trace is not None and len(trace.rows) < trace.n:
            trace.trial_starts.append(len(trace.rows))
        u = agent.start(x[None])
        n = 0
        while True:
            x_next, reward, term, trunc, _ = env.step(u[0])
            n += 1
            samples += 1
            u_next = agent.step(x[None], u, np.array([-reward]), x_next[None], np.array([term]))
            if len(costs) < cfg.horizon:
                costs.append(-reward)
                info = agent.info
                shaped.append(float(info.shaped_cost[0]) if info is not None else -reward)
            if trace is not None:
                trace.add(x, float(u[0, 0]))
            x, u = x_next, u_next
            if term or trunc or (max_samples is not None and samples >= max_samples):
                break
        agent.end_trial()
        lengths.append(n)
        if probes is not None and len(probe_q) < cfg.probe_trials:
            probe_q.append([float(v) for v in agent.q_value(probes[0][None], probes[1][None])[0]])
        if trunc:
            success = True
            break
        if max_samples is not None and samples >= max_samples:
            break
    return {"success": success, "lengths": lengths, "samples": samples, "costs": costs,
            "shaped": shaped, "probe_q": probe_q}


def probe_pairs() -> tuple[np.ndarray, np.ndarray]:
    """16 fixed (x, u) pairs spread over the state box: where D (Definition 2) is evaluated."""
    rng = np.random.default_rng(12345)
    x = rng.uniform(-0.8, 0.8, size=(16, 4)) * np.asarray(STATE_SCALE)
    return x, rng.uniform(-1, 1, size=(16, 1))


def make_agent(method: str, alpha0: float | None, guarded: bool, cfg: CartPoleConfig, agent_seed: int,
               src_rng: np.random.Generator) -> tuple[Any, Any, dict[str, Any], dict[str, Any]]:
    """The agent of one method before it meets the target (the experiment and `rlks bench cartpole`
    build it here): (agent, knowledge, source samples, record fields)."""
    spec = resolve(method, "cartpole").spec
    use = spec.use
    knowledge, src = (None, {})
    if spec.uses_knowledge:
        knowledge, src = source_knowledge(cfg, src_rng)
    shaper = None
    if use is Use.SHAPING:
        if alpha0 is None:
            raise ValueError(f"method {method!r} needs alpha0")
        shaper = KnowledgeShaper(knowledge, PowerSchedule(alpha0), cfg.dhdp.gamma, cfg.knowledge_skip_below)
    if use is Use.POTENTIAL:
        potential = LQRGuide(src["model"], source_lqr(src["model"], cfg))
        shaper = PotentialShaper(potential, cfg.dhdp.gamma)  # constant weight 1
    agent: DHDP | KnowledgeAgent = DHDP(cfg.dhdp, seed=agent_seed, shaper=shaper)
    extra: dict[str, Any] = {}
    if spec.coupled:
        assert isinstance(agent, DHDP)
        teacher = source_lqr(src["model"], cfg)
        extra["lqr_gain"] = teacher.K.ravel().tolist()
        if use in (Use.POLICY_INIT, Use.INIT_GUIDED):
            X = src["X"]
            u_t = teacher(X)
            U = np.clip(u_t + src_rng.normal(0.0, 0.3, size=u_t.shape), -1.0, 1.0)
            q = cfg.ks_alpha0 * knowledge.value(X, U, teacher)
            extra["init_actor_mse"] = agent.fit_actor(X, u_t, epochs=cfg.init_epochs)
            extra["init_critic_mse"] = agent.fit_critic(X, U, q, epochs=cfg.init_epochs)
        guide = LQRGuide(src["model"], teacher) if use in (Use.GUIDED, Use.INIT_GUIDED) else None
        fallback_seed = agent_seed  # the naive run's initial weights: knowledge off = naive from here
        agent = KnowledgeAgent(_FixedPolicy(teacher) if use is Use.CONTROL else agent, cfg, guide,
                               src["model"],
                               (lambda: DHDP(cfg.dhdp, seed=fallback_seed)) if guarded else None)
    return agent, knowledge, src, extra


def run_one(method: str, alpha0: float | None, target: float, run: int, seed: int,
            config: dict[str, Any]) -> dict[str, Any]:
    """One run of one method on one target; returns its results record."""
    cfg = CartPoleConfig.from_dict(config)
    t0 = time.perf_counter()
    mode = resolve(method, "cartpole")
    spec, guarded = mode.spec, mode.guard
    rng = np.random.default_rng(seed)
    agent_seed = int(rng.integers(2**31))
    env_seed = int(rng.integers(2**31))
    src_rng = np.random.default_rng(int(rng.integers(2**31)))
    agent, knowledge, src, extra = make_agent(spec.name, alpha0, guarded, cfg, agent_seed, src_rng)
    if spec.use is Use.PRETRAIN:
        src_env = ContinuousCartPoleEnv(cfg.source_length, cfg.success_steps)
        pre = _train(agent, src_env, replace(cfg, initial_angle=None), cfg.max_trials,
                     cfg.source_samples, int(src_rng.integers(2**31)))
        extra["source_trials"] = len(pre["lengths"])
        agent.trials[:] = 0
        agent.steps[:] = 0
    elif spec.use is Use.VALUE_INIT:
        X, U = src["X"], src_rng.uniform(-1, 1, size=src["U"].shape)
        q = knowledge.value(X, U, agent.policy)
        extra["qinit_mse"] = agent.fit_critic(X, U, q, epochs=cfg.qinit_epochs)
    env = ContinuousCartPoleEnv(target, cfg.success_steps)
    trace = _Trace(cfg.trace_steps) if cfg.trace_steps else None
    t_learn = time.perf_counter()
    out = _train(agent, env, cfg, cfg.max_trials, None, env_seed, trace, probe_pairs())
    if guarded:
        assert isinstance(agent, KnowledgeAgent) and agent.guard is not None
        extra["guard_tripped_at"] = agent.guard.tripped_at
    learn_s = time.perf_counter() - t_learn
    g = cfg.dhdp.gamma
    rec: dict[str, Any] = {
        "experiment": "cartpole", "method": mode.name,
        "alpha0": alpha0 if spec.alpha_sweep else None,
        "target": float(target), "run": run, "seed": seed, "success": out["success"],
        "samples": out["samples"],
        "samples_before": out["samples"] - (out["lengths"][-1] if out["success"] else 0),
        "episodes": len(out["lengths"]),
        "source_samples": cfg.source_samples if spec.use is not Use.NONE else 0,
        "trial_lengths": out["lengths"],
        "n_step_cost": n_step_return(out["costs"], g, cfg.horizon),
        "n_step_shaped_cost": n_step_return(out["shaped"], g, cfg.horizon),
        "probe_q": out["probe_q"],
        "wall_time": time.perf_counter() - t0,
        "step_time_us": 1e6 * learn_s / max(out["samples"], 1),
        **({"source_fit_mse": src["fit_mse"]} if src else {}), **extra,
    }
    if trace is not None:
        rec["trace"] = {"theta_x_u": trace.rows, "trial_starts": trace.trial_starts}
    return rec


def build_jobs(methods: list[str], alphas: list[float], targets: list[float], runs: int, seed: int,
               cfg: CartPoleConfig) -> list[dict[str, Any]]:
    """One job per (method, alpha0, target, run); the run seed is shared across methods."""
    jobs = expand_jobs(methods, alphas, targets, runs, seed, config=cfg.to_dict())
    # long jobs first keeps both workers busy to the end
    jobs.sort(key=lambda j: -j["target"])
    return jobs


def trajectory_jobs(methods: list[str], alphas: list[float], seed: int, cfg: CartPoleConfig,
                    length: float = 0.6, steps: int = 5000) -> list[dict[str, Any]]:
    """Fig. 5: one run per method at l = 0.6 m, every trial from 5 deg, traces recorded."""

    conf = replace(cfg, trace_steps=steps, initial_angle=float(np.radians(5.0))).to_dict()
    jobs = []
    for method in methods:
        for a in (alphas if method == "rlks" else [None]):
            jobs.append({"method": method, "alpha0": a, "target": length, "run": 0,
                         "seed": run_seed(seed, 0), "config": conf})
    return jobs


def run_trajectory_job(**job: Any) -> dict[str, Any]:
    rec = run_one(**job)
    rec["experiment"] = "cartpole_trajectories"
    return rec
