"""The per-phase tuner core (no ROS, no simulator): a toy linear plant per phase."""

from __future__ import annotations

import numpy as np
import pytest

from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.knowledge import PerAgentKnowledge, SquaredNextStateKnowledge
from rlks_ros.tuning import N_PHASES, ImpedanceTuner, TunerConfig, adjust_impedance

PRESCRIBED = np.array([[800.0, 5.0, 0.18], [800.0, 10.0, 0.17], [100.0, 3.0, 0.87], [110.0, 11.0, 0.17]])
A = np.array([[0.9, 0.0], [0.0, 0.9]])
Bm = np.array([[0.3, 0.0, -0.2], [0.0, 0.25, 0.0]])


def plant(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return x @ A.T + u @ Bm.T


def knowledge() -> PerAgentKnowledge:
    w = np.hstack([A, Bm, np.zeros((2, 1))])
    return PerAgentKnowledge([SquaredNextStateKnowledge(LinearDynamics(w, 2, 3)) for _ in range(N_PHASES)])


def test_query_complete_equals_observe() -> None:
    x0 = np.full((4, 2), 0.3)
    a = ImpedanceTuner(PRESCRIBED, TunerConfig(alpha0=0.8), knowledge(), seed=1)
    b = ImpedanceTuner(PRESCRIBED, TunerConfig(alpha0=0.8), knowledge(), seed=1)
    ua, ub = a.start(x0), b.start(x0)
    xa = xb = x0
    for _ in range(5):
        xa, xb = plant(xa, ua), plant(xb, ub)
        ua = a.observe(xa, False)
        states, actions, phases = b.query(xb)
        assert states.shape == (8, 2) and actions.shape == (8, 3) and list(phases) == [0, 1, 2, 3] * 2
        ub = b.complete(xb, False, knowledge().value(states, actions))
        assert np.array_equal(ua, ub)
        assert a.last["knowledge_used"]


def test_without_knowledge_answer_alpha_is_zero_and_matches_naive() -> None:
    x0 = np.full((4, 2), -0.2)
    shaped = ImpedanceTuner(PRESCRIBED, TunerConfig(alpha0=0.8), knowledge(), seed=3)
    naive = ImpedanceTuner(PRESCRIBED, TunerConfig(alpha0=None), None, seed=3)
    us, _ = shaped.start(x0), naive.start(x0)
    x1 = plant(x0, us)
    assert naive.query(x1) is None
    shaped.query(x1)
    assert np.array_equal(shaped.complete(x1, False, None), naive.complete(x1, False, None))
    assert shaped.last["alpha"] == 0.0 and not shaped.last["knowledge_used"]


def test_failure_ends_the_trial_and_bad_input_is_rejected() -> None:
    t = ImpedanceTuner(PRESCRIBED, TunerConfig(alpha0=None), seed=0)
    with pytest.raises(RuntimeError, match="start"):
        t.query(np.zeros((4, 2)))
    t.start(np.zeros((4, 2)))
    u = t.complete(np.ones((4, 2)), True, None)
    assert np.array_equal(u, np.zeros((4, 3)))
    assert t.agent.trials[0] == 1
    with pytest.raises(RuntimeError, match="start"):
        t.complete(np.zeros((4, 2)), False, None)
    t.start(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        t.query(np.full((4, 2), np.nan))
    with pytest.raises(ValueError, match="4 phases"):
        t.query(np.zeros(5))


def test_adjustment_scales_with_the_prescribed_magnitude() -> None:
    u = np.zeros((4, 3))
    u[0, 0] = 1.0
    u[2, 2] = -2.0  # clipped to -1
    out = adjust_impedance(PRESCRIBED, u, PRESCRIBED, 0.05)
    assert out[0, 0] == pytest.approx(840.0)
    assert out[2, 2] == pytest.approx(0.87 - 0.05 * 0.87)
    assert np.array_equal(out[1], PRESCRIBED[1])
