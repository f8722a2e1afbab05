"""The tuning task's rules, the per-phase learner and the one tuning loop (no ROS, no simulator)."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from rlks_ros.contract import FeatureSpec
from rlks_ros.core.dynamics import LinearDynamics
from rlks_ros.core.knowledge import PerAgentKnowledge, SquaredNextStateKnowledge
from rlks_ros.tuning.controller import CycleHandler, Event
from rlks_ros.tuning.learner import ImpedanceTuner, TunerConfig
from rlks_ros.tuning.loop import (
    Decision,
    FeatureSample,
    LoopConfig,
    Mode,
    PersonConfig,
    TuningLoop,
    answer_query,
    features_from_msg,
    run_tuning,
)
from rlks_ros.tuning.safety import SafetyLimits
from rlks_ros.tuning.task import (
    SuccessWindow,
    TaskConfig,
    adjust_impedance,
    assess,
    restart_impedance,
    stage_cost,
)

P = np.array([[800.0, 5.0, 0.18], [800.0, 10.0, 0.17], [100.0, 3.0, 0.87], [110.0, 11.0, 0.17]])
SPEC = FeatureSpec()
BOUNDS = SPEC.failure_bounds
TOL = SPEC.tolerances
A = np.array([[0.9, 0.0], [0.0, 0.9]])
Bm = np.array([[0.3, 0.0, -0.2], [0.0, 0.25, 0.0]])


def toy_knowledge() -> PerAgentKnowledge:
    w = np.hstack([A, Bm, np.zeros((2, 1))])
    return PerAgentKnowledge([SquaredNextStateKnowledge(LinearDynamics(w, 2, 3)) for _ in range(4)])


# ------------------------------------------------------------------ task rules


def test_assess_bounds_falls_reasons_and_tolerance() -> None:
    e = np.zeros((4, 2))
    a = assess(e, False, "", SPEC)
    assert not a.failed and a.in_tolerance.all() and a.reason == "" and not a.failed_phases.any()
    e[2, 0] = BOUNDS[2, 0]  # exactly at the bound fails
    a = assess(e, False, "", SPEC)
    assert a.failed and a.reason == "bound:SWF.peak" and list(a.failed_phases) == [False, False, True, False]
    assert not a.in_tolerance.any() and a.x[2, 0] == 1.0
    fall = assess(np.zeros((4, 2)), True, "fall", SPEC)
    assert fall.failed and fall.failed_phases.all() and fall.reason == "fall"
    # a plant that already folded its bound crossing into `fell` gets the same judgement
    folded = assess(e, True, "bound:SWF.peak", SPEC)
    assert folded.reason == a.reason and np.array_equal(folded.failed_phases, a.failed_phases)
    e = np.zeros((4, 2))
    e[1, 1] = TOL[1, 1]  # at the tolerance: out
    a = assess(e, False, "", SPEC)
    assert list(a.in_tolerance) == [True, False, True, True] and not a.failed
    big = assess(np.full((4, 2), 10.0), False, "", SPEC)
    assert np.all(big.x == 1.0)


def test_stage_cost_and_adjustment() -> None:
    task = TaskConfig()
    x = np.full((4, 2), 0.1)
    u = np.ones((4, 3))
    assert np.allclose(stage_cost(x, u, task), 25 * (0.02 + 0.01 * 3))
    u = np.zeros((4, 3))
    u[0, 0], u[2, 2] = 1.0, -2.0  # clipped to -1
    out = adjust_impedance(P, u, P, 0.05)
    assert out[0, 0] == pytest.approx(840.0) and out[2, 2] == pytest.approx(0.87 * 0.95)
    assert np.array_equal(out[1], P[1])
    per_phase = adjust_impedance(P, np.ones((4, 3)), P, [0.05, 0.01, 0.05, 0.0])
    assert per_phase[1, 0] == pytest.approx(808.0) and np.array_equal(per_phase[3], P[3])


def test_success_window_needs_7_of_10_and_restarts_after_a_failure() -> None:
    w = SuccessWindow(10, 7)
    good, bad = assess(np.zeros((4, 2)), False, "", SPEC), assess(np.full((4, 2), 0.05), False, "", SPEC)
    fail = assess(np.zeros((4, 2)), True, "fall", SPEC)
    assert [w.add(good) for _ in range(7)] == [False] * 6 + [True]
    assert not w.add(fail) and not w.success
    for _ in range(3):
        w.add(bad)
    assert [w.add(good) for _ in range(7)] == [False] * 6 + [True]


def test_restart_rules_and_task_validation() -> None:
    start, safe = P, P * 1.1
    assert np.array_equal(restart_impedance("last_safe", start, safe), safe)
    assert np.array_equal(restart_impedance("last_safe", start, None), start)
    assert np.array_equal(restart_impedance("trial_start", start, safe), start)
    with pytest.raises(ValueError, match="restart"):
        restart_impedance("somewhere", start, safe)
    with pytest.raises(ValueError, match="success_count"):
        TaskConfig(success_count=11)
    with pytest.raises(ValueError, match="action_scale"):
        TaskConfig(action_scale=0.0)


# ------------------------------------------------------------------ learner


def test_presets() -> None:
    assert TunerConfig.preset("fixed") == TunerConfig()
    paper = TunerConfig.preset("paper")
    assert paper.dhdp.weight_limit_mode == "unit" and paper.dhdp.critic_tol == 0.05
    assert paper.dhdp.replay_passes == 0 and paper.restart == "trial_start" and paper.failure_cost is None
    assert TunerConfig.from_dict(paper.to_dict()) == paper
    with pytest.raises(ValueError, match="learner"):
        TunerConfig.preset("clever")
    with pytest.raises(ValueError, match="state_dim"):
        TunerConfig(impedance_state=True)


def test_query_asks_for_the_applied_steps_in_full_step_units() -> None:
    t = ImpedanceTuner(P, TunerConfig(alpha0=0.8, exploration=0.0), True, seed=1)
    in_tol = np.array([True, False, False, False])
    u0 = t.start(np.full((4, 2), 0.3), P, in_tol)
    states, actions, phases = t.query(np.full((4, 2), 0.2), P, in_tol)
    assert states.shape == (8, 2) and list(phases) == [0, 1, 2, 3] * 2
    assert np.allclose(actions[0], 0.2 * u0[0]) and np.allclose(actions[1:4], u0[1:])
    step = t.step_scale(in_tol)
    assert step[0] == pytest.approx(0.01) and step[1] == pytest.approx(0.05)


def test_without_an_answer_the_update_is_the_naive_one() -> None:
    x0, x1 = np.full((4, 2), -0.2), np.full((4, 2), -0.1)
    shaped = ImpedanceTuner(P, TunerConfig(alpha0=0.8), True, seed=3)
    naive = ImpedanceTuner(P, TunerConfig(alpha0=None), False, seed=3)
    shaped.start(x0, P)
    naive.start(x0, P)
    assert naive.query(x1, P) is None and shaped.query(x1, P) is not None
    u_shaped = shaped.complete(x1, False, None, impedance=P)
    assert np.array_equal(u_shaped, naive.complete(x1, False, None, impedance=P))
    assert shaped.result.alpha == 0.0 and not shaped.result.knowledge_used


def _weights(t: ImpedanceTuner) -> dict[str, np.ndarray]:
    return {k: v.copy() for k, v in t.agent.state_dict().items()}


def test_a_learner_that_acts_first_commands_from_the_actor_before_the_update() -> None:
    """act_first: `complete` returns pi(x_{k+1}) of the actor as it was, the weights do not change
    until `learn`, and `learn` makes bitwise the weights of the learner that learns first on the
    same transition; alpha_i's counter and the exploration schedule count the update left."""
    x0, x1, x2 = np.full((4, 2), -0.3), np.full((4, 2), -0.2), np.full((4, 2), -0.1)
    quiet = TunerConfig(alpha0=None, exploration=0.0)
    first = ImpedanceTuner(P, quiet, seed=4)
    learns = ImpedanceTuner(P, replace(quiet, act_first=False), seed=4)
    assert np.array_equal(first.start(x0, P), learns.start(x0, P))
    before = _weights(first)
    u_old = first.agent.act(x1)
    u_first = first.complete(x1, False, None, impedance=P)
    u_learns = learns.complete(x1, False, None, impedance=P)
    assert np.array_equal(u_first, u_old) and not np.array_equal(u_first, u_learns)
    assert all(np.array_equal(before[k], v) for k, v in first.agent.state_dict().items())
    assert first.iteration == learns.iteration == 1
    first.learn()
    after = learns.agent.state_dict()
    assert all(np.array_equal(after[k], v) for k, v in first.agent.state_dict().items())
    assert first.iteration == 1
    first.learn()  # nothing left: no second update
    assert all(np.array_equal(after[k], v) for k, v in first.agent.state_dict().items())
    # the next cycle runs a left update first: calling learn or not gives the same learner
    lazy, eager = (ImpedanceTuner(P, TunerConfig(alpha0=None), seed=5) for _ in range(2))
    for t in (lazy, eager):
        t.start(x0, P)
        t.complete(x1, False, None, impedance=P)
    eager.learn()
    u_lazy = lazy.complete(x2, False, None, impedance=P)
    assert np.array_equal(u_lazy, eager.complete(x2, False, None, impedance=P))
    # with exploration the noise std counts the update left, as it counts the one done
    noisy = [ImpedanceTuner(P, replace(TunerConfig(alpha0=None), act_first=a), seed=6) for a in (True, False)]
    for t in noisy:
        t.start(x0, P)
    got = [t.complete(x1, False, None, impedance=P) for t in noisy]
    noise = [got[0] - noisy[0].agent.act(x1), None]
    noisy[0].learn()
    noise[1] = got[1] - noisy[1].agent.act(x1)
    inside = (np.abs(got[0]) < 1) & (np.abs(got[1]) < 1)  # not clipped
    assert inside.any() and np.allclose(noise[0][inside], noise[1][inside], rtol=0, atol=1e-12)


def test_the_paper_learner_learns_first_and_old_configs_load_in_their_order() -> None:
    assert TunerConfig().act_first and not TunerConfig.preset("paper").act_first
    old = TunerConfig().to_dict()
    del old["act_first"]  # a config written before the field: its runs learned first
    assert not TunerConfig.from_dict(old).act_first
    assert TunerConfig.from_dict(TunerConfig().to_dict()).act_first


def test_failure_ends_the_trial_and_bad_states_are_rejected() -> None:
    t = ImpedanceTuner(P, TunerConfig(alpha0=None), seed=0)
    with pytest.raises(RuntimeError, match="start"):
        t.query(np.zeros((4, 2)))
    t.start(np.zeros((4, 2)), P)
    u = t.complete(np.ones((4, 2)), True, None, failed_phases=np.array([False, False, True, False]))
    assert np.array_equal(u, np.zeros((4, 3))) and not t.in_trial
    assert t.agent.trials[0] == 0  # acts first: the failed trial is counted with its update ...
    t.learn()
    assert t.agent.trials[0] == 1  # ... here
    t.start(np.zeros((4, 2)), P)
    with pytest.raises(ValueError, match="non-finite"):
        t.query(np.full((4, 2), np.nan))
    with pytest.raises(ValueError, match="4 phases"):
        t.query(np.zeros(5))


# ------------------------------------------------------------------ loop


def sample(cycle: int, err: float = 0.05, fell: bool = False) -> FeatureSample:
    """Errors `err` as a fraction of each failure bound."""
    return FeatureSample(cycle, np.full((4, 2), err) * BOUNDS, fell, "fall" if fell else "")


def make_loop(learner: TunerConfig | None = None, **safety) -> TuningLoop:
    lp = TuningLoop(P, LoopConfig(learner=learner or TunerConfig(alpha0=None),
                                  safety=SafetyLimits(**safety)))
    lp.set_initial(P * 1.1)
    return lp


def test_a_failure_returns_to_the_last_safe_impedance_then_starts_a_new_trial() -> None:
    lp = make_loop()
    d0 = lp.handle(sample(0))
    assert d0.kind == "start" and d0.trial == 1 and lp.mode is Mode.RUNNING
    d1 = lp.handle(sample(1))
    assert d1.kind == "update" and d1.iteration == 1
    assert np.all(np.abs(d1.command - d0.command) <= lp.safety.max_delta + 1e-12)
    d2 = lp.handle(sample(2, err=1.0))  # at the failure bound
    assert d2.failed and d2.kind == "fail" and d2.trial == 2
    assert np.array_equal(d2.command, d0.command)  # cycle 1 ran at d0's command and did not fail
    assert "last impedance that did not fail" in d2.message and lp.mode is Mode.IDLE
    d3 = lp.handle(sample(3))
    assert d3.kind == "start" and "trial 2 starts" in d3.message


def test_the_paper_learner_returns_to_the_initial_impedance() -> None:
    lp = make_loop(TunerConfig.preset("paper", alpha0=None))
    for k in range(3):
        lp.handle(sample(k))
    d = lp.handle(sample(3, fell=True))
    assert d.kind == "fail" and np.array_equal(d.command, P * 1.1) and "initial impedance" in d.message


def test_the_return_is_rate_limited_over_several_cycles() -> None:
    lp = make_loop(TunerConfig.preset("paper", alpha0=None), max_step=0.01)
    lp.handle(sample(0))
    for k in range(1, 30):  # drift away by forcing the current impedance
        lp.current = np.clip(lp.current + 0.01 * np.abs(P), lp.safety.lower, lp.safety.upper)
        lp.handle(sample(k))
    d = lp.handle(sample(30, fell=True))
    assert d.kind == "fail" and lp.mode is Mode.RETURNING
    kinds = []
    for k in range(31, 80):
        d = lp.handle(sample(k))
        kinds.append(d.kind)
        assert np.all(np.abs(d.command - d.prev_current) <= lp.safety.max_delta + 1e-12)
        if lp.mode is Mode.IDLE:
            break
    assert kinds[-1] == "return" and np.array_equal(d.command, P * 1.1) and len(kinds) > 3


def test_success_and_the_window_after_a_failure() -> None:
    lp = make_loop()
    for k in range(6):
        d = lp.handle(sample(k, err=0.001))
        assert not d.success and d.in_tolerance.all()
    assert lp.handle(sample(6, err=0.001)).success
    lp.handle(sample(7, fell=True))
    assert not lp.handle(sample(8, err=0.001)).success


def test_hold_reject_and_reset() -> None:
    lp = make_loop()
    lp.handle(sample(0))
    cur = lp.current.copy()
    d = lp.hold(sample(1))
    assert d.kind == "hold" and np.array_equal(d.command, cur) and np.array_equal(lp.current, cur)
    d = lp.handle(sample(2))
    r = lp.reject(d)
    assert np.array_equal(r.command, cur) and np.array_equal(lp.current, cur)
    assert r.message.startswith("[rejected]") and lp.mode is Mode.IDLE
    lp.reset()
    assert lp.trial == 1 and lp.tuner.iteration == 0
    assert lp.observe(sample(3)).kind in ("return", "start")


def test_knowledge_is_asked_only_with_knowledge_and_bad_answers_are_ignored() -> None:
    lp = TuningLoop(P, LoopConfig(learner=TunerConfig(alpha0=0.8)), uses_knowledge=True)
    lp.set_initial(P)
    lp.handle(sample(0))
    step = lp.observe(sample(1))
    states, actions, phases = step.query
    assert states.shape == (8, 2) and actions.shape == (8, 3) and list(phases) == [0, 1, 2, 3] * 2
    d = lp.finish(step, np.full(8, np.nan))
    assert not d.knowledge_used and d.alpha == 0.0 and "rejected" in d.message
    step = lp.observe(sample(2))
    values = answer_query(toy_knowledge(), step)
    assert values.shape == (8,) and np.all(np.isfinite(values))
    d = lp.finish(step, values)
    assert d.knowledge_used and 0 < d.alpha < 1
    naive = make_loop()
    naive.handle(sample(0))
    assert naive.observe(sample(1)).query is None


def test_every_command_stays_in_the_envelope() -> None:
    """Whatever the learner proposes, each command is finite, inside the bounds, and within the
    rate limit of the one before (or on its way into the bounds)."""
    rng = np.random.default_rng(0)
    lp = make_loop(TunerConfig(alpha0=None, exploration=5.0), max_step=0.05)
    lp.current = lp.safety.upper.copy()  # at the edge
    for k in range(60):
        d = lp.handle(FeatureSample(k, rng.uniform(-0.9, 0.9, (4, 2)) * BOUNDS, bool(k % 17 == 5), ""))
        assert np.all(np.isfinite(d.command)) and lp.safety.contains(d.command)
        assert np.all(np.abs(d.command - d.prev_current) <= lp.safety.max_delta * (1 + 1e-12))


def test_run_tuning_on_a_toy_plant_reaches_success() -> None:
    """A per-phase linear plant whose errors respond to the impedance offset: the fixed learner
    brings all four phases into tolerance and counts the first cycle in its total."""
    target = P * 1.15
    J = np.array([[-0.6, 0.0, 0.3], [0.0, -0.5, 0.0]])

    def plant(imp: np.ndarray) -> FeatureSample:
        plant.k += 1
        off = (imp - target) / (0.05 * np.abs(P))  # in steps
        x = 0.02 * off @ J.T
        return FeatureSample(plant.k, x * BOUNDS, False, "")

    plant.k = 0
    lp = TuningLoop(P, LoopConfig(learner=TunerConfig(alpha0=None), seed=2))
    lp.set_initial(P)
    out = run_tuning(lp, plant, plant(P), max_cycles=200)
    assert out.success and 7 <= out.cycles <= 200 and len(out.in_tolerance_phases) == out.cycles


def gait_msg(**kw):
    from rlks_msgs.msg import GaitFeatures

    msg = GaitFeatures(cycle=4, peak_angle=[0.2, 0.1, 1.0, 0.1], duration=[0.1, 0.4, 0.2, 0.3])
    for k, v in kw.items():
        setattr(msg, k, v)
    return msg


def test_feature_checks_name_the_field() -> None:
    s = features_from_msg(gait_msg(peak_angle_error=[0.01, 0.0, 0.0, -0.02]))
    assert s.cycle == 4 and s.errors.shape == (4, 2) and s.errors[3, 0] == -0.02
    for kw, text in (
        ({"peak_angle": [0.2, math.nan, 1.0, 0.1]}, "peak_angle is not finite"),
        ({"duration_error": [0.0, 0.0, math.nan, 0.0]}, "duration_error is not finite"),
        ({"peak_angle": [0.2, 0.1, 4.0, 0.1]}, "peak_angle out of range"),
        ({"duration": [0.1, -0.1, 0.2, 0.3]}, "duration out of range"),
        ({"duration": [0.1, 2.5, 0.2, 0.3]}, "duration out of range"),
        ({"duration_error": [0.0, 0.0, 3.0, 0.0]}, "duration_error out of range"),
    ):
        with pytest.raises(ValueError, match=text):
            features_from_msg(gait_msg(**kw))

    class Short:  # what a sender with ROS_PYTHON_CHECK_FIELDS unset could hand over in process
        cycle, fell, failure_reason = 1, False, ""
        peak_angle = [0.1, 0.2]
        duration = peak_angle_error = duration_error = [0.0] * 4

    with pytest.raises(ValueError, match="peak_angle has 2 values"):
        features_from_msg(Short())


def test_loop_config_round_trip() -> None:
    cfg = LoopConfig(learner=TunerConfig.preset("paper"), task=replace(TaskConfig(), success_count=6),
                     safety=SafetyLimits(band=0.3), seed=9)
    assert LoopConfig.from_dict(cfg.to_dict()) == cfg


def test_bad_input_to_the_loop_names_the_problem() -> None:
    lp = TuningLoop(P, LoopConfig(learner=TunerConfig(alpha0=None)))
    with pytest.raises(RuntimeError, match="set_initial"):
        lp.observe(sample(0))
    with pytest.raises(ValueError, match=r"initial impedance\[SWF, theta_e\] = nan"):
        bad = P.copy()
        bad[2, 2] = np.nan
        lp.set_initial(bad)
    with pytest.raises(ValueError, match=r"initial impedance\[STF, K\] = -1.0"):
        neg = P.copy()
        neg[0, 0] = -1.0
        lp.set_initial(neg)
    with pytest.raises(ValueError, match="shape"):
        lp.set_initial(np.ones(5))
    lp.set_initial(P.reshape(-1))  # 12 values phase-major are accepted
    with pytest.raises(ValueError, match="errors of cycle 3 are not finite"):
        lp.handle(FeatureSample(3, np.full((4, 2), np.nan), False, ""))
    with pytest.raises(ValueError, match="errors of cycle 4 have 6 values"):
        lp.handle(FeatureSample(4, np.zeros(6), False, ""))
    # a device that starts outside the bounds is brought inside by the first command
    out = TuningLoop(P, LoopConfig(learner=TunerConfig(alpha0=None)))
    out.set_initial(P * 2.0)
    d = out.handle(sample(0))
    assert out.safety.contains(d.command) and "outside the bounds" in d.message


def test_a_cycle_not_measured_is_skipped_in_both_loops() -> None:
    """An invalid measurement (a damaged stream) teaches nothing and judges nothing: the command,
    the trial, the learner's iteration, the success window and a person's estimate stay."""
    bad = FeatureSample(9, np.zeros((4, 2)), False, "", invalid="a gap between samples")
    for person in (None, PersonConfig()):
        lp = TuningLoop(P, LoopConfig(learner=TunerConfig(alpha0=None), person=person))
        lp.set_initial(P * 1.1)
        handler = CycleHandler(lp)
        for k in range(3):
            step, _ = handler.begin(sample(k, err=0.001))
            handler.finish(step, None)
        before = (lp.current.copy(), lp.trial, lp.tuner.iteration, lp.mode,
                  lp.estimate.n if lp.estimate is not None else list(lp.window._hist))
        d, events = handler.begin(bad)
        assert isinstance(d, Decision) and d.kind == "hold" and events == Event.INVALID
        assert np.array_equal(d.command, before[0]) and "a gap between samples" in d.message
        assert not d.success and not d.failed
        after = (lp.current, lp.trial, lp.tuner.iteration, lp.mode,
                 lp.estimate.n if lp.estimate is not None else list(lp.window._hist))
        assert np.array_equal(after[0], before[0]) and after[1:] == before[1:]


def test_features_from_msg_reads_an_invalid_cycle() -> None:
    msg = SimpleNamespace(cycle=4, peak_angle=[0.0] * 4, duration=[0.0] * 4, peak_angle_error=[0.0] * 4,
                          duration_error=[0.0] * 4, fell=False, failure_reason="", invalid=True,
                          invalid_reason="3 of 500 samples missing")
    assert features_from_msg(msg).invalid == "3 of 500 samples missing"
    del msg.invalid, msg.invalid_reason  # a message of the older schema (a recorded bag)
    assert features_from_msg(msg).invalid == ""
