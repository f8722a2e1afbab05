"""The simulated subject as a tuning plant: one gait cycle per impedance, its features out.

`GaitPlant` wraps the walker with what every user of it needs, defined once: the gait node
(the ROS plant), the tuning environment and the experiments all run cycles through it. It reports
what the walker did; judging the cycle (failure bounds, tolerance) is the task's
(`rlks_ros.tuning.task.assess`), as for a real device.

- ``run(impedance)`` runs one gait cycle (prosthetic heel strike to the next) and returns a
  `PlantCycle`: features, errors against the contract's targets, and whether the walker failed and
  why (fall, buckle, timeout, missing phase, simulator error);
- a walker failure rebuilds the walker before the next cycle, warmed up with the next impedance:
  the subject keeps walking;
- non-finite features never leave it: they become 0 and the cycle a walker failure.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rlks_ros.contract import FeatureSpec, validate_impedance
from sim_nodes.prosthesis.stream import KneeStreamer
from sim_nodes.prosthesis.walker import GaitCycleResult, ProsthesisWalker, WalkerConfig

__all__ = ["GaitPlant", "PlantCycle"]


@dataclass(frozen=True)
class PlantCycle:
    """One simulated gait cycle."""

    cycle: int
    """Cycle counter from 0 (the first cycle, at the initial impedance)."""
    impedance: NDArray[np.float64]
    """(4, 3) the impedance the cycle ran with."""
    features: NDArray[np.float64]
    """(4, 2) [peak angle rad, duration s] per phase (0 for a missing phase)."""
    errors: NDArray[np.float64]
    """(4, 2) features - targets."""
    fell: bool
    """The walker failed (fall, buckle, timeout, missing phase, ...); it is rebuilt before the next
    cycle. An error past a failure bound is not a walker failure (`rlks_ros.tuning.task.assess`)."""
    reason: str
    """Why the walker failed ('' when it did not)."""
    duration_s: float
    """Simulated duration of the cycle, s (0 after a simulator error)."""
    cpu_s: float
    """CPU time the cycle took."""


class GaitPlant:
    """A simulated subject of one body weight (module docstring)."""

    def __init__(self, body_weight: float, initial_impedance: ArrayLike | None = None,
                 walker_config: WalkerConfig | None = None, spec: FeatureSpec | None = None,
                 gui: bool = False, variability: float | None = None, seed: int = 0) -> None:
        """``initial_impedance``: warm the walker up with it now; None: the first ``run`` (or
        ``reset``) does. ``variability``: the subject's stride-to-stride variation
        (`walker.StrideVariability`: 0 none, 1 typical), its strides drawn with ``seed``;
        None: as ``walker_config`` says."""
        self.spec = spec or FeatureSpec()
        self.body_weight = float(body_weight)
        cfg = walker_config or WalkerConfig()
        if variability is not None:
            cfg = replace(cfg, variability=replace(cfg.variability, level=float(variability), seed=int(seed)))
        self.variability = cfg.variability
        self._walker = ProsthesisWalker(self.body_weight, cfg, gui=gui)
        self._needs_reset = initial_impedance is None
        if initial_impedance is not None:
            self._walker.reset(validate_impedance(initial_impedance, "initial_impedance"))
        self.cycle = -1
        self.falls = 0
        self.last_result: GaitCycleResult | None = None
        """The walker's record of the last cycle (its samples; None after a simulator error)."""

    def reset(self, impedance: ArrayLike) -> None:
        """Restart the walker (warmed up) at ``impedance``; the cycle counter goes on."""
        self._walker.reset(validate_impedance(impedance, "impedance"))
        self._needs_reset = False

    def run(self, impedance: ArrayLike) -> PlantCycle:
        """One gait cycle with ``impedance`` (4, 3); ValueError for an invalid impedance."""
        imp = validate_impedance(impedance, "impedance")
        cpu0 = time.process_time()
        if self._needs_reset:
            self._walker.reset(imp)
            self._needs_reset = False
        self.last_result = None
        try:
            res = self._walker.run_cycle(imp)
            self.last_result = res
            features = np.asarray(res.features, dtype=np.float64)
            walker_failed, reason, duration = bool(res.failed), str(res.reason), float(res.duration_s)
        except Exception as exc:  # noqa: BLE001 - a simulator error is reported as a failure
            features = np.zeros((4, 2))
            walker_failed, reason, duration = True, f"simulator error: {exc}", 0.0
        if not np.all(np.isfinite(features)):
            features = np.where(np.isfinite(features), features, 0.0)
            walker_failed, reason = True, reason or "non_finite"
        if walker_failed:
            self._needs_reset = True
            self.falls += 1
        self.cycle += 1
        return PlantCycle(self.cycle, imp, features, features - self.spec.targets, walker_failed,
                          reason if walker_failed else "", duration, time.process_time() - cpu0)

    @property
    def weight_n(self) -> float:
        """The subject's weight, N (the unit of the stream's load; known once the walker was reset)."""
        return self._walker.weight_n

    def streamer(self, rate_hz: float | None = None, with_phase: bool = True,
                 start_ns: int = 0) -> KneeStreamer:
        """A `stream.KneeStreamer` of this subject's cycles (feed it `last_result` after each run)."""
        return KneeStreamer(self._walker.config.dt, self._walker.weight_n, rate_hz, start_ns=start_ns,
                            with_phase=with_phase)

    def close(self) -> None:
        self._walker.close()

    def __enter__(self) -> GaitPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
