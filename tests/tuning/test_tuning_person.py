"""The loop with a person whose strides vary (`PersonConfig`), on the toy linear plant of
test_tuning_model with stride noise: it holds to see the mean gait, declares success on it, and its
safeguard undoes a step that made things worse."""

from __future__ import annotations

import numpy as np
import pytest
from test_tuning_model import BOUNDS, J, P, reversed_model, true_model

from rlks_ros.contract import FeatureSpec
from rlks_ros.tuning.estimate import EstimateConfig
from rlks_ros.tuning.learner import TunerConfig, mode_config
from rlks_ros.tuning.loop import DecisionKind, FeatureSample, LoopConfig, Mode, PersonConfig, TuningLoop
from rlks_ros.tuning.task import stage_cost

SD = np.tile([np.deg2rad(1.0), 0.010], (4, 1))
TOL = FeatureSpec().tolerances


def noisy_plant(target: np.ndarray, sd: np.ndarray, seed: int):
    rng = np.random.default_rng(seed)

    def truth(imp: np.ndarray) -> np.ndarray:
        off = ((imp - target) / (0.05 * np.abs(P))).reshape(12)
        return (off @ J.T).reshape(4, 2) * BOUNDS

    def plant(imp: np.ndarray) -> FeatureSample:
        plant.k += 1
        return FeatureSample(plant.k, truth(imp) + sd * rng.standard_normal((4, 2)), False, "")

    plant.k, plant.truth = 0, truth
    return plant


def tune(model, seed: int, sd: np.ndarray = SD, cycles: int = 150, mode: str = "model"):
    target = P * (1 + np.random.default_rng(seed).uniform(-0.12, 0.12, P.shape))
    plant = noisy_plant(target, sd, seed)
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), mode), person=PersonConfig()),
                      model=model)
    loop.set_initial(P)
    kinds, sample = [], plant(P)
    for _ in range(cycles):
        d = loop.handle(sample)
        kinds.append(d.kind)
        if d.success:
            break
        sample = plant(d.command)
    return loop, plant, target, kinds, d


def _true_cost(plant, imp) -> float:
    x = np.clip(plant.truth(imp) / BOUNDS, -1, 1)
    return float(stage_cost(x, np.zeros((4, 3)), LoopConfig().task).sum())


def test_through_the_stride_noise_to_a_mean_gait_truly_in_tolerance():
    """Five subjects (1 deg / 10 ms stride SD): each declares success (within 400 cycles: the default
    guard band keeps 30 % of each tolerance clear, and the slowest of these takes 360; with 20 % it
    took 172), its true mean gait at the end is inside the tolerance, and the loop held the impedance
    for the estimate on the way."""
    for seed in range(5):
        loop, plant, target, kinds, d = tune(true_model(), seed, cycles=400)
        assert d.success, (seed, len(kinds))
        assert np.all(np.abs(plant.truth(loop.current)) < TOL), (seed, plant.truth(loop.current) / TOL)
        assert DecisionKind.ESTIMATE in kinds and DecisionKind.UPDATE in kinds


def test_far_from_the_target_one_stride_says_enough():
    """Without noise and far off, the loop steps after single cycles (the first two), then confirms
    the mean gait within a few cycles."""
    loop, plant, target, kinds, d = tune(true_model(), 7, sd=np.full((4, 2), 1e-9))
    assert kinds[:2] == [DecisionKind.START, DecisionKind.UPDATE]
    assert d.success and len(kinds) <= 10


def test_the_safeguard_undoes_steps_of_a_wrong_model_and_never_ends_worse():
    """A model with the wrong sign pushes the wrong way: the safeguard undoes those steps, and the
    impedance the loop leaves the person at without success (`TuningLoop.leave`) is the start itself."""
    wrong = true_model()
    wrong.weights[:, 8:20] *= -1.0
    for seed in range(3):
        loop, plant, target, kinds, d = tune(wrong, seed, cycles=60)
        assert DecisionKind.UNDO in kinds, seed
        if not d.success:
            assert np.array_equal(loop.leave(), P), seed
        end = loop.current if d.success else loop.leave()
        assert _true_cost(plant, end) <= _true_cost(plant, P), seed


def test_each_decision_carries_the_estimate_it_was_made_on():
    """While the impedance is held, the decision's estimate counts the cycles walked there and its
    mean is theirs (exactly: fewer than 3 cycles give the plain mean); a new impedance starts again
    at one cycle; the paper's loop carries none."""
    plant = noisy_plant(P, SD, 3)
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model"), person=PersonConfig()),
                      model=true_model())
    loop.set_initial(P)
    sample, seen = plant(P), []
    for _ in range(12):
        d = loop.handle(sample)
        seen.append((sample.errors, d))
        sample = plant(d.command)
    held = [e for e, d in seen[:2]]
    assert seen[0][1].estimate.cycles == 1
    if seen[0][1].kind is DecisionKind.ESTIMATE:
        assert seen[1][1].estimate.cycles == 2
        np.testing.assert_array_equal(seen[1][1].estimate.mean, np.mean(held, axis=0))
    for (_, prev), (_, d) in zip(seen, seen[1:], strict=False):
        moved = not np.array_equal(prev.command, prev.prev_current)
        assert d.estimate.cycles == (1 if moved else prev.estimate.cycles + 1)
        assert np.all(d.estimate.se > 0)
    paper = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "naive")))
    paper.set_initial(P)
    assert paper.handle(plant(P)).estimate is None


def _source_model(sign: float, seed: int):
    """F_s fitted on 200 noisy cycles of random steps of a subject whose J has this sign (the fit
    computes its own held-out residuals, `core.guard.HeldOut`)."""
    from rlks_ros.knowledge.prosthesis import fit_coupled_model

    rng = np.random.default_rng(seed)
    U = 0.5 * rng.uniform(-1, 1, size=(200, 12))  # steps in units of action_scale x |prescribed|
    clean = np.vstack([np.zeros(8), np.cumsum(U @ (sign * J).T, axis=0)])  # x_{k+1} = x_k + J u_k
    seen = clean + (SD / BOUNDS).reshape(8) * rng.standard_normal(clean.shape)  # each stride's noise
    X, Xn = seen[:-1], seen[1:]
    return fit_coupled_model(X.reshape(-1, 4, 2), U.reshape(-1, 4, 3), Xn.reshape(-1, 4, 2))


def test_the_persons_guard_trips_on_wrong_knowledge_and_holds_on_right():
    """The guard of the person loop (`standardized_miss`, allowance from held-out source residuals):
    a source whose effects are the wrong way round trips it within 60 cycles, in 3 of 3 subjects; a
    right one (fitted on the same kind of noisy source cycles) does not trip it in 100 cycles."""
    for seed in range(3):
        for sign, trips in ((-1.0, True), (1.0, False)):
            model = _source_model(sign, 10 + seed)
            assert model.heldout is not None and model.heldout.allowance > 1.0
            target = P * (1 + np.random.default_rng(seed).uniform(-0.12, 0.12, P.shape))
            plant = noisy_plant(target, SD, seed)
            cfg = LoopConfig(learner=mode_config(TunerConfig(), "model"), person=PersonConfig(), guard=True,
                             fallback=mode_config(TunerConfig(), "naive"))
            loop = TuningLoop(P, cfg, model=model)
            loop.set_initial(P)
            sample = plant(P)
            for _ in range(60 if trips else 100):
                d = loop.handle(sample)
                sample = plant(d.command)
            assert loop.guard.tripped is trips, (seed, sign, loop.guard.statistic, loop.guard.steps)


def _walk_in_place(person: PersonConfig, cycles: int = 25) -> tuple[list[DecisionKind], bool]:
    """The decisions of a loop fed strides of one mean gait, every mean inside its tolerance and one
    (SWE peak, 0.8 tolerance) outside the aim band, with almost no spread: until success or a step."""
    rng = np.random.default_rng(0)
    mean = 0.1 * TOL
    mean[3, 0] = 0.8 * TOL[3, 0]
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model"), person=person),
                      model=true_model())
    loop.set_initial(P)
    kinds = []
    for k in range(cycles):
        d = loop.handle(FeatureSample(k, mean + 0.01 * TOL * rng.standard_normal((4, 2)), False, ""))
        kinds.append(d.kind)
        if d.success or not np.array_equal(d.command, P):
            break
    return kinds, d.success


def test_a_nearly_confirmed_impedance_is_held_to_confirm_it():
    """`PersonConfig.hold_confirmable`: where every mean is inside and the success test would pass
    within max_confirm cycles, the loop holds to confirm (success without a step); without it, the
    feature outside the aim band makes the loop step away before the test can pass."""
    exact = EstimateConfig(guard_band=0.0)  # the tolerance as the limit: 0.8 of it is inside
    kinds, success = _walk_in_place(PersonConfig(hold_confirmable=True, estimate=exact))
    assert success and set(kinds) == {DecisionKind.ESTIMATE}, kinds
    kinds, success = _walk_in_place(PersonConfig(hold_confirmable=False, estimate=exact))
    assert not success and kinds[-1] is DecisionKind.START and len(kinds) >= 3, kinds


def test_model_adapt_learns_a_wrong_source_J_from_the_subjects_steps():
    """A source J that is the subject's with its columns reversed and shrunk: Gauss-Newton on it
    never confirms an impedance in 250 cycles (0 of 5 subjects); mode model-adapt, learning J from
    its own steps (`ModelTuner.learn_step`), declares success in at least 3 of the same 5 (4 with
    the default 30 % guard band; in 150 cycles 2, where the 20 % band gave 3), every one truly in
    tolerance."""
    outcome = {}
    for mode in ("model", "model-adapt"):
        for seed in range(5):
            loop, plant, _target, _kinds, d = tune(reversed_model(0.6), seed, mode=mode, cycles=250)
            true = bool(np.all(np.abs(plant.truth(loop.current)) < TOL))
            outcome[mode, seed] = (d.success, true, loop.tuner.adapted)
    assert not any(outcome["model", s][0] for s in range(5)) and outcome["model", 0][2] == 0
    wins = [outcome["model-adapt", s] for s in range(5) if outcome["model-adapt", s][0]]
    assert len(wins) >= 3 and all(true and adapted > 0 for _, true, adapted in wins), outcome


def _walk(person: PersonConfig, model, plant, start: np.ndarray, cycles: int):
    """Mode model on ``model`` from ``start``: the loop and its decisions, until success or ``cycles``."""
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model"), person=person), model=model)
    loop.set_initial(start)
    decisions, sample = [], plant(start)
    for _ in range(cycles):
        d = loop.handle(sample)
        decisions.append(d)
        if d.success:
            break
        sample = plant(d.command)
    return loop, decisions


def _anchored_run(person: PersonConfig, cycles: int = 80):
    """A wrong-signed model from a start 15 % above prescribed, the target 10 % below."""
    wrong = true_model()
    wrong.weights[:, 8:20] *= -1.0
    return _walk(person, wrong, noisy_plant(P * 0.9, SD, 3), P * 1.15, cycles)


def test_a_stalled_model_tuner_starts_to_learn_J_where_it_stalled():
    """`PersonConfig.adapt_after`: the wrong source J above, 40 cycles. Until cycle n the decisions
    are plain `model`'s to the last bit and nothing is learnt; from n on the tuner learns J from its
    steps (the note says so) and declares success in at least 3 of the 5 subjects within 400
    cycles, every one truly in tolerance (`model` declares none in 150: the test above; learning
    from the first step, model-adapt there needs fewer cycles than this late start)."""
    def run(person: PersonConfig, seed: int, cycles: int):
        target = P * (1 + np.random.default_rng(seed).uniform(-0.12, 0.12, P.shape))
        plant = noisy_plant(target, SD, seed)
        return (*_walk(person, reversed_model(0.6), plant, P, cycles), plant)

    wins = 0
    for seed in range(5):
        _, plain, _ = run(PersonConfig(), seed, 150)
        loop, later, plant = run(PersonConfig(adapt_after=40), seed, 400)
        assert not plain[-1].success and loop.tuner.adapted > 0
        assert all(np.array_equal(a.command, b.command) for a, b in zip(plain[:40], later[:40], strict=True))
        assert "learns the subject's J" in later[40].message and not any(
            "learns the subject's J" in d.message for d in later[:40] + later[41:])
        if later[-1].success:
            assert np.all(np.abs(plant.truth(loop.current)) < TOL)
            wins += 1
    assert wins >= 3
    assert not loop.tuner.start_adapting(2.0) and loop.tuner.adapt == 1.0  # already learning
    with pytest.raises(ValueError, match="adapt_after"):
        PersonConfig(adapt_after=-1)
    with pytest.raises(ValueError, match="adapt = 0.0"):
        loop.tuner.start_adapting(0.0)


def test_a_stuck_run_starts_again_once_from_the_prescribed_impedance():
    """`PersonConfig.anchor_after`: after n cycles without success and with steps undone, the loop
    walks back to the prescribed impedance (rate-limited) and starts a new trial there, once; the
    person is still left where they started if nothing is confirmed."""
    loop, decisions = _anchored_run(PersonConfig(anchor_after=12, anchor_undone=1))
    back = [i for i, d in enumerate(decisions) if "back to the prescribed impedance" in d.message]
    assert len(back) == 1, [d.message for d in decisions]
    i = back[0]
    assert i >= 12 and any(d.kind is DecisionKind.UNDO for d in decisions[:i])
    assert decisions[i].kind is DecisionKind.RETURN and decisions[i].trial == decisions[i - 1].trial + 1
    # it walks back until it is at the prescribed impedance, and the next trial starts from there
    j = next(k for k in range(i, len(decisions)) if decisions[k].kind is not DecisionKind.RETURN)
    assert np.allclose(decisions[j - 1].command, P) and decisions[j].kind is DecisionKind.START
    assert np.allclose(decisions[j].prev_current, P)
    if not any(d.success for d in decisions):
        assert np.array_equal(loop.leave(), P * 1.15)


def test_the_anchor_waits_for_undone_steps_and_is_off_by_default():
    _, off = _anchored_run(PersonConfig(), cycles=40)
    _, never = _anchored_run(PersonConfig(anchor_after=5, anchor_undone=10**6), cycles=40)
    for decisions in (off, never):
        assert not any("back to the prescribed impedance" in d.message for d in decisions)
    for bad in ({"anchor_after": -1}, {"anchor_undone": 1.5}):
        with pytest.raises(ValueError, match=f"PersonConfig.{next(iter(bad))}"):
            PersonConfig(**bad)


def _odd_stride_run(odd_strides: int, strides: list[str], seed: int = 3, after: str = "hold") -> list:
    """The toy subject (almost no noise) tuned until the loop first holds an impedance it stepped
    to (``after="step"``: until its first step in the trial); then the given strides there: 'ok'
    (the plant's), 'bound' (one past a failure bound in which the person stood: the STF duration,
    as a switched stride), 'fall'. The decisions on those."""
    target = P * (1 + np.random.default_rng(seed).uniform(-0.12, 0.12, P.shape))
    plant = noisy_plant(target, np.full((4, 2), 1e-6), seed)
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model"),
                                    person=PersonConfig(odd_strides=odd_strides)), model=true_model())
    loop.set_initial(P)
    d = loop.handle(plant(P))
    kind = DecisionKind.ESTIMATE if after == "hold" else DecisionKind.UPDATE
    while not (d.kind is kind and d.prev_mode is Mode.RUNNING):
        d = loop.handle(plant(d.command))
        assert not d.success
    out = [d]
    for s in strides:
        sample = plant(d.command)
        if s == "bound":
            errors = sample.errors.copy()
            errors[0, 1] = 1.5 * FeatureSpec().failure_bounds[0, 1]
            sample = FeatureSample(sample.cycle, errors, False, "")
        elif s == "fall":
            sample = FeatureSample(sample.cycle, sample.errors, True, "fall")
        d = loop.handle(sample)
        out.append(d)
    return out


def test_an_odd_stride_at_a_walked_impedance_is_held_and_left_out():
    """`PersonConfig.odd_strides`: a stride past a bound in which the person stood, at an impedance
    already walked without failure, is held (the command, the trial and the estimate unchanged);
    one more than allowed there, a fall, or such a stride right after a step ends the trial; off (the
    default), the first one does."""
    d = _odd_stride_run(1, ["bound", "bound"])
    assert d[1].kind is DecisionKind.ESTIMATE and d[1].failed and "odd stride" in d[1].message
    assert d[1].trial == d[0].trial and np.array_equal(d[1].command, d[0].command)
    assert d[1].estimate.cycles == d[0].estimate.cycles  # left out of the mean gait
    assert d[2].kind is DecisionKind.FAIL and d[2].trial == d[0].trial + 1
    d = _odd_stride_run(1, ["bound", "ok"])
    assert d[2].estimate.cycles == d[0].estimate.cycles + 1 and not d[2].failed
    assert _odd_stride_run(0, ["bound"])[1].kind is DecisionKind.FAIL
    assert _odd_stride_run(2, ["fall"])[1].kind is DecisionKind.FAIL
    assert _odd_stride_run(2, ["bound"], after="step")[1].kind is DecisionKind.FAIL  # the step's outcome
    with pytest.raises(ValueError, match="odd_strides"):
        PersonConfig(odd_strides=-1)


def test_the_hold_counts_grow_with_the_persons_stride_variance():
    """`PersonConfig.hold_scale`: the hold counts times the pooled stride variance over a typical
    person's (the features' median, at least 1); off (the default), the counts as given."""
    rng = np.random.default_rng(0)
    prior = np.asarray(PersonConfig().estimate.prior_sd)
    counts = {}
    for scale in (False, True):
        for spread in (0.5, 2.0):
            loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model"),
                                            person=PersonConfig(hold_scale=scale)), model=true_model())
            for _ in range(400):
                loop.estimate.add(spread * prior * rng.standard_normal((4, 2)))
            counts[scale, spread] = loop._hold_counts()
    base = (PersonConfig().max_hold, PersonConfig().max_confirm)
    assert counts[False, 0.5] == counts[False, 2.0] == counts[True, 0.5] == base
    hold, confirm = counts[True, 2.0]
    assert 3.5 * base[0] < hold < 4.5 * base[0] and 3.5 * base[1] < confirm < 4.5 * base[1]
