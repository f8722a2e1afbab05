"""The Gymnasium tuning environment rlks_ros/ProsthesisTuning-v0."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rlks_ros.tasks  # noqa: F401  (registers the environment)
from rlks_ros.contract import FeatureSpec
from rlks_ros.tasks.prosthesis import (
    ProsthesisTuningEnv,
    TuningEnvConfig,
    errors_to_observation,
    observation_to_errors,
)


@pytest.fixture(scope="module")
def env():
    e = ProsthesisTuningEnv(max_cycles=5)
    yield e
    e.close()


def test_check_env():
    e = gym.make("rlks_ros/ProsthesisTuning-v0", max_cycles=3)
    check_env(e.unwrapped, skip_render_check=True)
    e.close()


def test_reset_is_seeded(env):
    o1, i1 = env.reset(seed=3)
    o2, i2 = env.reset(seed=3)
    o3, i3 = env.reset(seed=4)
    assert np.array_equal(o1, o2) and np.array_equal(i1["impedance"], i2["impedance"])
    assert not np.array_equal(i1["impedance"], i3["impedance"])
    rel = i1["impedance"] / env.prescribed - 1.0
    assert np.all(np.abs(rel) <= 0.1 + 1e-12)


def test_exact_start_and_given_start(env):
    _, info = env.reset(seed=0, options={"exact": True})
    assert np.array_equal(info["impedance"], env.prescribed)
    assert info["in_tolerance"].all()
    start = env.prescribed * 1.1
    _, info = env.reset(seed=0, options={"initial_impedance": start})
    assert np.allclose(info["impedance"], start)


def test_step_info_and_reward(env):
    env.reset(seed=0, options={"exact": True})
    u = np.full((4, 3), 0.5, dtype=np.float32)
    obs, reward, term, trunc, info = env.step(u)
    assert obs.shape == (4, 2) and obs.dtype == np.float32
    expected = env.prescribed + 0.5 * 0.05 * np.abs(env.prescribed)
    assert np.allclose(info["impedance"], expected)
    assert reward == pytest.approx(-info["phase_costs"].sum())
    assert info["in_tolerance"].shape == (4,) and info["errors"].shape == (4, 2)
    assert not term and not trunc


def test_impedance_clipped_to_safe_bounds(env):
    env.reset(seed=0, options={"initial_impedance": env.upper})
    _, _, _, _, info = env.step(np.ones((4, 3), dtype=np.float32))
    assert info["clipped"].all()
    assert np.allclose(info["impedance"], env.upper)
    _, _, _, _, info = env.step(np.full((4, 3), 5.0))
    assert info["action_clipped"].all()


@pytest.mark.parametrize("restart", ["last_safe", "trial_start"])
def test_failure_restarts_the_trial_where_the_rule_says(restart):
    e = ProsthesisTuningEnv(max_cycles=10, config=TuningEnvConfig(restart=restart))
    try:
        start = e.prescribed.copy()
        _, info = e.reset(seed=0, options={"initial_impedance": start})
        u = np.zeros((4, 3), dtype=np.float32)
        u[2, 2] = -1.0  # lower SWF theta_e by 5 % a step until the swing peak fails
        failures = 0
        last_ok = info["impedance"]
        for _ in range(10):
            _, _, term, trunc, info = e.step(u)
            assert np.all(np.isfinite(info["errors"]))
            if info["failure"]:
                failures += 1
                assert info["trial"] == 2 and info["failure_reason"] == "bound:SWF.peak"
                assert np.allclose(e._impedance, last_ok if restart == "last_safe" else start)
                break
            last_ok = info["impedance"]
        assert failures == 1
    finally:
        e.close()


def test_success_after_seven_good_cycles():
    e = ProsthesisTuningEnv(max_cycles=20)
    try:
        e.reset(seed=0, options={"exact": True})
        zero = np.zeros((4, 3), dtype=np.float32)
        terms = [e.step(zero)[2] for _ in range(7)]
        assert terms == [False] * 6 + [True]
    finally:
        e.close()


def test_truncation(env):
    env.reset(seed=0, options={"exact": True})
    zero = np.zeros((4, 3), dtype=np.float32)
    for _ in range(4):
        env.step(zero)
    *_, term, trunc, _ = env.step(zero)
    assert trunc or term


def test_observation_error_round_trip():
    spec = FeatureSpec()
    err = np.array([[0.1, 0.05], [-0.05, -0.1], [0.0, 0.01], [0.02, 0.0]])
    assert np.allclose(observation_to_errors(errors_to_observation(err, spec), spec), err,
                       atol=1e-6)
    assert np.all(np.abs(errors_to_observation(err * 100, spec)) <= 1.0)


def test_bad_kwargs_rejected():
    with pytest.raises(ValueError, match="body_weight"):
        ProsthesisTuningEnv(body_weight=1.0)
    with pytest.raises(ValueError, match="init_noise"):
        ProsthesisTuningEnv(init_noise=-0.1)


@pytest.mark.parametrize(("phase", "param", "sign"), [(0, 0, -1), (1, 1, +1), (2, 2, +1), (3, 1, +1)])
def test_error_state_responds_smoothly_to_actions(phase, param, sign):
    """Repeating one action moves that phase's normalised peak or duration error
    monotonically, cycle after cycle (the state is informative for a learner)."""
    e = ProsthesisTuningEnv(max_cycles=10)
    try:
        obs, _ = e.reset(seed=0, options={"exact": True})
        u = np.zeros((4, 3), dtype=np.float32)
        u[phase, param] = 1.0
        col = 1 if (phase, param) == (1, 1) else 0
        xs = [float(obs[phase, col])]
        for _ in range(3):
            obs, _, _, _, info = e.step(u)
            assert not info["failure"]
            xs.append(float(obs[phase, col]))
        steps = np.diff(xs) * sign
        assert np.all(steps > 0), xs
    finally:
        e.close()


def test_the_persons_long_run_mean_is_seeded_and_judged_by_every_feature():
    """`person_mean_errors`: the same seed gives bitwise the same mean (cached or not), another seed
    another one; the truth is inside tolerance only when every mean is (strictly) and at most 1 in
    20 strides failed."""
    from rlks_ros.contract import prescribed_impedance
    from rlks_ros.tasks.prosthesis import PersonTruth, person_mean_errors

    p = prescribed_impedance()
    a = person_mean_errors(0.1, p, 4, 1.0, seed=5)
    assert a.errors.shape == a.se.shape == (4, 2) and a.failed_share == 0.0
    assert (a.failed, a.strides) == (0, 4)
    np.testing.assert_array_equal(person_mean_errors(0.1, p.copy(), 4, 1.0, seed=5).errors, a.errors)
    assert not np.array_equal(person_mean_errors(0.1, p, 4, 1.0, seed=6).errors, a.errors)
    tol = FeatureSpec().tolerances
    inside = PersonTruth(0.5 * tol, tol, 3, 60)  # 3 in 60: the share is a hair above 0.05
    assert inside.failed_share == 1.0 - 57 / 60 > 0.05 and inside.in_tolerance(FeatureSpec())
    assert not PersonTruth(0.5 * tol, tol, 4, 60).in_tolerance(FeatureSpec())
    assert not PersonTruth(tol * np.where(np.arange(8).reshape(4, 2) == 3, 1.0, 0.0), tol, 0,
                           60).in_tolerance(FeatureSpec())
