"""dHDP (Si & Wang) with the shaped critic error (75) and the actor objective (77)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from rlks_ros.core import _dhdp_kernels as K
from rlks_ros.core.dhdp import DHDP, DHDPConfig
from sim_nodes.cartpole import STATE_SCALE, CartPoleParams, ContinuousCartPoleEnv

CFG = DHDPConfig(state_scale=STATE_SCALE)


def agent(seed: int = 0, **kw: float) -> DHDP:
    return DHDP(DHDPConfig(**{"state_scale": STATE_SCALE, **kw}), seed=seed)


def test_weights_start_uniform_in_range_and_runs_reproduce() -> None:
    a, b, c = agent(3), agent(3), agent(4)
    for k, w in a.state_dict().items():
        assert np.all(np.abs(w) <= 0.1)
        assert np.array_equal(w, b.state_dict()[k])
        assert not np.array_equal(w, c.state_dict()[k])


def test_forward_matches_the_torch_modules() -> None:
    a = agent(1, init_range=1.0)
    x = np.array([[0.05, -0.3, 0.4, 0.2]])
    u = np.array([[0.3]])
    xn = torch.from_numpy(x / np.asarray(STATE_SCALE))
    with torch.no_grad():
        assert np.allclose(a.act(x), a.actor_module()(xn).numpy())
        assert np.allclose(a.q_value(x, u), a.critic_module()(xn, torch.from_numpy(u)).numpy())
    # no bias units: Q_hat(0, 0) = 0 and pi(0) = 0 (Assumption 1)
    assert a.act(np.zeros((1, 4)))[0, 0] == 0.0
    assert a.q_value(np.zeros((1, 4)), np.zeros((1, 1)))[0] == 0.0


def test_critic_cycle_is_a_gradient_step_on_eq_76() -> None:
    a = agent(2, init_range=1.0, weight_limit=1e9)
    xn = np.array([0.3, -0.2, 0.5, 0.1])
    u = np.array([0.4])
    target, lr = 0.7, 0.3
    critic = a.critic_module()
    q = critic(torch.from_numpy(xn)[None], torch.from_numpy(u)[None])[0]
    loss = 0.5 * (target - q) ** 2
    g1, g2 = torch.autograd.grad(loss, [critic.w1, critic.w2])
    expect1 = a.Wc1[0].detach().numpy() - lr * g1.numpy()
    expect2 = a.Wc2[0].detach().numpy() - lr * g2.numpy()
    e, used = K.critic_cycles(a._np["Wc1"][0], a._np["Wc2"][0], xn, u, target, lr, 1, 0.0, 1e9)
    assert used == 1
    assert e == pytest.approx(target - float(q.detach()))
    assert np.allclose(a._np["Wc1"][0], expect1, atol=1e-12)
    assert np.allclose(a._np["Wc2"][0], expect2, atol=1e-12)


def test_actor_cycle_is_a_gradient_step_on_eq_77() -> None:
    a = agent(5, init_range=1.0, weight_limit=1e9)
    xn = np.array([0.3, -0.2, 0.5, 0.1])
    lr = 0.3
    actor, critic = a.actor_module(), a.critic_module()
    x = torch.from_numpy(xn)[None]
    q = critic(x, actor(x))[0]
    g1, g2 = torch.autograd.grad(0.5 * q**2, [actor.w1, actor.w2])
    expect1 = a.Wa1[0].detach().numpy() - lr * g1.numpy()
    expect2 = a.Wa2[0].detach().numpy() - lr * g2.numpy()
    wc = a.state_dict()
    used = K.actor_cycles(a._np["Wa1"][0], a._np["Wa2"][0], a._np["Wc1"][0], a._np["Wc2"][0], xn, lr,
                          1, 0.0, 1e9)
    assert used == 1
    assert np.allclose(a._np["Wa1"][0], expect1, atol=1e-12)
    assert np.allclose(a._np["Wa2"][0], expect2, atol=1e-12)
    # the critic is not touched by the actor's cycles
    assert np.array_equal(a.state_dict()["Wc1"], wc["Wc1"])


def test_guided_actor_cycle_is_a_gradient_step_on_eq_77_plus_the_knowledge_term() -> None:
    """ks-guided: E_a = Q_hat^2 / 2 + w (u^T H u / 2 + h^T u), one step against autograd."""
    a = DHDP(DHDPConfig(state_dim=4, action_dim=3, state_scale=STATE_SCALE, init_range=1.0,
                        weight_limit=1e9), seed=6)
    xn = np.array([0.3, -0.2, 0.5, 0.1])
    rng = np.random.default_rng(0)
    m = rng.normal(size=(3, 3))
    H, h, w, lr = m @ m.T, rng.normal(size=3), 0.7, 0.2
    actor, critic = a.actor_module(), a.critic_module()
    x = torch.from_numpy(xn)[None]
    u = actor(x)[0]
    q = critic(x, u[None])[0]
    Ht, ht = torch.from_numpy(H), torch.from_numpy(h)
    e = 0.5 * q**2 + w * (0.5 * u @ Ht @ u + ht @ u)
    g1, g2 = torch.autograd.grad(e, [actor.w1, actor.w2])
    expect1 = a.Wa1[0].detach().numpy() - lr * g1.numpy()
    expect2 = a.Wa2[0].detach().numpy() - lr * g2.numpy()
    K.actor_cycles_guided(a._np["Wa1"][0], a._np["Wa2"][0], a._np["Wc1"][0], a._np["Wc2"][0], xn, lr,
                          1, 0.0, 1e9, H, h, w, 0, 0.0)
    assert np.allclose(a._np["Wa1"][0], expect1, atol=1e-12)
    assert np.allclose(a._np["Wa2"][0], expect2, atol=1e-12)
    # weight 0 is eq. 77 bit for bit
    b, c = agent(5, init_range=1.0, weight_limit=1e9), agent(5, init_range=1.0, weight_limit=1e9)
    K.actor_cycles(b._np["Wa1"][0], b._np["Wa2"][0], b._np["Wc1"][0], b._np["Wc2"][0], xn, lr, 3, 0.0, 1e9)
    K.actor_cycles_guided(c._np["Wa1"][0], c._np["Wa2"][0], c._np["Wc1"][0], c._np["Wc2"][0], xn, lr, 3,
                          0.0, 1e9, np.eye(1), np.ones(1), 0.0, 0, 0.0)
    assert np.array_equal(b._np["Wa1"], c._np["Wa1"]) and np.array_equal(b._np["Wa2"], c._np["Wa2"])


def test_value_objective_is_a_gradient_step_on_q_hat_itself() -> None:
    """actor_objective 'value' (for potential-shaped costs): E_a = Q_hat, one step against autograd,
    and a step lowers Q_hat even where it is negative (eq. 77 would raise it toward 0)."""
    a = agent(5, init_range=1.0, weight_limit=1e9)
    xn = np.array([0.3, -0.2, 0.5, 0.1])
    lr = 0.05
    actor, critic = a.actor_module(), a.critic_module()
    x = torch.from_numpy(xn)[None]
    q0 = critic(x, actor(x))[0]
    g1, g2 = torch.autograd.grad(q0, [actor.w1, actor.w2])
    expect1 = a.Wa1[0].detach().numpy() - lr * g1.numpy()
    expect2 = a.Wa2[0].detach().numpy() - lr * g2.numpy()
    m = a.config.action_dim
    used = K.actor_cycles_guided(a._np["Wa1"][0], a._np["Wa2"][0], a._np["Wc1"][0], a._np["Wc2"][0], xn,
                                 lr, 1, 0.0, 1e9, np.zeros((m, m)), np.zeros(m), 0.0, 1, 0.0)
    assert used == 1
    assert np.allclose(a._np["Wa1"][0], expect1, atol=1e-12)
    assert np.allclose(a._np["Wa2"][0], expect2, atol=1e-12)
    # where Q_hat < 0 (a potential-shaped cost), 'value' lowers it and 'squared' raises it
    for objective, lower in ((1, True), (0, False)):
        b = agent(5, init_range=1.0, weight_limit=1e9)
        if float(b.critic_module()(x, b.actor_module()(x))[0].detach()) > 0:
            b._np["Wc2"][0] *= -1.0  # the critic has no output bias: flipping Wc2 flips Q_hat
        before = float(b.critic_module()(x, b.actor_module()(x))[0].detach())
        assert before < 0
        K.actor_cycles_guided(b._np["Wa1"][0], b._np["Wa2"][0], b._np["Wc1"][0], b._np["Wc2"][0], xn,
                              0.05, 5, 0.0, 1e9, np.zeros((m, m)), np.zeros(m), 0.0, objective, 0.0)
        after = float(b.critic_module()(x, b.actor_module()(x))[0].detach())
        assert (after < before) == lower
    # eq. 77 with a target U_c (potential shaping's -Phi(x)): a step on (Q_hat - U_c)^2 / 2
    c = agent(5, init_range=1.0, weight_limit=1e9)
    actor, critic = c.actor_module(), c.critic_module()
    uc = -0.4
    g1, g2 = torch.autograd.grad(0.5 * (critic(x, actor(x))[0] - uc) ** 2, [actor.w1, actor.w2])
    expect1 = c.Wa1[0].detach().numpy() - lr * g1.numpy()
    expect2 = c.Wa2[0].detach().numpy() - lr * g2.numpy()
    K.actor_cycles_guided(c._np["Wa1"][0], c._np["Wa2"][0], c._np["Wc1"][0], c._np["Wc2"][0], xn, lr, 1,
                          0.0, 1e9, np.zeros((m, m)), np.zeros(m), 0.0, 0, uc)
    assert np.allclose(c._np["Wa1"][0], expect1, atol=1e-12)
    assert np.allclose(c._np["Wa2"][0], expect2, atol=1e-12)
    with pytest.raises(ValueError, match="actor_objective"):
        DHDPConfig(actor_objective="abs")


def test_weight_limit_modes() -> None:
    """Si & Wang's rule divides a layer by its largest |weight| (back to 1); 'limit' scales it back
    to the limit instead."""
    for mode, expect in (("unit", 1.0), ("limit", 2.0)):
        a = DHDP(DHDPConfig(state_scale=STATE_SCALE, weight_limit=2.0, weight_limit_mode=mode), seed=1)
        K.critic_cycles(a._np["Wc1"][0], a._np["Wc2"][0], np.ones(4), np.ones(1), 500.0, 0.3, 50, 0.0,
                        2.0 if mode == "unit" else -2.0)
        assert max(np.abs(a._np["Wc2"][0]).max(), np.abs(a._np["Wc1"][0]).max()) == pytest.approx(expect)
    with pytest.raises(ValueError, match="weight_limit_mode"):
        DHDPConfig(weight_limit_mode="soft")


def test_replay_learns_a_constant_cost_to_go_and_stays_reproducible() -> None:
    """A steady stage cost c learned from replayed transitions: Q -> c / (1 - gamma), which the
    online rule with T_c = 0.05 misses (the issue's cause 1)."""
    cfg = DHDPConfig(state_dim=2, action_dim=1, state_scale=(1.0, 1.0), gamma=0.8, lr_critic=0.1,
                     lr_decay=0.0, critic_cycles=1, actor_cycles=1, critic_tol=0.0, actor_tol=0.0,
                     weight_limit=10.0, weight_limit_mode="limit", replay_passes=20)
    runs = []
    for _ in range(2):
        a = DHDP(cfg, seed=3)
        x = np.array([[0.5, -0.5]])
        u = np.zeros((1, 1))
        for _ in range(60):
            u = a.update(x, u, np.array([0.2]), x, np.array([False]))
        runs.append(a.q_value(x, u)[0])
    assert runs[0] == runs[1]
    assert runs[0] == pytest.approx(0.2 / (1 - 0.8), rel=0.1)


def test_fit_actor_initialises_the_actor_to_given_actions() -> None:
    a = DHDP(DHDPConfig(state_dim=2, action_dim=3, state_scale=(1.0, 1.0), weight_limit=10.0,
                        weight_limit_mode="limit"), seed=0)
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (200, 2))
    target = np.tanh(x @ np.array([[0.8, -0.5, 0.2], [0.3, 0.6, -0.9]]))
    mse = a.fit_actor(x, target, epochs=600, agent=0)
    assert mse < 1e-3 and np.allclose(a.act(x[None])[0], target, atol=0.1)


def test_cycles_stop_at_their_thresholds_and_weights_are_rescaled() -> None:
    a = agent(0)
    xn = np.zeros(4)
    u = np.zeros(1)
    # target equals Q_hat(0, 0) = 0: E_c = 0 < T_c, no cycle
    assert K.critic_cycles(a._np["Wc1"][0], a._np["Wc2"][0], xn, u, 0.0, 0.3, 50, 0.05, 1.5)[1] == 0
    e, used = K.critic_cycles(a._np["Wc1"][0], a._np["Wc2"][0], np.ones(4), np.ones(1), 5.0, 0.3, 50,
                              0.05, 1.5)
    assert 0 < used <= 50
    assert np.max(np.abs(a._np["Wc1"][0])) <= 1.5 + 1e-12
    assert np.max(np.abs(a._np["Wc2"][0])) <= 1.5 + 1e-12


def test_learning_rate_decays_within_a_trial_and_restarts() -> None:
    a = agent(0)
    assert a._lr(0.3)[0] == pytest.approx(0.3)
    a.trial_steps[:] = 5
    assert a._lr(0.3)[0] == pytest.approx(0.25)
    a.trial_steps[:] = 1000
    assert a._lr(0.3)[0] == pytest.approx(0.005)
    a.start(np.zeros((1, 4)))
    assert a._lr(0.3)[0] == pytest.approx(0.3)


class _AddingShaper:
    """A shaper stub: alpha_i = 0.5, always active, R' = R + `delta`."""

    def __init__(self, delta: float) -> None:
        self.delta = delta

    def alpha(self, i: int) -> float:
        return 0.5

    def active(self, i: int) -> bool:
        return True

    def __call__(self, cost, x, u, xn, un, term, i, policy=None):  # noqa: ANN001
        return cost + self.delta, np.full_like(cost, self.delta)


def test_step_uses_the_shaped_cost_in_the_critic_target() -> None:
    a = DHDP(CFG, seed=0, shaper=_AddingShaper(0.25))
    x = np.array([[0.01, 0.0, 0.0, 0.0]])
    a.step(x, np.zeros((1, 1)), np.array([1.0]), x, np.array([True]))
    assert a.info.shaped_cost[0] == pytest.approx(1.25)
    assert a.info.alpha == 0.5
    assert a.info.critic_cycles > 0  # e_c ~ 1.25 > T_c


@pytest.mark.parametrize("where", ["x", "u", "cost", "x_next"])
def test_non_finite_input_is_rejected(where: str) -> None:
    a = agent(0)
    args = {"x": np.zeros((1, 4)), "u": np.zeros((1, 1)), "cost": np.zeros(1), "x_next": np.zeros((1, 4))}
    args[where] = np.full_like(args[where], np.inf if where == "u" else np.nan)
    with pytest.raises(ValueError, match="non-finite"):
        a.step(args["x"], args["u"], args["cost"], args["x_next"], np.zeros(1))
    with pytest.raises(ValueError, match="non-finite"):
        a.update(args["x"], args["u"], args["cost"], args["x_next"], np.zeros(1))


def test_non_finite_knowledge_is_rejected() -> None:
    a = DHDP(CFG, seed=0, shaper=_AddingShaper(np.nan))
    x = np.array([[0.01, 0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="shaped cost"):
        a.step(x, np.zeros((1, 1)), np.array([1.0]), x, np.array([False]))


def test_batched_agents_are_independent() -> None:
    """Two agents in one object learn exactly as two separate agents would."""
    pair = DHDP(CFG, n_agents=2, seed=0)
    single = [DHDP(CFG, seed=0) for _ in range(2)]
    for i, s in enumerate(single):
        s.load_state_dict(pair.state_dict(), agents=np.array([i]))
    rng = np.random.default_rng(0)
    for _ in range(30):
        x, xn = rng.normal(0, 0.05, (2, 4)), rng.normal(0, 0.05, (2, 4))
        u = rng.uniform(-1, 1, (2, 1))
        cost = rng.uniform(0, 1, 2)
        term = rng.random(2) < 0.1
        out = pair.step(x, u, cost, xn, term)
        for i, s in enumerate(single):
            assert np.allclose(out[i], s.step(x[i:i + 1], u[i:i + 1], cost[i:i + 1], xn[i:i + 1],
                                              term[i:i + 1])[0])
    for i, s in enumerate(single):
        for k, v in pair.state_dict().items():
            assert np.allclose(v[i], s.state_dict()[k][0])


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    a = agent(9)
    a.step(np.full((1, 4), 0.1), np.zeros((1, 1)), np.ones(1), np.full((1, 4), 0.2), np.ones(1, bool))
    b = DHDP.load(a.save(tmp_path / "agent.npz"))
    assert b.config == a.config
    for k, v in a.state_dict().items():
        assert np.array_equal(v, b.state_dict()[k])


def run_cartpole(seed: int, max_trials: int, length: float = 0.5) -> int | None:
    env = ContinuousCartPoleEnv(length)
    a = agent(seed)
    for trial in range(max_trials):
        x, _ = env.reset(seed=seed * 10_000 + trial)
        u = a.start(x[None])
        while True:
            xn, r, term, trunc, _ = env.step(u[0])
            u_next = a.step(x[None], u, np.array([-r]), xn[None], np.array([term]))
            x, u = xn, u_next
            if term or trunc:
                break
        a.end_trial()
        if trunc:
            return trial + 1
    return None


def test_dhdp_learns_to_balance_the_cart_pole() -> None:
    """Si & Wang report high success rates; a sample of three seeds must mostly succeed."""
    results = [run_cartpole(seed, 300) for seed in range(3)]
    assert sum(r is not None for r in results) >= 2


def test_cartpole_env_checks_and_physics() -> None:
    check_env(ContinuousCartPoleEnv(), skip_render_check=True)
    env = ContinuousCartPoleEnv(0.5, max_steps=50)
    x, _ = env.reset(options={"initial_angle": math.radians(5)})
    steps = 0
    term = False
    while not term:
        x, r, term, trunc, info = env.step(np.zeros(1))
        steps += 1
        assert not trunc
    # with no force the pole falls the way it leans, past 12 deg, in well under a second
    assert x[0] > math.radians(12) and r == -1.0 and info["failed"]
    assert steps < 50
    # a longer pole falls more slowly
    slow = ContinuousCartPoleEnv(1.5, max_steps=500)
    slow.reset(options={"initial_angle": math.radians(5)})
    n = 0
    while not slow.step(np.zeros(1))[2]:
        n += 1
    assert n > steps
    # pushing the cart to the right tilts the pole the other way
    env.reset(options={"initial_angle": 0.0})
    assert env.step(np.ones(1))[0][1] < 0
    # truncation at max_steps
    short = ContinuousCartPoleEnv(0.5, max_steps=3)
    short.reset(options={"initial_angle": 0.0})
    assert [short.step(np.zeros(1))[3] for _ in range(3)] == [False, False, True]


def test_cartpole_rejects_bad_parameters_naming_them() -> None:
    with pytest.raises(ValueError, match="half_pole_length"):
        ContinuousCartPoleEnv(-1.0)
    with pytest.raises(ValueError, match="initial_angle"):
        ContinuousCartPoleEnv().reset(options={"initial_angle": 1.0})
    with pytest.raises(ValueError, match="action"):
        env = ContinuousCartPoleEnv()
        env.reset()
        env.step(np.array([np.nan]))
    assert CartPoleParams().pole_mass == 0.1


def test_fit_critic_initialises_the_critic_to_given_values() -> None:
    """The Q-value initialisation baseline: the torch critic module is fitted in place."""
    a = agent(0)
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.5, 0.5, (200, 4)) * np.asarray(STATE_SCALE)
    u = rng.uniform(-1, 1, (200, 1))
    targets = 0.3 * np.tanh(x[:, 0] / STATE_SCALE[0]) + 0.2 * u[:, 0]
    before = np.mean((a.q_value(x[None], u[None])[0] - targets) ** 2)
    mse = a.fit_critic(x, u, targets, epochs=300)
    after = np.mean((a.q_value(x[None], u[None])[0] - targets) ** 2)
    assert after == pytest.approx(mse, rel=0.2)
    assert after < 0.2 * before
    assert np.max(np.abs(a.state_dict()["Wc1"])) <= 1.5 + 1e-12
