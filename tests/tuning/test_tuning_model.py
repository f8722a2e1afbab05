"""The coupled source model F_s, the model-based tuner, and the learner modes that use the model
(ks-init, ks-guided), on toy linear plants (no simulator)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rlks_ros.contract import FeatureSpec
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.knowledge.prosthesis import fit_coupled_levels, fit_coupled_model
from rlks_ros.tuning.learner import ImpedanceTuner, TunerConfig, _ModelGuide, mode_config
from rlks_ros.tuning.loop import FeatureSample, LoopConfig, TuningLoop, run_tuning
from rlks_ros.tuning.model import ModelTuner, ModelTunerConfig, check_coupled, gauss_newton, tolerance_weights

P = np.array([[800.0, 5.0, 0.18], [800.0, 10.0, 0.17], [100.0, 3.0, 0.87], [110.0, 11.0, 0.17]])
BOUNDS = FeatureSpec().failure_bounds
FAST = {"init_states": 200, "init_epochs": 200}
RNG = np.random.default_rng(0)
J = 0.02 * RNG.normal(size=(8, 12))  # a step of 5 % moves an error by about 0.1 of its bound,
for q in range(4):  # mostly through the phase's own parameters, as on the simulated subject
    J[2 * q:2 * q + 2, 3 * q:3 * q + 3] += np.array([[-0.12, 0.03, 0.09], [0.03, -0.09, 0.0]])


def true_model() -> LinearDynamics:
    return LinearDynamics(np.hstack([np.eye(8), J, np.zeros((8, 1))]), 8, 12)


def reversed_model(scale: float) -> LinearDynamics:
    """A wrong source: the subject's J with its columns reversed, times ``scale``."""
    return LinearDynamics(np.hstack([np.eye(8), scale * J[:, ::-1], np.zeros((8, 1))]), 8, 12)


def toy_plant(target: np.ndarray):
    """Errors linear in the impedance offset from `target`, in steps of 5 % of |prescribed|."""
    def plant(imp: np.ndarray) -> FeatureSample:
        plant.k += 1
        off = ((imp - target) / (0.05 * np.abs(P))).reshape(12)
        return FeatureSample(plant.k, (off @ J.T).reshape(4, 2) * BOUNDS, False, "")
    plant.k = 0
    return plant


def test_incremental_fit_recovers_the_coupled_model() -> None:
    rng = np.random.default_rng(1)
    X = rng.uniform(-0.5, 0.5, (60, 4, 2))
    U = rng.uniform(-1, 1, (60, 4, 3))
    Xn = X + (U.reshape(60, 12) @ J.T).reshape(60, 4, 2)
    m = fit_coupled_model(X, U, Xn, ridge=0.0)
    assert np.allclose(m.B, J, atol=1e-10) and np.array_equal(m.A, np.eye(8)) and not m.c.any()
    assert check_coupled(m) is m
    with pytest.raises(ValueError, match="too few"):
        fit_coupled_model(X[:5], U[:5], Xn[:5])
    with pytest.raises(ValueError, match="linear F_s with state 8"):
        check_coupled(LinearDynamics(np.zeros((2, 6)), 2, 3))


def static_walk(n: int, noise: float, seed: int) -> tuple[np.ndarray, ...]:
    """A source's random walk on a static plant, errors = c + J a + stride noise (a the impedance
    offset in steps): its transitions (X, U, Xn) and its levels (E, A)."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-0.1, 0.1, 8)
    a = np.cumsum(np.vstack([np.zeros((1, 12)), rng.uniform(-1, 1, (n, 12))]), axis=0)
    E = c + a @ J.T + noise * rng.normal(size=(n + 1, 8))
    U = (a[1:] - a[:-1]).reshape(n, 4, 3)
    return E[:-1].reshape(n, 4, 2), U, E[1:].reshape(n, 4, 2), E.reshape(n + 1, 4, 2), a.reshape(n + 1, 4, 3)


def test_the_levels_fit_recovers_a_static_plants_J_and_needs_fewer_cycles_where_strides_vary() -> None:
    # exactly (to rounding) without noise, whatever the source's own errors at the prescribed impedance
    X, U, Xn, E, A = static_walk(40, 0.0, 3)
    m = fit_coupled_levels(E, A, ridge=0.0)
    assert np.allclose(m.B, J, atol=1e-10) and np.array_equal(m.A, np.eye(8)) and not m.c.any()
    assert check_coupled(m) is m and m.heldout is not None and m.heldout.samples == 40
    assert np.allclose(m.change_moment, np.mean((Xn - X).reshape(40, 8) ** 2, axis=0))
    # with stride noise the levels see each stride once and spread over the walk: over 8 walks of
    # 60 cycles its J is closer to the plant's every time, by about a third in all (0.66 measured)
    walks = [static_walk(60, 0.05, seed) for seed in range(8)]
    fits = [(fit_coupled_levels(E, A), fit_coupled_model(X, U, Xn)) for X, U, Xn, E, A in walks]
    miss = np.array([[np.linalg.norm(fit.B - J) for fit in pair] for pair in fits])
    assert (miss[:, 0] < miss[:, 1]).all() and miss[:, 0].sum() < 0.8 * miss[:, 1].sum()
    with pytest.raises(ValueError, match="14 cycles are too few .* give at least 15"):
        fit_coupled_levels(E[:14], A[:14])  # 13 transitions for 13 parameters: no residual variance
    assert np.isfinite(fit_coupled_levels(E[:15], A[:15]).prediction_variance).all()
    with pytest.raises(ValueError, match="expected"):
        fit_coupled_levels(E, A[:, :2])


def test_gauss_newton_solves_the_model_inside_its_box() -> None:
    m = true_model()
    w = tolerance_weights(FeatureSpec())
    u_true = np.random.default_rng(2).uniform(-0.5, 0.5, 12)
    x = -(J @ u_true)  # errors that u_true (among others: 12 actions, 8 errors) cancels
    u = gauss_newton(m, x, w, damping=1e-9).reshape(12)
    assert np.allclose(x + J @ u, 0.0, atol=1e-6) and np.linalg.norm(u) <= np.linalg.norm(u_true)
    lo, hi = np.full(12, -0.1), np.full(12, 0.2)
    u = gauss_newton(m, x, w, damping=1e-3, lower=lo, upper=hi).reshape(12)
    assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)
    # scipy's BVLS (ks-init's teacher) finds the same step where it converges (1e-9)
    assert np.allclose(gauss_newton(m, x, w, 1.0, lo, hi, solver="bvls"), gauss_newton(m, x, w, 1.0, lo, hi),
                       rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="solver = 'cvx' is not allowed"):
        gauss_newton(m, x, w, 1.0, solver="cvx")


def test_the_model_tuner_tunes_a_plant_its_model_describes() -> None:
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model")), model=true_model())
    tuner = loop.tuner
    assert isinstance(tuner, ModelTuner) and tuner.bounds is not None
    plant = toy_plant(P * 1.1)
    loop.set_initial(P)
    out = run_tuning(loop, plant, plant(P), max_cycles=60)
    assert out.success and out.cycles <= 12 and out.trials == 1
    assert tuner.result.knowledge_used is False and loop.uses_knowledge is False


def test_mode_config() -> None:
    base = TunerConfig()
    assert mode_config(base, "naive").alpha0 is None
    assert mode_config(base, "pbrs", 0.5).shaping == "pbrs"
    ks = mode_config(base, "ks-init+guided", 0.8)
    assert ks.knowledge_use == "init+guided" and ks.full_state and ks.dhdp.state_dim == 8
    assert mode_config(base, "model").knowledge_use == "model"
    with pytest.raises(ValueError, match="mode = 'magic' is not allowed"):
        mode_config(base, "magic")
    with pytest.raises(ValueError, match="no learner"):
        ImpedanceTuner(P, mode_config(base, "model"), seed=0)
    with pytest.raises(ValueError, match="needs the coupled source model"):
        TuningLoop(P, LoopConfig(learner=mode_config(base, "model")))
    with pytest.raises(ValueError, match="coupled source model"):
        ImpedanceTuner(P, mode_config(base, "ks-guided"), seed=0)


def test_ks_init_starts_the_actors_at_the_models_policy() -> None:
    cfg = replace(mode_config(TunerConfig(), "ks-init", 0.8), exploration=0.0, **FAST)
    t = ImpedanceTuner(P, cfg, seed=0, model=true_model())
    x = np.random.default_rng(3).uniform(-0.3, 0.3, (20, 8))
    teach = t.teacher(x)
    acts = np.stack([t.start(xi.reshape(4, 2), P) for xi in x])
    assert not t.uses_knowledge  # no server queries: the knowledge is in the weights
    naive = ImpedanceTuner(P, replace(cfg, alpha0=None), seed=0)
    naive_err = np.mean(np.abs(np.stack([naive.start(xi.reshape(4, 2), P) for xi in x]) - teach))
    assert np.mean(np.abs(acts - teach)) < 0.35 * naive_err


def test_the_guide_is_the_gradient_of_the_models_knowledge() -> None:
    cfg = mode_config(TunerConfig(), "ks-guided", 0.8)
    t = ImpedanceTuner(P, cfg, seed=1, model=true_model())
    guide = _ModelGuide(t, 1.0)
    x = np.random.default_rng(4).uniform(-0.4, 0.4, (3, 8))
    states = np.tile(x[None], (4, 1, 1))
    H, h = guide.terms(states)
    u = t.agent.act(states)  # (4, 3, 3)
    u_all = u.transpose(1, 0, 2).reshape(3, 12)
    eps = 1e-6
    for p in range(4):
        grad = H[p] @ u[p].T + h[p].T  # (3 actions, 3 states)
        for j in range(3):
            du = np.zeros(12)
            du[3 * p + j] = eps
            num = (t.model_value(x, u_all + du) - t.model_value(x, u_all - du)) / (2 * eps)
            assert np.allclose(grad[j], num, rtol=1e-5, atol=1e-7)


def test_a_ks_guided_learner_tunes_the_toy_plant() -> None:
    cfg = replace(mode_config(TunerConfig(), "ks-init+guided", 0.8), **FAST)
    t = ImpedanceTuner(P, cfg, seed=2, model=true_model())
    loop = TuningLoop(P, LoopConfig(learner=cfg, seed=2), tuner=t)
    plant = toy_plant(P * 1.1)
    loop.set_initial(P)
    out = run_tuning(loop, plant, plant(P), max_cycles=100)
    assert out.success and out.cycles <= 40


# --------------------------------------------------------------------------- negative-transfer guard
def _guarded(model: LinearDynamics, mode: str = "model") -> TuningLoop:
    cfg = LoopConfig(learner=mode_config(TunerConfig(**FAST), mode), guard=True,
                     fallback=mode_config(TunerConfig(), "naive"))
    return TuningLoop(P, cfg, model=model)


def test_the_guard_keeps_a_model_that_predicts_the_plant() -> None:
    model = LinearDynamics(true_model().weights, 8, 12, change_moment=np.full(8, 0.01))
    loop = _guarded(model)
    plant = toy_plant(P * 1.1)
    loop.set_initial(P)
    out = run_tuning(loop, plant, plant(P), max_cycles=60)
    assert out.success and isinstance(loop.tuner, ModelTuner)
    assert loop.guard is not None and not loop.guard.tripped and loop.guard.steps >= 5


@pytest.mark.parametrize("mode", ["model", "ks-init"])
def test_the_guard_drops_a_model_whose_predictions_fail(mode: str) -> None:
    wrong = LinearDynamics(np.hstack([np.eye(8), -J, np.zeros((8, 1))]), 8, 12,
                           change_moment=np.full(8, 0.01))  # every effect the wrong way round
    loop = _guarded(wrong, mode)
    plant = toy_plant(P * 1.1)
    sample = plant(P)
    loop.set_initial(P)
    notes = []
    for _ in range(15):
        d = loop.handle(sample)
        notes.append(d.message)
        assert np.all(d.command >= loop.safety.lower - 1e-9) and np.all(d.command <= loop.safety.upper + 1e-9)
        sample = plant(d.command)
    assert loop.guard is not None and loop.guard.tripped and loop.guard.tripped_at <= 3
    assert isinstance(loop.tuner, ImpedanceTuner) and loop.tuner.model is None
    assert loop.tuner.config == loop.config.fallback
    assert any("guard" in n for n in notes) and loop.trial == 2


def test_the_guard_needs_a_fallback_and_the_coupled_model() -> None:
    with pytest.raises(ValueError, match="fallback"):
        LoopConfig(guard=True)
    cfg = LoopConfig(learner=mode_config(TunerConfig(), "rlks"), guard=True,
                     fallback=mode_config(TunerConfig(), "naive"))
    with pytest.raises(ValueError, match="coupled source model"):
        TuningLoop(P, cfg)
    noiseless = LinearDynamics(true_model().weights, 8, 12)
    with pytest.raises(ValueError, match="change_moment"):
        _guarded(noiseless)


def test_fit_records_the_prediction_variance_and_the_step_size() -> None:
    rng = np.random.default_rng(5)
    X = rng.uniform(-0.5, 0.5, (200, 4, 2))
    U = rng.uniform(-1, 1, (200, 4, 3))
    Xn = X + (U.reshape(200, 12) @ J.T).reshape(200, 4, 2) + rng.normal(0, 0.01, (200, 4, 2))
    m = fit_coupled_model(X, U, Xn)
    assert m.prediction_variance is not None and m.change_moment is not None
    assert np.allclose(m.prediction_variance, 1e-4, rtol=0.35)
    assert np.allclose(m.change_moment, np.mean((Xn - X).reshape(200, 8) ** 2, axis=0))
    meta, arrays = m.to_arrays()
    again = LinearDynamics.from_arrays(meta, arrays)
    assert np.array_equal(again.prediction_variance, m.prediction_variance)
    assert np.array_equal(again.change_moment, m.change_moment)


def test_shifted_source_phases_give_the_same_model_with_its_phases_relabelled() -> None:
    """The prosthesis experiment's deliberately wrong knowledge (`source_phase_shift`): the same
    fit, with phase p's three step columns moved to phase p + 1."""
    rng = np.random.default_rng(7)
    X = rng.uniform(-0.5, 0.5, (40, 4, 2))
    U = rng.uniform(-1, 1, (40, 4, 3))
    Xn = X + (U.reshape(40, 12) @ J.T).reshape(40, 4, 2) + rng.normal(0, 0.01, (40, 4, 2))
    right = fit_coupled_model(X, U, Xn)
    wrong = fit_coupled_model(X, np.roll(U, 1, axis=1), Xn)
    assert np.allclose(np.roll(wrong.B.reshape(8, 4, 3), -1, axis=1).reshape(8, 12), right.B, atol=1e-10)
    assert not np.allclose(wrong.B, right.B, atol=1e-3)


def test_pbrs_has_a_constant_weight_and_aims_the_actor_at_minus_the_potential() -> None:
    """pbrs: R' = R + gamma Phi(x') - Phi(x) with Phi = V' at weight 1 in every cycle, and the
    actor's eq. 77 target U_c = -Phi(x_{k+1}) (the shaped Q is Q - Phi)."""
    cfg = mode_config(TunerConfig(), "pbrs", 0.5)
    assert cfg.shaping == "pbrs" and cfg.schedule == "constant" and cfg.alpha0 == 1.0
    tuner = ImpedanceTuner(P, cfg, uses_knowledge=True, seed=0)
    seen = {}
    update = tuner.agent.update

    def spy(*args, **kw):
        seen.update(kw)
        return update(*args, **kw)

    tuner.agent.update = spy
    x = np.full((4, 2), 0.2)
    tuner.start(x)
    v = np.array([1.0, 2.0, 3.0, 4.0, 0.5, 0.6, 0.7, 0.8])
    for _ in range(3):
        assert tuner.query(x) is not None and tuner.alpha() == 1.0
        tuner.complete(x, False, v)
        tuner.learn()  # the update, after the command
        cost = tuner.result.cost
        expect = cost + cfg.dhdp.gamma * v[4:] - v[:4]
        assert np.allclose(tuner.result.shaped_cost, expect)
        assert np.allclose(seen["actor_target"], -v[4:] / cfg.value_scale)


def test_the_model_tuner_learns_the_subjects_J_from_its_steps() -> None:
    """`ModelTuner.learn_step` (recursive least squares, the source's J as the prior): with a source
    J that differs from the subject's, 40 exact observations along random steps bring J to the
    subject's (to 1e-3 of its size); noisier observations move it less; adapt 0 leaves F_s as it is."""
    source = reversed_model(0.5)
    rng = np.random.default_rng(3)
    steps = rng.uniform(-1, 1, (40, 12))
    still = ModelTuner(P, source)
    learnt = ModelTuner(P, source, ModelTunerConfig(adapt=1.0))
    noisy = ModelTuner(P, source, ModelTunerConfig(adapt=1.0))
    x = np.zeros(8)
    for u in steps:
        for tuner, var in ((still, 1e-12), (learnt, 1e-12), (noisy, 1.0)):
            tuner.learn_step(x, u, x + J @ u, np.full(8, var))
    assert still.model is source and still.adapted == 0
    assert learnt.adapted == 40 and np.abs(learnt.model.B - J).max() < 1e-3 * np.abs(J).max()
    before = np.abs(source.B - J).max()
    assert np.abs(learnt.model.B - J).max() < np.abs(noisy.model.B - J).max() < before
    assert np.array_equal(learnt.model.c, source.c) and np.array_equal(learnt.model.A, source.A)
    with pytest.raises(ValueError, match="adapt"):
        ModelTunerConfig(adapt=-1.0)


def test_model_adapt_in_the_papers_loop_learns_from_each_stride() -> None:
    """The paper's loop on the noise-free toy plant, the source J the subject's with its columns
    reversed and shrunk: `model` never meets the window rule in 150 cycles, model-adapt (one
    observation per update) meets it in every one of 5 subjects within 40 cycles."""
    source = reversed_model(0.6)
    for mode, budget in (("model", 150), ("model-adapt", 40)):
        for seed in range(5):
            target = P * (1 + np.random.default_rng(seed).uniform(-0.12, 0.12, P.shape))
            plant = toy_plant(target)
            loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), mode)), model=source)
            loop.set_initial(P)
            out = run_tuning(loop, plant, plant(P), max_cycles=budget)
            assert out.success == (mode == "model-adapt"), (mode, seed)
            assert (loop.tuner.adapted > 0) == (mode == "model-adapt")


_TORCH_CHECK = """
import sys
import numpy as np
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.tuning.learner import TunerConfig, mode_config
from rlks_ros.tuning.loop import FeatureSample, LoopConfig, TuningLoop, run_tuning
P, J = np.array({P}), np.array({J})
guard = {guard}
config = LoopConfig(learner=mode_config(TunerConfig(), "model"), guard=guard,
                    fallback=mode_config(TunerConfig(), "naive") if guard else None)
model = LinearDynamics(np.hstack([np.eye(8), J, np.zeros((8, 1))]), 8, 12, change_moment=np.full(8, 0.01))
loop = TuningLoop(P, config, model=model)
loop.warm_up()
def plant(imp):
    off = ((imp - 1.1 * P) / (0.05 * np.abs(P))).reshape(12)
    return FeatureSample(0, (off @ J.T).reshape(4, 2) * np.array({bounds}), False, "")
loop.set_initial(P)
run_tuning(loop, plant, plant(P), max_cycles=10)
print("torch" in sys.modules)
"""


@pytest.mark.parametrize("guard", [False, True])
def test_a_model_loop_loads_torch_only_with_a_fallback_learner(guard: bool) -> None:
    """The product's tuner plans with the linear F_s: warming it up and tuning leave torch (seconds
    at start-up) unloaded; a guarded loop warms its fallback learner up at the start, torch with it."""
    import subprocess
    import sys

    code = _TORCH_CHECK.format(P=P.tolist(), J=J.tolist(), guard=guard, bounds=BOUNDS.tolist())
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip().splitlines()[-1] == str(guard), out.stderr
