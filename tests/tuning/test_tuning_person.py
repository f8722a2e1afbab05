"""The loop with a person whose strides vary (`PersonConfig`), on the toy linear plant of
test_tuning_model with stride noise: it holds to see the mean gait, declares success on it, and its
safeguard undoes a step that made things worse."""

from __future__ import annotations

import numpy as np
from test_tuning_model import BOUNDS, J, P, true_model

from rlks_ros.contract import FeatureSpec
from rlks_ros.tuning.learner import TunerConfig, mode_config
from rlks_ros.tuning.loop import DecisionKind, FeatureSample, LoopConfig, PersonConfig, TuningLoop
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


def tune(model, seed: int, sd: np.ndarray = SD, cycles: int = 150):
    target = P * (1 + np.random.default_rng(seed).uniform(-0.12, 0.12, P.shape))
    plant = noisy_plant(target, sd, seed)
    loop = TuningLoop(P, LoopConfig(learner=mode_config(TunerConfig(), "model"), person=PersonConfig()),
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
    """Five subjects (1 deg / 10 ms stride SD): each declares success, its true mean gait at the end
    is inside the tolerance, and the loop held the impedance for the estimate on the way."""
    for seed in range(5):
        loop, plant, target, kinds, d = tune(true_model(), seed)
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
    impedance the loop leaves the person at (`TuningLoop.leave`) is truly no worse than the start."""
    wrong = true_model()
    wrong.weights[:, 8:20] *= -1.0
    for seed in range(3):
        loop, plant, target, kinds, d = tune(wrong, seed, cycles=60)
        assert DecisionKind.UNDO in kinds, seed
        assert _true_cost(plant, loop.leave()) <= _true_cost(plant, P), seed
