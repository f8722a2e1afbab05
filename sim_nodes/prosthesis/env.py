"""Gymnasium environment `sim_nodes/ProsthesisTuning-v0`: tune the knee impedance.

One step = one gait cycle of the walker (prosthetic heel strike to the next).

- Observation, float32 shape (4, 2): per phase (STF, STE, SWF, SWE) the
  [peak-angle error, duration error] of the last cycle divided by the failure bounds
  (2 x [7, 5, 6, 4] deg; 0.2 s), clipped to [-1, 1]. Error = measured - target, angles
  flexion positive. `errors_to_observation` / `observation_to_errors` convert.
- Action, float32 shape (4, 3) in [-1, 1]: per phase adjustment of (K, B, theta_e),
  applied as delta = u x 0.05 x |prescribed value|.
- Stage cost per phase i: c_i = w (x_i1^2 + x_i2^2 + r sum_j u_ij^2), w = 25, r = 0.01
  (the lab's quadratic form); reward = -sum_i c_i; info["phase_costs"] has the c_i.
- Success (terminated): at least 7 of the last 10 cycles in tolerance for all four
  phases (|peak error| < 1 deg and |duration error| < 0.02 s).
- Failure: |peak error| >= the bound, |duration error| >= 0.2 s, or a failed gait cycle
  (fall, missing phase, ...). It restarts the trial: the walker and the impedance go back
  to the trial's initial impedance; info["failure"], info["failure_reason"], info["trial"].
  After `max_trials` failed trials the episode terminates unsuccessfully.
- Truncation after `max_cycles` gait cycles (default 200).
- The impedance is clipped to the safe bounds [max(0, (1 - band) p), (1 + band) p] around
  each prescribed value p (|p| for the width); info["clipped"] flags each parameter.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from sim_nodes.prosthesis.body import validate_body_weight
from sim_nodes.prosthesis.features import FeatureSpec
from sim_nodes.prosthesis.phases import N_PHASES, validate_impedance
from sim_nodes.prosthesis.prescribed import prescribed_impedance
from sim_nodes.prosthesis.walker import GaitCycleResult, ProsthesisWalker, WalkerConfig


@dataclass(frozen=True)
class TuningEnvConfig:
    """Task settings of the tuning environment."""

    action_scale: float = 0.05
    """Impedance change per unit action, fraction of |prescribed value|."""
    safe_band: float = 0.5
    """Safe bounds: prescribed value +- this fraction of its magnitude (K, B >= 0)."""
    cost_weight: float = 25.0
    """w in c_i = w (x1^2 + x2^2 + r |u|^2)."""
    action_cost: float = 0.01
    """r in c_i = w (x1^2 + x2^2 + r |u|^2)."""
    success_window: int = 10
    """Cycles looked back on for success."""
    success_count: int = 7
    """In-tolerance cycles needed within the window."""
    max_cycles: int = 200
    """Gait cycles per episode before truncation."""
    max_trials: int = 50
    """Failed trials after which the episode terminates (the lab's limit)."""
    spec: FeatureSpec = field(default_factory=FeatureSpec)
    """Targets, tolerances and failure bounds."""


def errors_to_observation(
    errors: ArrayLike, spec: FeatureSpec | None = None
) -> NDArray[np.float32]:
    """(4, 2) raw errors [rad, s] -> normalised observation (clipped to [-1, 1])."""
    spec = spec or FeatureSpec()
    x = np.asarray(errors, dtype=np.float64) / spec.failure_bounds
    return np.clip(x, -1.0, 1.0).astype(np.float32)


def observation_to_errors(obs: ArrayLike, spec: FeatureSpec | None = None) -> NDArray[np.float64]:
    """Normalised observation (4, 2) or (8,) -> raw errors [rad, s] (4, 2)."""
    spec = spec or FeatureSpec()
    return np.asarray(obs, dtype=np.float64).reshape(N_PHASES, 2) * spec.failure_bounds


class ProsthesisTuningEnv(gym.Env):
    """Knee-impedance tuning task on the PyBullet walker (paper Sec. VII-C)."""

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
    ) -> None:
        self.config = config or TuningEnvConfig()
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
        width = self.config.safe_band * np.abs(self.prescribed)
        self.lower = self.prescribed - width
        self.lower[:, :2] = np.maximum(self.lower[:, :2], 0.0)
        self.upper = self.prescribed + width
        self.feature_spec = self.config.spec
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(N_PHASES, 2), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(N_PHASES, 3), dtype=np.float32)
        self._walker = ProsthesisWalker(
            self.body_weight, walker_config, gui=gui
        )
        self._history: deque[bool] = deque(maxlen=self.config.success_window)
        self._impedance = self.prescribed.copy()
        self._trial_start = self.prescribed.copy()

    # ------------------------------------------------------------------ helpers
    def clip_impedance(self, impedance: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Clip to the safe bounds; returns (clipped, per-parameter flags)."""
        imp = np.asarray(impedance, dtype=np.float64)
        clipped = np.clip(imp, self.lower, self.upper)
        return clipped, clipped != imp

    def _cycle(self) -> tuple[GaitCycleResult, NDArray[np.float64], bool, str]:
        res = self._walker.run_cycle(self._impedance)
        err = res.features - self.feature_spec.targets
        bounds = self.feature_spec.failure_bounds
        reason = res.reason
        failed = res.failed
        if not failed and np.any(np.abs(err) >= bounds):
            failed = True
            bad = np.argwhere(np.abs(err) >= bounds)
            reason = "bound:" + ",".join(
                f"{('STF', 'STE', 'SWF', 'SWE')[i]}.{('peak', 'duration')[j]}" for i, j in bad
            )
        return res, err, failed, reason

    def _info(self, res, err, failed, reason, costs, clipped, action_clipped) -> dict[str, Any]:
        tol = self.feature_spec.tolerances
        in_tol = np.all(np.abs(err) < tol, axis=1) & ~np.full(N_PHASES, failed)
        return {
            "errors": err,
            "features": res.features,
            "in_tolerance": in_tol,
            "phase_costs": costs,
            "impedance": self._impedance.copy(),
            "clipped": clipped,
            "action_clipped": action_clipped,
            "failure": failed,
            "failure_reason": reason,
            "trial": self._trial,
            "cycle": self._cycle_count,
            "cycles_in_trial": self._cycles_in_trial,
            "success": self._success(),
            "gait_failed": res.failed,
        }

    def _success(self) -> bool:
        return sum(self._history) >= self.config.success_count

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
        self._trial = 1
        self._cycle_count = 0
        self._cycles_in_trial = 0
        self._history.clear()
        self._walker.reset(self._impedance)
        res, err, failed, reason = self._cycle()
        if failed:  # a start that cannot walk: restart it once so the first step is clean
            self._walker.reset(self._impedance)
        obs = errors_to_observation(err, self.feature_spec)
        costs = self.config.cost_weight * np.sum(obs.astype(np.float64) ** 2, axis=1)
        info = self._info(res, err, failed, reason, costs, clipped,
                          np.zeros((N_PHASES, 3), dtype=bool))
        return obs, info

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
        proposed = self._impedance + u_c * self.config.action_scale * np.abs(self.prescribed)
        self._impedance, clipped = self.clip_impedance(proposed)
        res, err, failed, reason = self._cycle()
        self._cycle_count += 1
        self._cycles_in_trial += 1
        tol = self.feature_spec.tolerances
        all_in = (not failed) and bool(np.all(np.abs(err) < tol))
        self._history.append(all_in)
        obs = errors_to_observation(err, self.feature_spec)
        x = obs.astype(np.float64)
        c = self.config
        costs = c.cost_weight * (np.sum(x**2, axis=1) + c.action_cost * np.sum(u_c**2, axis=1))
        info = self._info(res, err, failed, reason, costs, clipped, action_clipped)
        terminated = self._success()
        if failed:
            self._trial += 1
            self._cycles_in_trial = 0
            self._history.clear()
            self._impedance = self._trial_start.copy()
            self._walker.reset(self._impedance)
            info["trial"] = self._trial
            if self._trial > c.max_trials:
                terminated = True
        truncated = (not terminated) and self._cycle_count >= self._max_cycles
        return obs, float(-costs.sum()), bool(terminated), bool(truncated), info

    def close(self) -> None:
        self._walker.close()
