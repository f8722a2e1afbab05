"""The tuner node's cycle logic without ROS (TuningLoop) and its feature checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rlks_msgs.msg import GaitFeatures

from rlks_ros.nodes.tuner import (
    FeatureLimits,
    FeatureSample,
    TunerNodeConfig,
    TuningLoop,
    features_from_msg,
)

P = np.array([[800.0, 5.0, 0.18], [800.0, 10.0, 0.17], [100.0, 3.0, 0.87], [110.0, 11.0, 0.17]])
LIMITS = FeatureLimits(np.tile([0.2, 0.2], (4, 1)), np.tile([0.017, 0.02], (4, 1)))


def sample(cycle: int, err: float = 0.05, fell: bool = False) -> FeatureSample:
    return FeatureSample(cycle, np.full((4, 2), err), fell, "fall" if fell else "")


def loop(**kw) -> TuningLoop:
    lp = TuningLoop(P, TunerNodeConfig(alpha0=0.0, **kw), LIMITS)
    lp.set_initial(P * 1.1)
    return lp


def run(lp: TuningLoop, s: FeatureSample):
    step = lp.observe(s)
    return step, lp.finish(step, None)


def test_trial_start_update_failure_and_return_to_the_initial_impedance() -> None:
    lp = loop()
    step, d0 = run(lp, sample(0))
    assert step.kind == "start" and step.query is None and d0.kind == "start" and d0.trial == 1
    _, d1 = run(lp, sample(1))
    assert d1.kind == "update" and d1.iteration == 1
    assert np.all(np.abs(d1.command - d0.command) <= lp.safety.max_delta + 1e-12)
    _, d2 = run(lp, sample(2, err=0.3))  # |error| >= bound: failure
    assert d2.failed and d2.kind == "fail" and d2.trial == 2
    assert np.array_equal(d2.command, P * 1.1)  # close enough to return in one step
    assert "initial impedance reached" in d2.message
    step, d3 = run(lp, sample(3))
    assert step.kind == "start" and "trial 2 starts" in d3.message


def test_return_is_rate_limited_over_several_cycles() -> None:
    lp = loop(max_step=0.01)
    run(lp, sample(0))
    for k in range(1, 30):  # drift away by forcing the current impedance
        lp.current = np.clip(lp.current + 0.01 * np.abs(P), lp.safety.lower, lp.safety.upper)
        run(lp, sample(k))
    _, d = run(lp, sample(30, fell=True))
    assert d.kind == "fail" and lp.mode == "returning"
    kinds = []
    for k in range(31, 80):
        _, d = run(lp, sample(k))
        kinds.append(d.kind)
        if lp.mode == "idle":
            break
    assert kinds[-1] == "return" and np.array_equal(d.command, P * 1.1)
    assert len(kinds) > 3


def test_success_needs_7_of_10_in_tolerance_and_restarts_after_a_failure() -> None:
    lp = loop()
    for k in range(6):
        _, d = run(lp, sample(k, err=0.001))
        assert not d.success and d.in_tolerance.all()
    _, d = run(lp, sample(6, err=0.001))
    assert d.success
    run(lp, sample(7, fell=True))
    _, d = run(lp, sample(8, err=0.001))
    assert not d.success


def test_hold_reject_and_reset() -> None:
    lp = loop()
    run(lp, sample(0))
    cur = lp.current.copy()
    d = lp.hold(sample(1))
    assert d.kind == "hold" and np.array_equal(d.command, cur) and np.array_equal(lp.current, cur)
    _, d = run(lp, sample(2))
    r = lp.reject(d)
    assert np.array_equal(r.command, cur) and np.array_equal(lp.current, cur)
    assert r.message.startswith("[rejected]") and lp.mode == "idle"
    lp.reset()
    assert lp.trial == 1 and lp.tuner.iteration == 0
    step, d = run(lp, sample(3))
    assert step.kind in ("return", "start")


def test_query_asked_only_with_knowledge_and_bad_answers_are_ignored() -> None:
    lp = TuningLoop(P, TunerNodeConfig(alpha0=0.8), LIMITS)
    lp.set_initial(P)
    run(lp, sample(0))
    step = lp.observe(sample(1))
    states, actions, phases = step.query
    assert states.shape == (8, 2) and actions.shape == (8, 3) and list(phases) == [0, 1, 2, 3] * 2
    d = lp.finish(step, np.full(8, np.nan))
    assert not d.knowledge_used and d.alpha == 0.0 and "rejected" in d.message
    step = lp.observe(sample(2))
    d = lp.finish(step, np.ones(8))
    assert d.knowledge_used and 0 < d.alpha < 1


def gait_msg(**kw) -> GaitFeatures:
    msg = GaitFeatures(cycle=4, peak_angle=[0.2, 0.1, 1.0, 0.1], duration=[0.1, 0.4, 0.2, 0.3])
    for k, v in kw.items():
        setattr(msg, k, v)
    return msg


def test_feature_checks() -> None:
    s = features_from_msg(gait_msg(peak_angle_error=[0.01, 0.0, 0.0, -0.02]))
    assert s.cycle == 4 and s.errors.shape == (4, 2) and s.errors[3, 0] == -0.02
    for kw, text in (
        ({"peak_angle": [0.2, math.nan, 1.0, 0.1]}, "not finite"),
        ({"duration_error": [0.0, 0.0, math.nan, 0.0]}, "not finite"),
        ({"peak_angle": [0.2, 0.1, 4.0, 0.1]}, "pi"),
        ({"duration": [0.1, -0.1, 0.2, 0.3]}, "duration"),
        ({"duration": [0.1, 2.5, 0.2, 0.3]}, "duration"),
        ({"duration_error": [0.0, 0.0, 3.0, 0.0]}, "duration_error"),
    ):
        with pytest.raises(ValueError, match=text):
            features_from_msg(gait_msg(**kw))

    class Short:  # what a sender with ROS_PYTHON_CHECK_FIELDS unset could hand over in process
        cycle, fell, failure_reason = 1, False, ""
        peak_angle = [0.1, 0.2]
        duration = peak_angle_error = duration_error = [0.0] * 4

    with pytest.raises(ValueError, match="2 values"):
        features_from_msg(Short())
