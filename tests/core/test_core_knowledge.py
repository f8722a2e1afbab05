"""Knowledge sources (eqs. 17-23), the learned dynamics (21-22) and the shaped cost (9-10)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rlks_ros.core.dynamics import LinearDynamics, MLPConfig, MLPDynamics, load_dynamics
from rlks_ros.core.knowledge import (
    FailureCost,
    ModelRolloutKnowledge,
    PerAgentKnowledge,
    QTableKnowledge,
    QuadraticCost,
    SquaredNextStateKnowledge,
    load_knowledge,
    monte_carlo_table,
    q_learning_table,
)
from rlks_ros.core.shaping import (
    SCHEDULES,
    ExponentialSchedule,
    KnowledgeShaper,
    LinearSchedule,
    PowerSchedule,
    make_schedule,
    shaped_cost,
    shaping_term,
)
from rlks_ros.core.tabular import TabularAgent, TabularConfig, TabularMDP, shaped_value_iteration
from sim_nodes.gridworld import WindyGridworldEnv, base_task


# ------------------------------------------------------------------ schedules and R'
def test_power_schedule_starts_at_alpha0_and_vanishes() -> None:
    s = PowerSchedule(0.8)
    assert s(0) == pytest.approx(0.8)
    assert s(1) == pytest.approx(0.64)
    assert all(0 < s(i) < 1 for i in range(200))
    assert s(200) < 1e-15


@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_every_schedule_is_in_range_and_nonincreasing(name: str) -> None:
    s = make_schedule(name, 0.5)
    vals = [s(i) for i in range(300)]
    assert all(0 <= v < 1 for v in vals)
    assert all(b <= a for a, b in zip(vals, vals[1:], strict=False))


def test_schedules_reject_bad_input_naming_the_field() -> None:
    with pytest.raises(ValueError, match="alpha0"):
        PowerSchedule(1.2)
    with pytest.raises(ValueError, match="half_life"):
        ExponentialSchedule(0.5, half_life=0)
    with pytest.raises(ValueError, match="alpha schedule"):
        make_schedule("bogus", 0.5)
    assert LinearSchedule(0.5, horizon=10)(10) == 0.0


def test_shaped_cost_is_eq_9_10_and_terminal_has_no_future() -> None:
    assert shaped_cost(1.0, 0.5, 2.0, 3.0, 0.9) == pytest.approx(1.0 + 0.5 * (2.0 - 0.9 * 3.0))
    assert shaped_cost(1.0, 0.5, 2.0, 3.0, 0.9, terminal=True) == pytest.approx(1.0 + 0.5 * 2.0)
    out = shaping_term(0.5, np.array([1.0, 2.0]), np.array([1.0, 1.0]), 0.9, np.array([False, True]))
    assert np.allclose(out, [0.5 * 0.1, 1.0])


def test_shaping_telescopes_along_an_episode() -> None:
    """For a fixed alpha: sum_k gamma^k R_f,k = alpha Q'(x_0, u_0) on an episode that terminates."""
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 5, size=12)  # knowledge of the visited (x_k, u_k)
    gamma, alpha = 0.9, 0.8
    terminal = np.zeros(11, dtype=bool)
    terminal[-1] = True
    r_f = shaping_term(alpha, q[:-1], q[1:], gamma, terminal)
    assert np.sum(r_f * gamma ** np.arange(11)) == pytest.approx(alpha * q[0])


# ------------------------------------------------------------------ tabular sources
def chain_mdp() -> tuple[TabularMDP, callable]:
    """0 -> 1 -> 2 -> 3 (terminal); action 0 moves on (cost 1), action 1 stays (cost 2)."""
    S, A = 4, 2
    P = np.zeros((S, A, S))
    C = np.zeros((S, A))
    for s in range(3):
        P[s, 0, s + 1] = 1.0
        P[s, 1, s] = 1.0
        C[s] = [1.0, 2.0]
    P[3, :, 3] = 1.0
    term = np.array([False, False, False, True])

    def sample(s: int, a: int, rng: np.random.Generator) -> tuple[int, float, bool]:
        s2 = int(np.argmax(P[s, a]))
        return s2, float(C[s, a]), bool(term[s2])

    return TabularMDP(P, C, term), sample


def test_monte_carlo_table_is_eq_18() -> None:
    mdp, sample = chain_mdp()
    gamma = 0.9
    kn = monte_carlo_table(sample, 4, 2, lambda s, rng: 0, horizon=20, gamma=gamma, rollouts=1,
                           rng=np.random.default_rng(0))
    # from state 0, action 1: cost 2 (stay), then move on 3 times at cost 1
    assert kn.value(np.array([0]), np.array([1]))[0] == pytest.approx(2 + gamma + gamma**2 + gamma**3)
    assert kn.value(np.array([2]), np.array([0]))[0] == pytest.approx(1.0)
    # a short horizon truncates the sum at N terms
    short = monte_carlo_table(sample, 4, 2, lambda s, rng: 0, horizon=2, gamma=gamma, rollouts=1,
                              rng=np.random.default_rng(0))
    assert short.table[0, 1] == pytest.approx(2 + gamma)


def test_q_learning_table_approaches_the_exact_source_values() -> None:
    """eqs. 19-20 on the gridworld source: greedy actions match exact value iteration's."""
    task = base_task()
    env = WindyGridworldEnv(task)
    cfg = TabularConfig(lr=0.5, epsilon=0.3)
    agent = TabularAgent(task.n_states, 4, cfg, np.random.default_rng(0))

    def episode(Q: np.ndarray) -> None:
        agent.Q = Q
        agent.run_episode(env)

    kn = q_learning_table(episode, task.n_states, 4, episodes=3000)
    P, C, term = task.model()
    exact = shaped_value_iteration(TabularMDP(P, C, term), 0.9, 200)[-1]
    s0 = task.index(task.start)
    assert abs(kn.table[s0].min() - exact[s0].min()) < 0.5


def test_qtable_state_map_and_state_value() -> None:
    table = np.array([[1.0, 2.0], [0.5, -1.0]])
    kn = QTableKnowledge(table, state_map=np.array([1, 1, 0]))
    assert np.allclose(kn.value(np.array([0, 2]), np.array([1, 0])), [-1.0, 1.0])
    assert np.allclose(kn.state_value(np.array([0, 1, 2])), [-1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="state_map"):
        QTableKnowledge(table, state_map=np.array([0, 5]))


# ------------------------------------------------------------------ model sources
def linear_system(n: int = 300, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    A = np.array([[1.0, 0.1], [0.0, 0.95]])
    Bm = np.array([[0.0], [0.2]])
    x = rng.uniform(-1, 1, (n, 2))
    u = rng.uniform(-1, 1, (n, 1))
    return A, Bm, x, u, x @ A.T + u @ Bm.T + 0.05


def test_linear_dynamics_recovers_a_linear_system() -> None:
    A, Bm, x, u, x_next = linear_system()
    model = LinearDynamics.fit(x, u, x_next)
    assert np.allclose(model.weights[:, :2], A, atol=1e-10)
    assert np.allclose(model.weights[:, 2:3], Bm, atol=1e-10)
    assert np.allclose(model.weights[:, 3], 0.05, atol=1e-10)
    assert model.loss(x, u, x_next) < 1e-20


def test_mlp_dynamics_beats_linear_on_a_nonlinear_system(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-2, 2, (400, 1))
    u = rng.uniform(-1, 1, (400, 1))
    x_next = np.sin(x) + 0.3 * u * x
    lin = LinearDynamics.fit(x, u, x_next)
    mlp = MLPDynamics.fit(x, u, x_next, MLPConfig(epochs=600), seed=0)
    assert mlp.loss(x, u, x_next) < 0.2 * lin.loss(x, u, x_next)
    mlp.save(tmp_path / "m.npz")
    back = load_dynamics(tmp_path / "m.npz")
    assert np.allclose(back.predict(x[:5], u[:5]), mlp.predict(x[:5], u[:5]))


def test_dynamics_reject_bad_samples() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        LinearDynamics.fit(np.array([[np.nan, 0.0]]), np.zeros((1, 1)), np.zeros((1, 2)))
    model = LinearDynamics.fit(*linear_system()[2:])
    with pytest.raises(ValueError, match="shape"):
        model.predict(np.zeros((3, 5)), np.zeros((3, 1)))


def test_model_rollout_is_eq_23() -> None:
    """A hand-rolled N-step return of F_s under pi equals the source's value."""
    A, Bm, x, u, x_next = linear_system()
    model = LinearDynamics.fit(x, u, x_next)
    cost = QuadraticCost((1.0, 0.5), (0.1,))
    gamma, N = 0.9, 7
    kn = ModelRolloutKnowledge(model, cost, gamma, N)

    def pi(s: np.ndarray) -> np.ndarray:
        return -0.5 * s[:, :1]

    x0, u0 = np.array([[0.3, -0.2]]), np.array([[0.4]])
    total, xs, us = 0.0, x0, u0
    for j in range(N):
        total += gamma**j * (np.sum(np.array([1.0, 0.5]) * xs**2) + 0.1 * us[0, 0] ** 2)
        xs = model.predict(xs, us)
        us = pi(xs)
    assert kn.value(x0, u0, pi)[0] == pytest.approx(total)
    with pytest.raises(ValueError, match="policy"):
        kn.value(x0, u0)


def test_model_rollout_stops_at_failure() -> None:
    """Failure cost 1 on the failing transition, nothing after: Q' = gamma^(steps to failure)."""
    model = LinearDynamics(np.array([[1.0, 0.0, 0.1]]), 1, 1)  # x' = x + 0.1
    kn = ModelRolloutKnowledge(model, FailureCost((1.0,)), 0.9, 100)
    q = kn.value(np.array([[0.75], [0.95]]), np.zeros((2, 1)), lambda s: np.zeros((len(s), 1)))
    # 0.75 -> 0.85 -> 0.95 -> 1.05 fails on the 3rd transition; 0.95 fails on the 1st
    assert np.allclose(q, [0.9**2, 1.0])
    # no failure within the horizon N = 100: nothing is charged
    wide = ModelRolloutKnowledge(model, FailureCost((10.0,)), 0.9, 100)
    assert wide.value(np.array([[0.0]]), np.zeros((1, 1)), lambda s: np.zeros((len(s), 1)))[0] == 0.0


def test_squared_next_state_and_its_potential() -> None:
    model = LinearDynamics(np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 0.0, 0.0, 0.0]]), 2, 1)
    kn = SquaredNextStateKnowledge(model)
    x = np.array([[0.2, 0.0], [2.0, 0.0]])
    u = np.array([[0.0], [1.0]])
    assert np.allclose(kn.value(x, u), [0.04, 6.25])
    # the best action drives x0 + 0.5 u to 0 when reachable, else sits at the bound
    assert np.allclose(kn.state_value(x), [0.0, 1.5**2], atol=1e-4)


def test_every_source_saves_and_loads(tmp_path: Path) -> None:
    model = LinearDynamics.fit(*linear_system()[2:])
    pi = lambda s: np.tanh(s[:, :1])  # noqa: E731
    x, u = np.array([[0.1, 0.2], [-0.3, 0.4]]), np.array([[0.5], [-0.5]])
    sources = [
        QTableKnowledge(np.arange(8.0).reshape(4, 2), state_map=np.array([0, 1, 2, 3, 3]),
                        meta={"task": "demo"}),
        ModelRolloutKnowledge(model, FailureCost((1.0, 2.0)), 0.9, 50, meta={"samples": 300}),
        ModelRolloutKnowledge(model, QuadraticCost((1.0, 1.0), (0.01,)), 0.95, 20),
        SquaredNextStateKnowledge(model, -1.0, 1.0),
        PerAgentKnowledge([SquaredNextStateKnowledge(model), SquaredNextStateKnowledge(
            LinearDynamics(model.weights * 0.5, 2, 1))], meta={"phases": 2}),
    ]
    for i, src in enumerate(sources):
        path = src.save(tmp_path / f"k{i}.npz")
        back = load_knowledge(path)
        assert type(back) is type(src)
        assert back.meta == src.meta
        assert back.fingerprint() == src.fingerprint()
        if isinstance(src, QTableKnowledge):
            s, a = np.array([0, 4]), np.array([1, 0])
            assert np.array_equal(back.value(s, a), src.value(s, a))
        else:
            assert np.allclose(back.value(x, u, pi), src.value(x, u, pi))
    assert len({s.fingerprint() for s in sources}) == len(sources)


def test_load_rejects_foreign_files(tmp_path: Path) -> None:
    p = tmp_path / "x.npz"
    np.savez(p, a=np.zeros(2))
    with pytest.raises(ValueError, match="not an rlks file"):
        load_knowledge(p)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_knowledge(tmp_path / "missing.npz")


def test_knowledge_shaper_batches_both_terms() -> None:
    kn = QTableKnowledge(np.array([[1.0, 2.0], [3.0, 4.0]]))
    sh = KnowledgeShaper(kn, PowerSchedule(0.5), 0.9)
    out, r_f = sh(np.array([0.1, 0.1]), np.array([0, 1]), np.array([1, 0]), np.array([1, 0]),
                  np.array([1, 1]), np.array([False, True]), 0)
    assert np.allclose(r_f, [0.5 * (2.0 - 0.9 * 4.0), 0.5 * 3.0])
    assert np.allclose(out, 0.1 + r_f)
    skip = KnowledgeShaper(kn, PowerSchedule(0.5), 0.9, skip_below=0.3)
    assert not skip.active(1)  # alpha_1 = 0.25


def test_per_agent_knowledge_routes_rows_to_agents() -> None:
    m1 = LinearDynamics(np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]), 2, 1)
    m2 = LinearDynamics(np.array([[2.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0]]), 2, 1)
    kn = PerAgentKnowledge([SquaredNextStateKnowledge(m1), SquaredNextStateKnowledge(m2)])
    x = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    u = np.zeros((4, 1))
    assert np.allclose(kn.value(x, u), [1.0, 4.0, 1.0, 4.0])  # row r -> agent r % 2
    assert np.allclose(kn.value_for(1, x[:1], u[:1]), [4.0])
    with pytest.raises(ValueError, match="phase"):
        kn.value_for(2, x[:1], u[:1])


# --------------------------------------------------------------------------- LQR of a fitted model
def test_lqr_matches_the_scalar_riccati_solution_and_clips_to_the_box() -> None:
    from rlks_ros.core.lqr import lqr

    pol = lqr(np.eye(1), np.eye(1), np.eye(1), np.eye(1))
    phi = (1.0 + np.sqrt(5.0)) / 2.0  # P = 1 + P / (1 + P)  ->  the golden ratio
    assert pol.P[0, 0] == pytest.approx(phi)
    assert pol.K[0, 0] == pytest.approx(phi / (1.0 + phi))
    assert pol(np.array([[0.5]]))[0, 0] == pytest.approx(-0.5 * phi / (1.0 + phi))
    assert pol(np.array([[10.0]]))[0, 0] == -1.0  # box-constrained
    disc = lqr(np.eye(1), np.eye(1), np.eye(1), np.eye(1), gamma=0.5)
    p = disc.P[0, 0]  # the discounted Riccati equation P = 1 + g P - g^2 P^2 / (1 + g P)
    assert p == pytest.approx(1.0 + 0.5 * p - 0.25 * p * p / (1.0 + 0.5 * p))
    with pytest.raises(ValueError, match="action_weight"):
        lqr(np.eye(1), np.eye(1), np.eye(1), -np.eye(1))
    with pytest.raises(ValueError, match="gamma"):
        lqr(np.eye(1), np.eye(1), np.eye(1), np.eye(1), gamma=0.0)


def test_lqr_of_the_fitted_cartpole_model_balances_the_source() -> None:
    from rlks_ros.experiments import cartpole as cp
    from sim_nodes.cartpole import ContinuousCartPoleEnv

    cfg = cp.CartPoleConfig()
    X, U, Xn = cp.collect_source_samples(0.5, 200, np.random.default_rng(0))
    pol = cp.source_lqr(LinearDynamics.fit(X, U, Xn), cfg)
    env = ContinuousCartPoleEnv(0.5, 2000)
    x, _ = env.reset(seed=0)
    for _ in range(2000):
        x, _, term, trunc, _ = env.step(pol(x))
        assert not term
        if trunc:
            break
    assert trunc


def test_lqr_guide_gradient_is_the_derivative_of_its_q() -> None:
    from rlks_ros.experiments import cartpole as cp

    cfg = cp.CartPoleConfig()
    X, U, Xn = cp.collect_source_samples(0.5, 200, np.random.default_rng(1))
    model = LinearDynamics.fit(X, U, Xn)
    pol = cp.source_lqr(model, cfg)
    guide = cp.LQRGuide(model, pol)
    rng = np.random.default_rng(2)
    x = X[rng.integers(len(X), size=3)]
    H, h = guide.terms(x[None])

    def q(xs: np.ndarray, u: np.ndarray) -> np.ndarray:  # Q_L up to terms constant in u
        xp = xs @ model.A.T + u @ model.B.T
        return (cfg.lqr_action_weight * np.sum(u * u, axis=1) / _scale(guide)
                + np.einsum("ki,ij,kj->k", xp, guide._P, xp))

    u = rng.uniform(-1, 1, size=(3, 1))
    eps = 1e-6
    fd = (q(x, u + eps) - q(x, u - eps)) / (2 * eps)
    assert np.allclose(H[0] @ u.T + h[0].T, fd[None], rtol=1e-5, atol=1e-8)
    # the gradient vanishes at the unconstrained LQR action
    u_star = -(x @ pol.K.T)
    assert np.allclose(H[0] @ u_star.T + h[0].T, 0.0, atol=1e-6 * np.abs(h).max() + 1e-9)


def _scale(guide: object) -> float:
    """The guide's normalisation (P / scale): recovered from the stored P."""
    return float(guide._scale)  # type: ignore[attr-defined]


def test_the_compiled_rollout_gives_the_numpy_rollouts_values_exactly():
    """eq. 23 with a linear F_s, the failure cost and a one-agent actor runs compiled
    (`_rollout_kernel`); it must give the numpy loop's values bit for bit (the committed cart-pole
    records depend on them), also for a two-agent policy, which takes the numpy loop."""
    from rlks_ros.core.dhdp import DHDP, DHDPConfig
    from rlks_ros.experiments.cartpole import CartPoleConfig, source_knowledge
    from sim_nodes.cartpole import STATE_SCALE

    kn, _ = source_knowledge(CartPoleConfig(), np.random.default_rng(3))
    for seed in range(5):
        agent = DHDP(DHDPConfig(state_scale=STATE_SCALE, init_range=1.0), seed=seed)
        rng = np.random.default_rng(seed)
        X = rng.uniform(-0.9, 0.9, size=(200, 4)) * np.asarray(STATE_SCALE)
        U = rng.uniform(-1, 1, size=(200, 1))
        assert kn._compiled(agent.policy) is not None
        fast, slow = kn.value(X, U, agent.policy), kn._rollout(X, U, agent.policy)
        assert np.array_equal(fast, slow) and 0 < fast.mean() < 1
    two = DHDP(DHDPConfig(state_scale=STATE_SCALE), n_agents=2, seed=0)
    assert kn._compiled(two.policy) is None


def test_a_coupled_model_keeps_its_heldout_residuals_through_a_file(tmp_path: Path) -> None:
    """The guard's calibration (`LinearDynamics.heldout`, the source's held-out residuals) is saved
    with the model and loaded back exactly; a model fitted without it loads without it."""
    from rlks_ros.core.guard import heldout_residuals

    x, u, xn = linear_system()[2:]
    model = LinearDynamics.fit(x, u, xn)
    model.heldout = heldout_residuals(LinearDynamics.fit, x, u, xn, np.ones(x.shape[1]))
    back = load_dynamics(model.save(tmp_path / "m.npz"))
    assert np.array_equal(back.heldout.moment, model.heldout.moment)
    assert (back.heldout.allowance, back.heldout.samples) == (model.heldout.allowance, model.heldout.samples)
    assert load_dynamics(LinearDynamics.fit(x, u, xn).save(tmp_path / "n.npz")).heldout is None
