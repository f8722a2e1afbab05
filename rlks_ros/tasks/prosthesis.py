"""The impedance-tuning task on the simulated subject: Gymnasium `rlks_ros/ProsthesisTuning-v0`, and
the source samples that the knowledge is fitted to.

One step = one gait cycle of the simulated subject (`plant.GaitPlant`, heel strike to heel
strike). The task's rules come from `rlks_ros.tuning.task` and the safety envelope from
`rlks_ros.tuning.safety`, the same objects the tuning loop uses:

- Observation, float32 shape (4, 2): per phase (STF, STE, SWF, SWE) the normalised state
  [peak-angle error, duration error] / failure bound, clipped to [-1, 1]
  (`errors_to_observation` / `observation_to_errors` convert).
- Action, float32 shape (4, 3) in [-1, 1]: per phase adjustment of (K, B, theta_e), applied as
  the task's impedance step delta = u x 0.05 x |prescribed value|, then the safety envelope
  (bounds prescribed +- 50 %, K, B >= 0; at most 10 % of |prescribed| per cycle).
- Stage cost per phase (the task's): c_i = 25 (x_i1^2 + x_i2^2 + 0.01 sum_j u_ij^2);
  reward = -sum_i c_i; info["phase_costs"] has the c_i.
- Success (terminated): the task's rule, 7 of the last 10 cycles in tolerance in all four phases.
- Failure: the task's rule (a failed gait cycle, or an error past its failure bound). The trial
  restarts at the task's restart impedance (default ``last_safe``: the impedance of the last cycle
  that did not fail; ``trial_start``: the trial's initial impedance); info["failure"],
  info["failure_reason"], info["trial"]. After `max_trials` failed trials the episode terminates.
- Truncation after `max_cycles` gait cycles (default 200).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from rlks_ros.contract import N_PHASES, FeatureSpec, prescribed_impedance, validate_impedance
from rlks_ros.tuning.safety import SafetyEnvelope, SafetyLimits
from rlks_ros.tuning.task import (
    RESTARTS,
    Assessment,
    SuccessWindow,
    TaskConfig,
    adjust_impedance,
    assess,
    normalised_state,
    restart_impedance,
    stage_cost,
)
from sim_nodes.prosthesis.body import validate_body_weight
from sim_nodes.prosthesis.plant import GaitPlant, PlantCycle
from sim_nodes.prosthesis.walker import WalkerConfig

__all__ = ["TuningEnvConfig", "ProsthesisTuningEnv", "errors_to_observation", "observation_to_errors",
           "collect_source_samples", "collect_source_levels", "collect_source_box", "true_mean_errors",
           "PersonTruth", "person_mean_errors"]


@dataclass(frozen=True)
class TuningEnvConfig:
    """Settings of the tuning environment."""

    task: TaskConfig = field(default_factory=TaskConfig)
    """Cost, success rule, impedance step and feature spec (`rlks_ros.tuning.task`)."""
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    """Bounds and rate limit of the impedance."""
    restart: str = "last_safe"
    """Where a trial restarts after a failure: 'last_safe' or 'trial_start'."""
    max_cycles: int = 200
    """Gait cycles per episode before truncation."""
    max_trials: int = 50
    """Failed trials after which the episode terminates (the lab's limit)."""

    def __post_init__(self) -> None:
        if self.restart not in RESTARTS:
            raise ValueError(f"TuningEnvConfig.restart = {self.restart!r} is not allowed: one of {RESTARTS}")


def errors_to_observation(errors: ArrayLike, spec: FeatureSpec | None = None) -> NDArray[np.float32]:
    """(4, 2) raw errors [rad, s] -> normalised observation (the task's state, as float32)."""
    return normalised_state(errors, spec or FeatureSpec()).astype(np.float32)


def observation_to_errors(obs: ArrayLike, spec: FeatureSpec | None = None) -> NDArray[np.float64]:
    """Normalised observation (4, 2) or (8,) -> raw errors [rad, s] (4, 2)."""
    spec = spec or FeatureSpec()
    return np.asarray(obs, dtype=np.float64).reshape(N_PHASES, 2) * spec.failure_bounds


class ProsthesisTuningEnv(gym.Env):
    """Knee-impedance tuning task on the simulated subject (paper Sec. VII-C)."""

    # No gymnasium render modes: the `gui` flag opens PyBullet's own window instead (a
    # declared 'human' mode would make check_env open a window on headless machines).
    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        body_weight: float = 0.10,
        init_noise: float = 0.10,
        initial_impedance: ArrayLike | None = None,
        max_cycles: int | None = None,
        config: TuningEnvConfig | None = None,
        walker_config: WalkerConfig | None = None,
        prescribed: ArrayLike | None = None,
        render_mode: str | None = None,
        gui: bool = False,
        variability: float = 0.0,
        stride_seed: int = 0,
    ) -> None:
        """``variability``: the subject's stride-to-stride variation (0 none, 1 typical), its strides
        drawn with ``stride_seed``."""
        self.config = config or TuningEnvConfig()
        self.task = self.config.task
        if max_cycles is not None:
            if int(max_cycles) < 1:
                raise ValueError(f"max_cycles = {max_cycles!r} must be >= 1")
            self._max_cycles = int(max_cycles)
        else:
            self._max_cycles = self.config.max_cycles
        self.body_weight = validate_body_weight(body_weight)
        if not (0.0 <= float(init_noise) < 1.0):
            raise ValueError(f"init_noise = {init_noise!r} must be in [0, 1) (fraction)")
        self.init_noise = float(init_noise)
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r}; only None (use gui=True to watch)")
        self.render_mode = render_mode
        self.prescribed = (
            validate_impedance(prescribed, "prescribed") if prescribed is not None
            else prescribed_impedance()
        )
        self._fixed_start = (
            None if initial_impedance is None
            else validate_impedance(initial_impedance, "initial_impedance")
        )
        self.safety = SafetyEnvelope(self.prescribed, self.config.safety)
        self.lower, self.upper = self.safety.lower, self.safety.upper
        self.feature_spec = self.task.spec
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(N_PHASES, 2), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(N_PHASES, 3), dtype=np.float32)
        self._plant = GaitPlant(self.body_weight, None, walker_config, self.feature_spec, gui=gui,
                                variability=variability if variability else None, seed=stride_seed)
        self._window = SuccessWindow(self.task.success_window, self.task.success_count)
        self._impedance = self.prescribed.copy()
        self._trial_start = self.prescribed.copy()
        self._last_safe: NDArray[np.float64] | None = None

    # ------------------------------------------------------------------ helpers
    def clip_impedance(self, impedance: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Clip to the safety bounds; returns (clipped, per-parameter flags)."""
        imp = np.asarray(impedance, dtype=np.float64)
        clipped = self.safety.clip_to_bounds(imp)
        return clipped, clipped != imp

    def _info(self, res: PlantCycle, a: Assessment, costs: NDArray[np.float64],
              clipped: NDArray[np.bool_], action_clipped: NDArray[np.bool_]) -> dict[str, Any]:
        return {
            "errors": res.errors,
            "features": res.features,
            "in_tolerance": a.in_tolerance,
            "phase_costs": costs,
            "impedance": res.impedance.copy(),
            "clipped": clipped,
            "action_clipped": action_clipped,
            "failure": a.failed,
            "failure_reason": a.reason,
            "trial": self._trial,
            "cycle": self._cycle_count,
            "cycles_in_trial": self._cycles_in_trial,
            "success": self._window.success,
            "gait_failed": res.fell,
        }

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Options: "initial_impedance" (4, 3) array, or "exact": True (prescribed), or
        "noise": fraction overriding init_noise."""
        super().reset(seed=seed)
        options = options or {}
        if "initial_impedance" in options:
            start = validate_impedance(options["initial_impedance"], "initial_impedance")
        elif options.get("exact", False):
            start = self.prescribed.copy()
        elif self._fixed_start is not None:
            start = self._fixed_start.copy()
        else:
            noise = float(options.get("noise", self.init_noise))
            if not (0.0 <= noise < 1.0):
                raise ValueError(f"options['noise'] = {noise!r} must be in [0, 1)")
            u = self.np_random.uniform(-noise, noise, size=self.prescribed.shape)
            start = self.prescribed * (1.0 + u)
        start, clipped = self.clip_impedance(start)
        self._trial_start = start
        self._impedance = start.copy()
        self._last_safe = None
        self._trial = 1
        self._cycle_count = 0
        self._cycles_in_trial = 0
        self._window.clear()
        self._plant.reset(self._impedance)
        res = self._plant.run(self._impedance)
        a = assess(res.errors, res.fell, res.reason, self.feature_spec)
        if a.failed:  # a start that cannot walk: restart it once so the first step is clean
            self._plant.reset(self._impedance)
        costs = stage_cost(a.x, np.zeros((N_PHASES, 3)), self.task)
        info = self._info(res, a, costs, clipped, np.zeros((N_PHASES, 3), dtype=bool))
        if not a.failed:
            self._last_safe = self._impedance.copy()
        return a.x.astype(np.float32), info

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        u = np.asarray(action, dtype=np.float64)
        if u.shape != (N_PHASES, 3) and u.shape != (N_PHASES * 3,):
            raise ValueError(f"action must have shape (4, 3) or (12,), got {u.shape}")
        u = u.reshape(N_PHASES, 3)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action contains non-finite values: {u.tolist()}")
        u_c = np.clip(u, -1.0, 1.0)
        action_clipped = u_c != u
        proposed = adjust_impedance(self._impedance, u_c, self.prescribed, self.task.action_scale)
        result = self.safety.apply(self._impedance, proposed)
        self._impedance = result.command.copy()
        res = self._plant.run(self._impedance)
        self._cycle_count += 1
        self._cycles_in_trial += 1
        a = assess(res.errors, res.fell, res.reason, self.feature_spec)
        terminated = self._window.add(a)
        costs = stage_cost(a.x, u_c, self.task)
        info = self._info(res, a, costs, result.clipped, action_clipped)
        info["success"] = terminated
        if a.failed:
            self._trial += 1
            self._cycles_in_trial = 0
            self._impedance = restart_impedance(self.config.restart, self._trial_start, self._last_safe)
            info["trial"] = self._trial
            if self._trial > self.config.max_trials:
                terminated = True
        else:
            self._last_safe = self._impedance.copy()
        truncated = (not terminated) and self._cycle_count >= self._max_cycles
        return a.x.astype(np.float32), float(-costs.sum()), bool(terminated), bool(truncated), info

    def close(self) -> None:
        self._plant.close()


def collect_source_samples(body_weight: float, n: int, seed: int,
                           env_kwargs: dict[str, Any] | None = None) -> tuple[np.ndarray, ...]:
    """n transitions per phase, X (n, 4, 2), U (n, 4, 3), Xn (n, 4, 2), in normalised units.

    A transition that crosses a trial restart (the environment reset the impedance after a
    failure) is not a response to u_k and is left out.

    The simulated subject is deterministic, so the same arguments give bitwise the same samples: a
    process keeps the last few sets and hands out copies. Runs with the same index share their
    seed across methods and targets (`experiments.common.run_seed`), so a worker walks each set
    once instead of once per run.
    """
    return tuple(a.copy() for a in _walk(*_walk_key(body_weight, n, seed, env_kwargs))[:3])


def collect_source_levels(body_weight: float, n: int, seed: int,
                          env_kwargs: dict[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The same walk as `collect_source_samples` (the same arguments, the same cycles) as levels:
    E (m, 4, 2), the normalised errors of every cycle walked that did not fail, and A (m, 4, 3), the
    impedance it was walked at, as its offset from the prescribed one in steps (action units,
    (impedance - prescribed) / (action_scale |prescribed|); what the envelope applied, not what was
    asked). The fit of F_s on them is `knowledge.prosthesis.fit_coupled_levels`."""
    return tuple(a.copy() for a in _walk(*_walk_key(body_weight, n, seed, env_kwargs))[3:])


def _walk_key(body_weight: float, n: int, seed: int, env_kwargs: dict[str, Any] | None) -> tuple:
    return float(body_weight), int(n), int(seed), json.dumps(env_kwargs or {}, sort_keys=True)


@functools.lru_cache(maxsize=16)
def _walk(body_weight: float, n: int, seed: int, env_kwargs: str) -> tuple[np.ndarray, ...]:
    """The source's random walk: X, U, Xn (`collect_source_samples`) and E, A (`collect_source_levels`)."""
    rng = np.random.default_rng(seed)
    env = ProsthesisTuningEnv(body_weight=body_weight, stride_seed=seed, **json.loads(env_kwargs))
    width = env.task.action_scale * np.abs(env.prescribed)
    E: list[np.ndarray] = []
    A: list[np.ndarray] = []

    def level(x: Any, info: dict[str, Any]) -> None:
        if not info["failure"]:
            E.append(np.asarray(x, dtype=np.float64))
            A.append(np.divide(info["impedance"] - env.prescribed, width, out=np.zeros_like(width),
                               where=width > 0))

    try:
        x, info = env.reset(seed=int(rng.integers(2**31)))
        level(x, info)
        X, U, Xn = [], [], []
        while len(X) < n:
            u = rng.uniform(-1.0, 1.0, size=(4, 3))
            x_next, _, terminated, truncated, info = env.step(u)
            level(x_next, info)
            X.append(np.asarray(x, dtype=np.float64))
            U.append(u)
            Xn.append(np.asarray(x_next, dtype=np.float64))
            x = x_next
            if info["failure"]:
                # the next cycle starts from the trial's initial impedance: measure it, no sample
                x, _, terminated, truncated, info = env.step(np.zeros((4, 3)))
                level(x, info)
            if terminated or truncated:
                x, info = env.reset()
                level(x, info)
        out = tuple(np.array(a) for a in (X, U, Xn)) + (np.array(E).reshape(-1, 4, 2),
                                                       np.array(A).reshape(-1, 4, 3))
    finally:
        env.close()
    for a in out:
        a.setflags(write=False)
    return out


def collect_source_box(body_weight: float, n: int, seed: int,
                       env_kwargs: dict[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The source subject walked one cycle at each of ``n`` impedances drawn uniformly in the box
    the subjects start in (prescribed x (1 + U(-init_noise, init_noise)) per parameter, the
    ``init_noise`` of ``env_kwargs``): E (m, 4, 2) and A (m, 4, 3) as `collect_source_levels` gives
    them, the cycles that did not fail. A design for the levels fit of F_s
    (`knowledge.prosthesis.fit_coupled_levels`) in place of the random walk: the walk's offsets drift
    as it goes (a random walk's spread grows with its length) and its cycles follow one another, so
    its fit of a sensitivity that changes from place to place averages over wherever the walk went;
    the box covers the impedances a subject's tuning starts from, evenly. The plant is static, so a
    cycle at a new impedance is that impedance's own. The same arguments give bitwise the same
    cycles."""
    return tuple(a.copy() for a in _box(*_walk_key(body_weight, n, seed, env_kwargs)))


@functools.lru_cache(maxsize=16)
def _box(body_weight: float, n: int, seed: int, env_kwargs: str) -> tuple[np.ndarray, np.ndarray]:
    kwargs = json.loads(env_kwargs)
    noise = float(kwargs.get("init_noise", 0.10))
    variability = float(kwargs.get("variability", 0.0))
    if not 0.0 < noise < 1.0:
        raise ValueError(f"init_noise = {noise!r} is not allowed for the box of the source's design: (0, 1)")
    task = TuningEnvConfig().task
    spec = task.spec
    prescribed = prescribed_impedance()
    width = task.action_scale * np.abs(prescribed)
    rng = np.random.default_rng(seed)
    E: list[np.ndarray] = []
    A: list[np.ndarray] = []
    with GaitPlant(validate_body_weight(body_weight), prescribed, spec=spec,
                   variability=variability if variability else None, seed=seed) as plant:
        for _ in range(int(n)):
            imp = prescribed * (1.0 + rng.uniform(-noise, noise, size=prescribed.shape))
            r = plant.run(imp)
            if not assess(r.errors, r.fell, r.reason, spec).failed:
                E.append(normalised_state(r.errors, spec))
                A.append(np.divide(imp - prescribed, width, out=np.zeros_like(width), where=width > 0))
    out = (np.array(E).reshape(-1, 4, 2), np.array(A).reshape(-1, 4, 3))
    for a in out:
        a.setflags(write=False)
    return out


def true_mean_errors(body_weight: float, impedance: ArrayLike, cycles: int = 3,
                     spec: FeatureSpec | None = None) -> tuple[NDArray[np.float64], bool]:
    """The truth a simulator knows and a clinic does not: the noise-free mean gait's errors (4, 2)
    at ``impedance`` (the deterministic plant, variability 0, over ``cycles`` cycles after its
    warm-up), and whether any of those cycles failed."""
    spec = spec or FeatureSpec()
    imp = validate_impedance(impedance, "impedance")
    with GaitPlant(body_weight, imp, spec=spec, variability=0.0) as plant:
        runs = [plant.run(imp) for _ in range(int(cycles))]
    failed = any(assess(r.errors, r.fell, r.reason, spec).failed for r in runs)
    return np.mean([r.errors for r in runs], axis=0), failed


@dataclass(frozen=True)
class PersonTruth:
    """A person's long-run mean gait at one impedance (`person_mean_errors`)."""

    errors: NDArray[np.float64]
    """(4, 2) mean errors over the strides that did not fail."""
    se: NDArray[np.float64]
    """(4, 2) their standard errors."""
    failed: int
    """Strides that failed."""
    strides: int
    """Strides walked."""

    @property
    def failed_share(self) -> float:
        """The share of strides that failed, as the records carry it (1 - the share walked)."""
        return 1.0 - (self.strides - self.failed) / self.strides

    def in_tolerance(self, spec: FeatureSpec) -> bool:
        """Every feature's mean inside its tolerance, and at most 1 stride in 20 failed (counted in
        whole strides: 3 of 60 is 1 in 20, where the share in floating point is a hair above 0.05)."""
        return 20 * self.failed <= self.strides and bool(np.all(np.abs(self.errors) < spec.tolerances))


def person_mean_errors(body_weight: float, impedance: ArrayLike, cycles: int, variability: float,
                       seed: int, spec: FeatureSpec | None = None) -> PersonTruth:
    """The truth about a person whose strides vary: their mean gait at ``impedance`` over ``cycles``
    strides drawn with ``seed`` (the same seed at two impedances gives the same strides, so their
    difference is measured with common random numbers). A clinic sees only the strides walked; the
    simulator can walk the same person as long as it likes."""
    return _person_mean(float(body_weight), validate_impedance(impedance, "impedance").tobytes(), int(cycles),
                        float(variability), int(seed), spec or FeatureSpec())


@functools.lru_cache(maxsize=64)
def _person_mean(body_weight: float, impedance: bytes, cycles: int, variability: float, seed: int,
                 spec: FeatureSpec) -> PersonTruth:
    imp = np.frombuffer(impedance, dtype=np.float64).reshape(4, 3)
    with GaitPlant(body_weight, imp, spec=spec, variability=variability, seed=seed) as plant:
        runs = [plant.run(imp) for _ in range(cycles)]
    ok = [r.errors for r in runs if not assess(r.errors, r.fell, r.reason, spec).failed]
    failed = len(runs) - len(ok)
    if len(ok) < 2:
        nan = np.full((4, 2), np.nan)
        return PersonTruth(nan, nan, failed, len(runs))
    e = np.asarray(ok, dtype=np.float64)
    return PersonTruth(e.mean(axis=0), e.std(axis=0, ddof=1) / np.sqrt(len(e)), failed, len(runs))
