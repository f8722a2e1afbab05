"""PyBullet knee-prosthesis gait simulator: the plant of the impedance-tuning task.

- `walker.ProsthesisWalker`: planar human-prosthesis walker with a load-bearing prosthetic
  knee and event-driven gait timing; `run_cycle(impedance)`. Design and measurements:
  README.md in this folder.
- `stream.KneeStreamer`: the walker's cycles as the sample stream a powered knee publishes.
  The phase machine and a cycle's features are the contract's (`rlks_ros.gait`).
- `plant.GaitPlant`: the walker as a tuning plant (one gait cycle per impedance).
- `sensitivity.sensitivity_report`, `sensitivity.initial_tolerance_fraction`,
  `sensitivity.benchmark_speed`.
- `calibrate.calibrate_impedance`: the offline calibration (also at other body weights).
"""

from rlks_ros.contract import (
    PHASE_NAMES,
    FeatureSpec,
    Phase,
    load_prescribed,
    prescribed_impedance,
    validate_impedance,
)
from sim_nodes.prosthesis.walker import GaitCycleResult, ProsthesisWalker, WalkerConfig

__all__ = [
    "PHASE_NAMES",
    "FeatureSpec",
    "GaitCycleResult",
    "Phase",
    "ProsthesisWalker",
    "WalkerConfig",
    "load_prescribed",
    "prescribed_impedance",
    "validate_impedance",
]
