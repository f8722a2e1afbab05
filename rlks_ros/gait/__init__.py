"""A knee's gait cycles: its phases, a cycle's features and the cycles of a joint-angle stream.

numpy only (no pybullet, torch or rclpy), so a device driver and the gait-cycle node load it cheaply.

- `phases.PhaseMachine`: the finite-state controller's phase rules (load and knee angle/velocity
  thresholds with hysteresis and minimum phase times), shared by the simulated knee, the
  gait-cycle node and the Open Source Leg adapter (its state machine's criteria);
- `features.cycle_features`: a cycle's peak angles and phase durations, and whether its phases came
  in order: the one definition of the features, used by the simulator and by the stream's cycles;
- `stream.CycleSegmenter`: the gait cycles of a stream of knee samples, each checked (dropped
  samples, gaps, stamps out of order, non-finite values, missing or extra phases, implausible
  durations); `stream.StampPairing` pairs a joint state with the load sample of the same stamp.
"""

from rlks_ros.gait.features import CycleFeatures, cycle_features, phase_features
from rlks_ros.gait.phases import PhaseMachine, PhaseMachineConfig
from rlks_ros.gait.stream import CycleSegmenter, KneeSample, StampPairing, StreamCycle, StreamLimits

__all__ = ["CycleFeatures", "CycleSegmenter", "KneeSample", "PhaseMachine", "PhaseMachineConfig",
           "StampPairing", "StreamCycle", "StreamLimits", "cycle_features", "phase_features"]
